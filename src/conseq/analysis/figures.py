"""The report's figures (Figures 4.1-4.7, D.1 and D.2 of the thesis, target semantics, Brownian
fraction, evaluation success, selection draws).

Each ``fig_*`` function draws one PNG through :func:`conseq.analysis.plots.curve_figure` into a
:class:`~conseq.analysis.reportparts.ReportParts` (or adds a note why it is left out);
:data:`FIGURES` lists them in the order the report draws them.
"""

from __future__ import annotations

import numpy as np

from conseq.analysis import metrics
from conseq.analysis import stats as S
from conseq.analysis.measures import (
    convergence,
    early_late_episodes,
    eval_curves,
    rolling_curve,
    success_curve,
    thin,
)
from conseq.analysis.plots import (
    TASK_COLORS,
    Curve,
    Marker,
    Panel,
    variant_curve,
)
from conseq.analysis.reportparts import (
    TASK_LABELS,
    ReportParts,
    main_variants,
    selection_variants,
    target_variants,
    variant_label,
)
from conseq.analysis.tables import THESIS_MLP_ERROR

#: Rolling window [steps] of Figure 4.1.
STEP_WINDOW = 300


def fig_4_1(parts: ReportParts) -> None:
    task = (
        "reach"
        if parts.study.get("reach", "sac")
        else next((t for t in parts.study.tasks if parts.study.get(t, "sac")), None)
    )
    run = parts.study.get(task, "sac") if task else None
    steps = run.steps() if run else None
    if steps is None or steps.empty:
        parts.skip("Figure 4.1", "no SAC run with a step log")
        return
    steps = steps.sort_values(["seed", "episode", "step"], kind="stable")
    per_seed = {int(s): g["step_distance"].to_numpy(dtype=np.float64) for s, g in steps.groupby("seed")}
    seeds = sorted(per_seed)
    t = min(len(v) for v in per_seed.values())
    rolled = np.stack([S.rolling_mean(per_seed[s][:t], STEP_WINDOW) for s in seeds])
    idx = thin(t)
    band = parts.band(rolled[:, idx])
    raw = per_seed[seeds[0]][:t]
    pidx = thin(t, 40_000)
    # Convergence episode of each seed -> that seed's step count when the episode began.
    starts = []
    for _seed, conv, lengths in zip(run.seeds, convergence(run), run.per_seed("length")):
        starts.append(
            np.nan if not np.isfinite(conv) else float(np.concatenate([[0], np.cumsum(lengths)])[int(conv)])
        )
    c = parts.ci(np.array(starts))
    markers = []
    if c.defined:
        markers.append(
            Marker(c.value, f"convergence (mean over seeds): step {c.value:.0f}", "red", ":", c.low, c.high)
        )
    panel = Panel(
        f"SAC on {TASK_LABELS.get(task, task)}",
        [Curve(f"rolling mean over {STEP_WINDOW} steps, mean over seeds", idx + 1, band, "#1f77b4")],
        markers,
        points=(pidx + 1, raw[pidx], f"single steps of seed {seeds[0]}"),
        hlines=[(metrics.BROWNIAN_STEP, f"Brownian threshold {metrics.BROWNIAN_STEP} m")],
        ylim=(0, float(np.quantile(raw, 0.995)) * 1.05 or None),
    )
    parts.figure(
        "fig-4-1",
        "fig_4_1_step_distance.png",
        "Figure 4.1: step distance per step",
        f"Euclidean distance between consecutive flange positions at every training step of SAC on "
        f"{task}; rolling mean over {STEP_WINDOW} steps, mean over {band.n} seeds with 95% bootstrap band; "
        "grey: the single steps of one seed; red dotted line: convergence (shaded: its 95% interval over "
        "seeds).",
        [panel],
        "training step of one agent",
        "step distance [m]",
    )


def fig_4_2(parts: ReportParts) -> None:
    from scipy.stats import gaussian_kde

    panels = []
    for variant in ("sac", "def1_fk"):
        task = "reach"
        run = parts.study.get(task, variant)
        steps = run.steps() if run else None
        if steps is None or steps.empty:
            continue
        n = early_late_episodes(run.num_episodes)
        groups = {}
        for seed, g in steps.groupby("seed"):
            last_episode = run.num_episodes
            groups[int(seed)] = (
                g.loc[g["episode"] < n, "step_distance"].to_numpy(np.float64),
                g.loc[
                    (g["episode"] >= last_episode - n) & (g["episode"] < last_episode), "step_distance"
                ].to_numpy(np.float64),
            )
        top = max(
            float(
                np.quantile(np.concatenate([a for pair in groups.values() for a in pair if len(a)]), 0.995)
            ),
            1e-3,
        )
        grid = np.linspace(0.0, top * 1.05, 300)
        curves = []
        for part, label, color in (
            (0, f"first {n} episodes", "#1f77b4"),
            (1, f"last {n} episodes", "#2ca02c"),
        ):
            dens = []
            for seed in sorted(groups):
                x = groups[seed][part]
                if len(x) > 20_000:
                    x = parts.rng_for(x).choice(x, 20_000, replace=False)
                if len(x) < 2 or np.std(x) == 0:
                    continue
                dens.append(gaussian_kde(x)(grid))
            if dens:
                curves.append(Curve(label, grid, parts.band(np.stack(dens)), color))
        if curves:
            panels.append(
                Panel(
                    f"{variant_label(variant)} on {TASK_LABELS[task]}",
                    curves,
                    [
                        Marker(
                            metrics.BROWNIAN_STEP,
                            f"Brownian threshold {metrics.BROWNIAN_STEP} m",
                            "#555555",
                            "--",
                        )
                    ],
                    xlim=(0, grid[-1]),
                )
            )
    if not panels:
        parts.skip("Figure 4.2", "no reach run with a step log")
        return
    parts.figure(
        "fig-4-2",
        "fig_4_2_step_distance_density.png",
        "Figure 4.2: density of step distances, early vs late training",
        "Kernel density of the distance the flange travels per step in the first and in the last n "
        "episodes of training (n = 500, or a third of a shorter run), mean over seeds with 95% bootstrap "
        "band; dashed: the Brownian threshold.",
        panels,
        "step distance [m]",
        "density [1/m]",
    )


def fig_4_3(parts: ReportParts) -> None:
    panels = []
    for model, data in parts.study.approx.items():
        if data.loss is None or data.loss.empty:
            continue
        frame = data.loss
        if "batch" not in frame.columns:
            frame = frame.assign(batch=np.arange(1, len(frame) + 1))
        if "seed" in frame.columns and frame["seed"].nunique() > 1:
            table = frame.pivot_table(index="seed", columns="batch", values="loss").dropna(axis=1)
            x, curves = table.columns.to_numpy(np.float64), table.to_numpy(np.float64)
            points = None
        else:
            frame = frame.sort_values("batch")
            x, curves = frame["batch"].to_numpy(np.float64), frame["loss"].to_numpy(np.float64)[None, :]
            points = (x, curves[0], "per batch")
        window = max(1, curves.shape[1] // 50)
        smooth = S.rolling_mean(curves, window)
        unit = (
            "MSE of next xyz [m²]"
            if model == "mlp"
            else "MSE of normalised displacement"
            if model == "learned"
            else "MSE loss"
        )
        panels.append(
            Panel(
                f"{model} ({curves.shape[1]} batches)",
                [
                    Curve(
                        f"rolling mean over {window} batches"
                        + (f", mean over {len(smooth)} seeds" if len(smooth) > 1 else ""),
                        x,
                        parts.band(smooth),
                        "#1f77b4",
                        show_n=False,
                    )
                ],
                points=points,
                yscale="log",
                ylabel=unit,
            )
        )
    if not panels:
        parts.skip("Figure 4.3", "no approximator loss in approx/<model>/")
        return
    parts.figure(
        "fig-4-3",
        "fig_4_3_approx_loss.png",
        "Figure 4.3: approximator training loss",
        "MSE training loss of the state approximators per batch (log scale); the mlp is the thesis's "
        "network (loss on the raw next position), learned is this project's model (loss on the "
        "normalised displacement, so the two scales differ).",
        panels,
        "training batch",
        "MSE loss",
        sharey=False,
    )


def fig_4_4(parts: ReportParts) -> None:
    from scipy.stats import gaussian_kde

    panels = []
    for model, data in parts.study.approx.items():
        e = data.errors
        if e is None or len(e) < 2:
            continue
        top = max(float(np.quantile(e, 0.995)) * 1.1, 1e-6)
        grid = np.linspace(0.0, top, 400)
        curves = []
        if np.std(e) > 0:
            sample = e if len(e) <= 20_000 else parts.rng_for(e).choice(e, 20_000, replace=False)
            curves.append(
                Curve("density", grid, S.Band(*(gaussian_kde(sample)(grid),) * 3, 1), "#1f77b4", show_n=False)
            )
        mean = float(e.mean())
        markers = [Marker(mean, f"mean {mean:.4f} m", "red", ":")]
        if model == "mlp":
            markers.append(Marker(THESIS_MLP_ERROR, f"thesis MLP mean {THESIS_MLP_ERROR} m", "black", "-."))
        if metrics.BROWNIAN_STEP <= top:
            markers.append(
                Marker(
                    metrics.BROWNIAN_STEP, f"Brownian threshold {metrics.BROWNIAN_STEP} m", "#555555", "--"
                )
            )
        panels.append(Panel(f"{model} ({len(e)} test transitions)", curves, markers, xlim=(0, top)))
    if not panels:
        parts.skip("Figure 4.4", "no approximator errors in approx/<model>/")
        return
    parts.figure(
        "fig-4-4",
        "fig_4_4_approx_error.png",
        "Figure 4.4: approximator prediction error",
        "Kernel density of the Euclidean distance between the predicted and the actual next flange "
        "position on held-out random-policy transitions; red dotted line: the mean.",
        panels,
        "prediction error [m]",
        "density [1/m]",
        sharey=False,
    )


def _success_panels(parts: ReportParts, variants: tuple[str, ...], difference: bool) -> list[Panel]:
    panels = []
    for task in parts.study.tasks:
        sac = parts.study.get(task, "sac")
        others = [v for v in variants if parts.study.get(task, v)]
        if sac is None or not others:
            continue
        curves = []
        if difference:
            for v in others:
                run = parts.study.get(task, v)
                t = min(run.num_episodes, sac.num_episodes)
                x, a = success_curve(run, t)
                _, b = success_curve(sac, t)
                band = S.bootstrap_difference_curve(a, b, reps=parts.reps, rng=parts.rng_for(a, b))
                curves.append(variant_curve(v, x, band, label=f"{variant_label(v)} − SAC"))
            panels.append(Panel(TASK_LABELS.get(task, task), curves, zero_line=True))
        else:
            for v in ("sac", *others):
                x, c = success_curve(parts.study.get(task, v))
                curves.append(variant_curve(v, x, parts.band(c)))
            panels.append(Panel(TASK_LABELS.get(task, task), curves, ylim=(-0.02, 1.02)))
    return panels


def fig_compare(parts: ReportParts) -> None:
    window = metrics.SUCCESS_WINDOW
    specs = [
        (
            "fig-4-6",
            "fig_4_6_def1_vs_sac.png",
            "Figure 4.6: SAC vs consequential action selection (definition 1)",
            ("def1_fk", "def1_learned"),
            False,
        ),
        (
            "fig-4-7",
            "fig_4_7_def1_minus_sac.png",
            "Figure 4.7: success rate difference, definition 1 − SAC",
            ("def1_fk", "def1_learned"),
            True,
        ),
        (
            "fig-D-1",
            "fig_D_1_def2_vs_sac.png",
            "Figure D.1: SAC vs consequential action selection (definition 2)",
            ("def2_fk",),
            False,
        ),
        (
            "fig-D-2",
            "fig_D_2_def2_minus_sac.png",
            "Figure D.2: success rate difference, definition 2 − SAC",
            ("def2_fk",),
            True,
        ),
    ]
    for key, file, title, variants, difference in specs:
        panels = _success_panels(parts, variants, difference)
        if not panels:
            parts.skip(title.split(":")[0], f"no {' / '.join(variants)} run beside a SAC run")
            continue
        if difference:
            caption = (
                f"Difference of the rolling success rates (window {window} episodes) of consequential action "
                "selection and SAC on each task; mean difference over seeds with a 95% bootstrap band (seeds "
                "of the two variants resampled independently). Above zero: selection is better."
            )
            ylabel = "success rate difference"
        else:
            caption = (
                f"Rolling success rate (window {window} episodes) of SAC and of consequential action "
                "selection on each task; mean over seeds with 95% bootstrap bands."
            )
            ylabel = f"success rate (rolling {window} episodes)"
        parts.figure(key, file, title, caption, panels, "episode", ylabel)


def fig_4_5(parts: ReportParts) -> None:
    curves, markers = [], []
    for task in parts.study.tasks:
        run = parts.study.get(task, "sac")
        if run is None:
            continue
        x, c = success_curve(run)
        curves.append(Curve(TASK_LABELS.get(task, task), x, parts.band(c), TASK_COLORS.get(task)))
        conv = parts.ci(convergence(run))
        if conv.defined:
            markers.append(
                Marker(
                    conv.value,
                    f"convergence {TASK_LABELS.get(task, task)}: episode {conv.value:.0f}",
                    TASK_COLORS.get(task, "k"),
                    ":",
                )
            )
    if not curves:
        parts.skip("Figure 4.5", "no SAC runs")
        return
    parts.figure(
        "fig-4-5",
        "fig_4_5_sac_success.png",
        "Figure 4.5: success rate of SAC on the three tasks",
        f"Rolling success rate (window {metrics.SUCCESS_WINDOW} episodes) of SAC on each task, mean over "
        "seeds with 95% bootstrap bands; dotted lines: mean convergence episode.",
        [Panel("SAC", curves, markers, ylim=(-0.02, 1.02))],
        "episode",
        f"success rate (rolling {metrics.SUCCESS_WINDOW} episodes)",
    )


def fig_target(parts: ReportParts) -> None:
    panels = []
    for task in parts.study.tasks:
        variants = [v for v in target_variants() if parts.study.get(task, v)]
        if len(variants) < 2:
            continue
        train_curves, eval_c = [], []
        for v in variants:
            run = parts.study.get(task, v)
            x, c = success_curve(run)
            train_curves.append(variant_curve(v, x, parts.band(c)))
            ev = eval_curves(run)
            if ev is not None:
                eval_c.append(variant_curve(v, ev[0], parts.band(ev[1]), markers=True))
        panels.append(
            Panel(
                f"{TASK_LABELS.get(task, task)}: training episodes (rolling {metrics.SUCCESS_WINDOW})",
                train_curves,
                ylim=(-0.02, 1.02),
            )
        )
        if eval_c:
            panels.append(
                Panel(f"{TASK_LABELS.get(task, task)}: deterministic evaluation", eval_c, ylim=(-0.02, 1.02))
            )
    if not panels:
        parts.skip("Target semantics figure", "no sac_terminal / sac_auto_alpha runs")
        return
    parts.figure(
        "fig-target",
        "fig_target_semantics.png",
        "Target semantics: bootstrapping through the goal vs a terminal goal",
        "Success rate of SAC with the default target (bootstrapping through the goal), with the goal as a "
        "true terminal, and with automatic α; left: rolling training success, right: the deterministic "
        "policy on the fixed evaluation episodes; mean over seeds with 95% bootstrap bands.",
        panels,
        "episode",
        "success rate",
    )


def fig_brownian(parts: ReportParts) -> None:
    panels = []
    for task in parts.study.tasks:
        curves = []
        for v in main_variants():
            run = parts.study.get(task, v)
            if run is None:
                continue
            x, c = rolling_curve(run, "brownian_fraction")
            curves.append(variant_curve(v, x, parts.band(c)))
        if curves:
            panels.append(Panel(TASK_LABELS.get(task, task), curves, ylim=(-0.02, 1.02)))
    if not panels:
        parts.skip("Brownian fraction figure", "no runs")
        return
    parts.figure(
        "fig-brownian",
        "fig_brownian_fraction.png",
        "Brownian fraction over training",
        f"Fraction of steps per episode whose flange travel is below {metrics.BROWNIAN_STEP} m, rolling "
        f"mean over {metrics.SUCCESS_WINDOW} episodes, mean over seeds with 95% bootstrap bands.",
        panels,
        "episode",
        f"Brownian fraction (steps < {metrics.BROWNIAN_STEP} m)",
    )


def fig_eval(parts: ReportParts) -> None:
    panels = []
    for task in parts.study.tasks:
        curves = []
        for v in main_variants():
            run = parts.study.get(task, v)
            ev = eval_curves(run) if run else None
            if ev is not None:
                curves.append(variant_curve(v, ev[0], parts.band(ev[1]), markers=True))
        if curves:
            panels.append(Panel(TASK_LABELS.get(task, task), curves, ylim=(-0.02, 1.02)))
    if not panels:
        parts.skip("Evaluation figure", "no evaluations logged")
        return
    parts.figure(
        "fig-eval",
        "fig_eval_success.png",
        "Deterministic evaluation success over training",
        "Success rate of each agent's deterministic policy (the mean action) on fixed evaluation episodes, "
        "measured every few training episodes; mean over seeds with 95% bootstrap bands.",
        panels,
        "training episode",
        "evaluation success rate",
    )


def fig_draws(parts: ReportParts) -> None:
    panels = []
    for task in parts.study.tasks:
        curves = []
        for v in selection_variants():
            run = parts.study.get(task, v)
            if run is None or "mean_draws" not in run.episodes.columns:
                continue
            x, c = rolling_curve(run, "mean_draws")
            curves.append(variant_curve(v, x, parts.band(c)))
        if curves:
            panels.append(Panel(TASK_LABELS.get(task, task), curves))
    if not panels:
        parts.skip("Selection draws figure", "no selection runs")
        return
    parts.figure(
        "fig-draws",
        "fig_selection_draws.png",
        "Policy draws per step under consequential selection",
        f"Mean number of policy draws per step needed to find a consequential action (at most K), rolling "
        f"mean over {metrics.SUCCESS_WINDOW} episodes, mean over seeds with 95% bootstrap bands.",
        panels,
        "episode",
        "draws per step",
    )


#: The figure steps in the order the report runs them (after the tables; they share its random generator).
FIGURES = (
    fig_4_1,
    fig_4_2,
    fig_4_3,
    fig_4_4,
    fig_4_5,
    fig_compare,
    fig_target,
    fig_brownian,
    fig_eval,
    fig_draws,
)
