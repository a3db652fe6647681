"""The cost of velocity's mixture actor: the strong recipe's velocity training step with its
actor (a bounded 4-component mixture with the weight average) against the single Gaussian it
replaced, side by side in one process, one torch thread, after the warm-up.

    .venv/bin/python benchmarks/bench_velocity_actor.py [--agents 3] [--steps 200]

Prints milliseconds per population step (every agent's environment step and its 2 updates) and
the ratio. The strong study runs velocity as populations of 3 and 2 agents, one per core.
"""

from __future__ import annotations

import argparse

import torch
from bench_sac_throughput import seconds_per_step

from conseq.learn.process import prepare_cpu_process
from conseq.run.config import load_config

#: Takes velocity's actor out of configs/strong.toml: the single Gaussian without the average.
SINGLE_GAUSSIAN = [
    "sac.actor_components=1",
    "sac.mixture_floor=0.0",
    "sac.mixture_weight_penalty=0.0",
    "sac.mixture_weight_bound=1.0",
    "sac.policy_average=0.0",
]
WARMUP = 300


def ms_per_step(agents: int, steps: int, extra: list[str]) -> float:
    """Milliseconds per population step of the strong velocity config (plus ``extra``)."""
    config = load_config(
        "strong",
        assignments=[
            "task=velocity",
            "episodes=100000",
            f'seeds="0-{agents - 1}"',
            f"sac.warmup_steps={WARMUP}",
            "eval_episodes=0",
            "log_steps=false",
            *extra,
        ],
    )
    return 1000 * seconds_per_step(config, WARMUP + 50, steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=3)
    parser.add_argument("--steps", type=int, default=200, help="timed population steps")
    args = parser.parse_args()
    torch.set_num_threads(1)
    prepare_cpu_process()
    # Interleaved, twice each, the faster of the two kept: the first timing in a process runs slow.
    gaussian, mixture = float("inf"), float("inf")
    for _ in range(2):
        gaussian = min(gaussian, ms_per_step(args.agents, args.steps, SINGLE_GAUSSIAN))
        mixture = min(mixture, ms_per_step(args.agents, args.steps, []))
    print(f"velocity, strong recipe, {args.agents} agents, 1 thread: ms per population step (best of 2)")
    print(f"{'single Gaussian (the recipe before)':<40}{gaussian:>8.1f}")
    print(f"{'bounded 4-component mixture + average':<40}{mixture:>8.1f}   {mixture / gaussian:.2f}x")


if __name__ == "__main__":
    main()
