"""The report's comparison of action spaces (presets/action_space.toml; docs/action_spaces.md):
each learner in joint space beside the same learner in task space, with the thesis's measures
(Brownian fraction early and late, the early step lengths, convergence, final success) and the
differences task − joint with bootstrap intervals; Figures 4.1 and 4.2 in task space.

Only studies that hold a task-space run get these parts, so no other report changes.
"""

from __future__ import annotations

import numpy as np

from conseq.analysis import metrics
from conseq.analysis.figures import density_panel, step_distance_figure
from conseq.analysis.measures import (
    convergence,
    early_late_episodes,
    early_success,
    final_success,
    step_weighted,
)
from conseq.analysis.reportparts import ReportParts, Table, variant_label
from conseq.analysis.studydata import RunData
from conseq.analysis.tables import Recorder, episodes, percent, points, task_label

#: (joint-space variant, the same learner in task space), in the order the report shows them.
PAIRS = (("sac", "sac_task"), ("def1_fk", "def1_fk_task"), ("thesis_sac", "thesis_sac_task"))


def _pairs(parts: ReportParts, task: str) -> list[tuple[RunData, RunData]]:
    found = [(parts.study.get(task, j), parts.study.get(task, t)) for j, t in PAIRS]
    return [(j, t) for j, t in found if j is not None and t is not None]


def has_task_space(parts: ReportParts) -> bool:
    return any(_pairs(parts, task) for task in parts.study.tasks)


def early_median_step(run: RunData, n: int) -> np.ndarray:
    """Per seed: the median flange travel [m] of the steps of its first ``n`` episodes (NaN
    without a step log)."""
    steps = run.steps()
    if steps is None or steps.empty:
        return np.full(len(run.seeds), np.nan)
    early = steps[steps["episode"] < n]
    return np.array([float(g["step_distance"].median()) for _, g in early.groupby("seed")])


def _measures(run: RunData, n: int) -> dict[str, np.ndarray]:
    return {
        "brownian_first": step_weighted(run, "brownian_fraction", "early", n),
        "brownian_last": step_weighted(run, "brownian_fraction", "late", n),
        "median_step_first": early_median_step(run, n),
        "early_success": early_success(run, n),
        "convergence": convergence(run),
        "final_success": final_success(run),
    }


def _metres(e) -> str:
    return e.format(1.0, 3, " m")


def table_action_space(parts: ReportParts) -> None:
    """Joint against task space for each learner run in both."""
    if not has_task_space(parts):
        return
    rows = []
    for task in parts.study.tasks:
        for joint, task_run in _pairs(parts, task):
            n = early_late_episodes(min(joint.num_episodes, task_run.num_episodes))
            values = {}
            for space, run in (("joint", joint), ("task", task_run)):
                rec = Recorder(parts, "action_space", task, run.variant)
                m = values[space] = _measures(run, n)
                rows.append(
                    [
                        task_label(task),
                        variant_label(joint.variant),
                        space,
                        str(n),
                        percent(rec.ci(f"brownian_first_{n}", m["brownian_first"])),
                        percent(rec.ci(f"brownian_last_{n}", m["brownian_last"])),
                        _metres(rec.ci(f"median_step_first_{n}", m["median_step_first"])),
                        percent(rec.ci(f"early_success_{n}", m["early_success"])),
                        episodes(rec.ci("convergence_episode", m["convergence"])),
                        percent(rec.ci("success_rate", m["final_success"])),
                    ]
                )
            rec = Recorder(parts, "action_space", task, f"{task_run.variant}-minus-{joint.variant}")
            j, t = values["joint"], values["task"]
            median = rec.diff(f"median_step_first_{n}", t["median_step_first"], j["median_step_first"])
            rows.append(
                [
                    task_label(task),
                    variant_label(joint.variant),
                    "task − joint",
                    str(n),
                    points(rec.diff(f"brownian_first_{n}", t["brownian_first"], j["brownian_first"])),
                    points(rec.diff(f"brownian_last_{n}", t["brownian_last"], j["brownian_last"])),
                    _metres(median),
                    points(rec.diff(f"early_success_{n}", t["early_success"], j["early_success"])),
                    episodes(rec.diff("convergence_episode", t["convergence"], j["convergence"])),
                    points(rec.diff("success_rate", t["final_success"], j["final_success"])),
                ]
            )
    parts.tables.append(
        Table(
            "table-action-space",
            "Joint space against task space",
            "Each learner with joint-change actions (0.125 rad per unit, the thesis's) and with "
            "flange-displacement actions (task space, 0.055 m per unit, solved by inverse kinematics; "
            "docs/action_spaces.md): the Brownian fraction (steps under "
            f"{metrics.BROWNIAN_STEP} m) over the first and the last n episodes, the median step "
            "length over the first n, the success over the first n, convergence and the final "
            "success rate. Mean over seeds [95% bootstrap interval]; the rows 'task − joint' are "
            "differences of the means with stratified bootstrap intervals. At this scale uniform "
            "random actions are as Brownian in both spaces (45%), so a difference is the learner's, "
            "not the scale's.",
            [
                "task",
                "learner",
                "action space",
                "n (episodes)",
                "Brownian, first n",
                "Brownian, last n",
                "median step, first n",
                "success, first n",
                "convergence (episodes)",
                "final success",
            ],
            rows,
        )
    )


def fig_action_space(parts: ReportParts) -> None:
    """Figure 4.1 in task space, and Figure 4.2 for every learner in both spaces on reach."""
    if not has_task_space(parts):
        return
    step_distance_figure(
        parts,
        "sac_task",
        "fig-4-1-task",
        "fig_4_1_step_distance_task_space.png",
        "Figure 4.1, task space: step distance per step",
    )
    panels = []
    for joint, task_run in _pairs(parts, "reach" if "reach" in parts.study.tasks else parts.study.tasks[0]):
        for run in (joint, task_run):
            steps = run.steps()
            panel = density_panel(parts, run, steps) if steps is not None and not steps.empty else None
            if panel is not None:
                panels.append(panel)
    if not panels:
        parts.skip("Figure 4.2 per action space", "no step logs")
        return
    parts.figure(
        "fig-4-2-action-space",
        "fig_4_2_step_distance_density_action_space.png",
        "Figure 4.2 per action space: density of step distances, early vs late training",
        "Kernel density of the flange travel per step in the first and the last n episodes of "
        "training, each learner in joint space and in task space, mean over seeds with 95% "
        "bootstrap band; dashed: the Brownian threshold.",
        panels,
        "step distance [m]",
        "density [1/m]",
    )
