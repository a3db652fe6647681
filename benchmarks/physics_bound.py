"""The ceiling of velocity where a step carries out only part of its joint change (MuJoCo dynamic).

Velocity succeeds when the step that enters the goal region (Chebyshev error < 0.1 m) moves the
flange more than 0.07 m. In MuJoCo's dynamic mode one 0.2 s control period carries out about 63%
of the commanded joint change (:func:`conseq.env.planner.step_fraction`), so the fast entries of the
kinematic simulator become slow ones. This counts, per episode, whether any one-step entry faster
than 0.07 m exists at all when a step moves ``fraction`` x 0.125 rad per joint: over landing
points drawn in the goal box (all their inverse-kinematics branches) and final actions on the faces
of a 9^3 grid, from a joint vector inside the limits and outside the region
(:func:`conseq.env.planner.fastest_entries`). An episode without
one cannot succeed under that step model, whatever the policy, so the share of episodes with one
bounds every policy's success from above (the arm's momentum across steps, about 1% of a step
here, is what ``--fraction`` above the measured one allows for). ``conseq oracle --backend mujoco``
is the bound from below: a planner that reaches such entries.

    python benchmarks/physics_bound.py --episodes 1000 --fraction 0.634,0.66,1
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from conseq.deploy.evaluation import FRESH_SEED
from conseq.env.planner import fastest_entries
from conseq.env.tasks import FAST_STEP_DISTANCE


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=FRESH_SEED, help="seed of episode 0 (fresh episodes)")
    parser.add_argument("--fraction", default="0.634,0.66,1", help="step fractions, comma-separated")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    rows = []
    for fraction in (float(f) for f in args.fraction.split(",")):
        best = fastest_entries(args.episodes, args.seed, fraction)
        ceiling = float((best > FAST_STEP_DISTANCE).mean())
        median = float(np.median(best))
        rows.append({"fraction": fraction, "ceiling": ceiling, "median_fastest_entry_m": median})
        share = f"{100 * ceiling:.1f}% of {args.episodes} episodes"
        print(f"fraction {fraction:.3f}: a fast entry exists in {share}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = {"task": "velocity", "episodes": args.episodes, "seed": args.seed, "rows": rows}
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
