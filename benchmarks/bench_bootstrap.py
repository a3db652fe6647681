"""The report's bootstrap intervals of this checkout against an earlier commit's, in one process.

The IQM and P(improvement) intervals of a study report (``conseq.analysis.stats.iqm_ci`` and
``probability_of_improvement_ci``, ``--reps`` resamples each) on scores of ``--runs`` runs x
``--tasks`` tasks, as the quick study's table of them has (3 seeds, 3 tasks). This checkout's
``src/conseq/analysis/stats.py`` and ``--baseline``'s (read with ``git show``) compute the same
intervals in alternation (bench_step's interleaved rounds), ``--rounds`` times, on fresh random
scores each round; the intervals must agree to 1e-12 (the same draws;
a trimmed mean of tied scores may sum in another order), and the ratio is the baseline's time over
this checkout's, per round (median and quartiles).

    .venv/bin/python benchmarks/bench_bootstrap.py --baseline c70603c~1 [--rounds 20] [--reps 2000]
        [--runs 3] [--tasks 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics

import numpy as np
from bench_step import interleaved, paired_ratios
from bench_update import baseline_module

from conseq.analysis import stats as current
from conseq.run.rundir import atomic_write, provenance


def intervals(module, x: np.ndarray, y: np.ndarray, reps: int) -> tuple[float, ...]:
    """Both intervals of ``module`` for scores x and y, as numbers."""
    iqm = module.iqm_ci(x, reps=reps, rng=1)
    poi = module.probability_of_improvement_ci(x, y, reps=reps, rng=2)
    return iqm.value, iqm.low, iqm.high, poi.value, poi.low, poi.high


def stepper(module, runs: int, tasks: int, reps: int, results: list):
    """``run(count)``: ``count`` pairs of intervals of ``module`` on fresh random scores (the same
    sequence of scores for every module), appended to ``results`` (a stepper as
    bench_step.interleaved takes)."""
    rng = np.random.default_rng(0)

    def run(count: int) -> None:
        for _ in range(count):
            x, y = rng.random((runs, tasks)), rng.random((runs, tasks))
            results.append(intervals(module, x, y, reps))

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="the commit whose stats.py is the baseline")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--reps", type=int, default=current.DEFAULT_REPS)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--tasks", type=int, default=3)
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args()
    baseline = baseline_module(args.baseline, "src/conseq/analysis/stats.py")
    results: dict[str, list] = {"current": [], "baseline": []}
    steppers = {
        name: stepper(module, args.runs, args.tasks, args.reps, results[name])
        for name, module in (("current", current), ("baseline", baseline))
    }
    times = interleaved(steppers, 1, args.rounds)
    assert np.allclose(results["current"], results["baseline"], rtol=0, atol=1e-12), results
    ratio = paired_ratios(times, {"current": 1, "baseline": 1}, reference="baseline")["current"]
    ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    print(
        f"IQM + P(improvement) intervals, {args.runs} runs x {args.tasks} tasks, {args.reps} resamples: "
        f"{ms['baseline']:.1f} ms at {args.baseline}, {ms['current']:.1f} ms here; "
        f"{ratio['median']:.2f}x [{ratio['q1']:.2f}, {ratio['q3']:.2f}], "
        "the intervals equal to 1e-12 in every round"
    )
    if args.json:
        row = {
            "ms_baseline": ms["baseline"],
            "ms_current": ms["current"],
            "ratio": [ratio["q1"], ratio["median"], ratio["q3"]],
        }
        text = json.dumps({**provenance(), **vars(args), **row}, indent=1) + "\n"
        atomic_write(args.json, lambda tmp: tmp.write_text(text))
        print(f"-> {args.json}")


if __name__ == "__main__":
    main()
