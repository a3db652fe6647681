"""The random policy's flange step in joint and task space: the numbers behind the task-space scale.

Uniform random actions in [-1, 1]^3 (the warm-up's, and a fresh policy's up to its spread) on the
vector environment, ``--envs`` arms for ``--steps`` steps per task (episodes restart as in
training; the restarting steps, which move nothing, are left out). For each action space, and for
task space at each ``--scales`` value, it prints the flange step's mean, median, 5th and 95th
percentiles, the Brownian fraction (step < 0.05 m, SPEC 6), the fraction above 0.07 m (the velocity
task's fast arrival) and the largest joint change of a step. docs/action_spaces.md quotes it.

Run: ``.venv/bin/python benchmarks/action_space_steps.py`` (about half a minute on 2 cores).
"""

from __future__ import annotations

import argparse

import numpy as np

from conseq.env import robot
from conseq.env.envs import UR5eTaskVectorEnv


def measure(task: str, space: str, envs: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Flange steps [m] and largest joint changes [rad] of random actions."""
    env = UR5eTaskVectorEnv(envs, task, action_space=space)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    travel, turn = [], []
    for _ in range(steps):
        q0, restarting = env.batch.q.copy(), env._needs_reset.copy()
        _, _, _, _, info = env.step(rng.uniform(-1, 1, (envs, 3)))
        moved = ~restarting
        travel.append(info["step_distance"][moved])
        turn.append(np.abs(env.batch.q - q0).max(axis=1)[moved])
    return np.concatenate(travel), np.concatenate(turn)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=100)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scales", type=float, nargs="*", default=[0.05, 0.055, 0.06])
    args = parser.parse_args()
    print("task       space  scale[m]  mean   median  p5     p95    brownian  >0.07  max joint change")
    for task in ("reach", "via_point", "velocity"):
        settings = [("joint", None)] + [("task", s) for s in args.scales]
        for space, scale in settings:
            if scale is not None:
                robot.TASK_ACTION_SCALE = scale
            d, turn = measure(task, space, args.envs, args.steps, args.seed)
            shown = "-" if scale is None else f"{scale:.3f}"
            p5, p95 = np.percentile(d, [5, 95])
            print(
                f"{task:10s} {space:5s}  {shown:8s}  {d.mean():.4f} {np.median(d):.4f}  {p5:.4f} {p95:.4f}  "
                f"{(d < robot.BROWNIAN_STEP).mean():.3f}     {(d > 0.07).mean():.3f}  {turn.max():.3f} rad"
            )


if __name__ == "__main__":
    main()
