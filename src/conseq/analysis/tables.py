"""The report's tables (Tables 4.1 and 4.2 of the thesis, IQM / probability of improvement, Brownian
fraction, selection statistics, target semantics, the thesis's numbers, SB3 success per block).

Each ``table_*`` function adds one :class:`~conseq.analysis.reportparts.Table` (or a note why it is
left out) to a :class:`~conseq.analysis.reportparts.ReportParts`, recording every number in its
summary; :data:`TABLES` lists them in the order the report computes them.
"""

from __future__ import annotations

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

#: The thesis's numbers (SPEC section 7; one run each).
THESIS = {
    ("sac", "reach"): (1.00, 1000),
    ("sac", "via_point"): (0.97, 1000),
    ("sac", "velocity"): (0.93, 4000),
    ("def1_fk", "reach"): (1.00, 1250),
}
THESIS_MLP_ERROR = 0.0564
#: Stable-Baselines3 SAC reference of SPEC section 7 (one seed): success per block of 250 episodes.
SB3_BLOCKS = {
    "reach": [0.78, 1.00, 1.00, 1.00],
    "via_point": [0.29, 0.60, 0.76, 0.84, 0.76, 0.82],
    "velocity": [0.33, 0.52, 0.61, 0.62, 0.68, 0.71, 0.71, 0.74],
}
BLOCK = 250


def _pct(e: S.Estimate) -> str:
    return e.format(100.0, 1, " %")


def _eps(e: S.Estimate) -> str:
    return e.format(1.0, 0)


def table_runs(parts: ReportParts) -> None:
    rows = []
    for (task, variant), run in parts.study.runs.items():
        target = run.config.get("episodes", "?")
        rows.append(
            [
                run.name,
                task,
                variant_label(variant),
                run.status or "–",
                ", ".join(str(s) for s in run.seeds),
                f"{run.num_episodes} / {target}",
                str(int(run.episodes["env_steps"].max())),
            ]
        )
    parts.tables.append(
        Table(
            "runs",
            "Runs",
            "The population runs of this study (one agent per seed).",
            [
                "run",
                "task",
                "variant",
                "status",
                "seeds",
                "episodes (all seeds) / planned",
                "population steps",
            ],
            rows,
        )
    )


def table_4_1(parts: ReportParts) -> None:
    tasks = [t for t in parts.study.tasks if parts.study.get(t, "sac")]
    if not tasks:
        parts.skip("Table 4.1", "no SAC runs")
        return
    rows = {
        k: [k]
        for k in (
            "Success rate",
            "Episodes before convergence",
            "Seeds converged",
            "Evaluation success (deterministic policy)",
            "Episodes run",
        )
    }
    for task in tasks:
        run = parts.study.get(task, "sac")
        conv = convergence(run)
        rows["Success rate"].append(
            _pct(parts.record("4.1", task, "sac", "success_rate", parts.ci(final_success(run))))
        )
        rows["Episodes before convergence"].append(
            _eps(parts.record("4.1", task, "sac", "convergence_episode", parts.ci(conv)))
        )
        rows["Seeds converged"].append(converged_count(run, conv))
        rows["Evaluation success (deterministic policy)"].append(
            _pct(parts.record("4.1", task, "sac", "eval_success", parts.ci(final_eval_success(run))))
        )
        rows["Episodes run"].append(str(run.num_episodes))
    parts.tables.append(
        Table(
            "table-4-1",
            "Table 4.1",
            "Success rate (final: mean over the last 10% of episodes) and episodes before "
            "convergence of SAC on "
            "each task; mean over seeds with 95% bootstrap interval. 'Seeds converged' counts the "
            "seeds whose "
            "convergence episode lies before the last 10% of the run (a later one means the run "
            "ended while the "
            "success rate was still rising).",
            ["", *[TASK_LABELS.get(t, t) for t in tasks]],
            list(rows.values()),
        )
    )


def table_4_2(parts: ReportParts) -> None:
    rows = []
    for task in parts.study.tasks:
        sac = parts.study.get(task, "sac")
        for variant in main_variants():
            run = parts.study.get(task, variant)
            if run is None or (variant != "sac" and sac is None):
                continue
            n = early_late_episodes(run.num_episodes)
            succ, conv = final_success(run), convergence(run)
            row = [
                TASK_LABELS.get(task, task),
                variant_label(variant),
                _pct(parts.record("4.2", task, variant, "success_rate", parts.ci(succ))),
                _eps(parts.record("4.2", task, variant, "convergence_episode", parts.ci(conv))),
                converged_count(run, conv),
                _pct(
                    parts.record(
                        "4.2", task, variant, f"early_success_first_{n}", parts.ci(early_success(run, n))
                    )
                ),
                _pct(parts.record("4.2", task, variant, "eval_success", parts.ci(final_eval_success(run)))),
            ]
            if variant == "sac":
                row += ["–", "–", "–"]
            else:
                ns = early_late_episodes(sac.num_episodes)
                m = min(n, ns)
                if run.finished and sac.finished:
                    d_succ = parts.record(
                        "4.2",
                        task,
                        variant,
                        "success_rate_minus_sac",
                        parts.diff_ci(succ, final_success(sac)),
                    )
                    d_conv = parts.record(
                        "4.2", task, variant, "convergence_minus_sac", parts.diff_ci(conv, convergence(sac))
                    )
                    row += [d_succ.format(100.0, 1, " pp"), _eps(d_conv)]
                else:
                    row += [f"– (unfinished: {run.num_episodes} vs {sac.num_episodes} episodes)", "–"]
                d_early = parts.record(
                    "4.2",
                    task,
                    variant,
                    f"early_success_minus_sac_first_{m}",
                    parts.diff_ci(early_success(run, m), early_success(sac, m)),
                )
                row.append(d_early.format(100.0, 1, " pp"))
            rows.append(row)
    if not any(r[1] != "SAC" for r in rows):
        parts.skip("Table 4.2", "no def1/def2 runs beside SAC")
        return
    parts.tables.append(
        Table(
            "table-4-2",
            "Table 4.2",
            "Consequential action selection (definitions 1 and 2 with the exact fk approximator, "
            "definition 1 with "
            "the learned one) against SAC: final success rate, episodes before convergence, "
            "success over the first "
            "episodes (the first 500, or a third of a shorter run), the deterministic policy's "
            "success at the last "
            "evaluation, and the differences to SAC (pp: percentage points; the final-result "
            "differences only "
            "between finished runs, the early-success one over the first episodes both have run). "
            "Mean over seeds "
            "[95% bootstrap interval]; seeds converged as in Table 4.1.",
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


def table_iqm(parts: ReportParts) -> None:
    variants = [v for v in main_variants()[1:] + target_variants()[1:] if parts.study.has(v)]
    if not variants:
        parts.skip("IQM / probability of improvement", "no variant beside SAC")
        return
    rows, left_out = [], []
    for variant in ["sac", *variants]:
        tasks = []
        for t in parts.study.tasks:
            run, sac = parts.study.get(t, variant), parts.study.get(t, "sac")
            if run is None or sac is None:
                continue
            if run.finished and sac.finished:
                tasks.append(t)
            else:
                left_out.append(run.name)
        groups = [(TASK_LABELS.get(t, t), [t]) for t in tasks]
        if len(tasks) > 1:
            groups.append(("all tasks", tasks))
        for label, group in groups:
            row = [variant_label(variant), label]
            for metric, fn in (("final_success", final_success), ("mean_success", mean_success)):
                x = _stack_tasks([fn(parts.study.get(t, variant)) for t in group])
                y = _stack_tasks([fn(parts.study.get(t, "sac")) for t in group])
                task_key = label if len(group) > 1 else group[0]
                iqm = parts.record(
                    "iqm",
                    task_key,
                    variant,
                    f"iqm_{metric}",
                    S.iqm_ci(x, reps=parts.reps, rng=parts.rng_for(x)),
                )
                row.append(_pct(iqm))
                if variant == "sac":
                    row.append("–")
                else:
                    poi = parts.record(
                        "iqm",
                        task_key,
                        variant,
                        f"p_improvement_{metric}",
                        S.probability_of_improvement_ci(x, y, reps=parts.reps, rng=parts.rng_for(x, y)),
                    )
                    row.append(poi.format(1.0, 2))
            rows.append(row)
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
            "IQM over seeds (and over tasks in 'all tasks') of the final success rate and of the "
            "mean success over "
            "all of training (area under the success curve, which rewards learning early), with "
            "95% stratified "
            "bootstrap intervals; P(X > SAC) is the probability that a run of the variant scores "
            "higher than a run "
            "of SAC on the same task (ties count one half; 0.5 = no difference), averaged over "
            "tasks (rliable's "
            "definitions).",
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
            n = early_late_episodes(run.num_episodes)
            early = parts.record(
                "brownian",
                task,
                variant,
                f"brownian_first_{n}",
                parts.ci(step_weighted(run, "brownian_fraction", "early", n)),
            )
            late = parts.record(
                "brownian",
                task,
                variant,
                f"brownian_last_{n}",
                parts.ci(step_weighted(run, "brownian_fraction", "late", n)),
            )
            change = parts.record(
                "brownian",
                task,
                variant,
                "brownian_late_minus_early",
                parts.ci(
                    step_weighted(run, "brownian_fraction", "late", n)
                    - step_weighted(run, "brownian_fraction", "early", n)
                ),
            )
            rows.append(
                [
                    TASK_LABELS.get(task, task),
                    variant_label(variant),
                    str(n),
                    _pct(early),
                    _pct(late),
                    change.format(100.0, 1, " pp"),
                ]
            )
    parts.tables.append(
        Table(
            "table-brownian",
            "Brownian fraction early vs late",
            f"Fraction of steps whose flange travel is below {metrics.BROWNIAN_STEP} m (Brownian "
            "steps) over the "
            "first and the last n episodes of training; mean over seeds [95% bootstrap interval].",
            ["task", "variant", "n (episodes)", "first n", "last n", "change"],
            rows,
        )
    )


def table_selection(parts: ReportParts) -> None:
    rows = []
    for task in parts.study.tasks:
        for variant in selection_variants():
            run = parts.study.get(task, variant)
            if run is None or "mean_draws" not in run.episodes.columns:
                continue
            n = early_late_episodes(run.num_episodes)
            cells = [TASK_LABELS.get(task, task), variant_label(variant)]
            for column, part, fmt in (
                ("mean_draws", "all", "draws"),
                ("mean_draws", "early", "draws"),
                ("mean_draws", "late", "draws"),
                ("no_qualified_fraction", "all", "pct"),
                ("no_qualified_fraction", "late", "pct"),
                ("mean_prediction_error", "all", "m"),
            ):
                e = parts.record(
                    "selection",
                    task,
                    variant,
                    f"{column}_{part}",
                    parts.ci(step_weighted(run, column, part, n)),
                )
                cells.append(
                    e.format(1.0, 2)
                    if fmt == "draws"
                    else _pct(e)
                    if fmt == "pct"
                    else e.format(1.0, 4, " m")
                )
            rows.append(cells)
    if not rows:
        parts.skip("Selection statistics", "no selection runs")
        return
    parts.tables.append(
        Table(
            "table-selection",
            "Selection statistics",
            "Rejection sampling of consequential actions: mean number of policy draws per step (K "
            "= 10 at most), "
            "the fraction of steps where no draw qualified (the largest predicted move is taken "
            "then), over all "
            "training, the first and the last n episodes (n as in the Brownian table), and the "
            "approximator's mean "
            "error on the executed action [m]. Mean over seeds [95% bootstrap interval].",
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


def table_target(parts: ReportParts) -> None:
    rows = []
    for task in parts.study.tasks:
        if not any(parts.study.get(task, v) for v in target_variants()[1:]):
            continue
        for variant in target_variants():
            run = parts.study.get(task, variant)
            if run is None:
                continue
            sac_cfg = run.config.get("sac", {})
            n = early_late_episodes(run.num_episodes)
            rows.append(
                [
                    TASK_LABELS.get(task, task),
                    variant_label(variant),
                    "bootstrap through the goal"
                    if sac_cfg.get("bootstrap_at_goal", True)
                    else "goal is terminal",
                    "automatic" if sac_cfg.get("auto_alpha", False) else f"fixed {sac_cfg.get('alpha', 0.2)}",
                    _pct(parts.record("target", task, variant, "success_rate", parts.ci(final_success(run)))),
                    _eps(
                        parts.record(
                            "target", task, variant, "convergence_episode", parts.ci(convergence(run))
                        )
                    ),
                    _pct(
                        parts.record(
                            "target", task, variant, "eval_success", parts.ci(final_eval_success(run))
                        )
                    ),
                    _pct(
                        parts.record(
                            "target",
                            task,
                            variant,
                            f"truncated_last_{n}",
                            parts.ci(truncated_fraction(run, n)),
                        )
                    ),
                    parts.record(
                        "target", task, variant, f"length_last_{n}", parts.ci(step_weighted_length(run, n))
                    ).format(1.0, 1),
                ]
            )
    if not rows:
        parts.skip("Target semantics", "no sac_terminal / sac_auto_alpha runs")
        return
    parts.tables.append(
        Table(
            "table-target",
            "Target semantics",
            "SAC with the goal as a non-terminal state for the critic (the default, "
            "bootstrap_at_goal=True) against "
            "the textbook terminal target, with fixed and automatic entropy coefficient α (SPEC "
            "section 4): final "
            "success rate, convergence, evaluation success, and over the last n episodes the "
            "fraction ending at the "
            "time limit without success (hovering near the goal) and the mean episode length [steps].",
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


def table_thesis(parts: ReportParts) -> None:
    rows = []
    for (variant, task), (success, conv) in THESIS.items():
        run = parts.study.get(task, variant)
        name = f"{variant_label(variant)}, {TASK_LABELS.get(task, task)}"
        if run is None:
            rows.append([f"{name}: success rate", f"{success:.0%}", "not run", "–"])
            rows.append([f"{name}: episodes before convergence", f"{conv}", "not run", "–"])
            continue
        s = parts.ci(final_success(run))
        c = parts.ci(convergence(run))
        parts.record("thesis", task, variant, "success_rate", s)
        parts.record("thesis", task, variant, "convergence_episode", c)
        rows.append([f"{name}: success rate", f"{success:.0%}", _pct(s) + f" (n={s.n})", _inside(success, s)])
        note = "" if run.num_episodes >= conv else f" (runs of {run.num_episodes} episodes)"
        rows.append(
            [
                f"{name}: episodes before convergence",
                f"{conv}",
                _eps(c) + f" (n={c.n}){note}",
                _inside(conv, c),
            ]
        )
    for model, data in parts.study.approx.items():
        if data.errors is None:
            continue
        e = parts.ci(data.errors)
        parts.record("thesis", "reach", model, "approx_mean_error_m", e)
        thesis = f"{THESIS_MLP_ERROR} m" if model == "mlp" else "–"
        rows.append(
            [
                f"{model} approximator: mean prediction error",
                thesis,
                e.format(1.0, 4, " m") + f" ({e.n} test samples)",
                _inside(THESIS_MLP_ERROR, e) if model == "mlp" else "–",
            ]
        )
    if not any(m == "mlp" for m in parts.study.approx):
        rows.append(["MLP approximator: mean prediction error", f"{THESIS_MLP_ERROR} m", "not run", "–"])
    parts.tables.append(
        Table(
            "table-thesis",
            "This study next to the thesis",
            "The thesis's headline numbers (SPEC section 7; one run each) next to this study's "
            "(mean over seeds "
            "[95% bootstrap interval]; for the approximator the interval is over test samples). "
            "The last column "
            "says whether the thesis's value lies inside this study's interval.",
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
        m = run.matrix("is_success", blocks * BLOCK).reshape(len(run.seeds), blocks, BLOCK).mean(axis=2)
        cells = []
        for b in range(blocks):
            e = parts.record("blocks", task, "sac", f"success_block_{b + 1}", parts.ci(m[:, b]))
            cells.append(e.format(1.0, 2))
        ref = [f"{x:.2f}" for x in SB3_BLOCKS.get(task, [])]
        width = max(width, blocks, len(ref))
        rows.append([TASK_LABELS.get(task, task), "this study", *cells])
        rows.append([TASK_LABELS.get(task, task), "SB3 reference (1 seed)", *ref])
    if not rows:
        parts.skip("Success per block", f"no SAC run reached {BLOCK} episodes")
        return
    rows = [r + [""] * (width + 2 - len(r)) for r in rows]
    parts.tables.append(
        Table(
            "table-blocks",
            f"SAC success per block of {BLOCK} episodes",
            "Training success rate of SAC in consecutive blocks of episodes, this study (mean over "
            "seeds [95% "
            "bootstrap interval]) next to the Stable-Baselines3 reference measured for SPEC "
            "section 7 (one seed).",
            ["task", "source", *[f"{b * BLOCK + 1}-{(b + 1) * BLOCK}" for b in range(width)]],
            rows,
        )
    )


def _stack_tasks(columns: list[np.ndarray]) -> np.ndarray:
    """(runs x tasks) from per-task score vectors (cut to the fewest runs so rows align)."""
    k = min(len(c) for c in columns)
    return np.stack([c[:k] for c in columns], axis=1)


def _inside(value: float, e: S.Estimate) -> str:
    if not e.defined:
        return "–"
    if e.n < 2:
        return "n/a (one run)"
    return (
        "yes" if e.low <= value <= e.high else ("no (study higher)" if e.low > value else "no (study lower)")
    )


#: The table steps in the order the report runs them (they share the report's random generator).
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
