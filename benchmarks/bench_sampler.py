"""The strong recipe's training batches: milliseconds per batch of replay and hindsight sampling.

For each task, a population of the strong study's size (5 agents) on ``--config
strong`` fills its replay with ``--fill`` environment steps of random actions, then draws batches
(the config's batch per agent, hindsight goals for 80% of them, 3-step returns). With
``--baseline COMMIT`` the sampler of that commit (``conseq.learn.sampler`` as it was there) draws
from the same replay in the same process, the two timed in ``--rounds`` interleaved rounds of
``--batches`` batches (the order reversed every other round), and the speed-up is the median over
rounds of the ratio within a round, with its quartiles (bench_step's protocol: the machine's slow
spells fall on both)::

    .venv/bin/python benchmarks/bench_sampler.py [--baseline COMMIT] [--fill 3000] [--batches 200]
        [--rounds 9] [--threads 1] [--core 1] [--config strong | FILE] [--json FILE]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import tempfile

import torch
from bench_step import interleaved, paired_ratios, step_config  # benchmarks/bench_step.py
from bench_update import baseline_module, stepper  # benchmarks/bench_update.py

from conseq.env.tasks import TASKS
from conseq.learn.process import prepare_cpu_process
from conseq.run.rundir import atomic_write, provenance
from conseq.run.train import Trainer


def time_samplers(task: str, args: argparse.Namespace, baseline) -> dict:
    """Milliseconds per batch of this checkout's sampler (and the baseline's) on ``task``."""
    config = step_config(task, args.fill, config=args.config)
    with tempfile.TemporaryDirectory() as workdir:
        trainer = Trainer(config, workdir)
        for _ in range(args.fill):  # warm-up steps: random actions, no updates
            trainer.train_step()
        now = trainer.sampler
        samplers = {"now": now}
        if baseline is not None:
            samplers["baseline"] = baseline.BatchSampler(
                now.replay, now.task, now.gamma, now.n_step, now.her_ratio, now.bootstrap_at_goal
            )
        size, generators = config.sac.batch_size, trainer.sac.generators
        # bench_update's stepper calls update(batch): here sample(size, generators), one batch a call
        steppers = {n: stepper(functools.partial(s.sample, size), generators) for n, s in samplers.items()}
        for run in steppers.values():
            run(10)
        times = interleaved(steppers, args.batches, args.rounds)
    row = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    if baseline is not None:
        ratio = paired_ratios(times, {"now": 1, "baseline": 1}, "baseline")["now"]
        row["speedup"] = ratio
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", help="a commit whose sampler to time beside this one")
    parser.add_argument("--fill", type=int, default=3000)
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--core", type=int, default=None, help="pin the process to this CPU core")
    parser.add_argument("--config", default="strong", help="a shipped config or a config file")
    parser.add_argument("--json", help="write the numbers here")
    args = parser.parse_args()
    if args.core is not None:
        os.sched_setaffinity(0, {args.core})
    torch.set_num_threads(args.threads)
    prepare_cpu_process()
    baseline = baseline_module(args.baseline, "src/conseq/learn/sampler.py") if args.baseline else None
    results = {}
    for task in TASKS:
        row = results[task] = time_samplers(task, args, baseline)
        text = f"{task}: {row['now']:.3f} ms per batch"
        if baseline is not None:
            s = row["speedup"]
            text += f", baseline {row['baseline']:.3f} ms: {s['median']:.2f}x [{s['q1']:.2f}, {s['q3']:.2f}]"
        print(text)
    if args.json:
        text = json.dumps({**provenance(), "baseline": args.baseline, "tasks": results}, indent=2) + "\n"
        atomic_write(args.json, lambda tmp: tmp.write_text(text))


if __name__ == "__main__":
    main()
