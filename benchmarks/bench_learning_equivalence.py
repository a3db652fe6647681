"""Learning equivalence: Stable-Baselines3 SAC vs conseq's population SAC on the reach task.

Both sides: thesis networks (512-256-64), alpha 0.2, gamma 0.99, tau 0.01, batch 256, lr 3e-4,
1000 warm-up steps, one gradient step per environment step, and the same target semantics
(``bootstrap_at_goal``: for SB3 a wrapper reports reaching the goal as a truncation, so SB3
bootstraps through it as conseq does). Prints the rolling success rate (window 100) at the
checkpoints with 95% bootstrap intervals over seeds, and whether the intervals overlap.

    .venv/bin/python benchmarks/bench_learning_equivalence.py --seeds 5 --episodes 1500 \
        --out out/equivalence [--precisions float32 bfloat16]

Runs are kept in --out: a second call reuses finished runs (conseq runs also resume).
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd

CHECKPOINTS = (50, 100, 150, 250, 500, 1000, 1500)


class GoalAsTruncation(gym.Wrapper):
    """Report reaching the goal as a truncation: SB3 then bootstraps through it."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, False, truncated or terminated, info


def run_sb3(seed: int, episodes: int, out: str) -> str:
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    import conseq  # noqa: F401
    from conseq.learn.process import prepare_cpu_process

    path = Path(out) / f"sb3_seed{seed}.parquet"
    if path.exists():
        return f"sb3 seed {seed}: cached"
    torch.set_num_threads(1)
    prepare_cpu_process()
    successes: list[bool] = []

    class StopAfterEpisodes(BaseCallback):
        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"]):
                if done:
                    successes.append(bool(info["is_success"]))
            return len(successes) < episodes

    env = GoalAsTruncation(gym.make("conseq/UR5eReach-v0"))
    model = SAC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": [512, 256, 64]},
        learning_rate=3e-4,
        buffer_size=1_000_000,
        batch_size=256,
        tau=0.01,
        gamma=0.99,
        ent_coef=0.2,
        learning_starts=1000,
        train_freq=1,
        gradient_steps=1,
        seed=seed,
        device="cpu",
    )
    model.learn(total_timesteps=episodes * 50, callback=StopAfterEpisodes())
    frame = pd.DataFrame({"seed": seed, "episode": np.arange(len(successes)), "is_success": successes})
    frame.to_parquet(path, index=False)
    return f"sb3 seed {seed}: done"


def run_conseq(seeds: int, episodes: int, out: str, precision: str = "float32") -> str:
    import torch

    from conseq.learn.process import prepare_cpu_process
    from conseq.run.config import load_config
    from conseq.run.rundir import RunDir
    from conseq.run.train import resume, train

    torch.set_num_threads(1)
    prepare_cpu_process()
    run_dir = Path(out) / f"conseq_{precision}"
    state = RunDir(run_dir).status()
    if state == "finished":
        return f"conseq {precision}: cached"
    if state == "running":
        resume(run_dir)
    else:
        cfg = load_config(
            assignments=[
                f"episodes={episodes}",
                f'seeds="0-{seeds - 1}"',
                "log_steps=false",
                "eval_every=250",
                f"precision={precision}",
            ]
        )
        train(cfg, run_dir)
    return f"conseq {precision}: done"


def summarise(out: Path, seeds: int, episodes: int, precisions: list[str]) -> None:
    from conseq.analysis.metrics import rolling_success_rate
    from conseq.analysis.stats import bootstrap_ci

    sides = {
        "SB3": [pd.read_parquet(out / f"sb3_seed{s}.parquet").is_success.to_numpy() for s in range(seeds)]
    }
    for precision in precisions:
        frame = pd.read_parquet(out / f"conseq_{precision}" / "episodes.parquet")
        sides[f"conseq {precision}"] = [
            g.sort_values("episode").is_success.to_numpy() for _, g in frame.groupby("seed")
        ]
    print(
        f"rolling success rate (window 100), mean over {seeds} seeds [95% bootstrap interval]; "
        "'overlap': the interval overlaps SB3's"
    )
    print(
        f"{'episode':>8}"
        + "".join(f"{name:>26}" for name in sides)
        + "".join(f"{'overlap ' + name.split()[-1]:>18}" for name in list(sides)[1:])
    )
    checkpoints = [c for c in CHECKPOINTS if c < episodes] + [episodes]
    for checkpoint in sorted(set(checkpoints)):
        estimates = {
            name: bootstrap_ci([rolling_success_rate(x)[checkpoint - 1] for x in runs])
            for name, runs in sides.items()
        }
        ref = estimates["SB3"]
        overlaps = [ref.low <= e.high and e.low <= ref.high for name, e in estimates.items() if name != "SB3"]
        print(
            f"{checkpoint:>8}"
            + "".join(f"{e.format(100, 1, ' %'):>26}" for e in estimates.values())
            + "".join(f"{o!s:>18}" for o in overlaps)
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=1500)
    parser.add_argument("--out", type=Path, default=Path("out/equivalence"))
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument(
        "--precisions",
        nargs="+",
        default=["float32"],
        choices=["float32", "bfloat16"],
        help="conseq sides to run (bfloat16: the faster update, checked here)",
    )
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        jobs = [pool.submit(run_conseq, args.seeds, args.episodes, str(args.out), p) for p in args.precisions]
        jobs += [pool.submit(run_sb3, s, args.episodes, str(args.out)) for s in range(args.seeds)]
        for job in jobs:
            print(job.result(), flush=True)
    summarise(args.out, args.seeds, args.episodes, args.precisions)


if __name__ == "__main__":
    main()
