"""State approximators on the reaching task: accuracy, def1 agreement with fk, fit time.

Collects 100,000 random-policy training transitions (train stream of ``--seed``) and 10,000
held-out test transitions (its test stream), fits the thesis's ``mlp`` (faithful; several seeds,
because its ReLU output and 5-unit bottleneck make it very seed dependent) and this project's
``learned`` model, and prints mean / median / 95th-percentile Euclidean error [m], the agreement of
each model's definition-1 decisions (predicted displacement > 0.05 m) with fk's, and fit time.
Reference rows: ``fk`` (exact) and "no movement" (predict the current position).

Run: ``.venv/bin/python benchmarks/bench_approx.py`` (options: ``--samples``, ``--test-samples``,
``--mlp-seeds``, ``--seed``, ``--threads``, ``--json PATH``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from conseq import approx
from conseq.env import robot

THESIS_MLP_MEAN = 0.0564
TARGET_MEAN, TARGET_AGREEMENT = 0.005, 0.98


class NoMovement(approx.Approximator):
    """Trivial baseline: the flange stays where it is."""

    name = "no movement"

    def predict(self, obs, action):
        return np.asarray(obs)[..., robot.FLANGE].astype(np.float64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reach")
    parser.add_argument("--samples", type=int, default=100_000)
    parser.add_argument("--test-samples", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0, help="data seed (train and test streams)")
    parser.add_argument("--mlp-seeds", type=int, default=5, help="fit seeds of the thesis MLP")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", default=None, help="also write the rows here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    start = time.perf_counter()
    train = approx.collect_transitions(args.task, args.samples, args.seed, split="train")
    test = approx.collect_transitions(args.task, args.test_samples, args.seed, split="test")
    print(
        f"{args.task}: {len(train)} train / {len(test)} test transitions (seed {args.seed}) collected in "
        f"{time.perf_counter() - start:.1f} s; fk says {100 * np.mean(test.displacement > 0.05):.1f}% "
        f"of test actions are non-Brownian, mean step {test.displacement.mean():.4f} m"
    )

    rows = []

    def run(label: str, model: approx.Approximator, fit_seed: int | None) -> dict:
        fit_s = 0.0
        if fit_seed is not None:
            t = time.perf_counter()
            model.fit(train, seed=fit_seed)
            fit_s = time.perf_counter() - t
        s = approx.evaluate(model, test).summary
        row = {"model": label, "fit_seed": fit_seed, "fit_s": fit_s, **s}
        rows.append(row)
        print(
            f"  {label:<28} mean {s['mean']:.5f}  median {s['median']:.5f}  p95 {s['p95']:.5f}  "
            f"agree {100 * s['def1_agreement']:6.2f}%  fit {fit_s:6.1f} s",
            flush=True,
        )
        return row

    run("fk (exact)", approx.make_approximator("fk"), None)
    run("no movement", NoMovement(), None)
    mlp_rows = [
        run(f"mlp (thesis) seed {s}", approx.make_approximator("mlp"), s) for s in range(args.mlp_seeds)
    ]
    relu_rows = [
        run(f"mlp, ReLU on inputs, seed {s}", approx.make_approximator("mlp", input_relu=True), s)
        for s in range(min(args.mlp_seeds, 3))
    ]
    learned = run("learned", approx.make_approximator("learned"), args.seed)

    def stats(rs: list[dict], key: str) -> str:
        v = np.array([r[key] for r in rs])
        return f"{np.median(v):.4f} (median of {len(v)}; min {v.min():.4f}, max {v.max():.4f})"

    print()
    print("| model | mean [m] | median [m] | p95 [m] | def1 agreement with fk | fit [s] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['mean']:.4f} | {r['median']:.4f} | {r['p95']:.4f} | "
            f"{100 * r['def1_agreement']:.2f}% | {r['fit_s']:.1f} |"
        )
    print()
    print(f"thesis MLP mean error {THESIS_MLP_MEAN} m; faithful mlp here: mean {stats(mlp_rows, 'mean')}")
    print(f"  with the literal input ReLU: mean {stats(relu_rows, 'mean')}")
    ok = learned["mean"] <= TARGET_MEAN and learned["def1_agreement"] >= TARGET_AGREEMENT
    print(
        f"learned: mean {learned['mean']:.5f} m (target <= {TARGET_MEAN}), agreement "
        f"{100 * learned['def1_agreement']:.2f}% (target >= {100 * TARGET_AGREEMENT:.0f}%), "
        f"fit {learned['fit_s']:.0f} s on {args.threads} thread(s): {'MET' if ok else 'NOT MET'}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
