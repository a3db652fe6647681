"""How early the SPEC's convergence measure lets a run converge, and how far each seed is from it.

The convergence episode (docs/spec.md, section 6) is the first episode from which the trailing
success rate over 100 episodes stays at or above 95% of the final rate. With a final rate of 1, a
run whose only failures are its first ``k`` episodes converges at episode

    0 (k = 0),   20 k - 1 (1 <= k <= 5),   k + 94 (k >= 5),

so an aim of 60 episodes allows at most 3 failed episodes among the first 61, and 100 at most 6
among the first 101 (later failures count only within their own window of 100). A seed's *floor* is
the episode it would converge at had every episode after its warm-up (the ``warmup_steps`` of
random actions, whose episodes mostly time out) succeeded, as it went in the warm-up: what a
learner that is perfect from its first update would score under the measure (the episode that
straddles the warm-up's end counts as a success, so the floor is a little low). Per seed of each
run directory: the convergence episode, the warm-up's episodes, the floor, the failures in all,
the last failure.

    .venv/bin/python benchmarks/convergence_floor.py RUN [RUN ...] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from conseq.analysis import metrics
from conseq.run.rundir import atomic_write, provenance


def failures_floor(failures: int) -> int:
    """The convergence episode of a run whose ``failures`` failed episodes come first and whose
    every later episode succeeds (the closed form in this module's docstring)."""
    success = np.ones(failures + 200)
    success[:failures] = 0.0
    return int(metrics.convergence_episode(success))


def seed_row(episodes, warmup_steps: int) -> dict[str, int | None]:
    """The measures of one seed's training episodes (a frame ordered by episode)."""
    success = episodes["is_success"].to_numpy(dtype=np.float64)
    warmup_episodes = int((episodes["env_steps"].to_numpy() <= warmup_steps).sum())
    perfect_after_warmup = success.copy()
    perfect_after_warmup[warmup_episodes:] = 1.0
    failed = np.flatnonzero(success < 0.5)
    return {
        "convergence": metrics.convergence_episode(success),
        "warmup_episodes": warmup_episodes,
        "floor": metrics.convergence_episode(perfect_after_warmup),
        "failures": int(failed.size),
        "last_failure": int(failed[-1]) if failed.size else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (episodes.parquet, config.json)")
    parser.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    args = parser.parse_args()
    floors = ", ".join(f"{k} -> {failures_floor(k)}" for k in (1, 3, 5, 6, 20))
    print(f"k failed episodes first, then none: converged at {floors}")
    rows = []
    print("| run | seed | converged | warm-up episodes | floor | failures | last failure |")
    print("|---|---|---|---|---|---|---|")
    for run in args.runs:
        config = json.loads((run / "config.json").read_text())
        frame = pq.read_table(run / "episodes.parquet").to_pandas()
        for seed, episodes in frame.groupby("seed"):
            row = {"run": str(run), "task": config["task"], "seed": int(seed)}
            row |= seed_row(episodes.sort_values("episode"), config["sac"]["warmup_steps"])
            rows.append(row)
            cells = [row[k] for k in ("convergence", "warmup_episodes", "floor", "failures", "last_failure")]
            print(f"| {run.name} | {seed} | " + " | ".join(str(c) for c in cells) + " |")
    if args.json:
        text = json.dumps({**provenance(), "rows": rows}, indent=1) + "\n"
        atomic_write(args.json, lambda tmp: tmp.write_text(text))
        print(f"-> {args.json}")


if __name__ == "__main__":
    main()
