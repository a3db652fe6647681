"""The report's fresh-episode table: each finished run's trained policies on episodes that no
training or evaluation has seen, deterministic and with definition 1 at deployment, beside the
planner with exact kinematics on the same episodes (the ceiling every success rate is set against).

Episode ``i`` is reset with seed ``FRESH_SEED + i`` for every policy and for the planner, so the
rows of one task are paired. The policies run through :func:`conseq.deploy.evaluation.evaluate_run`, the
loop of ``conseq evaluate``: ``conseq evaluate RUN --episodes N --mode deterministic,def1,critic``
prints the per-agent numbers behind a row. Policies run in the environment they were trained for (the run's
task options); the planner plans on the task itself, whose episodes do not depend on them.
"""

from __future__ import annotations

import numpy as np

from conseq.analysis import stats as S
from conseq.analysis.reportparts import ReportParts, Table, variant_label
from conseq.analysis.studydata import RunData
from conseq.analysis.tables import Recorder, percent, task_label
from conseq.deploy.evaluation import FRESH_SEED, available_modes, evaluate_run
from conseq.env import planner

#: Modes of the trained policies the table shows (names of conseq.deploy.evaluation.POLICY_MODES).
MODES = ("deterministic", "deterministic + def1", "deterministic + critic")


def finished_with_policy(run: RunData | None) -> bool:
    """Whether ``run`` finished and every population of it saved its policy.pt."""
    return run is not None and run.finished and all((root / "policy.pt").exists() for root in run.roots)


def _policy_row(parts: ReportParts, task: str, variant: str) -> list[str] | None:
    run = parts.study.get(task, variant)
    if not finished_with_policy(run):
        return None
    supported = set.intersection(*(set(available_modes(root)) for root in run.roots))
    modes = tuple(m for m in MODES if m in supported)
    results: dict[str, dict] = {mode: {} for mode in modes}
    for root in run.roots:  # one population run, or each of those that split the seeds
        for mode, per_seed in evaluate_run(root, parts.fresh_episodes, FRESH_SEED, modes=modes).items():
            results[mode].update(per_seed)
    rec = Recorder(parts, "fresh", task, variant)
    cells = []
    for mode in MODES:
        if mode not in results:  # a policy saved without its critics
            cells.append("–")
            continue
        per_seed = np.array([r.success_rate for r in results[mode].values()])
        cells.append(percent(rec.ci(f"fresh_success_{mode.replace(' + ', '_')}", per_seed)))
    return [task_label(task), variant_label(variant), *cells]


def _planner_row(parts: ReportParts, task: str) -> list[str]:
    result = planner.solve(task, parts.fresh_episodes, FRESH_SEED)
    solved, n, rate = int(result.success.sum()), result.episodes, result.success_rate
    # The planner is deterministic: no interval over seeds.
    parts.record("fresh", task, "planner", "fresh_success", S.Estimate(rate, rate, rate, n))
    share = f"{100 * rate:.1f}% ({solved} / {n})"
    return [task_label(task), "planner with exact kinematics", share, "–", "–"]


def table_fresh(parts: ReportParts) -> None:
    """Fresh-episode success of every finished run's policies, and the planner's, per task."""
    if parts.fresh_episodes <= 0:
        parts.skip("Fresh-episode evaluation", "switched off (--fresh-episodes 0)")
        return
    rows = []
    for task in parts.study.tasks:
        task_rows = [_policy_row(parts, task, variant) for (t, variant) in parts.study.runs if t == task]
        task_rows = [r for r in task_rows if r is not None]
        if task_rows:
            rows += [*task_rows, _planner_row(parts, task)]
    if not rows:
        parts.skip("Fresh-episode evaluation", "no finished run with a policy.pt")
        return
    parts.tables.append(
        Table(
            "table-fresh",
            "Fresh episodes",
            f"Success of the trained policies on {parts.fresh_episodes} fresh episodes per agent "
            f"(episode i seeded {FRESH_SEED} + i: not the training evaluations' episodes), as the "
            "deterministic policy (tanh of the Gaussian mean) and with definition 1 applied at "
            "deployment (the mean action where it moves the flange more than 0.05 m, else the first "
            "policy sample that does; TrainedPolicy(..., selection='def1')), and with the agent's "
            "own critics choosing among the mean action and 9 policy samples (selection='critic'; "
            "– for policies saved without their critics). Mean over seeds [95% "
            "bootstrap interval]. The planner (conseq oracle) knows the exact kinematics and solves "
            "the same episodes: the ceiling for every row above it.",
            ["task", "policy", "deterministic", "deterministic + def1", "deterministic + critic"],
            rows,
        )
    )
