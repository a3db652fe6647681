"""Speed of the UR5e task environments: steps per second.

(a) one environment through ``gymnasium.make`` (default wrappers: PassiveEnvChecker, OrderEnforcing,
TimeLimit), random pre-generated actions, reset when an episode ends; (b) Gymnasium's MuJoCo
``Reacher-v5`` through the same loop, for comparison; (c) the native vector environment with
N = 1024 (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``), counted as
num_envs * steps / time.

Run: ``.venv/bin/python benchmarks/bench_envs.py`` (options: ``--steps``, ``--vector-steps``,
``--num-envs``, ``--repeats``; the best of the repeats is reported).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
import types

import gymnasium as gym
import numpy as np

import conseq

SINGLE_TARGET = 20_000
VECTOR_TARGET = 1_000_000


def single_env_rate(env_id: str, steps: int, seed: int = 0, **kwargs) -> float:
    """Steps per second of one environment made with ``gymnasium.make``, random actions."""
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(steps, *env.action_space.shape)).astype(env.action_space.dtype)
    env.reset(seed=seed)
    step, reset = env.step, env.reset
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = step(action)
        if terminated or truncated:
            reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def vector_env_rate(env_id: str, num_envs: int, steps: int, seed: int = 0) -> float:
    """Environment steps per second (num_envs * steps / time) of the native vector environment."""
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point")
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, size=(steps, num_envs, 3)).astype(np.float32)
    env.reset(seed=seed)
    step = env.step
    start = time.perf_counter()
    for action in actions:
        step(action)
    elapsed = time.perf_counter() - start
    env.close()
    return num_envs * steps / elapsed


def allow_reacher_without_imageio() -> str | None:
    """Gymnasium's MuJoCo envs import ``imageio`` (only to save rendered frames to files); when it is
    not installed, stand in an empty module so Reacher-v5 loads. Stepping never uses it."""
    if importlib.util.find_spec("imageio") is not None:
        return None
    sys.modules["imageio"] = types.ModuleType("imageio")
    return "imageio is not installed: an empty stand-in module lets Reacher-v5 load (it only saves frames)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=50_000, help="steps per single-env run")
    parser.add_argument("--vector-steps", type=int, default=500, help="steps per vector-env run")
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement; the best counts")
    args = parser.parse_args()

    note = allow_reacher_without_imageio()
    if note:
        print(f"note: {note}")
    # Round robin over the environments, best of the repeats each: the machine is shared, so a
    # slow moment then hits one repeat of every environment rather than all repeats of one.
    single_runs: dict[str, list[float]] = {env_id: [] for env_id in [*conseq.ENV_IDS.values(), "Reacher-v5"]}
    vector_runs: dict[str, list[float]] = {env_id: [] for env_id in conseq.ENV_IDS.values()}
    reacher_error = None
    for _ in range(args.repeats):
        for env_id in single_runs:
            if env_id == "Reacher-v5" and reacher_error is not None:
                continue
            try:
                single_runs[env_id].append(single_env_rate(env_id, args.steps))
            except Exception as exc:
                if env_id != "Reacher-v5":
                    raise
                reacher_error = f"{type(exc).__name__}: {exc}"
        for env_id in vector_runs:
            vector_runs[env_id].append(vector_env_rate(env_id, args.num_envs, args.vector_steps))
    if reacher_error:
        print(f"Reacher-v5 could not be run: {reacher_error}")
    reacher = max(single_runs["Reacher-v5"]) if single_runs["Reacher-v5"] else None

    rows: list[tuple[str, float, float | None]] = []
    single = {task: max(single_runs[env_id]) for task, env_id in conseq.ENV_IDS.items()}
    vector = {task: max(vector_runs[env_id]) for task, env_id in conseq.ENV_IDS.items()}
    for task, env_id in conseq.ENV_IDS.items():
        rows.append((f"{env_id} (gymnasium.make)", single[task], SINGLE_TARGET))
    if reacher:
        rows.append(("Reacher-v5 (gymnasium.make, MuJoCo)", reacher, None))
    for task, env_id in conseq.ENV_IDS.items():
        rows.append((f"{env_id} vector N={args.num_envs}", vector[task], VECTOR_TARGET))

    width = max(len(name) for name, _, _ in rows)
    print(f"{'environment':<{width}}  {'steps/s':>12}  {'target':>10}  {'x target':>8}  {'x Reacher':>9}")
    for name, rate, target in rows:
        vs_target = f"{rate / target:8.2f}" if target else f"{'':>8}"
        vs_reacher = f"{rate / reacher:9.2f}" if reacher else f"{'':>9}"
        target_text = f"{target:>10,}" if target else f"{'':>10}"
        print(f"{name:<{width}}  {rate:>12,.0f}  {target_text}  {vs_target}  {vs_reacher}")
    for task in conseq.ENV_IDS:
        print(f"{task}: vector N={args.num_envs} / single = {vector[task] / single[task]:.1f}x")
    missed = [n for n, r, t in rows if t and r < t]
    print("all targets met" if not missed else f"targets missed: {', '.join(missed)}")


if __name__ == "__main__":
    main()
