"""The head-to-head: the recipes a user of the field would pick instead, against the strong recipe.

Peers (Stable-Baselines3 and sb3-contrib, with hindsight experience replay on the goal-dictionary
environments of :mod:`conseq.env.wrappers`), each with the RL Zoo's published hyperparameters for
``FetchReach-v1`` (the zoo's reaching goal task; its panda-gym entries use the same values):

- ``sac_her``: SB3 SAC + HerReplayBuffer (zoo ``her.yml``, FetchReach-v1, SAC): 256-256 networks,
  lr 1e-3, batch 256, gamma 0.95, 1,000 random warm-up steps, ``future`` goals 4 per transition,
  observations normalised (VecNormalize).
- ``tqc_her``: sb3-contrib TQC + HerReplayBuffer (zoo ``tqc.yml``, FetchReach-v1): as above with
  64-64 networks and one critic of 25 quantiles.

Each runs on two observations: ``zoo`` (the thesis's observation, goal in world coordinates, no
via phase: the task as published) and ``strong`` (the strong recipe's task options: goal relative to
the flange, and the via phase flag on via point; a goal dictionary carries no relative goal, so
only via point's phase flag differs), at the strong study's episode budgets (150 / 500
/ 1,500). Each job is one process on one core (torch one thread) and measures what the strong
study reports: final training success (last 10% of episodes), convergence (the SPEC rule, window
100), the deterministic policy on 1,000 fresh episodes (episode i seeded 2,000,000 + i, as
``conseq evaluate``), environment steps and wall time.

    python benchmarks/peers.py run --task reach --peer sac_her --obs zoo --seed 0 --out out/peers
    python benchmarks/peers.py grid --seeds 0-2 --out out/peers --workers 2    # every job, resumable
    python benchmarks/peers.py summary --out out/peers --strong runs/strong-lean > peers.md

The tuned head-to-head screens each peer over ``benchmarks/peers_grid.toml`` (its method and
search space are written there) on the ``relative`` observation (``strong``, plus the goal
relative to the flange computed by :class:`conseq.deploy.her.RelativeGoalExtractor` from the
goal dictionaries, goals left unnormalised), with SB3's hindsight buffer (``--her stored``) and
with termination recomputed for relabeled goals (``--her terminating``)::

    python benchmarks/peers.py screen --out out/peers-screen --workers 2     # resumable

Each job writes ``OUT/<task>__<peer>__<obs>[__<config>][__terminating]/seed<S>/``:
``episodes.parquet`` (success, length per training episode), ``result.json`` (the numbers), both
written atomically; a finished job is skipped when the grid runs again.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
#: Grid keys that go to the policy, to HER's buffer; the rest are the algorithm's arguments.
POLICY_KEYS = ("net_arch", "n_critics")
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
PEERS = {
    "sac_her": {"algo": "sac", "policy_kwargs": {}},  # SB3's default networks, 256-256
    "tqc_her": {"algo": "tqc", "policy_kwargs": {"net_arch": [64, 64], "n_critics": 1}},
}
HER = {"goal_selection_strategy": "future", "n_sampled_goal": 4}


def load_grid(path: Path = GRID_FILE) -> dict[str, dict[str, dict]]:
    """The screening grid: peer -> configuration -> changes (ValueError names an unknown peer or
    key)."""
    import tomllib

    grid = tomllib.loads(path.read_text())
    allowed = {*POLICY_KEYS, *HER_KEYS, "gamma", "learning_rate", "batch_size", "gradient_steps"}
    allowed |= {"target_entropy", "learning_starts"}
    for peer, configs in grid.items():
        if peer not in PEERS:
            raise ValueError(f"{path.name}: unknown peer {peer!r}; valid: {', '.join(PEERS)}")
        for name, changes in configs.items():
            bad = set(changes) - allowed
            if bad:
                raise ValueError(f"{path.name}: [{peer}.{name}] has unknown key {sorted(bad)[0]!r}")
    return grid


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

    @property
    def name(self) -> str:
        name = f"{self.task}__{self.peer}__{self.obs}"
        if self.config:
            name += f"__{self.config}"
        return name + ("__terminating" if self.her == "terminating" else "")

    def changes(self) -> dict:
        """The grid configuration's changes to the peer's starting point ({} for none)."""
        return dict(load_grid()[self.peer][self.config]) if self.config else {}

    def dir(self, out: Path) -> Path:
        return out / self.name / f"seed{self.seed}"


def task_options(task: str, obs: str) -> dict:
    """The environment's task options: none for the zoo's observation; for ``strong``, the strong
    recipe's own (configs/strong.toml, read from there) but ``goal_relative``, which a goal
    dictionary cannot carry (its goal columns would not follow a relabeled goal; the desired goal
    is an input of the peer's networks anyway). So ``strong`` differs from ``zoo`` on via point
    only: the via phase flag."""
    if obs == "zoo":
        return {}
    if obs == "relative":
        return task_options(task, "strong")
    from conseq.run.config import load_config

    options = dict(load_config("strong", assignments=[f"task={task}"]).task_options)
    options.pop("goal_relative", None)
    return options


def make_env(task: str, obs: str, seed: int):
    """One goal-dictionary environment of ``task`` (for training or evaluation)."""
    import gymnasium as gym

    from conseq import ENV_IDS
    from conseq.env.wrappers import GoalDictWrapper

    env = GoalDictWrapper(gym.make(ENV_IDS[task], **task_options(task, obs)))
    env.reset(seed=seed)
    return env


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    write(tmp)
    os.replace(tmp, path)


def model_arguments(job: Job) -> dict:
    """The peer's constructor arguments for ``job``: the published settings, the grid
    configuration's changes over them, the hindsight buffer and, for the ``relative``
    observation, the relative-goal features."""
    from stable_baselines3 import HerReplayBuffer

    from conseq.deploy.her import RelativeGoalExtractor, TerminatingHerReplayBuffer

    changes = job.changes()
    policy_kwargs = {
        **PEERS[job.peer]["policy_kwargs"],
        **{k: changes[k] for k in POLICY_KEYS if k in changes},
    }
    if job.obs == "relative":
        policy_kwargs["features_extractor_class"] = RelativeGoalExtractor
    her = {**HER, **{k: changes[k] for k in HER_KEYS if k in changes}}
    rest = {k: v for k, v in changes.items() if k not in (*POLICY_KEYS, *HER_KEYS)}
    return {
        **ZOO_COMMON,
        **rest,
        "replay_buffer_class": TerminatingHerReplayBuffer if job.her == "terminating" else HerReplayBuffer,
        "replay_buffer_kwargs": her,
        "policy_kwargs": policy_kwargs,
    }


def _model(job: Job, venv, **overrides):
    """The peer of ``job`` on ``venv`` (``overrides``: constructor arguments over its own)."""
    from stable_baselines3 import SAC

    if PEERS[job.peer]["algo"] == "tqc":
        from sb3_contrib import TQC as Algo
    else:
        Algo = SAC
    arguments = {**model_arguments(job), **overrides}
    return Algo("MultiInputPolicy", venv, seed=job.seed, device="cpu", verbose=0, **arguments)


def normalizer(venv, job: Job, gamma: float):
    """VecNormalize as the zoo runs it; with the relative goal, the goals stay unnormalised."""
    from stable_baselines3.common.vec_env import VecNormalize

    keys = ["observation"] if job.obs == "relative" else None
    return VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=gamma, norm_obs_keys=keys)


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
    seeded 2,000,000 + i, as ``conseq evaluate``; each env's first episode), observations
    normalised with the training statistics."""
    from conseq import ENV_IDS
    from conseq.deploy.evaluation import FRESH_SEED
    from conseq.deploy.sb3 import make_vec_env

    envs = make_vec_env(
        ENV_IDS[job.task], episodes, seed=FRESH_SEED, goal_dict=True, monitor=False,
        **task_options(job.task, job.obs),
    )  # fmt: skip
    obs = envs.reset()
    done, solved = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    while not done.all():
        action, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        obs, _, dones, infos = envs.step(action)
        for i in np.flatnonzero(dones & ~done):
            solved[i] = bool(infos[i]["is_success"])
        done |= dones
    return float(solved.mean())


def run_job(job: Job, out: Path) -> dict:
    """Train one peer on one task and seed, evaluate it, write its files; returns the result."""
    import pandas as pd
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from conseq.analysis import metrics

    torch.set_num_threads(1)
    folder = job.dir(out)
    folder.mkdir(parents=True, exist_ok=True)
    arguments = model_arguments(job)
    venv = normalizer(DummyVecEnv([lambda: make_env(job.task, job.obs, job.seed)]), job, arguments["gamma"])
    model = _model(job, venv)
    recorder = _episode_recorder(job.episodes)
    start = time.perf_counter()
    model.learn(total_timesteps=50 * job.episodes, callback=recorder)
    train_s = time.perf_counter() - start
    venv.training = False
    start = time.perf_counter()
    fresh = fresh_success(model, venv, job)
    fresh_s = time.perf_counter() - start
    success = np.array(recorder.success[: job.episodes], dtype=np.float64)
    conv = metrics.convergence_episode(success)
    result = {
        "task": job.task,
        "peer": job.peer,
        "obs": job.obs,
        "task_options": task_options(job.task, job.obs),
        "seed": job.seed,
        "episodes": len(success),
        "env_steps": int(model.num_timesteps),
        "train_wall_s": round(train_s, 1),
        "fresh_wall_s": round(fresh_s, 1),
        "final_success": metrics.final_success_rate(success),
        "convergence_episode": conv,
        "fresh_success": fresh,
        "fresh_episodes": FRESH_EPISODES,
        "config": job.config or "published",
        "her_semantics": job.her,
        "hyperparameters": _named(arguments)
        | {"normalize": "VecNormalize" + (" (observation only)" if job.obs == "relative" else "")},
        "commit": _commit(),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
    }
    frame = pd.DataFrame({"success": success, "length": recorder.length[: job.episodes]})
    _atomic_write(folder / "episodes.parquet", lambda p: frame.to_parquet(p, index=False))
    _atomic_write(folder / "result.json", lambda p: p.write_text(json.dumps(result, indent=2)))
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
    return (
        f"{job.name} seed {job.seed}: final {r['final_success']:.3f}, fresh {r['fresh_success']:.3f}, "
        f"{r['env_steps']} steps, {r['train_wall_s']:.0f} s"
    )


def run_jobs(jobs: list[Job], out: Path, workers: int) -> None:
    """Run the jobs without a ``result.json`` yet, the longest first, on ``workers`` processes."""
    todo = [j for j in jobs if not (j.dir(out) / "result.json").exists()]
    todo.sort(key=lambda j: -EPISODES[j.task])  # the longest first, so the workers end together
    print(f"{len(todo)} of {len(jobs)} jobs to run on {workers} workers", flush=True)
    with ProcessPoolExecutor(workers) as pool:
        for line in pool.map(_grid_worker, [(j, str(out)) for j in todo]):
            print(line, flush=True)


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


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
    screen.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    summary = sub.add_parser("summary", help="the results as a Markdown page")
    summary.add_argument("--strong", type=Path, required=True, help="the strong study's directory")
    for p in (one, grid, screen, summary):
        p.add_argument("--out", type=Path, default=Path("out/peers"))
    args = parser.parse_args(argv)

    if args.command == "run":
        episodes = args.episodes or EPISODES[args.task]
        job = Job(args.task, args.peer, args.obs, args.seed, episodes, args.config, args.her)
        print(_grid_worker((job, str(args.out))))
    elif args.command == "grid":
        jobs = [
            Job(task, peer, obs, seed, EPISODES[task])
            for task in args.tasks.split(",")
            for obs in args.obs.split(",")
            for peer in args.peers.split(",")
            for seed in parse_seeds(args.seeds)
        ]
        # ``strong`` is a job of its own only where its task options differ from the zoo's.
        jobs = [
            j for j in jobs if j.obs == "zoo" or task_options(j.task, j.obs) != task_options(j.task, "zoo")
        ]
        run_jobs(jobs, args.out, args.workers)
    elif args.command == "screen":
        grid = load_grid()
        jobs = [
            Job(task, peer, "relative", seed, EPISODES[task], config, her)
            for peer in args.peers.split(",")
            for config in grid[peer]
            for her in args.her.split(",")
            for task in SCREEN_TASKS
            for seed in SCREEN_SEEDS
        ]
        run_jobs(jobs, args.out, args.workers)
    else:
        from peers_summary import summary_markdown  # benchmarks/peers_summary.py

        print(summary_markdown(args.out, args.strong))
    return 0


if __name__ == "__main__":
    sys.exit(main())
