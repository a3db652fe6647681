"""The trained policy with and without its noise, and with selection at deployment, on fresh episodes.

Runs every agent of each finished run given (its ``policy.pt``) on the same ``--episodes`` fresh
episodes (seeded from ``--eval-seed``, default 2,000,000: not the training evaluations' seeds)
in each mode of ``conseq.evaluation.POLICY_MODES`` its policy supports: the deterministic policy
(tanh of the Gaussian mean, as the training evaluations); the stochastic one (a Gaussian sample
through tanh, as in training); the deterministic policy with definition 1 at deployment
(``TrainedPolicy(..., selection="def1")``); and, where policy.pt kept the critics, the critics'
pick among the mean action and 9 policy samples (``selection="critic"``). For each it prints
the success rate per seed and overall, the fraction of episodes that reach the time limit, and,
of those, the fraction in which the arm has stalled (the flange moved less than 5 mm over the
last 5 steps). ``--json FILE`` also writes the numbers.

Run: ``.venv/bin/python benchmarks/eval_noise.py runs/paper/runs/via_point__sac [more runs]``
(options: ``--episodes``, ``--eval-seed``, ``--seed``, ``--json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from conseq.evaluation import FRESH_SEED, evaluate_run
from conseq.rundir import RunDir


def evaluate(run: Path, episodes: int, eval_seed: int, seed: int) -> dict:
    """Per mode: success per agent seed, time-out and stall fractions of one finished run."""
    config = RunDir(run).read_config()
    out = {"run": str(run), "task": config["task"], "episodes": episodes, "eval_seed": eval_seed, "modes": {}}
    for mode, per_agent in evaluate_run(run, episodes, eval_seed, seed).items():
        timed_out = np.concatenate([r.timed_out for r in per_agent.values()])
        stalled = np.concatenate([r.stalled for r in per_agent.values()])
        per_seed = {s: r.success_rate for s, r in per_agent.items()}
        out["modes"][mode] = {
            "success": float(np.mean(list(per_seed.values()))),
            "per_seed": per_seed,
            "timed_out": float(timed_out.mean()),
            "stalled_of_timed_out": float(stalled.sum() / max(timed_out.sum(), 1)),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "runs", type=Path, nargs="+", help="finished run directories (policy.pt and config.json)"
    )
    parser.add_argument("--episodes", type=int, default=200, help="episodes per agent")
    parser.add_argument("--eval-seed", type=int, default=FRESH_SEED)
    parser.add_argument("--seed", type=int, default=0, help="seed of the policy noise")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = []
    for run in args.runs:
        result = evaluate(run, args.episodes, args.eval_seed, args.seed)
        results.append(result)
        print(
            f"{run}: task {result['task']}, {len(result['modes']['deterministic']['per_seed'])} agents "
            f"x {args.episodes} episodes"
        )
        for mode, r in result["modes"].items():
            per_seed = " ".join(f"{s:.3f}" for s in r["per_seed"].values())
            print(
                f"{mode:>24}: success {r['success']:.3f} (per seed {per_seed}); "
                f"timed out {r['timed_out']:.3f}, of which stalled {r['stalled_of_timed_out']:.3f}"
            )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
