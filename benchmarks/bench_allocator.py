"""The strong recipe's step with glibc's allocator as it starts and as conseq sets it.

``conseq.learn.process.keep_freed_memory`` raises glibc's mmap and trim thresholds so that the
memory an update frees is reused by the next one instead of being returned to the kernel and
faulted in again. The setting is process-wide and cannot be undone, so each side runs in its own
child process: the strong study's population on each task (``bench_step.step_config``: 5 agents,
velocity 3), built, warmed up (and compiled, unless ``--eager``), then ``--steps`` environment
steps timed, pinned to ``--core``, one torch thread, denormals flushed on both sides. The two
sides alternate for ``--rounds`` rounds per task; the median of each is kept. Prints per task
the milliseconds and page faults per step of each side and their ratio; ``--json FILE`` writes
them.

    .venv/bin/python benchmarks/bench_allocator.py [--steps 150] [--rounds 2] [--core 1]
        [--tasks reach via_point velocity] [--eager] [--set precision=float32] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time

SIDES = ("glibc's default", "freed memory kept")
WARMUP = 400


def child(task: str, side: str, steps: int, core: int, eager: bool, assignments: list[str]) -> None:
    """One side on one task: prints {"ms_per_step", "faults_per_step", "precision"} as JSON."""
    os.sched_setaffinity(0, {core})
    import torch
    from bench_step import conseq_stepper, step_config

    from conseq.learn.process import keep_freed_memory

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    if side == SIDES[1] and not keep_freed_memory():
        raise SystemExit("this C library is not glibc: nothing to compare")
    config = step_config(task, WARMUP, compile=not eager, extra=tuple(assignments))
    with tempfile.TemporaryDirectory() as workdir:
        run = conseq_stepper(config, WARMUP + 50, workdir)
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        start = time.perf_counter()
        run(steps)
        seconds = time.perf_counter() - start
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    print(
        json.dumps(
            {
                "ms_per_step": 1000 * seconds / steps,
                "faults_per_step": faults / steps,
                "precision": config.precision,
            }
        )
    )


def measure(task: str, side: str, args) -> dict:
    """One child process's numbers."""
    command = [sys.executable, __file__, "--child", side, "--tasks", task, "--steps", str(args.steps)]
    command += ["--core", str(args.core), *(["--eager"] if args.eager else [])]
    command += [item for a in args.set for item in ("--set", a)]
    out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["reach", "via_point", "velocity"])
    parser.add_argument("--steps", type=int, default=150, help="timed environment steps per child")
    parser.add_argument("--rounds", type=int, default=2, help="children per side and task, alternating")
    parser.add_argument("--core", type=int, default=1)
    parser.add_argument("--eager", action="store_true", help="time the eager update (default: compiled)")
    parser.add_argument("--set", action="append", default=[], help="a config assignment, key=value")
    parser.add_argument("--json", help="also write the numbers to this file")
    parser.add_argument("--child", choices=SIDES, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.tasks[0], args.child, args.steps, args.core, args.eager, args.set)
        return
    update = "eager" if args.eager else "compiled"
    print(f"{platform.processor() or platform.machine()}, core {args.core}, {update}")
    rows = {}
    for task in args.tasks:
        runs = {side: [] for side in SIDES}
        for _ in range(args.rounds):
            for side in SIDES:
                runs[side].append(measure(task, side, args))
        row = {
            side: {
                "ms_per_step": statistics.median(r["ms_per_step"] for r in runs[side]),
                "faults_per_step": statistics.median(r["faults_per_step"] for r in runs[side]),
            }
            for side in SIDES
        }
        row["precision"] = runs[SIDES[0]][0]["precision"]
        row["speed-up"] = row[SIDES[0]]["ms_per_step"] / row[SIDES[1]]["ms_per_step"]
        rows[task] = row
        print(
            f"{task:10s} {row['precision']}: "
            + "; ".join(
                f"{s} {row[s]['ms_per_step']:.2f} ms, {row[s]['faults_per_step']:.0f} faults" for s in SIDES
            )
            + f"; {row['speed-up']:.2f}x",
            flush=True,
        )
    if args.json:
        from conseq.run.rundir import provenance

        with open(args.json, "w") as f:
            json.dump(
                {**provenance(), "steps": args.steps, "rounds": args.rounds, "tasks": rows}, f, indent=2
            )


if __name__ == "__main__":
    main()
