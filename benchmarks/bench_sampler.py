"""The strong recipe's training batches: milliseconds per batch of replay and hindsight sampling.

For each task, a population of the strong study's size (5 agents; velocity 3) on ``--config
strong`` fills its replay with ``--fill`` environment steps of random actions, then draws
``--batches`` batches (batch 256 per agent, hindsight goals for 80% of them, 3-step returns) in
``--rounds`` rounds; the median round is kept. Run it at two commits on an idle machine to compare
two samplers (the sampler is all that it times)::

    .venv/bin/python benchmarks/bench_sampler.py [--fill 3000] [--batches 200] [--rounds 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
import time

import torch
from bench_step import step_config  # benchmarks/bench_step.py

from conseq.env.tasks import TASKS
from conseq.run.rundir import machine
from conseq.run.train import Trainer


def time_sampler(task: str, fill: int, batches: int, rounds: int) -> float:
    """Median milliseconds per batch of the strong study's population on ``task``."""
    config = step_config(task, warmup=fill)
    with tempfile.TemporaryDirectory() as workdir:
        trainer = Trainer(config, workdir)
        for _ in range(fill):  # warm-up steps: random actions, no updates
            trainer.train_step()
        sample = trainer.sampler.sample
        size, generators = config.sac.batch_size, trainer.sac.generators
        for _ in range(10):
            sample(size, generators)
        times = []
        for _ in range(rounds):
            start = time.perf_counter()
            for _ in range(batches):
                sample(size, generators)
            times.append((time.perf_counter() - start) / batches * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fill", type=int, default=3000)
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout
    print(f"commit {commit.strip()}, {machine()}, {args.threads} thread(s)")
    for task in TASKS:
        print(f"{task}: {time_sampler(task, args.fill, args.batches, args.rounds):.2f} ms per batch")


if __name__ == "__main__":
    main()
