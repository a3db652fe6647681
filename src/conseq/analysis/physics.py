"""The report's physics table: each finished run's deterministic policy on the MuJoCo backend,
in ``settle`` and ``dynamic`` mode, beside the simulator it was trained on, on the same fresh
episodes (episode ``i`` seeded ``FRESH_SEED + i``, the fresh-episode table's episodes).

A policy trained on the exact kinematics meets physics here for the first time: in ``settle``
mode each step runs the servos to rest (well under a millimetre from the commanded pose), in
``dynamic`` mode a step lasts one 0.2 s control period, streamed to the UR5e servo as a UR
controller streams ``servoj`` targets, and the arm trails its command by about 0.03 rad at full
speed (docs/mujoco.md). ``conseq evaluate RUN --backend mujoco --backend-option mode=dynamic``
prints the per-agent numbers behind a cell. Off by default (``conseq report --physics-episodes N``):
a thousand settled episodes per agent take minutes.
"""

from __future__ import annotations

import numpy as np

from conseq.analysis.fresh import finished_with_policy
from conseq.analysis.reportparts import ReportParts, Table, variant_label
from conseq.analysis.tables import Recorder, percent, task_label
from conseq.deploy.evaluation import FRESH_SEED, evaluate_run

#: The table's columns: (header, backend, backend options, summary key); ``None``: the run's own.
BACKENDS = (
    ("trained on (kinematic)", None, None, "trained"),
    ("MuJoCo settle (servo ur5e)", "mujoco", {"mode": "settle", "servo": "ur5e"}, "mujoco_settle"),
    ("MuJoCo dynamic (servo ur5e)", "mujoco", {"mode": "dynamic", "servo": "ur5e"}, "mujoco_dynamic"),
)


def _row(parts: ReportParts, task: str, variant: str) -> list[str] | None:
    run = parts.study.get(task, variant)
    if not finished_with_policy(run):
        return None
    rec = Recorder(parts, "physics", task, variant)
    cells = []
    for _, backend, options, key in BACKENDS:
        per_seed: dict[int, float] = {}
        for root in run.roots:  # one population run, or each of those that split the seeds
            results = evaluate_run(
                root,
                parts.physics_episodes,
                FRESH_SEED,
                modes=("deterministic",),
                backend=backend,
                backend_options=options,
            )["deterministic"]
            per_seed.update({s: r.success_rate for s, r in results.items()})
        cells.append(percent(rec.ci(f"success_{key}", np.array(list(per_seed.values())))))
    return [task_label(task), variant_label(variant), *cells]


def table_physics(parts: ReportParts) -> None:
    """Deterministic success of every finished run's policies on MuJoCo (settle, dynamic)."""
    if parts.physics_episodes <= 0:
        return  # off unless asked for: not a skipped table
    rows = [_row(parts, task, variant) for (task, variant) in parts.study.runs]
    rows = [r for r in rows if r is not None]
    if not rows:
        parts.skip("Physics evaluation", "no finished run with a policy.pt")
        return
    parts.tables.append(
        Table(
            "table-physics",
            "Trained policies in physics",
            f"Success of the deterministic policies on {parts.physics_episodes} fresh episodes per "
            f"agent (episode i seeded {FRESH_SEED} + i) on the simulator they were trained on and on "
            "the MuJoCo backend with the UR5e servo: 'settle' runs each step's servo move to rest, "
            "'dynamic' streams it over one 0.2 s control period (the arm trails its command by "
            "about 0.03 rad at full speed; docs/mujoco.md). The observation is the measured joint "
            "angles and flange position. "
            "Mean over seeds [95% bootstrap interval].",
            ["task", "policy", *(header for header, *_ in BACKENDS)],
            rows,
        )
    )
