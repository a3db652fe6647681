"""Can a velocity run's critics choose the actions? Each step, every agent takes the action its
last critics (checkpoint.pt) value most among its policy's mean action and either an 11^3 grid
over the action box (the default; slow, about 1.5 s per episode and agent on one CPU core) or,
with ``--samples K``, K draws of its own stochastic policy (near the critic's data). Success and
time-outs on fresh episodes (seeds 2,000,000 + i).

    python benchmarks/velocity_critic_pick.py RUN [--episodes 300] [--samples K]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from gymnasium.utils import seeding
from velocity_failures import GRID, last_critics

from conseq.batch import TaskBatch
from conseq.evaluation import FRESH_SEED
from conseq.policy import TrainedPolicy
from conseq.tasks import MAX_EPISODE_STEPS


def critic_pick(run: Path, agent: int, seed: int, sac, episodes: int, samples: int) -> tuple[float, int]:
    """Success rate and time-outs of agent ``agent`` acting by its critics' best candidate."""
    policy = TrainedPolicy(run, seed=seed)
    sampler = TrainedPolicy(run, seed=seed, stochastic=True, noise_seed=seed)
    env = TaskBatch("velocity", episodes, task_options=policy.task_options)
    env.reset(np.arange(episodes), [seeding.np_random(FRESH_SEED + i)[0] for i in range(episodes)])
    grid = torch.as_tensor(GRID, dtype=torch.float32)
    ended, success = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    for _ in range(MAX_EPISODE_STEPS):
        obs = env.observation()
        mean = torch.as_tensor(np.clip(policy.act(obs), -1.0, 1.0), dtype=torch.float32)
        if samples:
            drawn = torch.as_tensor(np.stack([sampler.act(obs) for _ in range(samples)], axis=1))
        else:
            drawn = grid[None].expand(episodes, -1, -1)
        candidates = torch.cat([mean[:, None], drawn], dim=1)  # (E, K, 3)
        k = candidates.shape[1]
        states = torch.as_tensor(obs)[:, None].expand(-1, k, -1).reshape(1, episodes * k, -1)
        p = sac.num_agents
        actions = candidates.reshape(1, episodes * k, 3).expand(p, -1, -1).contiguous()
        with torch.no_grad():
            values = sac.q_value(states.expand(p, -1, -1).contiguous(), actions)[agent].view(episodes, k)
        action = candidates[torch.arange(episodes), values.argmax(dim=1)].numpy().astype(np.float64)
        live = ~ended
        _, terminated, succeeded, _ = env.step(action)
        success |= live & succeeded
        ended |= terminated
        if ended.all():
            break
    return float(success.mean()), int((~ended).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--samples", type=int, default=0, help="policy draws instead of the grid")
    args = parser.parse_args()
    seeds = json.loads((args.run / "config.json").read_text())["seeds"]
    sac = last_critics(args.run)
    for agent, seed in enumerate(seeds):
        rate, timeouts = critic_pick(args.run, agent, seed, sac, args.episodes, args.samples)
        print(
            f"seed {seed}: the critics' pick over the mean action + "
            f"{f'{args.samples} policy draws' if args.samples else '11^3 grid'}: "
            f"success {rate:.3f}, time-outs {timeouts}"
        )


if __name__ == "__main__":
    main()
