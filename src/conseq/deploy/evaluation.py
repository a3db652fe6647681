"""A trained run's policies on fresh episodes: the named seed ranges (screening, held out), the
policy modes, and :func:`evaluate_run`, the one loop behind ``conseq evaluate`` and the report's
fresh-episode tables (it rolls each agent out with :func:`conseq.env.rollout.rollout`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from conseq.env.rollout import Rollout, rollout

#: Seed of the first fresh episode (episode i: ``FRESH_SEED + i``): far from the training
#: evaluations' seeds (``eval_seed``, 1,000,000 by default) and from the training seeds. These are
#: the *screening* episodes: every research round and table before issue 31 chose on them.
FRESH_SEED = 2_000_000
#: Seed of the first held-out episode (episode i: ``HELD_OUT_SEED + i``, i < :data:`RANGE`): no
#: screen, research round or tuning has used them; final numbers only (docs/spec.md, section 8).
HELD_OUT_SEED = 7_000_000
#: Episodes in each named range (screening, held-out).
RANGE = 1_000_000
#: Training seeds for confirmations of a finished choice, never for screening: 20-29 (spent by the
#: confirmations of docs/spec.md section 8), 30-39 (named when 20-29 ran out), 40-59 (named when
#: 30-39 ran out), 60-79 (named when 40-59 ran out; all used since) and 80-99 (named when 60-79
#: ran out).
HELD_OUT_TRAINING_SEEDS = range(20, 100)

#: The ways a trained policy is run on fresh episodes: name -> TrainedPolicy keyword arguments.
POLICY_MODES = {
    "deterministic": {},
    "stochastic": {"stochastic": True},
    "deterministic + def1": {"selection": "def1"},
    "deterministic + critic": {"selection": "critic"},
}

#: Short names of the :data:`POLICY_MODES` (``conseq evaluate --mode``): a deployment selection
#: (``none``, ``def1``, ``critic``) stands for the deterministic policy with it.
MODE_NAMES = {
    "deterministic": "deterministic",
    "none": "deterministic",
    "stochastic": "stochastic",
    "def1": "deterministic + def1",
    "critic": "deterministic + critic",
}


def parse_modes(names: Sequence[str], available: Sequence[str] = tuple(POLICY_MODES)) -> tuple[str, ...]:
    """The :data:`POLICY_MODES` that ``names`` ask for, in their order without repeats: each a
    short name of :data:`MODE_NAMES`, a mode's full name, a comma-separated list of those, or
    ``all`` (every mode in ``available``). ValueError names an unknown one."""
    out: list[str] = []
    for name in (part.strip() for text in names for part in str(text).split(",")):
        if name == "all":
            wanted = list(available)
        elif name in MODE_NAMES or name in POLICY_MODES:
            wanted = [MODE_NAMES.get(name, name)]
        else:
            raise ValueError(f"unknown mode {name!r}; valid modes: {', '.join([*MODE_NAMES, 'all'])}")
        out += [m for m in wanted if m not in out]
    if not out:
        raise ValueError(f"no mode given; valid modes: {', '.join([*MODE_NAMES, 'all'])}")
    return tuple(out)


def available_modes(run_dir) -> tuple[str, ...]:
    """The :data:`POLICY_MODES` the run's ``policy.pt`` supports: the critic's pick needs the
    critics, which policies saved before them lack."""
    import torch

    blob = torch.load(Path(run_dir) / "policy.pt", weights_only=True)
    return tuple(m for m, kw in POLICY_MODES.items() if kw.get("selection") != "critic" or "critic" in blob)


def run_backend(
    config: dict, backend: str | None = None, backend_options: dict | None = None
) -> tuple[str, dict]:
    """The backend and its options a run is evaluated on: ``backend`` (default: the run's, from its
    ``config``), with the run's backend options where it is the run's backend, and
    ``backend_options`` over them."""
    trained = config.get("backend", "kinematic")
    name = trained if backend is None else backend
    options = dict(config.get("backend_options", {})) if name == trained else {}
    return name, {**options, **(backend_options or {})}


def evaluate_run(
    run_dir,
    episodes: int,
    seed: int = FRESH_SEED,
    noise_seed: int = 0,
    modes: tuple[str, ...] | None = None,
    agents: Sequence[int] | None = None,
    backend: str | None = None,
    backend_options: dict | None = None,
) -> dict[str, dict[int, Rollout]]:
    """Agents of the finished run in ``run_dir`` on the same ``episodes`` fresh episodes (episode
    ``i`` seeded ``seed + i``), in each of ``modes`` (names of :data:`POLICY_MODES`; default all
    the run's policy supports, :func:`available_modes`): mode -> agent seed -> Rollout.

    ``agents``: the agents' seeds (default: every agent of the run). The environment is the run's
    task with its task options, on the run's backend, or on ``backend`` with ``backend_options``
    (:func:`run_backend`): a policy trained on the kinematic simulator run in physics. The
    stochastic, def1 and critic modes draw their policy samples from ``noise_seed``.
    This is the one loop behind ``conseq evaluate`` and the report's fresh-episode table."""
    from conseq.deploy.policy import TrainedPolicy
    from conseq.run.rundir import RunDir

    config = RunDir(run_dir).read_config()
    name, options = run_backend(config, backend, backend_options)
    out: dict[str, dict[int, Rollout]] = {}
    for mode in modes or available_modes(run_dir):
        out[mode] = {}
        for agent_seed in config["seeds"] if agents is None else agents:
            policy = TrainedPolicy(run_dir, agent_seed, noise_seed=noise_seed, **POLICY_MODES[mode])
            out[mode][int(agent_seed)] = rollout(
                policy.act,
                config["task"],
                episodes,
                seed,
                config.get("task_options", {}),
                name,
                options,
            )
    return out
