"""The report's tables (Tables 4.1 and 4.2 of the thesis, IQM / probability of improvement, Brownian
fraction, selection statistics, target semantics, the thesis's numbers, SB3 success per block).

Each ``table_*`` function adds one :class:`~conseq.analysis.reportparts.Table` (or a note why it is
left out) to a :class:`~conseq.analysis.reportparts.ReportParts`, recording every number in its
summary; :data:`TABLES` lists them in the order the report computes them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from conseq.analysis import metrics
from conseq.analysis import stats as S
from conseq.analysis.measures import (
    converged_count,
    convergence,
    early_late_episodes,
    early_success,
    final_eval_success,
    final_success,
    mean_success,
    step_weighted,
    step_weighted_length,
    truncated_fraction,
)
from conseq.analysis.reportparts import (
    TASK_LABELS,
    ReportParts,
    Table,
    main_variants,
    selection_variants,
    target_variants,
    variant_label,
)
from conseq.analysis.studydata import RunData

#: The thesis's numbers (SPEC section 7; one run each): final success rate and episodes before convergence.
THESIS = {
    ("sac", "reach"): (1.00, 1000),
    ("sac", "via_point"): (0.97, 1000),
    ("sac", "velocity"): (0.93, 4000),
    ("def1_fk", "reach"): (1.00, 1250),
}
#: The thesis's mean prediction error [m] of its MLP approximator.
THESIS_MLP_ERROR = 0.0564
#: Stable-Baselines3 SAC reference of SPEC section 7 (one seed): success per block of 250 episodes.
SB3_BLOCKS = {
    "reach": [0.78, 1.00, 1.00, 1.00],
    "via_point": [0.29, 0.60, 0.76, 0.84, 0.76, 0.82],
    "velocity": [0.33, 0.52, 0.61, 0.62, 0.68, 0.71, 0.71, 0.74],
}
#: Episodes per block of the SB3 comparison.
BLOCK = 250


def task_label(task: str) -> str:
    """The task's name as the report writes it (its own name where it has no label)."""
    return TASK_LABELS.get(task, task)


# ----- cell formats ------------------------------------------------------------------------------
def percent(e: S.Estimate) -> str:
    """A fraction as percent, one decimal."""
    return e.format(100.0, 1, " %")


def points(e: S.Estimate) -> str:
    """A difference of fractions as percentage points, one decimal."""
    return e.format(100.0, 1, " pp")


def episodes(e: S.Estimate) -> str:
    """A number of episodes, no decimals."""
    return e.format(1.0, 0)


def _two_decimals(e: S.Estimate) -> str:
    """A plain number (draws per step, a probability, a success rate), two decimals."""
    return e.format(1.0, 2)


def _metres(e: S.Estimate) -> str:
    """A distance [m], four decimals."""
    return e.format(1.0, 4, " m")


# ----- recording ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Recorder:
    """Records the estimates of one table's (task, variant) in the report's summary."""

    parts: ReportParts
    table: str
    task: str
    variant: str

    def put(self, metric: str, e: S.Estimate) -> S.Estimate:
        """Record ``e`` as ``metric``; returns it."""
        return self.parts.record(self.table, self.task, self.variant, metric, e)

    def ci(self, metric: str, values: np.ndarray) -> S.Estimate:
        """Record the mean of ``values`` (one per seed) with its bootstrap interval as ``metric``."""
        return self.put(metric, self.parts.ci(values))

    def diff(self, metric: str, x: np.ndarray, y: np.ndarray) -> S.Estimate:
        """Record the difference of the means of ``x`` and ``y`` with its bootstrap interval."""
        return self.put(metric, self.parts.diff_ci(x, y))


def final_results(rec: Recorder, run: RunData) -> tuple[S.Estimate, S.Estimate, str]:
    """Record the final success rate (fraction) and the convergence episode of ``run``; returns their
    estimates and the seeds converged ('k / n')."""
    conv = convergence(run)
    success = rec.ci("success_rate", final_success(run))
    episode = rec.ci("convergence_episode", conv)
    return success, episode, converged_count(run, conv)


def _eval_success(rec: Recorder, run: RunData) -> S.Estimate:
    """Record the deterministic policy's success (fraction) at the last evaluation of ``run``."""
    return rec.ci("eval_success", final_eval_success(run))


# ----- the tables --------------------------------------------------------------------------------
def table_runs(parts: ReportParts) -> None:
    rows = [
        [
            run.name,
            task,
            variant_label(variant),
            run.status or "–",
            ", ".join(str(s) for s in run.seeds),
            f"{run.num_episodes} / {run.config.get('episodes', '?')}",
            str(int(run.episodes["env_steps"].max())),
            str(run.config.get("precision", "–")),
        ]
        for (task, variant), run in parts.study.runs.items()
    ]
    parts.tables.append(
        Table(
            "runs",
            "Runs",
            "The population runs of this study (one agent per seed), with the precision each "
            "trained in (conseq.learn.precision: auto is decided per machine and recorded).",
            [
                "run",
                "task",
                "variant",
                "status",
                "seeds",
                "episodes (all seeds) / planned",
                "population steps",
                "precision",
            ],
            rows,
        )
    )


def table_4_1(parts: ReportParts) -> None:
    tasks = [t for t in parts.study.tasks if parts.study.get(t, "sac")]
    if not tasks:
        parts.skip("Table 4.1", "no SAC runs")
        return
    labels = (
        "Success rate",
        "Episodes before convergence",
        "Seeds converged",
        "Evaluation success (deterministic policy)",
        "Episodes run",
    )
    columns = []
    for task in tasks:
        run = parts.study.get(task, "sac")
        rec = Recorder(parts, "4.1", task, "sac")
        success, episode, converged = final_results(rec, run)
        eval_success = _eval_success(rec, run)
        columns.append(
            [percent(success), episodes(episode), converged, percent(eval_success), str(run.num_episodes)]
        )
    parts.tables.append(
        Table(
            "table-4-1",
            "Table 4.1",
            "Success rate (final: mean over the last 10% of episodes) and episodes before convergence of "
            "SAC on each task; mean over seeds with 95% bootstrap interval. 'Seeds converged' counts the "
            "seeds whose convergence episode lies before the last 10% of the run (a later one means the run "
            "ended while the success rate was still rising).",
            ["", *[task_label(t) for t in tasks]],
            [[label, *cells] for label, cells in zip(labels, zip(*columns))],
        )
    )


def _differences_to_sac(rec: Recorder, run: RunData, sac: RunData) -> list[str]:
    """Table 4.2's differences of ``run`` to ``sac``: final success [pp] and convergence [episodes]
    (between finished runs only), and success over the first episodes both have run [pp]."""
    if run.finished and sac.finished:
        success = rec.diff("success_rate_minus_sac", final_success(run), final_success(sac))
        episode = rec.diff("convergence_minus_sac", convergence(run), convergence(sac))
        cells = [points(success), episodes(episode)]
    else:
        cells = [f"– (unfinished: {run.num_episodes} vs {sac.num_episodes} episodes)", "–"]
    m = min(early_late_episodes(run.num_episodes), early_late_episodes(sac.num_episodes))
    early = rec.diff(f"early_success_minus_sac_first_{m}", early_success(run, m), early_success(sac, m))
    return [*cells, points(early)]


def table_4_2(parts: ReportParts) -> None:
    rows = []
    for task in parts.study.tasks:
        sac = parts.study.get(task, "sac")
        for variant in main_variants():
            run = parts.study.get(task, variant)
            if run is None or (variant != "sac" and sac is None):
                continue
            rec = Recorder(parts, "4.2", task, variant)
            n = early_late_episodes(run.num_episodes)
            success, episode, converged = final_results(rec, run)
            early = rec.ci(f"early_success_first_{n}", early_success(run, n))
            row = [
                task_label(task),
                variant_label(variant),
                percent(success),
                episodes(episode),
                converged,
                percent(early),
                percent(_eval_success(rec, run)),
            ]
            row += ["–", "–", "–"] if variant == "sac" else _differences_to_sac(rec, run, sac)
            rows.append(row)
    if not any(r[1] != "SAC" for r in rows):
        parts.skip("Table 4.2", "no def1/def2 runs beside SAC")
        return
    parts.tables.append(
        Table(
            "table-4-2",
            "Table 4.2",
            "Consequential action selection (definitions 1 and 2 with the exact fk approximator, definition "
            "1 with the learned one) against SAC: final success rate, episodes before convergence, success "
            "over the first episodes (the first 500, or a third of a shorter run), the deterministic "
            "policy's success at the last evaluation, and the differences to SAC (pp: percentage points; "
            "the final-result differences only between finished runs, the early-success one over the first "
            "episodes both have run). Mean over seeds [95% bootstrap interval]; seeds converged as in Table "
            "4.1.",
            [
                "task",
                "variant",
                "success rate",
                "convergence (episodes)",
                "seeds converged",
                "early success",
                "evaluation success",
                "Δ success vs SAC",
                "Δ convergence vs SAC",
                "Δ early success vs SAC",
            ],
            rows,
        )
    )


def _finished_tasks(parts: ReportParts, variant: str, left_out: list[str]) -> list[str]:
    """The tasks where ``variant`` and SAC have both finished; appends the names of the variant's
    unfinished runs (or those beside an unfinished SAC run) to ``left_out``."""
    tasks = []
    for t in parts.study.tasks:
        run, sac = parts.study.get(t, variant), parts.study.get(t, "sac")
        if run is None or sac is None:
            continue
        if run.finished and sac.finished:
            tasks.append(t)
        else:
            left_out.append(run.name)
    return tasks


def _iqm_cells(parts: ReportParts, variant: str, task_key: str, group: list[str]) -> list[str]:
    """IQM of the final and of the mean success rate of ``variant`` over the seeds and tasks of
    ``group`` [%], each followed by its probability of improvement over SAC (none for SAC itself)."""
    rec = Recorder(parts, "iqm", task_key, variant)
    cells = []
    for metric, fn in (("final_success", final_success), ("mean_success", mean_success)):
        x = _stack_tasks([fn(parts.study.get(t, variant)) for t in group])
        y = _stack_tasks([fn(parts.study.get(t, "sac")) for t in group])
        cells.append(percent(rec.put(f"iqm_{metric}", S.iqm_ci(x, reps=parts.reps, rng=parts.rng_for(x)))))
        if variant == "sac":
            cells.append("–")
        else:
            poi = S.probability_of_improvement_ci(x, y, reps=parts.reps, rng=parts.rng_for(x, y))
            cells.append(_two_decimals(rec.put(f"p_improvement_{metric}", poi)))
    return cells


def table_iqm(parts: ReportParts) -> None:
    variants = [v for v in main_variants()[1:] + target_variants()[1:] if parts.study.has(v)]
    if not variants:
        parts.skip("IQM / probability of improvement", "no variant beside SAC")
        return
    rows, left_out = [], []
    for variant in ["sac", *variants]:
        tasks = _finished_tasks(parts, variant, left_out)
        groups = [(task_label(t), [t]) for t in tasks]
        if len(tasks) > 1:
            groups.append(("all tasks", tasks))
        for label, group in groups:
            task_key = label if len(group) > 1 else group[0]
            rows.append([variant_label(variant), label, *_iqm_cells(parts, variant, task_key, group)])
    if not rows:
        parts.skip("IQM / probability of improvement", "no finished runs")
        return
    if left_out:
        parts.skip(
            "IQM / probability of improvement for " + ", ".join(sorted(set(left_out))),
            "unfinished (final results are compared between finished runs only)",
        )
    parts.tables.append(
        Table(
            "table-iqm",
            "Interquartile mean and probability of improvement",
            "IQM over seeds (and over tasks in 'all tasks') of the final success rate and of the mean "
            "success over all of training (area under the success curve, which rewards learning early), "
            "with 95% stratified bootstrap intervals; P(X > SAC) is the probability that a run of the "
            "variant scores higher than a run of SAC on the same task (ties count one half; 0.5 = no "
            "difference), averaged over tasks (rliable's definitions).",
            [
                "variant",
                "task",
                "IQM final success",
                "P(X > SAC) final success",
                "IQM mean success",
                "P(X > SAC) mean success",
            ],
            rows,
        )
    )


def table_brownian(parts: ReportParts) -> None:
    rows = []
    for task in parts.study.tasks:
        for variant in (*main_variants(), *target_variants()[1:]):
            run = parts.study.get(task, variant)
            if run is None:
                continue
            rec = Recorder(parts, "brownian", task, variant)
            n = early_late_episodes(run.num_episodes)
            first = step_weighted(run, "brownian_fraction", "early", n)
            last = step_weighted(run, "brownian_fraction", "late", n)
            rows.append(
                [
                    task_label(task),
                    variant_label(variant),
                    str(n),
                    percent(rec.ci(f"brownian_first_{n}", first)),
                    percent(rec.ci(f"brownian_last_{n}", last)),
                    points(rec.ci("brownian_late_minus_early", last - first)),
                ]
            )
    parts.tables.append(
        Table(
            "table-brownian",
            "Brownian fraction early vs late",
            f"Fraction of steps whose flange travel is below {metrics.BROWNIAN_STEP} m (Brownian steps) over "
            "the first and the last n episodes of training; mean over seeds [95% bootstrap interval].",
            ["task", "variant", "n (episodes)", "first n", "last n", "change"],
            rows,
        )
    )


#: The selection table's cells: per-episode column, part of training ('all', 'early' = first n,
#: 'late' = last n episodes) and format.
SELECTION_CELLS: tuple[tuple[str, str, Callable[[S.Estimate], str]], ...] = (
    ("mean_draws", "all", _two_decimals),
    ("mean_draws", "early", _two_decimals),
    ("mean_draws", "late", _two_decimals),
    ("no_qualified_fraction", "all", percent),
    ("no_qualified_fraction", "late", percent),
    ("mean_prediction_error", "all", _metres),
)


def table_selection(parts: ReportParts) -> None:
    rows = []
    for task in parts.study.tasks:
        for variant in selection_variants():
            run = parts.study.get(task, variant)
            if run is None or "mean_draws" not in run.episodes.columns:
                continue
            rec = Recorder(parts, "selection", task, variant)
            n = early_late_episodes(run.num_episodes)
            cells = [
                fmt(rec.ci(f"{column}_{part}", step_weighted(run, column, part, n)))
                for column, part, fmt in SELECTION_CELLS
            ]
            rows.append([task_label(task), variant_label(variant), *cells])
    if not rows:
        parts.skip("Selection statistics", "no selection runs")
        return
    parts.tables.append(
        Table(
            "table-selection",
            "Selection statistics",
            "Rejection sampling of consequential actions: mean number of policy draws per step (K = 10 at "
            "most), the fraction of steps where no draw qualified (the largest predicted move is taken "
            "then), over all training, the first and the last n episodes (n as in the Brownian table), and "
            "the approximator's mean error on the executed action [m]. Mean over seeds [95% bootstrap "
            "interval].",
            [
                "task",
                "variant",
                "draws (all)",
                "draws (first n)",
                "draws (last n)",
                "no draw qualified (all)",
                "no draw qualified (last n)",
                "prediction error",
            ],
            rows,
        )
    )


def _target_settings(run: RunData) -> list[str]:
    """The run's TD target at the goal and its entropy coefficient α, as the target table writes them."""
    sac_cfg = run.config.get("sac", {})
    target = "bootstrap through the goal" if sac_cfg.get("bootstrap_at_goal", True) else "goal is terminal"
    alpha = "automatic" if sac_cfg.get("auto_alpha", False) else f"fixed {sac_cfg.get('alpha', 0.2)}"
    return [target, alpha]


def table_target(parts: ReportParts) -> None:
    rows = []
    for task in parts.study.tasks:
        if not any(parts.study.get(task, v) for v in target_variants()[1:]):
            continue
        for variant in target_variants():
            run = parts.study.get(task, variant)
            if run is None:
                continue
            rec = Recorder(parts, "target", task, variant)
            n = early_late_episodes(run.num_episodes)
            success, episode, _ = final_results(rec, run)
            eval_success = _eval_success(rec, run)
            timed_out = rec.ci(f"truncated_last_{n}", truncated_fraction(run, n))
            length = rec.ci(f"length_last_{n}", step_weighted_length(run, n))
            rows.append(
                [
                    task_label(task),
                    variant_label(variant),
                    *_target_settings(run),
                    percent(success),
                    episodes(episode),
                    percent(eval_success),
                    percent(timed_out),
                    length.format(1.0, 1),
                ]
            )
    if not rows:
        parts.skip("Target semantics", "no sac_terminal / sac_auto_alpha runs")
        return
    parts.tables.append(
        Table(
            "table-target",
            "Target semantics",
            "SAC with the goal as a non-terminal state for the critic (the default, bootstrap_at_goal=True) "
            "against the textbook terminal target, with fixed and automatic entropy coefficient α (SPEC "
            "section 4): final success rate, convergence, evaluation success, and over the last n episodes "
            "the fraction ending at the time limit without success (hovering near the goal) and the mean "
            "episode length [steps].",
            [
                "task",
                "variant",
                "TD target at the goal",
                "α",
                "success rate",
                "convergence (episodes)",
                "evaluation success",
                "timed out (last n)",
                "episode length (last n)",
            ],
            rows,
        )
    )


def _thesis_run_rows(parts: ReportParts, variant: str, task: str) -> list[list[str]]:
    """The thesis's final success rate and convergence episode of ``variant`` on ``task`` next to this
    study's."""
    success, conv = THESIS[(variant, task)]
    run = parts.study.get(task, variant)
    name = f"{variant_label(variant)}, {task_label(task)}"
    if run is None:
        return [
            [f"{name}: success rate", f"{success:.0%}", "not run", "–"],
            [f"{name}: episodes before convergence", f"{conv}", "not run", "–"],
        ]
    s, c, _ = final_results(Recorder(parts, "thesis", task, variant), run)
    note = "" if run.num_episodes >= conv else f" (runs of {run.num_episodes} episodes)"
    return [
        [f"{name}: success rate", f"{success:.0%}", percent(s) + f" (n={s.n})", _inside(success, s)],
        [
            f"{name}: episodes before convergence",
            f"{conv}",
            episodes(c) + f" (n={c.n}){note}",
            _inside(conv, c),
        ],
    ]


def _thesis_approx_rows(parts: ReportParts) -> list[list[str]]:
    """The mean prediction error [m] of each approximator (the thesis's for the MLP) next to this study's."""
    rows = []
    for model, data in parts.study.approx.items():
        if data.errors is None:
            continue
        e = Recorder(parts, "thesis", "reach", model).ci("approx_mean_error_m", data.errors)
        mlp = model == "mlp"
        rows.append(
            [
                f"{model} approximator: mean prediction error",
                f"{THESIS_MLP_ERROR} m" if mlp else "–",
                _metres(e) + f" ({e.n} test samples)",
                _inside(THESIS_MLP_ERROR, e) if mlp else "–",
            ]
        )
    if "mlp" not in parts.study.approx:
        rows.append(["MLP approximator: mean prediction error", f"{THESIS_MLP_ERROR} m", "not run", "–"])
    return rows


def table_thesis(parts: ReportParts) -> None:
    rows = [row for variant, task in THESIS for row in _thesis_run_rows(parts, variant, task)]
    rows += _thesis_approx_rows(parts)
    parts.tables.append(
        Table(
            "table-thesis",
            "This study next to the thesis",
            "The thesis's headline numbers (SPEC section 7; one run each) next to this study's (mean over "
            "seeds [95% bootstrap interval]; for the approximator the interval is over test samples). The "
            "last column says whether the thesis's value lies inside this study's interval.",
            ["quantity", "thesis", "this study", "thesis inside interval"],
            rows,
        )
    )


def table_blocks(parts: ReportParts) -> None:
    rows = []
    width = 0
    for task in parts.study.tasks:
        run = parts.study.get(task, "sac")
        if run is None:
            continue
        blocks = run.num_episodes // BLOCK
        if blocks == 0:
            continue
        rec = Recorder(parts, "blocks", task, "sac")
        m = run.matrix("is_success", blocks * BLOCK).reshape(len(run.seeds), blocks, BLOCK).mean(axis=2)
        cells = [_two_decimals(rec.ci(f"success_block_{b + 1}", m[:, b])) for b in range(blocks)]
        ref = [f"{x:.2f}" for x in SB3_BLOCKS.get(task, [])]
        width = max(width, blocks, len(ref))
        rows.append([task_label(task), "this study", *cells])
        rows.append([task_label(task), "SB3 reference (1 seed)", *ref])
    if not rows:
        parts.skip("Success per block", f"no SAC run reached {BLOCK} episodes")
        return
    rows = [r + [""] * (width + 2 - len(r)) for r in rows]
    parts.tables.append(
        Table(
            "table-blocks",
            f"SAC success per block of {BLOCK} episodes",
            "Training success rate of SAC in consecutive blocks of episodes, this study (mean over seeds "
            "[95% bootstrap interval]) next to the Stable-Baselines3 reference measured for SPEC section 7 "
            "(one seed).",
            ["task", "source", *[f"{b * BLOCK + 1}-{(b + 1) * BLOCK}" for b in range(width)]],
            rows,
        )
    )


def _stack_tasks(columns: list[np.ndarray]) -> np.ndarray:
    """(runs x tasks) from per-task score vectors (cut to the fewest runs so rows align)."""
    k = min(len(c) for c in columns)
    return np.stack([c[:k] for c in columns], axis=1)


def _inside(value: float, e: S.Estimate) -> str:
    """Whether ``value`` lies inside the interval of ``e`` (and on which side of it if not)."""
    if not e.defined:
        return "–"
    if e.n < 2:
        return "n/a (one run)"
    if e.low <= value <= e.high:
        return "yes"
    return "no (study higher)" if e.low > value else "no (study lower)"


#: The table steps in the order the report runs them.
TABLES = (
    table_runs,
    table_4_1,
    table_4_2,
    table_iqm,
    table_brownian,
    table_selection,
    table_target,
    table_thesis,
    table_blocks,
)
