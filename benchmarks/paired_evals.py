"""Two recipes' deterministic success, seed by seed, from ``conseq evaluate --json`` files.

``--a`` and ``--b`` each take the files of one recipe on one task (a run split into populations
is several files); agents are matched by training seed. Prints each seed's success under both,
each recipe's mean over seeds and the paired difference B - A, each with the report's 95%
percentile-bootstrap interval over seeds (``conseq.analysis.stats.bootstrap_ci``), and the episodes'
range (screening: 2,000,000 + i; held out: 7,000,000 + i; docs/spec.md section 8)::

    python benchmarks/paired_evals.py --a runs/old/*_eval.json --b runs/new/*_eval.json [--mode deterministic]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from conseq.analysis import stats as S


def seed_success(files: list[Path], mode: str) -> tuple[dict[int, float], set[int], set[str]]:
    """Success per training seed over ``files``, with their evaluation seeds and tasks."""
    success, eval_seeds, tasks = {}, set(), set()
    for path in files:
        d = json.loads(path.read_text())
        eval_seeds.add(int(d["eval_seed"]))
        tasks.add(d["task"])
        for seed, row in d["modes"][mode]["agents"].items():
            success[int(seed)] = float(row["success"])
    return success, eval_seeds, tasks


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", nargs="+", type=Path, required=True, help="the baseline's JSON files")
    parser.add_argument("--b", nargs="+", type=Path, required=True, help="the change's JSON files")
    parser.add_argument("--mode", default="deterministic", help="policy mode in the files")
    args = parser.parse_args(argv)
    a, a_eval, a_tasks = seed_success(args.a, args.mode)
    b, b_eval, b_tasks = seed_success(args.b, args.mode)
    if a_eval != b_eval or a_tasks != b_tasks or len(a_tasks) != 1:
        found = f"{a_tasks} {a_eval}; {b_tasks} {b_eval}"
        print(f"error: not one task on the same episodes ({found})", file=sys.stderr)
        return 2
    seeds = sorted(set(a) & set(b))
    if not seeds:
        print("error: no training seed in both sets", file=sys.stderr)
        return 2
    print(f"{a_tasks.pop()}, {args.mode}, episodes from {a_eval.pop():,}, seeds {seeds}")
    for s in seeds:
        print(f"  seed {s}: {100 * a[s]:.1f} -> {100 * b[s]:.1f} %")
    x, y = np.array([a[s] for s in seeds]), np.array([b[s] for s in seeds])
    print(f"  A: {S.bootstrap_ci(x).format(100, 1, ' %')}")
    print(f"  B: {S.bootstrap_ci(y).format(100, 1, ' %')}")
    print(f"  B - A, paired: {S.bootstrap_ci(y - x).format(100, 2, ' pp')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
