"""Speed of ``conseq.deploy.sb3.make_vec_env`` (an SB3 VecEnv over the native vector environment)
against SB3's ``DummyVecEnv`` over the same number of Gymnasium environments (``gymnasium.make``),
in environment steps per second (N x VecEnv steps / time), side by side for each N.

Both are bare (no Monitor / VecMonitor), stepped with the same pre-generated random actions
through SB3's ``VecEnv.step`` (auto-reset, per-environment infos, ``terminal_observation``).
``--goal-dict`` measures goal-dictionary observations (``GoalDictWrapper`` under DummyVecEnv).

Run: ``.venv/bin/python benchmarks/bench_sb3_vec_env.py`` (options: ``--task``, ``--num-envs``,
``--seconds`` per measurement, ``--repeats`` (best counts), ``--json FILE``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

import conseq
from conseq.deploy.sb3 import make_vec_env
from conseq.env.wrappers import GoalDictWrapper


def dummy_vec_env(env_id: str, n: int, goal_dict: bool) -> VecEnv:
    """SB3's DummyVecEnv over ``n`` environments from ``gymnasium.make``."""

    def make() -> gym.Env:
        env = gym.make(env_id)
        return GoalDictWrapper(env) if goal_dict else env

    return DummyVecEnv([make for _ in range(n)])


def rate(venv: VecEnv, seconds: float, seed: int = 0) -> float:
    """Environment steps per second of ``venv`` under random actions, over about ``seconds``."""
    n = venv.num_envs
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(64, n, 3)).astype(np.float32)
    venv.seed(seed)
    venv.reset()
    step = venv.step
    for action in actions[:4]:  # warm-up
        step(action)
    steps, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for action in actions:
            step(action)
        steps += len(actions)
    venv.close()
    return n * steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="reach", choices=list(conseq.ENV_IDS))
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--seconds", type=float, default=2.0, help="seconds per measurement")
    parser.add_argument("--repeats", type=int, default=2, help="measurements per point; the best counts")
    parser.add_argument("--goal-dict", action="store_true", help="goal-dictionary observations")
    parser.add_argument("--json", metavar="FILE", help="also write the results to FILE")
    args = parser.parse_args()
    if any(n < 1 for n in args.num_envs) or args.seconds <= 0 or args.repeats < 1:
        parser.error("--num-envs must be >= 1, --seconds > 0, --repeats >= 1")

    env_id = conseq.ENV_IDS[args.task]
    rows = []
    print(f"{env_id}{' (goal dicts)' if args.goal_dict else ''}: environment steps per second")
    print(f"{'N':>5}  {'DummyVecEnv':>12}  {'make_vec_env':>12}  {'ratio':>7}")
    for n in args.num_envs:
        # Alternating, best of the repeats: a slow moment on a shared machine hits one repeat of
        # each rather than every repeat of one.
        dummy, native = [], []
        for _ in range(args.repeats):
            dummy.append(rate(dummy_vec_env(env_id, n, args.goal_dict), args.seconds))
            ours = make_vec_env(env_id, n, goal_dict=args.goal_dict, monitor=False)
            native.append(rate(ours, args.seconds))
        row = {"num_envs": n, "dummy_vec_env": max(dummy), "make_vec_env": max(native)}
        row["ratio"] = row["make_vec_env"] / row["dummy_vec_env"]
        rows.append(row)
        print(f"{n:>5}  {row['dummy_vec_env']:>12,.0f}  {row['make_vec_env']:>12,.0f}  {row['ratio']:>6.1f}x")
    if args.json:
        result = {
            "env_id": env_id,
            "goal_dict": args.goal_dict,
            "seconds": args.seconds,
            "repeats": args.repeats,
            "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            "conseq": conseq.__version__,
            "rows": rows,
        }
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
