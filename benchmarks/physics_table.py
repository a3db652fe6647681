"""A Markdown table of trained policies in physics from ``conseq evaluate --json`` files.

Each file is one run (or one population of a run split over several) evaluated on one backend.
Files of the same run, action space, training backend and evaluation backend are pooled per
agent (a run split into populations ``NAME__seedsA-B`` or ``NAME_sA-B`` is one run); each row is
the mean over agents with a 95% percentile-bootstrap interval (as the report's), one row per policy
mode the files hold (deterministic, critic, ...) and per episode range (screening: 2,000,000 + i;
held out: 7,000,000 + i, docs/spec.md section 8)::

    conseq evaluate RUN --episodes 1000 --backend mujoco --backend-option mode=dynamic --json out/x.json
    python benchmarks/physics_table.py out/physics/*.json
"""

from __future__ import annotations

import json
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from conseq.analysis import stats as S
from conseq.deploy.evaluation import HELD_OUT_SEED, RANGE


def _evaluated_on(d: dict) -> str:
    """The backend, its mode and its servo model. Files without a servo were written before the
    streamed servo (commit ebda1d9) and ran what is now ``servo="soft"``."""
    if d["backend"] == "kinematic":
        lag = d["backend_options"].get("lag", 0.0)
        return f"kinematic, lag {lag} s" if lag else "kinematic"
    options = d["backend_options"]
    return f"{d['backend']} {options.get('mode', 'dynamic')}, servo {options.get('servo', 'soft')}"


def _episodes(d: dict) -> str:
    """Which named range the file's episodes come from."""
    seed = d.get("eval_seed", 2_000_000)
    return "held out" if HELD_OUT_SEED <= seed < HELD_OUT_SEED + RANGE else "screening"


def table(paths: list[Path]) -> str:
    pooled: dict[tuple[str, ...], dict[int, dict]] = defaultdict(dict)
    for path in paths:
        d = json.loads(Path(path).read_text())
        if "modes" not in d:  # not a conseq evaluate file (a robustness table, say)
            continue
        space = d["task_options"].get("action_space", "joint")
        run = re.sub(r"(__seeds|_s)\d+-\d+$", "", Path(d["run"]).name)  # a population of a run
        for mode, numbers in d["modes"].items():
            key = (run, space, d["trained_backend"], _evaluated_on(d), _episodes(d), mode)
            for seed, agent in numbers["agents"].items():
                pooled[key][int(seed)] = agent
    lines = [
        "| run | action space | trained on | evaluated on | episodes | mode | agents | success % "
        "| per agent % | timed out % |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (run, space, trained, evaluated, episodes, mode), agents in sorted(pooled.items()):
        rates = np.array([a["success"] for _, a in sorted(agents.items())])
        e = S.bootstrap_ci(rates, reps=2000, rng=12345)
        timed_out = np.mean([a["timed_out"] for a in agents.values()])
        per_agent = " / ".join(f"{100 * r:.1f}" for r in rates)
        lines.append(
            f"| {run} | {space} | {trained} | {evaluated} | {episodes} | {mode} | {len(rates)} "
            f"| {100 * e.value:.1f} [{100 * e.low:.1f}, {100 * e.high:.1f}] | {per_agent} "
            f"| {100 * timed_out:.1f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(table([Path(p) for p in sys.argv[1:]]))
