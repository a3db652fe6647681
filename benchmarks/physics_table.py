"""A Markdown table of trained policies in physics from ``conseq evaluate --json`` files.

Each file is one run (or one population of a run split over several) evaluated on one backend.
Files of the same run, action space, training backend and evaluation backend are pooled per
agent; each row is the mean over agents with a 95% percentile-bootstrap interval (as the report's)::

    conseq evaluate RUN --episodes 1000 --backend mujoco --backend-option mode=dynamic --json out/x.json
    python benchmarks/physics_table.py out/physics/*.json
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from conseq.analysis import stats as S


def _evaluated_on(d: dict) -> str:
    """The backend, its mode and its servo model. Files without a servo were written before the
    streamed servo (commit ebda1d9) and ran what is now ``servo="soft"``."""
    if d["backend"] == "kinematic":
        return "kinematic"
    options = d["backend_options"]
    return f"{d['backend']} {options.get('mode', 'dynamic')}, servo {options.get('servo', 'soft')}"


def table(paths: list[Path]) -> str:
    pooled: dict[tuple[str, str, str], dict[int, dict]] = defaultdict(dict)
    for path in paths:
        d = json.loads(Path(path).read_text())
        space = d["task_options"].get("action_space", "joint")
        run = Path(d["run"]).name.split("__seeds")[0]  # a population of a run split over several
        key = (run, space, d["trained_backend"], _evaluated_on(d))
        for seed, agent in d["modes"]["deterministic"]["agents"].items():
            pooled[key][int(seed)] = agent
    lines = [
        "| run | action space | trained on | evaluated on | agents | deterministic success % | per agent % "
        "| timed out % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (run, space, trained, evaluated), agents in sorted(pooled.items()):
        rates = np.array([a["success"] for _, a in sorted(agents.items())])
        e = S.bootstrap_ci(rates, reps=2000, rng=12345)
        timed_out = np.mean([a["timed_out"] for a in agents.values()])
        per_agent = " / ".join(f"{100 * r:.1f}" for r in rates)
        lines.append(
            f"| {run} | {space} | {trained} | {evaluated} | {len(rates)} | {100 * e.value:.1f} "
            f"[{100 * e.low:.1f}, {100 * e.high:.1f}] | {per_agent} | {100 * timed_out:.1f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table([Path(p) for p in sys.argv[1:]]))
