"""Trained policies and the planner under perturbed dynamics on the MuJoCo backend.

For every finished run in ``RUNS`` (a study's ``runs/`` folder; a task's populations are pooled),
the deterministic policy of every agent runs the same fresh episodes (episode i seeded
2,000,000 + i, as ``conseq evaluate``) in MuJoCo's dynamic mode with the streamed UR5e servo, once
nominal and once under each perturbation of :data:`PERTURBATIONS`: servo stiffness (kp) -30% and
+30%, a payload at the flange of 2.5 and 5 kg (the rated payload), 1, 2 and 4 physics steps
(2-8 ms) of command latency, Gaussian noise on the measured joints, and all of the worst at once.
The planner (:func:`conseq.env.planner.solve`, its step model measured on the perturbed backend)
runs the same episodes, for reference. Rows: mean success over agents [95% percentile bootstrap
over agents]; the planner's rate over its episodes.

Joint noise: UR publishes the UR5e's pose repeatability (+-0.03 mm, ISO 9283), not its encoders'
resolution; 1e-4 rad is about 0.09 mm at the 0.85 m reach, three times that repeatability, and
1e-3 rad a stress ten times larger.

Run: ``.venv/bin/python benchmarks/robustness.py runs/strong/runs --episodes 1000 --json
docs/results/physics/robustness.json`` (run directories or folders of them; a task given twice is
pooled; ``--workers`` processes; ``--only`` some perturbations).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from conseq.deploy.evaluation import FRESH_SEED
from conseq.run.rundir import atomic_write, provenance

#: Name -> MuJoCo backend options over the nominal dynamic mode.
PERTURBATIONS: dict[str, dict] = {
    "nominal": {},
    "kp -30%": {"gain_scale": 0.7},
    "kp +30%": {"gain_scale": 1.3},
    "payload 2.5 kg": {"payload": 2.5},
    "payload 5 kg": {"payload": 5.0},
    "latency 1 step (2 ms)": {"latency": 1},
    "latency 2 steps (4 ms)": {"latency": 2},
    "latency 4 steps (8 ms)": {"latency": 4},
    "joint noise 1e-4 rad": {"joint_noise": 1e-4},
    "joint noise 1e-3 rad": {"joint_noise": 1e-3},
    "all: kp -30%, 5 kg, 4 steps, 1e-4 rad": {
        "gain_scale": 0.7,
        "payload": 5.0,
        "latency": 4,
        "joint_noise": 1e-4,
    },
}
BASE = {"mode": "dynamic", "servo": "ur5e"}


def _policy_job(run: str, episodes: int, seed: int, options: dict) -> dict[int, float]:
    from conseq.deploy.evaluation import evaluate_run

    rollouts = evaluate_run(
        run, episodes, seed, modes=("deterministic",), backend="mujoco", backend_options=options
    )["deterministic"]
    return {seed: r.success_rate for seed, r in rollouts.items()}


def _planner_job(task: str, episodes: int, seed: int, options: dict) -> float:
    from conseq.env.planner import solve

    return solve(task, episodes, seed, backend="mujoco", backend_options=options).success_rate


def runs_by_task(roots: list[Path]) -> dict[str, list[Path]]:
    """Finished runs in ``roots`` (run directories, or folders of them) grouped by task (a run
    split into populations is one task)."""
    out: dict[str, list[Path]] = defaultdict(list)
    configs = [c for root in roots for c in sorted([*root.glob("config.json"), *root.glob("*/config.json")])]
    for config in configs:
        status = config.parent / "status.json"
        if status.exists() and json.loads(status.read_text()).get("state") == "finished":
            out[json.loads(config.read_text())["task"]].append(config.parent)
    return dict(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "runs", type=Path, nargs="+", help="run directories or folders of them (a study's runs/)"
    )
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument(
        "--eval-seed",
        type=int,
        default=FRESH_SEED,
        help="episode i is seeded EVAL_SEED + i (default: screening)",
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--only", nargs="*", default=None, help="perturbation names (default: all)")
    parser.add_argument("--no-planner", action="store_true")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from conseq.analysis import stats as S

    tasks = runs_by_task(args.runs)
    if not tasks:
        sys.exit(f"error: no finished runs in {', '.join(map(str, args.runs))}")
    names = args.only or list(PERTURBATIONS)
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = {}
        for name in names:
            options = {**BASE, **PERTURBATIONS[name]}
            for task, runs in tasks.items():
                for run in runs:
                    jobs[("policy", name, task, str(run))] = pool.submit(
                        _policy_job, str(run), args.episodes, args.eval_seed, options
                    )
                if not args.no_planner:
                    jobs[("planner", name, task, "")] = pool.submit(
                        _planner_job, task, args.episodes, args.eval_seed, options
                    )
        results = {key: job.result() for key, job in jobs.items()}
    table: dict = {"episodes": args.episodes, "eval_seed": args.eval_seed, "base": BASE, "rows": []}
    lines = ["| perturbation | " + " | ".join(f"{t} policies % | {t} planner %" for t in tasks) + " |"]
    lines.append("|---|" + "---|---|" * len(tasks))
    for name in names:
        cells, row = [], {"perturbation": name, "options": PERTURBATIONS[name], "tasks": {}}
        for task, runs in tasks.items():
            agents: dict[int, float] = {}
            for run in runs:
                agents.update(results[("policy", name, task, str(run))])
            rates = np.array([agents[s] for s in sorted(agents)])
            e = S.bootstrap_ci(rates, reps=2000, rng=12345)
            planner = None if args.no_planner else results[("planner", name, task, "")]
            row["tasks"][task] = {
                "agents": {str(s): agents[s] for s in sorted(agents)},
                "mean": e.value,
                "low": e.low,
                "high": e.high,
                "min_agent": float(rates.min()),
                "planner": planner,
            }
            cells.append(
                f"{100 * e.value:.1f} [{100 * e.low:.1f}, {100 * e.high:.1f}] (min {100 * rates.min():.1f})"
            )
            cells.append("" if planner is None else f"{100 * planner:.1f}")
        table["rows"].append(row)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    if args.json:
        atomic_write(
            args.json, lambda tmp: tmp.write_text(json.dumps({**provenance(), **table}, indent=1) + "\n")
        )
        print(f"-> {args.json}")


if __name__ == "__main__":
    main()
