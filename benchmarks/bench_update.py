"""The update of this checkout against the update of an earlier commit, side by side in one process.

For each task: a strong-recipe Trainer (the strong study's population, ``--config``) fills its
replay, one training batch is drawn, and two populations start from the trainer's weights: one
built by this checkout's ``conseq.learn.sac`` and one by ``--baseline``'s (its
``src/conseq/learn/sac.py``, read with ``git show`` and imported beside this checkout's other
modules, so the baseline must share their interfaces). Both update on that batch, in alternation,
one update each in turn, ``--pairs`` times; the ratio is the baseline's time over this checkout's,
per pair (a pair runs within milliseconds, so the machine's slow spells fall on both), as the
median with its quartiles.

    .venv/bin/python benchmarks/bench_update.py --baseline 33f1e09 [--tasks reach velocity]
        [--pairs 400] [--config strong | FILE] [--eager] [--core 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from bench_step import interleaved, paired_ratios, step_config

from conseq.env.tasks import TASKS
from conseq.learn import sac as current
from conseq.learn.process import prepare_cpu_process
from conseq.run.rundir import atomic_write, provenance
from conseq.run.train import Trainer

ROOT = Path(__file__).resolve().parents[1]


def baseline_module(commit: str, source_path: str = "src/conseq/learn/sac.py"):
    """The module at ``source_path`` as it was at ``commit`` (default: ``conseq.learn.sac``),
    imported under another name (``baseline_`` and its file's stem) beside this checkout's."""
    source = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{commit}:{source_path}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    name = f"baseline_{Path(source_path).stem}"
    path = Path(tempfile.mkdtemp()) / f"{name}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while defining
    spec.loader.exec_module(module)
    return module


def stepper(update, batch: dict):
    """``run(count)``: ``count`` updates on ``batch`` (a stepper as bench_step.interleaved takes)."""

    def run(count: int) -> None:
        for _ in range(count):
            update(batch)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="the commit whose update is the baseline")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--pairs", type=int, default=400)
    parser.add_argument("--config", default="strong", help="a shipped config or a config file")
    parser.add_argument("--eager", action="store_true", help="both eager (default: both compiled)")
    parser.add_argument("--core", type=int, default=None, help="pin the process to this CPU core")
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args()
    if args.core is not None:
        os.sched_setaffinity(0, {args.core})
    torch.set_num_threads(1)
    prepare_cpu_process()
    baseline = baseline_module(args.baseline)
    rows = []
    for task in args.tasks:
        config = step_config(task, warmup=300, config=args.config)
        with tempfile.TemporaryDirectory() as tmp:
            trainer = Trainer(config, tmp)
            trainer.start()
            for _ in range(310):
                trainer.train_step()
            batch = trainer.sampler.sample(config.sac.batch_size, trainer.sac.generators)
            source = trainer.sac
        updates = {}
        for name, module in (("baseline", baseline), ("this checkout", current)):
            sac = module.PopulationSAC(
                source.obs_dim, source.act_dim, list(config.seeds), config.sac, compiled=not args.eager
            )
            sac.load_state_dict(source.state_dict())
            for _ in range(5):  # compiles, and warms up
                sac.update(batch)
            updates[name] = stepper(sac.update, batch)
        # One update each in turn, the order swapped every pair: bench_step's rounds of one step.
        times = interleaved(updates, 1, args.pairs)
        ratio = paired_ratios(times, dict.fromkeys(times, 1), "baseline")["this checkout"]
        median, q1, q3 = ratio["median"], ratio["q1"], ratio["q3"]
        ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
        rows.append({"task": task, "agents": len(config.seeds), "ms_per_update": ms, "speedup": median})
        rows[-1]["speedup_quartiles"] = [q1, q3]
        print(
            f"{task:<10} P={len(config.seeds)}  baseline {ms['baseline']:.2f} ms, this checkout "
            f"{ms['this checkout']:.2f} ms per update: {median:.3f}x [{q1:.3f}, {q3:.3f}]",
            flush=True,
        )
    if args.json:
        meta = {"baseline": args.baseline, "config": args.config, "compiled": not args.eager}
        text = json.dumps({**meta, **provenance(), "rows": rows}, indent=2) + "\n"
        atomic_write(args.json, lambda tmp: tmp.write_text(text))


if __name__ == "__main__":
    main()
