"""Rolling out a policy on fresh episodes: success, time-outs and stalls.

:func:`rollout` runs ``episodes`` episodes of one task at once (a :class:`TaskBatch`), episode
``i`` reset with ``seeding.np_random(seed + i)`` (the same episode as ``env.reset(seed=seed+i)``
of the Gymnasium environment, and as :mod:`conseq.planner` plans), acting with any function from
observations (N, obs_dim) to actions (N, 3), such as :meth:`conseq.policy.TrainedPolicy.act`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from gymnasium.utils import seeding

from conseq.batch import TaskBatch
from conseq.tasks import EpisodeClock

#: Steps over which a stalled arm's flange travel is summed.
STALL_WINDOW = 5
#: Flange travel [m] over the last :data:`STALL_WINDOW` steps below which a timed-out arm stalled.
STALL_DISTANCE = 0.005


@dataclass(frozen=True)
class Rollout:
    """Per-episode outcomes (episodes,): success, timed out (no termination in 50 steps), stalled
    (timed out with the flange nearly still at the end), steps taken, return, and the final
    Euclidean distance [m] of the flange to the task's target."""

    success: np.ndarray
    timed_out: np.ndarray
    stalled: np.ndarray
    steps: np.ndarray
    returns: np.ndarray
    final_distance: np.ndarray

    @property
    def success_rate(self) -> float:
        return float(self.success.mean())


def rollout(
    act: Callable[[np.ndarray], np.ndarray],
    task: str,
    episodes: int,
    seed: int,
    task_options: dict | None = None,
    backend: str = "kinematic",
    backend_options: dict | None = None,
    stall_distance: float = STALL_DISTANCE,
    seeds: Sequence[int] | None = None,
) -> Rollout:
    """Run ``episodes`` episodes of ``task`` with ``act``, side by side; episode ``i`` is seeded
    ``seed + i``, or ``seeds[i]`` when ``seeds`` is given (then ``seed`` is unused)."""
    seeds = [seed + i for i in range(episodes)] if seeds is None else list(seeds)
    if len(seeds) != episodes:
        raise ValueError(f"need {episodes} seeds, got {len(seeds)}")
    env = TaskBatch(task, episodes, backend, task_options, backend_options)
    env.reset(np.arange(episodes), [seeding.np_random(s)[0] for s in seeds])
    clock = EpisodeClock(episodes)  # all episodes start together: one clock reading for all
    ended, success = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    steps = np.zeros(episodes, dtype=np.int64)
    returns, final_distance = np.zeros(episodes), np.zeros(episodes)
    recent = np.zeros((STALL_WINDOW, episodes))  # flange travel [m] of the last steps
    truncated = np.zeros(episodes, dtype=bool)
    while not (ended.all() or truncated.all()):
        action = np.asarray(act(env.observation()), dtype=np.float64)
        reward, terminated, succ, info = env.step(np.clip(action, -1.0, 1.0))
        live = ~ended
        recent[clock.elapsed[0] % STALL_WINDOW, live] = info["step_distance"][live]
        steps[live] += 1
        returns[live] += reward[live]
        final_distance[live] = info["distance"][live]
        success |= live & succ
        ended |= terminated
        truncated = clock.tick()
    timed_out = ~ended
    stalled = timed_out & (recent.sum(0) < stall_distance)
    return Rollout(success, timed_out, stalled, steps, returns, final_distance)


#: Seed of the first fresh episode (episode i: ``FRESH_SEED + i``): far from the training
#: evaluations' seeds (``eval_seed``, 1,000,000 by default) and from the training seeds. These are
#: the *screening* episodes: every research round and table before issue 31 chose on them.
FRESH_SEED = 2_000_000
#: Seed of the first held-out episode (episode i: ``HELD_OUT_SEED + i``, i < :data:`RANGE`): no
#: screen, research round or tuning has used them; final numbers only (docs/spec.md, section 8).
HELD_OUT_SEED = 7_000_000
#: Episodes in each named range (screening, held-out).
RANGE = 1_000_000
#: Training seeds no screen or research round has trained on: confirmations of a finished choice.
HELD_OUT_TRAINING_SEEDS = range(20, 30)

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
    from conseq.policy import TrainedPolicy
    from conseq.rundir import RunDir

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
