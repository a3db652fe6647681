"""The report's figures (Figures 4.1-4.7, D.1 and D.2 of the thesis, target semantics, Brownian
fraction, evaluation success, selection draws).

Each ``fig_*`` function draws one PNG through :func:`conseq.analysis.plots.curve_figure` into a
:class:`~conseq.analysis.reportparts.ReportParts` (or adds a note why it is left out);
:data:`FIGURES` lists them in the order the report draws them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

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
    ReportParts,
    main_variants,
    selection_variants,
    target_variants,
    variant_label,
)
from conseq.analysis.studydata import RunData
from conseq.analysis.tables import THESIS_MLP_ERROR, task_label

#: Rolling window [steps] of Figure 4.1.
STEP_WINDOW = 300
#: Most values a kernel density is fitted to (more are subsampled).
KDE_SAMPLES = 20_000
#: y range of a rate in [0, 1], with a margin.
RATE_YLIM = (-0.02, 1.02)
#: Label of the Brownian threshold [m] (steps shorter than it are Brownian).
BROWNIAN_LABEL = f"Brownian threshold {metrics.BROWNIAN_STEP} m"
#: y-axis label of each approximator's training loss.
LOSS_UNITS = {"mlp": "MSE of next xyz [m²]", "learned": "MSE of normalised displacement"}


# ----- curves and markers ------------------------------------------------------------------------
def run_success(parts: ReportParts, run: RunData) -> Curve:
    """The run's rolling success rate per episode (mean over seeds, bootstrap band) in its variant's style."""
    x, curves = success_curve(run)
    return variant_curve(run.variant, x, parts.band(curves))


def _rolling(parts: ReportParts, run: RunData, column: str) -> Curve:
    """The rolling mean of a per-episode ``column`` of the run, in its variant's style."""
    x, curves = rolling_curve(run, column)
    return variant_curve(run.variant, x, parts.band(curves))


def _evaluation(parts: ReportParts, run: RunData) -> Curve | None:
    """The deterministic policy's success at the run's evaluations (None where it has none)."""
    ev = eval_curves(run)
    return None if ev is None else variant_curve(run.variant, ev[0], parts.band(ev[1]), markers=True)


def _difference(parts: ReportParts, run: RunData, sac: RunData) -> Curve:
    """The run's rolling success rate minus SAC's over the episodes both have run (seeds of the two
    resampled independently)."""
    t = min(run.num_episodes, sac.num_episodes)
    x, a = success_curve(run, t)
    _, b = success_curve(sac, t)
    band = S.bootstrap_difference_curve(a, b, reps=parts.reps, rng=parts.rng_for(a, b))
    return variant_curve(run.variant, x, band, label=f"{variant_label(run.variant)} − SAC")


def _brownian_marker() -> Marker:
    """A dashed vertical line at the Brownian threshold [m]."""
    return Marker(metrics.BROWNIAN_STEP, BROWNIAN_LABEL, "#555555", "--")


def _kde_sample(parts: ReportParts, x: np.ndarray) -> np.ndarray:
    """``x``, or :data:`KDE_SAMPLES` of its values drawn without replacement by a generator keyed by ``x``."""
    return x if len(x) <= KDE_SAMPLES else parts.rng_for(x).choice(x, KDE_SAMPLES, replace=False)


def task_panels(
    parts: ReportParts,
    variants: tuple[str, ...],
    curve: Callable[[RunData], Curve | None],
    ylim: tuple[float, float] | None = RATE_YLIM,
) -> list[Panel]:
    """One panel per task with ``curve`` of each of ``variants`` run on it (where it gives one); tasks
    without a curve are left out."""
    panels = []
    for task in parts.study.tasks:
        runs = [parts.study.get(task, v) for v in variants]
        curves = [c for c in (curve(run) for run in runs if run is not None) if c is not None]
        if curves:
            panels.append(Panel(task_label(task), curves, ylim=ylim))
    return panels


# ----- the figures -------------------------------------------------------------------------------
def _convergence_steps(run: RunData) -> np.ndarray:
    """Per seed: the training step (of that seed's agent) at which its convergence episode began
    (NaN where it has none)."""
    starts = []
    for conv, lengths in zip(convergence(run), run.per_seed("length")):
        starts.append(
            np.nan if not np.isfinite(conv) else float(np.concatenate([[0], np.cumsum(lengths)])[int(conv)])
        )
    return np.array(starts)


def fig_4_1(parts: ReportParts) -> None:
    step_distance_figure(
        parts, "sac", "fig-4-1", "fig_4_1_step_distance.png", "Figure 4.1: step distance per step"
    )


def step_distance_figure(parts: ReportParts, variant: str, key: str, file: str, title: str) -> bool:
    """Figure 4.1 of ``variant``: its step distances over training on reach (else the first task it
    ran on), rolling mean over seeds with the convergence marked. False (and a note) without a
    step log."""
    task = (
        "reach"
        if parts.study.get("reach", variant)
        else next((t for t in parts.study.tasks if parts.study.get(t, variant)), None)
    )
    run = parts.study.get(task, variant) if task else None
    steps = run.steps() if run else None
    if steps is None or steps.empty:
        parts.skip(title.split(":")[0], f"no {variant_label(variant)} run with a step log")
        return False
    steps = steps.sort_values(["seed", "episode", "step"], kind="stable")
    per_seed = {int(s): g["step_distance"].to_numpy(dtype=np.float64) for s, g in steps.groupby("seed")}
    seeds = sorted(per_seed)
    t = min(len(v) for v in per_seed.values())
    rolled = np.stack([S.rolling_mean(per_seed[s][:t], STEP_WINDOW) for s in seeds])
    idx = thin(t)
    band = parts.band(rolled[:, idx])
    raw = per_seed[seeds[0]][:t]
    pidx = thin(t, 40_000)
    c = parts.ci(_convergence_steps(run))
    markers = []
    if c.defined:
        markers.append(
            Marker(c.value, f"convergence (mean over seeds): step {c.value:.0f}", "red", ":", c.low, c.high)
        )
    panel = Panel(
        f"{variant_label(variant)} on {task_label(task)}",
        [Curve(f"rolling mean over {STEP_WINDOW} steps, mean over seeds", idx + 1, band, "#1f77b4")],
        markers,
        points=(pidx + 1, raw[pidx], f"single steps of seed {seeds[0]}"),
        hlines=[(metrics.BROWNIAN_STEP, BROWNIAN_LABEL)],
        ylim=(0, float(np.quantile(raw, 0.995)) * 1.05 or None),
    )
    parts.figure(
        key,
        file,
        title,
        f"Euclidean distance between consecutive flange positions at every training step of "
        f"{variant_label(variant)} on {task}; rolling mean over {STEP_WINDOW} steps, mean over "
        f"{band.n} seeds with 95% bootstrap band; "
        "grey: the single steps of one seed; red dotted line: convergence (shaded: its 95% interval over "
        "seeds).",
        [panel],
        "training step of one agent",
        "step distance [m]",
    )
    return True


def _early_late_distances(
    run: RunData, steps: pd.DataFrame, n: int
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per seed: the step distances [m] (of the run's step log ``steps``) in its first and in its last
    ``n`` episodes."""
    last = run.num_episodes
    out = {}
    for seed, g in steps.groupby("seed"):
        episode, distance = g["episode"], g["step_distance"]
        out[int(seed)] = (
            distance[episode < n].to_numpy(np.float64),
            distance[(episode >= last - n) & (episode < last)].to_numpy(np.float64),
        )
    return out


def density_panel(parts: ReportParts, run: RunData, steps: pd.DataFrame) -> Panel | None:
    """Figure 4.2's panel of ``run``: the density [1/m] of its step distances in the first and in the
    last n episodes (None where no seed has enough distinct steps)."""
    from scipy.stats import gaussian_kde

    n = early_late_episodes(run.num_episodes)
    groups = _early_late_distances(run, steps, n)
    every = np.concatenate([a for pair in groups.values() for a in pair if len(a)])
    grid = np.linspace(0.0, max(float(np.quantile(every, 0.995)), 1e-3) * 1.05, 300)
    curves = []
    for part, label, color in ((0, f"first {n} episodes", "#1f77b4"), (1, f"last {n} episodes", "#2ca02c")):
        dens = []
        for seed in sorted(groups):
            x = _kde_sample(parts, groups[seed][part])
            if len(x) < 2 or np.std(x) == 0:
                continue
            dens.append(gaussian_kde(x)(grid))
        if dens:
            curves.append(Curve(label, grid, parts.band(np.stack(dens)), color))
    if not curves:
        return None
    return Panel(
        f"{variant_label(run.variant)} on {task_label(run.task)}",
        curves,
        [_brownian_marker()],
        xlim=(0, grid[-1]),
    )


def fig_4_2(parts: ReportParts) -> None:
    panels = []
    for variant in ("sac", "def1_fk"):
        run = parts.study.get("reach", variant)
        steps = run.steps() if run else None
        if steps is None or steps.empty:
            continue
        panel = density_panel(parts, run, steps)
        if panel is not None:
            panels.append(panel)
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


def _loss_curves(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, tuple | None]:
    """Batches, (seeds, batches) losses and, for a single seed, its raw points, from a loss table
    (batch, loss[, seed])."""
    if "batch" not in frame.columns:
        frame = frame.assign(batch=np.arange(1, len(frame) + 1))
    if "seed" in frame.columns and frame["seed"].nunique() > 1:
        table = frame.pivot_table(index="seed", columns="batch", values="loss").dropna(axis=1)
        return table.columns.to_numpy(np.float64), table.to_numpy(np.float64), None
    frame = frame.sort_values("batch")
    x, curves = frame["batch"].to_numpy(np.float64), frame["loss"].to_numpy(np.float64)[None, :]
    return x, curves, (x, curves[0], "per batch")


def fig_4_3(parts: ReportParts) -> None:
    panels = []
    for model, data in parts.study.approx.items():
        if data.loss is None or data.loss.empty:
            continue
        x, curves, points = _loss_curves(data.loss)
        window = max(1, curves.shape[1] // 50)
        smooth = S.rolling_mean(curves, window)
        label = f"rolling mean over {window} batches" + (
            f", mean over {len(smooth)} seeds" if len(smooth) > 1 else ""
        )
        panels.append(
            Panel(
                f"{model} ({curves.shape[1]} batches)",
                [Curve(label, x, parts.band(smooth), "#1f77b4", show_n=False)],
                points=points,
                yscale="log",
                ylabel=LOSS_UNITS.get(model, "MSE loss"),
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


def _error_panel(parts: ReportParts, model: str, e: np.ndarray) -> Panel:
    """Figure 4.4's panel of one approximator: the density [1/m] of its test errors ``e`` [m], their
    mean and (for the MLP) the thesis's."""
    from scipy.stats import gaussian_kde

    top = max(float(np.quantile(e, 0.995)) * 1.1, 1e-6)
    grid = np.linspace(0.0, top, 400)
    curves = []
    if np.std(e) > 0:
        density = gaussian_kde(_kde_sample(parts, e))(grid)
        curves.append(Curve("density", grid, S.Band(density, density, density, 1), "#1f77b4", show_n=False))
    mean = float(e.mean())
    markers = [Marker(mean, f"mean {mean:.4f} m", "red", ":")]
    if model == "mlp":
        markers.append(Marker(THESIS_MLP_ERROR, f"thesis MLP mean {THESIS_MLP_ERROR} m", "black", "-."))
    if metrics.BROWNIAN_STEP <= top:
        markers.append(_brownian_marker())
    return Panel(f"{model} ({len(e)} test transitions)", curves, markers, xlim=(0, top))


def fig_4_4(parts: ReportParts) -> None:
    panels = [
        _error_panel(parts, model, data.errors)
        for model, data in parts.study.approx.items()
        if data.errors is not None and len(data.errors) >= 2
    ]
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
    """Per task with SAC and one of ``variants``: their rolling success rates, or with ``difference``
    each variant's minus SAC's."""
    panels = []
    for task in parts.study.tasks:
        sac = parts.study.get(task, "sac")
        others = [run for v in variants if (run := parts.study.get(task, v))]
        if sac is None or not others:
            continue
        if difference:
            curves = [_difference(parts, run, sac) for run in others]
            panels.append(Panel(task_label(task), curves, zero_line=True))
        else:
            curves = [run_success(parts, run) for run in (sac, *others)]
            panels.append(Panel(task_label(task), curves, ylim=RATE_YLIM))
    return panels


#: Figures 4.6, 4.7, D.1 and D.2: key, file, title, the variants compared with SAC, and whether the
#: figure shows their difference to SAC (else both success rates).
COMPARE_FIGURES = (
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
)


def fig_compare(parts: ReportParts) -> None:
    window = metrics.SUCCESS_WINDOW
    for key, file, title, variants, difference in COMPARE_FIGURES:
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
        curves.append(Curve(task_label(task), x, parts.band(c), TASK_COLORS.get(task)))
        conv = parts.ci(convergence(run))
        if conv.defined:
            label = f"convergence {task_label(task)}: episode {conv.value:.0f}"
            markers.append(Marker(conv.value, label, TASK_COLORS.get(task, "k"), ":"))
    if not curves:
        parts.skip("Figure 4.5", "no SAC runs")
        return
    parts.figure(
        "fig-4-5",
        "fig_4_5_sac_success.png",
        "Figure 4.5: success rate of SAC on the three tasks",
        f"Rolling success rate (window {metrics.SUCCESS_WINDOW} episodes) of SAC on each task, mean over "
        "seeds with 95% bootstrap bands; dotted lines: mean convergence episode.",
        [Panel("SAC", curves, markers, ylim=RATE_YLIM)],
        "episode",
        f"success rate (rolling {metrics.SUCCESS_WINDOW} episodes)",
    )


def fig_target(parts: ReportParts) -> None:
    panels = []
    for task in parts.study.tasks:
        runs = [run for v in target_variants() if (run := parts.study.get(task, v))]
        if len(runs) < 2:
            continue
        label = task_label(task)
        train = [run_success(parts, run) for run in runs]
        evals = [c for c in (_evaluation(parts, run) for run in runs) if c is not None]
        panels.append(
            Panel(f"{label}: training episodes (rolling {metrics.SUCCESS_WINDOW})", train, ylim=RATE_YLIM)
        )
        if evals:
            panels.append(Panel(f"{label}: deterministic evaluation", evals, ylim=RATE_YLIM))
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
    panels = task_panels(parts, main_variants(), lambda run: _rolling(parts, run, "brownian_fraction"))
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
    panels = task_panels(parts, main_variants(), lambda run: _evaluation(parts, run))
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


def _draws(parts: ReportParts, run: RunData) -> Curve | None:
    """The rolling mean number of policy draws per step of a selection run (None where it logs none)."""
    return _rolling(parts, run, "mean_draws") if "mean_draws" in run.episodes.columns else None


def fig_draws(parts: ReportParts) -> None:
    panels = task_panels(parts, selection_variants(), lambda run: _draws(parts, run), ylim=None)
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


#: The figure steps in the order the report runs them (after the tables).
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
