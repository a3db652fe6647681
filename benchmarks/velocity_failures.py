"""Why a velocity run's deterministic policy fails: the anatomy of its slow arrivals.

For each agent of RUN, the deterministic policy (tanh of the mean) plays EPISODES fresh episodes
(seeds 2,000,000 + i, as ``conseq report``'s fresh-episode table). For every episode that ends
without success (a slow arrival) it reports the last step's length [m], the largest action
component, and whether a fast entry (a step into the goal region longer than 0.07 m) was open from
the state before it, searched over an 11^3 grid of actions with exact kinematics, with the
longest such step.

    python benchmarks/velocity_failures.py RUN [--episodes 1000]
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
from gymnasium.utils import seeding

from conseq import robot
from conseq.batch import TaskBatch
from conseq.evaluation import FRESH_SEED
from conseq.policy import TrainedPolicy
from conseq.tasks import FAST_STEP_DISTANCE, GOAL_TOLERANCE, MAX_EPISODE_STEPS

GRID = np.array(list(itertools.product(np.linspace(-1.0, 1.0, 11), repeat=3)))


def last_steps(policy: TrainedPolicy, episodes: int):
    """Success, termination, and the joints, action and goal of each episode's last step."""
    env = TaskBatch("velocity", episodes, task_options=policy.task_options)
    env.reset(np.arange(episodes), [seeding.np_random(FRESH_SEED + i)[0] for i in range(episodes)])
    ended, success = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    q_before, action_taken = np.zeros((episodes, 3)), np.zeros((episodes, 3))
    for _ in range(MAX_EPISODE_STEPS):
        action = np.clip(policy.act(env.observation()), -1.0, 1.0)
        live = ~ended
        q_before[live], action_taken[live] = env.backend.q[live], action[live]
        _, terminated, succeeded, _ = env.step(action)
        success |= live & succeeded
        ended |= terminated
        if ended.all():
            break
    return success, ended, q_before, action_taken, env.task.goal.copy()


def fast_entries(q: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Lengths [m] of the grid steps from joints ``q`` (3,) that enter the region fast."""
    start = robot.flange_position(q)
    landing = robot.flange_position(robot.clip_joints(q + robot.ACTION_SCALE * GRID))
    step = robot.distance(landing, start)
    inside = np.abs(landing - goal).max(axis=1) < GOAL_TOLERANCE
    return step[inside & (step > FAST_STEP_DISTANCE)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    seeds = json.loads((args.run / "config.json").read_text())["seeds"]
    for seed in seeds:
        policy = TrainedPolicy(args.run, seed=seed)
        success, ended, q_before, action, goal = last_steps(policy, args.episodes)
        slow = np.flatnonzero(ended & ~success)
        after = robot.clip_joints(q_before[slow] + robot.ACTION_SCALE * action[slow])
        lengths = robot.distance(robot.flange_position(after), robot.flange_position(q_before[slow]))
        open_entries = [fast_entries(q_before[i], goal[i]) for i in slow]
        print(
            f"seed {seed}: success {success.mean():.3f}; {len(slow)} slow arrivals, "
            f"{int((~ended).sum())} time-outs"
        )
        if len(slow):
            print(
                f"  last step [m]: median {np.median(lengths):.3f}, "
                f"range {lengths.min():.3f}-{lengths.max():.3f}"
            )
            print(f"  largest |action| component: median {np.median(np.abs(action[slow]).max(axis=1)):.2f}")
            best = [e.max() for e in open_entries if len(e)]
            print(
                f"  a fast entry was open from the state before: {len(best)} of {len(slow)}"
                + (f" (longest such step: median {np.median(best):.3f} m)" if best else "")
            )


if __name__ == "__main__":
    main()
