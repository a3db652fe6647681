"""The trained policy with and without its noise: success, time-outs, and whether the arm stalls.

Runs every agent of a finished run (its ``policy.pt``) on the same ``--episodes`` fixed episodes
three times: with the deterministic policy (tanh of the Gaussian mean, as the training
evaluations); with the stochastic one (a Gaussian sample through tanh, as in training); and with
the deterministic action unless definition 1 (exact kinematics) predicts it moves the flange less
than 0.05 m, in which case the first of 9 policy samples that moves more is taken (or the one that
moves most): consequential action selection at deployment. For each it prints the
success rate per seed and overall, the fraction of episodes that reach the time limit, and, of
those, the fraction in which the arm has stalled: the flange moved less than ``--stall`` metres
over the last 5 steps. The episodes are seeded from ``--eval-seed`` (default: not the training
evaluations' seeds, so these are fresh episodes).

Run: ``.venv/bin/python benchmarks/eval_noise.py runs/paper/runs/via_point__sac`` (options:
``--episodes``, ``--stall``, ``--eval-seed``, ``--seed``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from gymnasium.utils import seeding

from conseq.approx import make_approximator
from conseq.batch import TaskBatch
from conseq.envs import MAX_EPISODE_STEPS
from conseq.policy import TrainedPolicy
from conseq.sac import LOG_STD_MAX, LOG_STD_MIN
from conseq.selection import NonBrownianSelector, SelectionContext

#: Steps over which a stalled arm's flange travel is summed.
STALL_WINDOW = 5
#: Candidates of the definition-1 fallback: the deterministic action first, then policy samples.
FALLBACK_DRAWS = 10
MODES = ("deterministic", "stochastic", "deterministic + def1")


@torch.no_grad()
def rollout(actor, config: dict, agents: int, episodes: int, eval_seed: int, mode: str,
            noise: torch.Generator, stall_m: float) -> dict[str, np.ndarray]:
    """Roll out ``agents`` x ``episodes`` episodes of the run ``config`` (its config.json) with
    the policy of ``mode`` (one of :data:`MODES`). Returns per-episode arrays (agents, episodes):
    success, timed_out, stalled."""
    n = agents * episodes
    env = TaskBatch(config["task"], n, config["backend"], config.get("task_options", {}),
                    config.get("backend_options", {}))
    env.reset(np.arange(n), [seeding.np_random(eval_seed + j)[0] for _ in range(agents) for j in range(episodes)])
    ended, success = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    recent = np.zeros((STALL_WINDOW, n))  # flange travel [m] of the last steps of each episode
    selector = NonBrownianSelector(make_approximator("fk"), FALLBACK_DRAWS)
    for t in range(MAX_EPISODE_STEPS):
        obs = env.observation()
        out = actor(torch.from_numpy(obs).float().view(agents, episodes, -1)).reshape(n, 1, 6)
        mean, std = out[..., :3], out[..., 3:].clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
        if mode == "deterministic":
            action = torch.tanh(mean[:, 0])
        elif mode == "stochastic":
            action = torch.tanh(mean[:, 0] + std[:, 0] * torch.randn((n, 3), generator=noise))
        else:
            samples = mean + std * torch.randn((n, FALLBACK_DRAWS - 1, 3), generator=noise)
            candidates = torch.tanh(torch.cat([mean, samples], dim=1)).numpy().astype(np.float64)
            context = SelectionContext(obs, env.ee_pos.copy(), env.task.target.copy(), np.zeros(n, dtype=np.int64))
            action = torch.from_numpy(selector.select(candidates, context).action)
        _, terminated, succ, info = env.step(action.numpy().astype(np.float64))
        live = ~ended
        recent[t % STALL_WINDOW, live] = info["step_distance"][live]
        success |= live & succ
        ended |= terminated
        if ended.all():
            break
    timed_out = ~ended
    stalled = timed_out & (recent.sum(0) < stall_m)
    return {k: v.reshape(agents, episodes) for k, v in
            (("success", success), ("timed_out", timed_out), ("stalled", stalled))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a finished run directory (holds policy.pt and config.json)")
    parser.add_argument("--episodes", type=int, default=200, help="episodes per agent")
    parser.add_argument("--stall", type=float, default=0.005, help="stall threshold [m] over the last 5 steps")
    parser.add_argument("--eval-seed", type=int, default=2_000_000)
    parser.add_argument("--seed", type=int, default=0, help="seed of the policy noise")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = json.loads((args.run / "config.json").read_text())
    policy = TrainedPolicy(args.run)
    agents = policy.actor.weights[0].shape[0]
    print(f"{args.run}: task {config['task']}, {agents} agents x {args.episodes} episodes")
    for mode in MODES:
        r = rollout(policy.actor, config, agents, args.episodes, args.eval_seed, mode,
                    torch.Generator().manual_seed(args.seed), args.stall)
        per_seed = " ".join(f"{s:.2f}" for s in r["success"].mean(1))
        timed_out = r["timed_out"].mean()
        stalled = r["stalled"].sum() / max(r["timed_out"].sum(), 1)
        print(f"{mode:>20}: success {r['success'].mean():.3f} (per seed {per_seed}); "
              f"timed out {timed_out:.3f}, of which stalled {stalled:.3f}")


if __name__ == "__main__":
    main()
