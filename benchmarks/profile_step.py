"""Where a strong-recipe training step's time goes, per task.

Times every part of ``Trainer.train_step`` by wrapping it (the wrapping costs about a microsecond
a call): the environment step with the policy's draws (``env_step``), replay and hindsight
sampling (``sampler.sample``), and the update's parts: the TD targets, the critic step, the actor
step, the entropy coefficient's step and the target averaging; the optimisers' steps are taken
out of the critic and actor steps and shown on their own. With ``--compile`` the update is one
graph and is timed as one part. "other" is what is left of the step
(the loop and the checks between the parts). Populations as the strong study's (5 agents;
``--population`` sets another).

    .venv/bin/python benchmarks/profile_step.py [--steps 200] [--threads 1] [--tasks velocity] [--compile]
        [--config strong | FILE] [--population N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict

import torch
from bench_step import step_config

from conseq.env.tasks import TASKS
from conseq.learn import sac as sac_module
from conseq.learn.process import prepare_cpu_process
from conseq.run.train import Trainer


class Clock:
    """Seconds spent in wrapped callables, by name; a callable's own time excludes the wrapped
    callables it calls (so the parts add up to the whole)."""

    def __init__(self) -> None:
        self.spent: dict[str, float] = defaultdict(float)
        self._stack: list[list[float]] = []

    def wrap(self, owner, attribute: str, name: str) -> None:
        inner = getattr(owner, attribute)

        def timed(*args, **kwargs):
            self._stack.append([0.0])
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                total = time.perf_counter() - start
                children = self._stack.pop()[0]
                self.spent[name] += total - children
                if self._stack:
                    self._stack[-1][0] += total

        setattr(owner, attribute, timed)


def profile(
    task: str,
    warmup: int,
    steps: int,
    compile: bool = False,
    config: str = "strong",
    population: int | None = None,
) -> tuple[float, dict[str, float]]:
    """Milliseconds per step and the share of each part, for ``task`` (``compile``: the
    compiled update, compiled during the warm-up; ``population``: agents, default the strong
    study's)."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(step_config(task, warmup // 2, compile, config, population), tmp)
        trainer.start()
        for _ in range(warmup):
            trainer.train_step()
        clock = Clock()
        sac = trainer.sac
        clock.wrap(trainer, "env_step", "environment step (with the policy's draws)")
        clock.wrap(trainer.sampler, "sample", "replay + hindsight sampling")
        if compile:  # one graph: its parts cannot be timed from Python
            clock.wrap(sac, "update", "update (one compiled graph)")
        else:
            clock.wrap(sac, "td_targets", "update: TD targets")
            clock.wrap(sac, "critic_step", "update: critic loss + backward")
            clock.wrap(sac, "actor_step", "update: actor loss + backward")
            clock.wrap(sac, "entropy_step", "update: entropy coefficient")
            clock.wrap(sac, "target_step", "update: target + weight averages")
            clock.wrap(sac_module, "adam_step", "update: Adam steps")
        clock.wrap(trainer, "train_step", "other (loop, checks, logging)")
        start = time.perf_counter()
        for _ in range(steps):
            trainer.train_step()
        total = time.perf_counter() - start
    return 1e3 * total / steps, {name: spent / total for name, spent in clock.spent.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--compile", action="store_true", help="the compiled update (compile = true)")
    parser.add_argument("--config", default="strong", help="a shipped config or a config file")
    parser.add_argument("--population", type=int, help="agents (default: the strong study's)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    prepare_cpu_process()
    for task in args.tasks:
        ms, shares = profile(task, args.warmup, args.steps, args.compile, args.config, args.population)
        kind = "compiled" if args.compile else "eager"
        print(f"{task}: {ms:.1f} ms per step ({args.threads} thread(s), {kind})")
        for name, share in sorted(shares.items(), key=lambda kv: -kv[1]):
            print(f"  {share:6.1%}  {name}")


if __name__ == "__main__":
    main()
