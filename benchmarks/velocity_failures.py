"""Why a velocity run's deterministic policy fails: the anatomy of its slow arrivals.

For each agent of RUN, the deterministic policy (tanh of the mean) plays EPISODES fresh episodes
(seeds 2,000,000 + i, as ``conseq report``'s fresh-episode table). For every episode that ends
without success (a slow arrival) it reports the last step's length [m], the largest action
component, and whether a fast entry (a step into the goal region longer than 0.07 m) was open from
the state before it, searched over an 11^3 grid of actions with exact kinematics, with the
longest such step. Where one was, it also asks the run's last critics (checkpoint.pt) whether
they knew: their value of the policy's slow action against the best of the fast entries.

    python benchmarks/velocity_failures.py RUN [--episodes 1000]
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
import torch
from gymnasium.utils import seeding

from conseq import robot
from conseq.batch import TaskBatch
from conseq.config import config_from_dict
from conseq.evaluation import FRESH_SEED
from conseq.policy import TrainedPolicy
from conseq.rundir import RunDir
from conseq.sac import PopulationSAC
from conseq.tasks import FAST_STEP_DISTANCE, GOAL_TOLERANCE, MAX_EPISODE_STEPS

GRID = np.array(list(itertools.product(np.linspace(-1.0, 1.0, 11), repeat=3)))


def last_steps(policy: TrainedPolicy, episodes: int):
    """Success, termination, and the observation, joints, action and goal of each episode's
    last step."""
    env = TaskBatch("velocity", episodes, task_options=policy.task_options)
    env.reset(np.arange(episodes), [seeding.np_random(FRESH_SEED + i)[0] for i in range(episodes)])
    ended, success = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    q_before, action_taken = np.zeros((episodes, 3)), np.zeros((episodes, 3))
    obs_before = np.zeros_like(env.observation())
    for _ in range(MAX_EPISODE_STEPS):
        obs = env.observation()
        action = np.clip(policy.act(obs), -1.0, 1.0)
        live = ~ended
        obs_before[live], q_before[live], action_taken[live] = obs[live], env.backend.q[live], action[live]
        _, terminated, succeeded, _ = env.step(action)
        success |= live & succeeded
        ended |= terminated
        if ended.all():
            break
    return success, ended, obs_before, q_before, action_taken, env.task.goal.copy()


def fast_entries(q: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid actions (F, 3) from joints ``q`` (3,) that enter the goal region fast, and the
    lengths [m] of their steps (F,)."""
    start = robot.flange_position(q)
    landing = robot.flange_position(robot.clip_joints(q + robot.ACTION_SCALE * GRID))
    step = robot.distance(landing, start)
    fast = (np.abs(landing - goal).max(axis=1) < GOAL_TOLERANCE) & (step > FAST_STEP_DISTANCE)
    return GRID[fast], step[fast]


def last_critics(run: Path) -> PopulationSAC:
    """The population's critics (and actors) at the run's last checkpoint."""
    values = RunDir(run).read_config()
    config = config_from_dict({k: v for k, v in values.items() if k not in ("conseq_version", "git_commit")})
    obs_dim = TaskBatch(config.task, 1, task_options=config.task_options).observation().shape[1]
    sac = PopulationSAC(obs_dim, 3, list(config.seeds), config.sac)
    sac.load_state_dict(torch.load(run / "checkpoint.pt", weights_only=False)["sac"])
    return sac


def critic_values(sac: PopulationSAC, agent: int, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Agent ``agent``'s critic value (K,) of each action (K, 3) in one observation (obs_dim,)."""
    p = sac.num_agents
    obs_t = torch.as_tensor(np.repeat(obs[None], len(actions), 0))[None].expand(p, -1, -1).contiguous()
    act_t = torch.as_tensor(actions, dtype=torch.float32)[None].expand(p, -1, -1).contiguous()
    with torch.no_grad():
        return sac.q_value(obs_t, act_t)[agent].numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    seeds = json.loads((args.run / "config.json").read_text())["seeds"]
    sac = last_critics(args.run)
    for agent, seed in enumerate(seeds):
        policy = TrainedPolicy(args.run, seed=seed)
        success, ended, obs, q_before, action, goal = last_steps(policy, args.episodes)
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
            best = [steps.max() for _, steps in open_entries if len(steps)]
            print(
                f"  a fast entry was open from the state before: {len(best)} of {len(slow)}"
                + (f" (longest such step: median {np.median(best):.3f} m)" if best else "")
            )
            taken, fastest = [], []
            for i, (entries, _) in zip(slow, open_entries):
                if len(entries):
                    values = critic_values(sac, agent, obs[i], np.concatenate([action[i][None], entries]))
                    taken.append(values[0])
                    fastest.append(values[1:].max())
            if taken:
                taken, fastest = np.array(taken), np.array(fastest)
                print(
                    f"  the last critics value the slow action at {np.median(taken):.2f} (median), the best "
                    f"fast entry at {np.median(fastest):.2f}; the fast entry higher in "
                    f"{int((fastest > taken).sum())} of {len(taken)}"
                )


if __name__ == "__main__":
    main()
