"""The head-to-head: the recipes a user of the field would pick instead, against the strong recipe.

Peers, each from its published hyperparameters:

- ``sac_her``: SB3 SAC + HerReplayBuffer (RL Zoo ``her.yml``, FetchReach-v1, SAC, the zoo's
  reaching goal task; its panda-gym entries use the same values): 256-256 networks, lr 1e-3, batch
  256, gamma 0.95, 1,000 random warm-up steps, ``future`` goals 4 per transition, observations
  normalised (VecNormalize).
- ``tqc_her``: sb3-contrib TQC + HerReplayBuffer (zoo ``tqc.yml``, FetchReach-v1): as above with
  64-64 networks and one critic of 25 quantiles.
- ``crossq``: sbx's CrossQ (sbx-rl 0.28, JAX; ``pip install sbx-rl``, imported only inside a
  crossq job), with sbx's own defaults (the zoo has no goal-task entry for it): lr 1e-3 for actor
  and critics (Adam, b1 0.5), batch 256, gamma 0.99, 100 random warm-up steps, one update per
  step, the actor and the entropy coefficient updated every 3rd (``policy_delay`` 3), actor 256-256,
  two critics 1024-1024 (the paper's are 2048 wide), batch renormalisation in actor and critics
  (momentum 0.99, renormalisation warm-up 100,000 steps), no target networks, entropy target
  -|A| = -3. It takes no goal dictionaries: no HER, and no VecNormalize (its batch
  renormalisation normalises its inputs); it learns on the flat environment. Its screen starts
  from critics 256-256 (``qf256``), about 10x faster a step on CPU cores than 1024 wide
  (peers_grid.toml says what each width costs).

The HER peers run on the goal-dictionary environments of :mod:`conseq.env.wrappers`, on two
observations: ``zoo`` (the thesis's observation, goal in world coordinates, no via phase: the task
as published) and ``strong`` (the strong recipe's task options: goal relative to the flange, and
the via phase flag on via point; a goal dictionary carries no relative goal, so only via point's
phase flag differs). CrossQ runs on ``zoo`` and on ``relative``: the flat observation with the
strong recipe's task options themselves (goal relative to the flange, the via phase flag on via
point), as ``conseq train --config strong`` sees it. Each peer runs at the strong study's episode
budgets (150 / 500 / 1,500). Each job is one process on one core (torch one thread, XLA one
thread) and measures what the strong study reports: final training success (last 10% of
episodes), convergence (the SPEC rule, window 100), the deterministic policy on 1,000 fresh
episodes (episode i seeded ``--eval-seed`` + i: by default 2,000,000 + i, the screening episodes
``conseq evaluate`` uses; ``--eval-seed 7000000`` the held-out ones, final numbers only:
docs/spec.md, section 8), environment steps and wall time.

    python benchmarks/peers.py run --task reach --peer sac_her --obs zoo --seed 0 --out out/peers
    python benchmarks/peers.py grid --seeds 0-2 --out out/peers --workers 2    # every job, resumable
    python benchmarks/peers.py summary --out out/peers --strong runs/strong-lean > peers.md

The tuned head-to-head screens each peer over ``benchmarks/peers_grid.toml`` (its method and
search space are written there) on the ``relative`` observation (for the HER peers: ``strong``,
plus the goal relative to the flange computed by :class:`conseq.deploy.her.RelativeGoalExtractor`
from the goal dictionaries, goals left unnormalised; for CrossQ: its flat observation above), with
SB3's hindsight buffer (``--her stored``) and, for the HER peers, with termination recomputed for
relabeled goals (``--her terminating``)::

    python benchmarks/peers.py screen --out out/peers-screen --workers 2     # resumable
    python benchmarks/peers.py screen-table --out out/peers-screen            # by configuration
    python benchmarks/peers.py screen --peers sac_her --configs zoo --her terminating \
        --seeds 25-29 --eval-seed 7000000 --out out/peers-held-out            # a chosen one, held out
    python benchmarks/peers.py curves --out out/peers-screen --task via_point \
        --pick sac_her:zoo:terminating --strong-run RUN --png curves.png      # learning curves

Each job writes ``OUT/<task>__<peer>__<obs>[__<config>][__terminating]/seed<S>/``:
``episodes.parquet`` (success, length per training episode), ``result.json`` (the numbers), both
written atomically; a finished job is skipped when the grid runs again. A job evaluated on other
episodes than the screening ones (``--eval-seed`` other than 2,000,000) trains again (jobs keep no
model) and writes ``episodes_eval<SEED>.parquet`` and ``result_eval<SEED>.json`` beside them: it
never reuses, nor is taken for, a screening result (the summary and ``conseq report --peers`` read
``result.json``, whose episodes the study's own SAC is measured on).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from conseq.deploy.evaluation import FRESH_SEED, HELD_OUT_SEED
from conseq.run.config import parse_seeds
from conseq.run.rundir import machine

TASKS = ("reach", "via_point", "velocity")
#: The strong study's episode budgets (presets/strong.toml).
EPISODES = {"reach": 150, "via_point": 500, "velocity": 1500}
FRESH_EPISODES = 1000
OBSERVATIONS = ("zoo", "strong", "relative")
#: How relabeled transitions end: SB3's stored done, or recomputed for the new goal.
HER_SEMANTICS = ("stored", "terminating")
#: The screening grid: peer -> configuration name -> changes to the peer's starting point.
GRID_FILE = Path(__file__).with_name("peers_grid.toml")
#: The grid's tasks and seeds (screening seeds only: docs/spec.md, section 8).
SCREEN_TASKS = ("via_point", "velocity")
SCREEN_SEEDS = (0, 1)
#: Grid keys every peer takes: the algorithm's arguments, and the policy's (net_arch, n_critics).
SHARED_KEYS = (
    "gamma",
    "learning_rate",
    "batch_size",
    "gradient_steps",
    "target_entropy",
    "learning_starts",
    "net_arch",
    "n_critics",
)
#: Grid keys that go to the policy, to HER's buffer; the rest are the algorithm's arguments.
POLICY_KEYS = ("net_arch", "n_critics", "renorm_warmup_steps")
HER_KEYS = ("n_sampled_goal", "goal_selection_strategy")

#: The zoo's FetchReach-v1 hyperparameters (her.yml for SAC, tqc.yml for TQC), as published.
ZOO_COMMON = {
    "buffer_size": 1_000_000,
    "ent_coef": "auto",
    "batch_size": 256,
    "gamma": 0.95,
    "learning_rate": 1e-3,
    "learning_starts": 1000,
}
#: sbx 0.28's CrossQ defaults (sbx/crossq/crossq.py, policies.py), as published; left to sbx, not
#: repeated here: Adam's b1 0.5, batch renormalisation in actor and critics, two critics, ReLU,
#: one update per step, entropy target -|A|.
SBX_CROSSQ = {
    "buffer_size": 1_000_000,
    "ent_coef": "auto",
    "batch_size": 256,
    "gamma": 0.99,
    "learning_rate": 1e-3,
    "learning_starts": 100,
    "policy_delay": 3,
}
SBX_CROSSQ_POLICY = {
    "net_arch": {"pi": [256, 256], "qf": [1024, 1024]},
    "batch_norm_momentum": 0.99,
    "renorm_warmup_steps": 100_000,  # steps of the renormalisation's warm-up (r_max, d_max ramps)
}
#: Each peer: its algorithm, its published arguments and policy_kwargs, whether it learns on goal
#: dictionaries with HER (otherwise on the flat environment, unnormalised), its observations and
#: the grid keys it takes besides :data:`SHARED_KEYS`.
PEERS = {
    "sac_her": {  # SB3's default networks, 256-256
        "algo": "sac",
        "arguments": ZOO_COMMON,
        "policy_kwargs": {},
        "goal_dict": True,
        "observations": OBSERVATIONS,
        "grid_keys": HER_KEYS,
    },
    "tqc_her": {
        "algo": "tqc",
        "arguments": ZOO_COMMON,
        "policy_kwargs": {"net_arch": [64, 64], "n_critics": 1},
        "goal_dict": True,
        "observations": OBSERVATIONS,
        "grid_keys": HER_KEYS,
    },
    "crossq": {  # the flat observation carries the relative goal itself: no separate "strong"
        "algo": "crossq",
        "arguments": SBX_CROSSQ,
        "policy_kwargs": SBX_CROSSQ_POLICY,
        "goal_dict": False,
        "observations": ("zoo", "relative"),
        "grid_keys": ("policy_delay", "renorm_warmup_steps"),
    },
}
HER = {"goal_selection_strategy": "future", "n_sampled_goal": 4}
#: How a crossq job asks for sbx where it is missing (one line).
SBX_MISSING = "the crossq peer needs sbx, which is not installed: pip install sbx-rl (it pulls jax)"
#: XLA on one thread, as torch (added to XLA_FLAGS before jax is imported: :func:`xla_on_one_thread`).
ONE_THREAD_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def xla_on_one_thread() -> None:
    """Add :data:`ONE_THREAD_XLA` to ``XLA_FLAGS`` (call before jax is imported), after the flags
    already there (benchmarks/as_avx2.sh's instruction-set limit), unless they set XLA's CPU
    threading themselves."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {ONE_THREAD_XLA}".strip()


class PeerUnavailable(RuntimeError):
    """A peer whose package is not installed; the message says how to install it, in one line."""


def load_grid(path: Path = GRID_FILE) -> dict[str, dict[str, dict]]:
    """The screening grid: peer -> configuration -> changes (ValueError names an unknown peer, or a
    key that peer does not take)."""
    import tomllib

    grid = tomllib.loads(path.read_text())
    for peer, configs in grid.items():
        if peer not in PEERS:
            raise ValueError(f"{path.name}: unknown peer {peer!r}; valid: {', '.join(PEERS)}")
        allowed = {*SHARED_KEYS, *PEERS[peer]["grid_keys"]}
        for name, changes in configs.items():
            bad = set(changes) - allowed
            if bad:
                raise ValueError(f"{path.name}: [{peer}.{name}] has unknown key {sorted(bad)[0]!r}")
    return grid


def result_files(eval_seed: int) -> tuple[str, str]:
    """A job's result and episodes file names for evaluation episodes from ``eval_seed``:
    ``result.json`` and ``episodes.parquet`` on the screening episodes, ``result_eval<SEED>.json``
    and ``episodes_eval<SEED>.parquet`` on others."""
    suffix = "" if eval_seed == FRESH_SEED else f"_eval{eval_seed}"
    return f"result{suffix}.json", f"episodes{suffix}.parquet"


@dataclass(frozen=True)
class Job:
    task: str
    peer: str
    obs: str
    seed: int
    episodes: int
    #: A configuration of the grid ("" : the peer's published settings, as first run).
    config: str = ""
    her: str = "stored"
    #: Seed of the first evaluation episode (episode i: ``eval_seed + i``).
    eval_seed: int = FRESH_SEED

    def __post_init__(self) -> None:
        """ValueError for an observation the peer has not, or HER semantics for a peer without HER."""
        valid = PEERS[self.peer]["observations"]
        if self.obs not in valid:
            raise ValueError(f"{self.peer} has no observation {self.obs!r}; valid: {', '.join(valid)}")
        if not self.goal_dict and self.her != "stored":
            raise ValueError(f"{self.peer} learns without hindsight goals: --her {self.her} does not apply")

    @property
    def goal_dict(self) -> bool:
        """Whether the peer learns on goal dictionaries with HER (else on the flat environment)."""
        return PEERS[self.peer]["goal_dict"]

    @property
    def name(self) -> str:
        name = f"{self.task}__{self.peer}__{self.obs}"
        if self.config:
            name += f"__{self.config}"
        return name + ("__terminating" if self.her == "terminating" else "")

    @property
    def result_file(self) -> str:
        """``result.json`` on the screening episodes, ``result_eval<SEED>.json`` on others."""
        return result_files(self.eval_seed)[0]

    @property
    def episodes_file(self) -> str:
        """``episodes.parquet``, with the result's suffix (:attr:`result_file`)."""
        return result_files(self.eval_seed)[1]

    def changes(self) -> dict:
        """The grid configuration's changes to the peer's starting point ({} for none)."""
        return dict(load_grid()[self.peer][self.config]) if self.config else {}

    def task_options(self) -> dict:
        """The environment's task options for this peer and observation (:func:`task_options`)."""
        return task_options(self.task, self.obs, self.goal_dict)

    def dir(self, out: Path) -> Path:
        return out / self.name / f"seed{self.seed}"


def task_options(task: str, obs: str, goal_dict: bool = True) -> dict:
    """The environment's task options: none for the zoo's observation; for ``strong`` and
    ``relative``, the strong recipe's own (configs/strong.toml, read from there). A goal dictionary
    (``goal_dict``) drops ``goal_relative``: its goal columns would not follow a relabeled goal,
    and the desired goal is an input of the peer's networks anyway. So on goal dictionaries
    ``strong`` differs from ``zoo`` on via point only: the via phase flag."""
    if obs == "zoo":
        return {}
    from conseq.run.config import load_config

    options = dict(load_config("strong", assignments=[f"task={task}"]).task_options)
    if goal_dict:
        options.pop("goal_relative", None)
    return options


def make_env(task: str, obs: str, seed: int, goal_dict: bool = True):
    """One environment of ``task`` (for training): a goal dictionary one, or the flat one."""
    import gymnasium as gym

    from conseq import ENV_IDS
    from conseq.env.wrappers import GoalDictWrapper

    env = gym.make(ENV_IDS[task], **task_options(task, obs, goal_dict))
    if goal_dict:
        env = GoalDictWrapper(env)
    env.reset(seed=seed)
    return env


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    write(tmp)
    os.replace(tmp, path)


def model_arguments(job: Job) -> dict:
    """The peer's constructor arguments for ``job``: the published settings, the grid
    configuration's changes over them and, for a HER peer, the hindsight buffer and, for the
    ``relative`` observation, the relative-goal features."""
    peer = PEERS[job.peer]
    changes = job.changes()
    policy_kwargs = {**peer["policy_kwargs"], **{k: changes[k] for k in POLICY_KEYS if k in changes}}
    rest = {k: v for k, v in changes.items() if k not in (*POLICY_KEYS, *HER_KEYS)}
    if not job.goal_dict:
        return {**peer["arguments"], **rest, "policy_kwargs": policy_kwargs}
    from stable_baselines3 import HerReplayBuffer

    from conseq.deploy.her import RelativeGoalExtractor, TerminatingHerReplayBuffer

    if job.obs == "relative":
        policy_kwargs["features_extractor_class"] = RelativeGoalExtractor
    her = {**HER, **{k: changes[k] for k in HER_KEYS if k in changes}}
    return {
        **peer["arguments"],
        **rest,
        "replay_buffer_class": TerminatingHerReplayBuffer if job.her == "terminating" else HerReplayBuffer,
        "replay_buffer_kwargs": her,
        "policy_kwargs": policy_kwargs,
    }


def algorithm(peer: str):
    """The peer's algorithm class. sbx (and with it jax) is imported here only, in a crossq job;
    PeerUnavailable (one line) where it is not installed."""
    algo = PEERS[peer]["algo"]
    if algo == "crossq":
        xla_on_one_thread()
        try:
            from sbx import CrossQ
        except ImportError:
            raise PeerUnavailable(SBX_MISSING) from None
        return CrossQ
    if algo == "tqc":
        from sb3_contrib import TQC

        return TQC
    from stable_baselines3 import SAC

    return SAC


def require_installed(peers: set[str]) -> None:
    """PeerUnavailable (one line) where one of ``peers`` needs sbx and it is not installed; looks
    without importing it (jax's threads would not survive the workers' fork)."""
    import importlib.util

    if any(PEERS[p]["algo"] == "crossq" for p in peers) and importlib.util.find_spec("sbx") is None:
        raise PeerUnavailable(SBX_MISSING)


def _model(job: Job, venv, **overrides):
    """The peer of ``job`` on ``venv`` (``overrides``: constructor arguments over its own)."""
    policy = "MultiInputPolicy" if job.goal_dict else "MlpPolicy"
    arguments = {**model_arguments(job), **overrides}
    return algorithm(job.peer)(policy, venv, seed=job.seed, device="cpu", verbose=0, **arguments)


def normalizer(venv, job: Job, gamma: float):
    """VecNormalize as the zoo runs it; with the relative goal, the goals stay unnormalised."""
    from stable_baselines3.common.vec_env import VecNormalize

    keys = ["observation"] if job.obs == "relative" else None
    return VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=gamma, norm_obs_keys=keys)


def training_env(job: Job, gamma: float):
    """The one environment ``job`` trains on, as SB3's VecEnv: for a HER peer, goal dictionaries
    normalised as the zoo runs them (:func:`normalizer`); for CrossQ, the flat one as it is."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: make_env(job.task, job.obs, job.seed, job.goal_dict)])
    return normalizer(venv, job, gamma) if job.goal_dict else venv


def _episode_recorder(episodes: int):
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeRecorder(BaseCallback):
        """Records each finished training episode's success and length; stops after ``episodes``."""

        def __init__(self) -> None:
            super().__init__()
            self.success: list[bool] = []
            self.length: list[int] = []
            self._steps = 0

        def _on_step(self) -> bool:
            self._steps += 1
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done:
                    self.success.append(bool(info["is_success"]))
                    self.length.append(self._steps)
                    self._steps = 0
            return len(self.success) < episodes

    return EpisodeRecorder()


def fresh_success(model, venv, job: Job, episodes: int = FRESH_EPISODES) -> float:
    """The deterministic policy's success on ``episodes`` fresh episodes, side by side (episode i
    seeded ``job.eval_seed`` + i, as ``conseq evaluate --eval-seed``; each env's first episode), on
    the observation the peer trained on, normalised with the training statistics where ``venv``
    normalised them."""
    from stable_baselines3.common.vec_env import VecNormalize

    from conseq import ENV_IDS
    from conseq.deploy.sb3 import make_vec_env

    envs = make_vec_env(
        ENV_IDS[job.task], episodes, seed=job.eval_seed, goal_dict=job.goal_dict, monitor=False,
        **job.task_options(),
    )  # fmt: skip
    normalize = venv.normalize_obs if isinstance(venv, VecNormalize) else lambda obs: obs
    obs = envs.reset()
    done, solved = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    while not done.all():
        action, _ = model.predict(normalize(obs), deterministic=True)
        obs, _, dones, infos = envs.step(action)
        for i in np.flatnonzero(dones & ~done):
            solved[i] = bool(infos[i]["is_success"])
        done |= dones
    return float(solved.mean())


def run_job(job: Job, out: Path, fresh_episodes: int = FRESH_EPISODES) -> dict:
    """Train one peer on one task and seed, evaluate it on ``fresh_episodes`` episodes, write its
    files; returns the result."""
    import pandas as pd
    import torch

    from conseq.analysis import metrics
    from conseq.learn.process import keep_freed_memory

    torch.set_num_threads(1)
    keep_freed_memory()  # changes no number; denormals are left as the peers' users have them
    arguments = model_arguments(job)
    venv = training_env(job, arguments["gamma"])
    model = _model(job, venv)
    recorder = _episode_recorder(job.episodes)
    start = time.perf_counter()
    model.learn(total_timesteps=50 * job.episodes, callback=recorder)
    train_s = time.perf_counter() - start
    venv.training = False
    start = time.perf_counter()
    fresh = fresh_success(model, venv, job, fresh_episodes)
    fresh_s = time.perf_counter() - start
    success = np.array(recorder.success[: job.episodes], dtype=np.float64)
    conv = metrics.convergence_episode(success)
    normalize = "VecNormalize" + (" (observation only)" if job.obs == "relative" else "")
    result = {
        "task": job.task,
        "peer": job.peer,
        "obs": job.obs,
        "task_options": job.task_options(),
        "seed": job.seed,
        "episodes": len(success),
        "env_steps": int(model.num_timesteps),
        "train_wall_s": round(train_s, 1),
        "fresh_wall_s": round(fresh_s, 1),
        "final_success": metrics.final_success_rate(success),
        "convergence_episode": conv,
        "fresh_success": fresh,
        "fresh_episodes": fresh_episodes,
        "eval_seed": job.eval_seed,
        "config": job.config or "published",
        "her_semantics": job.her if job.goal_dict else "none",
        "hyperparameters": _named(arguments)
        | {"normalize": normalize if job.goal_dict else "none (CrossQ's batch renormalisation)"},
        "commit": _commit(),
        "machine": machine(),
    }
    frame = pd.DataFrame({"success": success, "length": recorder.length[: job.episodes]})
    folder = job.dir(out)
    folder.mkdir(parents=True, exist_ok=True)
    _atomic_write(folder / job.episodes_file, lambda p: frame.to_parquet(p, index=False))
    _atomic_write(folder / job.result_file, lambda p: p.write_text(json.dumps(result, indent=2)))
    return result


def _named(values: dict) -> dict:
    """``values`` for JSON: classes by their names, nested tables alike."""
    return {
        k: _named(v) if isinstance(v, dict) else (v.__name__ if isinstance(v, type) else v)
        for k, v in values.items()
    }


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _grid_worker(args: tuple[Job, str]) -> str:
    job, out = args
    r = run_job(job, Path(out))
    episodes = "" if job.eval_seed == FRESH_SEED else f" (episodes from seed {job.eval_seed})"
    return (
        f"{job.name} seed {job.seed}: final {r['final_success']:.3f}, fresh {r['fresh_success']:.3f}"
        f"{episodes}, {r['env_steps']} steps, {r['train_wall_s']:.0f} s"
    )


def unfinished(jobs: list[Job], out: Path) -> list[Job]:
    """The jobs without their result file under ``out`` yet (:attr:`Job.result_file`: a job
    evaluated on other episodes is not finished by the screening episodes' result, nor the reverse)."""
    return [j for j in jobs if not (j.dir(out) / j.result_file).exists()]


def run_jobs(jobs: list[Job], out: Path, workers: int) -> None:
    """Run the :func:`unfinished` jobs, the longest first, on ``workers`` processes;
    PeerUnavailable before any starts where a peer is not installed."""
    todo = unfinished(jobs, out)
    require_installed({j.peer for j in todo})
    todo.sort(key=lambda j: -EPISODES[j.task])  # the longest first, so the workers end together
    print(f"{len(todo)} of {len(jobs)} jobs to run on {workers} workers", flush=True)
    with ProcessPoolExecutor(workers) as pool:
        for line in pool.map(_grid_worker, [(j, str(out)) for j in todo]):
            print(line, flush=True)


def grid_jobs(
    tasks: list[str], peers: list[str], observations: list[str], seeds: list[int], eval_seed: int = FRESH_SEED
) -> list[Job]:
    """The published settings' jobs: each task, observation the peer has, peer and seed. An
    observation other than ``zoo`` is a job of its own only where its task options differ from the
    zoo's (on goal dictionaries: on via point only; CrossQ's ``relative``: on every task)."""
    jobs = [
        Job(task, peer, obs, seed, EPISODES[task], eval_seed=eval_seed)
        for task in tasks
        for obs in observations
        for peer in peers
        if obs in PEERS[peer]["observations"]
        for seed in seeds
    ]
    return [j for j in jobs if j.obs == "zoo" or j.task_options() != task_options(j.task, "zoo")]


def screen_jobs(
    peers: list[str],
    her: list[str],
    eval_seed: int = FRESH_SEED,
    configs: list[str] | None = None,
    tasks: tuple[str, ...] = SCREEN_TASKS,
    seeds: tuple[int, ...] = SCREEN_SEEDS,
) -> list[Job]:
    """The screening grid's jobs (:func:`load_grid`) on the ``relative`` observation: each peer,
    configuration (those named in ``configs`` only, where given), HER semantics (a peer without
    HER: ``stored`` only, which stands for none), task of ``tasks`` (of :data:`SCREEN_TASKS`) and
    seed of ``seeds`` (the screening seeds :data:`SCREEN_SEEDS`; a chosen configuration's held-out
    training seeds for its confirmation). ValueError names a configuration that no peer of ``peers`` has,
    or a task that the screen does not run."""
    grid = load_grid()
    unknown = set(configs or ()) - {c for peer in peers for c in grid[peer]}
    if unknown:
        raise ValueError(f"no peer of {', '.join(peers)} has a configuration {sorted(unknown)[0]!r}")
    if not set(tasks) <= set(SCREEN_TASKS):
        raise ValueError(
            f"the screen runs {', '.join(SCREEN_TASKS)}, not {sorted(set(tasks) - set(SCREEN_TASKS))[0]!r}"
        )
    return [
        Job(task, peer, "relative", seed, EPISODES[task], config, semantics, eval_seed)
        for peer in peers
        for config in grid[peer]
        if configs is None or config in configs
        for semantics in her
        if semantics == "stored" or PEERS[peer]["goal_dict"]
        for task in tasks
        for seed in seeds
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    one = sub.add_parser("run", help="one job")
    one.add_argument("--task", choices=TASKS, required=True)
    one.add_argument("--peer", choices=list(PEERS), required=True)
    one.add_argument("--obs", choices=OBSERVATIONS, default="zoo")
    one.add_argument("--seed", type=int, default=0)
    one.add_argument("--episodes", type=int, default=None, help="default: the strong study's budget")
    one.add_argument("--config", default="", help="a configuration of peers_grid.toml (default: published)")
    one.add_argument("--her", choices=HER_SEMANTICS, default="stored")
    grid = sub.add_parser("grid", help="every job not yet finished, one process per worker")
    grid.add_argument("--seeds", default="0-2")
    grid.add_argument("--tasks", default=",".join(TASKS))
    grid.add_argument("--peers", default=",".join(PEERS))
    grid.add_argument("--obs", default=",".join(OBSERVATIONS))
    grid.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    screen = sub.add_parser("screen", help="the screening grid (peers_grid.toml), every job not yet finished")
    screen.add_argument("--peers", default=",".join(PEERS))
    screen.add_argument("--her", default=",".join(HER_SEMANTICS))
    screen.add_argument("--configs", default=None, help="only these configurations (comma list; default all)")
    screen.add_argument("--tasks", default=",".join(SCREEN_TASKS), help="only these of the screen's tasks")
    screen.add_argument(
        "--seeds", default=None, help="training seeds (default: the screening seeds; held-out: 25-29)"
    )
    screen.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    summary = sub.add_parser("summary", help="the results as a Markdown page")
    summary.add_argument("--strong", type=Path, required=True, help="the strong study's directory")
    table = sub.add_parser("screen-table", help="the screen by configuration (Markdown)")
    curves = sub.add_parser("curves", help="learning curves beside the strong recipe")
    curves.add_argument("--task", choices=TASKS, required=True)
    curves.add_argument(
        "--pick", action="append", required=True, help="PEER:CONFIG:HER (HER: terminating, stored or none)"
    )
    curves.add_argument(
        "--strong-run",
        type=Path,
        action="append",
        default=[],
        help="a strong recipe run of the task (repeatable)",
    )
    curves.add_argument("--png", type=Path, required=True)
    table.add_argument(
        "--recipe", type=Path, nargs="*", default=(), help="conseq evaluate --json files of the strong recipe"
    )
    table.set_defaults(pick=None)
    for p in (table, curves):
        p.add_argument("--eval-seed", type=int, default=FRESH_SEED, help="their first evaluation episode")
    for p in (one, grid, screen, summary, table, curves):
        p.add_argument("--out", type=Path, default=Path("out/peers"))
    for p in (one, grid, screen):
        p.add_argument(
            "--eval-seed",
            type=int,
            default=FRESH_SEED,
            help=f"seed of the first evaluation episode (default {FRESH_SEED}, the screening episodes; "
            f"{HELD_OUT_SEED}: the held-out ones, final numbers only)",
        )
    args = parser.parse_args(argv)
    try:
        _command(args, parser)
    except PeerUnavailable as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


def _command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """Carry out the parsed command."""
    if args.command == "run":
        try:
            job = Job(
                args.task, args.peer, args.obs, args.seed, args.episodes or EPISODES[args.task],
                args.config, args.her, args.eval_seed,
            )  # fmt: skip
        except ValueError as exc:
            parser.error(str(exc))
        print(_grid_worker((job, str(args.out))))
    elif args.command == "grid":
        tasks, peers, observations = (text.split(",") for text in (args.tasks, args.peers, args.obs))
        try:
            jobs = grid_jobs(tasks, peers, observations, list(parse_seeds(args.seeds)), args.eval_seed)
        except ValueError as exc:
            parser.error(str(exc))
        run_jobs(jobs, args.out, args.workers)
    elif args.command == "screen":
        configs = args.configs.split(",") if args.configs else None
        try:
            seeds = parse_seeds(args.seeds) if args.seeds else SCREEN_SEEDS
            jobs = screen_jobs(
                args.peers.split(","),
                args.her.split(","),
                args.eval_seed,
                configs,
                tuple(args.tasks.split(",")),
                seeds,
            )
        except ValueError as exc:
            parser.error(str(exc))
        run_jobs(jobs, args.out, args.workers)
    elif args.command in ("screen-table", "curves"):
        from peers_summary import learning_curves, screen_markdown  # benchmarks/peers_summary.py

        if not args.out.is_dir():
            parser.error(f"--out {str(args.out)!r} is not a directory of peer jobs")
        files = result_files(args.eval_seed)
        picks = [tuple(p.split(":")) for p in args.pick or ()]
        if any(len(p) != 3 for p in picks):
            parser.error(f"--pick takes PEER:CONFIG:HER, got {args.pick}")
        try:
            if args.command == "screen-table":
                print(screen_markdown(args.out, files[0], tuple(args.recipe)))
                return
            learning_curves(args.out, args.task, picks, tuple(args.strong_run), args.png, *files)
        except ValueError as exc:
            parser.error(str(exc))
        print(args.png)
    else:
        from peers_summary import summary_markdown  # benchmarks/peers_summary.py

        print(summary_markdown(args.out, args.strong))


if __name__ == "__main__":
    sys.exit(main())
