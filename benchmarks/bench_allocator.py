"""The strong recipe's step with glibc's allocator as it starts and as conseq sets it.

``conseq.learn.process.keep_freed_memory`` raises glibc's mmap and trim thresholds so that the
memory an update frees is reused by the next one instead of being returned to the kernel and
faulted in again. The setting is process-wide and cannot be undone, so each side runs in its own
child process: the strong study's population on each task (``bench_step.step_config``: 5 agents),
built, warmed up (and compiled, unless ``--eager``), then ``--steps`` environment
steps timed, one torch thread, denormals flushed on both sides. The two sides run at the same
time, one on each of the first two cores, and start their timed steps together; they swap cores
each round, for ``--rounds`` rounds per task, and the median of each is kept. So a spell in which
the machine runs slow (on a shared host, minutes at 20-30% below its speed) falls on both.
Prints per task
the milliseconds and page faults per step of each side and their ratio; ``--json FILE`` writes
them. ``--learner SB3`` or ``sbx`` times that peer's SAC instead (``bench_step.peer_stepper``: the
same networks, batch and updates, one agent), to show whether the setting, which bench_step.py
gives every learner in its process, changes the peers' speed too.

    .venv/bin/python benchmarks/bench_allocator.py [--steps 150] [--rounds 4]
        [--tasks reach via_point velocity] [--eager] [--set precision=float32]
        [--learner conseq | SB3 | sbx] [--json FILE]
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

from peers import xla_on_one_thread  # benchmarks/peers.py

SIDES = ("glibc's default", "freed memory kept")
WARMUP = 400


def child(task: str, side: str, args) -> None:
    """One side on one task, pinned to ``args.core``: prints "ready" when warmed up, times its
    steps once a line comes on stdin, then prints {"ms_per_step", "faults_per_step",
    "precision"} as JSON."""
    os.sched_setaffinity(0, {args.core})
    xla_on_one_thread()  # before jax is imported, as bench_step.py
    import torch
    from bench_step import conseq_stepper, peer_stepper, sbx_sac, step_config
    from stable_baselines3 import SAC

    from conseq.learn.precision import resolve
    from conseq.learn.process import keep_freed_memory

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    if side == SIDES[1] and not keep_freed_memory():
        raise SystemExit("glibc's allocator cannot be set here (not glibc, or mallopt refused)")
    config = step_config(task, WARMUP, compile=not args.eager, extra=tuple(args.set))
    with tempfile.TemporaryDirectory() as workdir:
        if args.learner == "conseq":
            run = conseq_stepper(config, WARMUP + 50, workdir)
        else:
            run = peer_stepper(SAC if args.learner == "SB3" else sbx_sac(), config, WARMUP + 50)
        print("ready", flush=True)
        sys.stdin.readline()
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        start = time.perf_counter()
        run(args.steps)
        seconds = time.perf_counter() - start
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    precision = resolve(config.precision) if args.learner == "conseq" else "float32"
    per_step = {"ms_per_step": 1000 * seconds / args.steps, "faults_per_step": faults / args.steps}
    print(json.dumps({**per_step, "precision": precision}))


def measure_together(task: str, cores: dict[str, int], args) -> dict[str, dict]:
    """Both sides' numbers, each side in a child process on its core, timed at the same time."""
    children = {}
    try:
        for side, core in cores.items():
            command = [sys.executable, __file__, "--child", side, "--tasks", task, "--steps", str(args.steps)]
            command += ["--core", str(core), "--learner", args.learner, *(["--eager"] if args.eager else [])]
            command += [item for a in args.set for item in ("--set", a)]
            children[side] = subprocess.Popen(
                command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
            )
        for side, process in children.items():
            while (line := process.stdout.readline()) and line.strip() != "ready":
                pass
            if not line:
                raise SystemExit(f"the {side} side on {task} exited with {process.wait()} before its steps")
        for process in children.values():
            process.stdin.write("go\n")
            process.stdin.flush()
        results = {}
        for side, process in children.items():
            out, _ = process.communicate()
            if process.returncode:
                raise SystemExit(f"the {side} side on {task} exited with {process.returncode}")
            results[side] = json.loads(out.strip().splitlines()[-1])
    finally:
        for process in children.values():
            if process.poll() is None:
                process.kill()
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["reach", "via_point", "velocity"])
    parser.add_argument("--steps", type=int, default=150, help="timed environment steps per child")
    parser.add_argument("--rounds", type=int, default=4, help="rounds per task, the sides swapping cores")
    parser.add_argument("--core", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--eager", action="store_true", help="time the eager update (default: compiled)")
    parser.add_argument("--set", action="append", default=[], help="a config assignment, key=value")
    parser.add_argument("--learner", choices=("conseq", "SB3", "sbx"), default="conseq")
    parser.add_argument("--json", help="also write the numbers to this file")
    parser.add_argument("--child", choices=SIDES, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.tasks[0], args.child, args)
        return
    update = "eager" if args.eager else "compiled"
    print(f"{args.learner}, {platform.processor() or platform.machine()}, cores 0 and 1 swapped, {update}")
    rows = {}
    for task in args.tasks:
        runs = {side: [] for side in SIDES}
        for round_ in range(args.rounds):
            cores = {side: (i + round_) % 2 for i, side in enumerate(SIDES)}
            for side, result in measure_together(task, cores, args).items():
                runs[side].append(result)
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
