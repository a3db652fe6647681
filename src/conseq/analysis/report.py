"""The study report: the thesis's figures and tables (section 4, Appendix D) from several seeds.

:func:`build_report` reads a study directory (``study.json``, ``runs/<name>/`` run directories
written by :mod:`conseq.train`, optional ``approx/<model>/`` approximator outputs) and writes

* ``report/report.md`` and ``report/index.html`` (the same content; the page references the PNGs),
* ``report/figures/*.png`` (see :data:`FIGURES`),
* ``report/summary.csv`` (every number of every table, long format: table, task, variant, metric,
  value, low, high, n).

Statistics are over seeds (one agent per seed): means with 95% percentile-bootstrap intervals,
interquartile means and probabilities of improvement over SAC (see :mod:`conseq.analysis.stats`
and ``docs/report.md``). All files are written atomically.
"""

from __future__ import annotations

import html
import io
import json
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from conseq.analysis import metrics
from conseq.analysis import stats as S
from conseq.analysis.plots import TASK_COLORS, VARIANT_COLORS, VARIANT_MARKERS, VARIANT_STYLES, Curve, Marker, Panel, curve_figure
from conseq.rundir import RunDir, atomic_write
from conseq.tasks import TASKS

#: Variant names as the report writes them.
VARIANT_LABELS = {
    "sac": "SAC",
    "def1_fk": "def. 1 (fk)",
    "def2_fk": "def. 2 (fk)",
    "def1_learned": "def. 1 (learned)",
    "sac_terminal": "SAC, goal terminal",
    "sac_auto_alpha": "SAC, automatic α",
}
TASK_LABELS = {"reach": "task 1: reach", "via_point": "task 2: via point", "velocity": "task 3: velocity"}
#: Variants that compare consequential action selection with SAC (Table 4.2, Figures 4.6/4.7, D.1/D.2).
SELECTION_VARIANTS = ("def1_fk", "def2_fk", "def1_learned")
MAIN_VARIANTS = ("sac", *SELECTION_VARIANTS)
TARGET_VARIANTS = ("sac", "sac_terminal", "sac_auto_alpha")
#: Episodes of the "first vs last" comparisons (the thesis's 500, fewer in shorter runs).
EARLY_LATE = 500
#: Rolling window [steps] of Figure 4.1.
STEP_WINDOW = 300
#: Most points a curve is drawn (and bootstrapped) at.
MAX_POINTS = 1200

#: The thesis's numbers (SPEC section 7; one run each).
THESIS = {
    ("sac", "reach"): (1.00, 1000), ("sac", "via_point"): (0.97, 1000), ("sac", "velocity"): (0.93, 4000),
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


class StudyError(ValueError):
    """The directory holds no study (or nothing the report can use)."""


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


@dataclass
class RunData:
    """One population run of the study: its config and logs, per seed."""

    name: str
    task: str
    variant: str
    root: Path
    config: dict
    status: str | None
    episodes: pd.DataFrame
    evals: pd.DataFrame | None

    @property
    def seeds(self) -> list[int]:
        return sorted(int(s) for s in self.episodes["seed"].unique())

    def per_seed(self, column: str) -> list[np.ndarray]:
        """``column`` of every seed's episodes in episode order."""
        out = []
        for seed in self.seeds:
            rows = self.episodes[self.episodes["seed"] == seed].sort_values("episode")
            out.append(rows[column].to_numpy(dtype=np.float64))
        return out

    def matrix(self, column: str, length: int | None = None) -> np.ndarray:
        """(seeds, T) of ``column``, T the episodes every seed completed (or ``length`` if less)."""
        series = self.per_seed(column)
        t = min(len(s) for s in series)
        if length is not None:
            t = min(t, length)
        return np.stack([s[:t] for s in series])

    @property
    def num_episodes(self) -> int:
        """Episodes completed by every seed."""
        return int(self.episodes.groupby("seed")["episode"].count().min())

    def steps(self) -> pd.DataFrame | None:
        path = RunDir(self.root).steps
        return pd.read_parquet(path) if path.exists() else None


@dataclass
class ApproxData:
    """An approximator's outputs: per-batch training loss and per-sample test errors [m]."""

    model: str
    loss: pd.DataFrame | None
    errors: np.ndarray | None
    info: dict


@dataclass
class StudyData:
    root: Path
    meta: dict
    runs: dict[tuple[str, str], RunData]
    approx: dict[str, ApproxData]
    problems: list[str] = field(default_factory=list)

    def get(self, task: str, variant: str) -> RunData | None:
        return self.runs.get((task, variant))

    @property
    def tasks(self) -> list[str]:
        present = {t for t, _ in self.runs}
        return [t for t in TASKS if t in present] + sorted(present - set(TASKS))

    def has(self, variant: str) -> bool:
        return any(v == variant for _, v in self.runs)


def _read_table(path: Path) -> pd.DataFrame | None:
    if path.suffix == ".csv":
        return pd.read_csv(path) if path.exists() else None
    return pd.read_parquet(path) if path.exists() else None


def load_approx(study_dir: Path) -> dict[str, ApproxData]:
    """``approx/<model>/``: ``loss.parquet`` or ``loss.csv`` (batch, loss[, seed]) and
    ``errors.parquet`` (column ``error_m`` or ``error`` [m]), with ``fit.json`` / ``eval.json``."""
    out: dict[str, ApproxData] = {}
    root = Path(study_dir) / "approx"
    if not root.is_dir():
        return out
    for folder in sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: (p.name != "mlp", p.name)):
        loss = _read_table(folder / "loss.parquet")
        if loss is None:
            loss = _read_table(folder / "loss.csv")
        errors = None
        frame = _read_table(folder / "errors.parquet")
        if frame is not None:
            column = "error_m" if "error_m" in frame.columns else "error" if "error" in frame.columns else None
            if column is not None:
                errors = frame[column].to_numpy(dtype=np.float64)
        info = {}
        for name in ("fit.json", "eval.json"):
            if (folder / name).exists():
                try:
                    info.update(json.loads((folder / name).read_text()))
                except json.JSONDecodeError:
                    pass
        if loss is not None and not {"loss"} <= set(loss.columns):
            loss = None
        if loss is not None or errors is not None:
            out[folder.name] = ApproxData(folder.name, loss, errors, info)
    return out


def load_study(study_dir: Path) -> StudyData:
    """Read a study directory; raise :class:`StudyError` when it holds no study."""
    root = Path(study_dir)
    marker = root / "study.json"
    if not marker.is_file():
        raise StudyError(f"{str(root)!r} holds no study (no study.json)")
    try:
        meta = json.loads(marker.read_text())
    except json.JSONDecodeError as exc:
        raise StudyError(f"{str(marker)!r} does not parse: {exc}") from None
    entries = meta.get("runs")
    if not isinstance(entries, list):
        raise StudyError(f"{str(marker)!r} lists no runs")
    runs: dict[tuple[str, str], RunData] = {}
    problems: list[str] = []
    for entry in entries:
        name, task, variant = entry.get("name"), entry.get("task"), entry.get("variant")
        run = RunDir(root / "runs" / str(name))
        if not run.episodes.exists():
            problems.append(f"run {name!r} has no episodes yet (not started)")
            continue
        episodes = pd.read_parquet(run.episodes)
        if episodes.empty:
            problems.append(f"run {name!r} has no completed episodes yet")
            continue
        config = run.read_config() if run.config.exists() else {}
        status = run.status()
        if status != "finished":
            problems.append(f"run {name!r} is {status or 'not started'}: its unfinished curves are cut "
                            "to the episodes every seed completed")
        evals = pd.read_parquet(run.evals) if run.evals.exists() else None
        if evals is not None and evals.empty:
            evals = None
        runs[(task, variant)] = RunData(str(name), task, variant, run.root, config, status, episodes, evals)
    if not runs:
        raise StudyError(f"{str(root)!r} holds a study but no run has completed an episode yet")
    return StudyData(root, meta, runs, load_approx(root), problems)


# --------------------------------------------------------------------------------------------
# Measures per seed
# --------------------------------------------------------------------------------------------


def early_late_episodes(num_episodes: int) -> int:
    """Episodes of the first/last comparisons: 500, or a third of a shorter run (at least 1)."""
    return max(1, min(EARLY_LATE, num_episodes // 3))


def final_success(run: RunData) -> np.ndarray:
    """Final success rate (mean over the last 10% of episodes) of every seed."""
    return np.array([metrics.final_success_rate(s) for s in run.per_seed("is_success")])


def mean_success(run: RunData) -> np.ndarray:
    """Mean success over all of training (the area under the success curve) of every seed."""
    return np.array([s.mean() for s in run.per_seed("is_success")])


def early_success(run: RunData, n: int) -> np.ndarray:
    return np.array([s[:n].mean() for s in run.per_seed("is_success")])


def convergence(run: RunData) -> np.ndarray:
    """Convergence episode of every seed (NaN where it never succeeded)."""
    out = [metrics.convergence_episode(s) for s in run.per_seed("is_success")]
    return np.array([np.nan if c is None else float(c) for c in out])


def converged_count(run: RunData, conv: np.ndarray) -> str:
    """'k / n': seeds whose convergence episode lies before the last 10% of their run (a later one
    means the run ended while the success rate was still rising)."""
    cutoff = run.num_episodes - max(1, int(round(0.1 * run.num_episodes)))
    return f"{int((np.isfinite(conv) & (conv < cutoff)).sum())} / {len(conv)}"


def final_eval_success(run: RunData) -> np.ndarray:
    """Success of each seed's deterministic policy at its last evaluation."""
    if run.evals is None:
        return np.array([])
    last = run.evals.sort_values("episode").groupby("seed").tail(1)
    return last["eval_success"].to_numpy(dtype=np.float64)


def step_weighted(run: RunData, column: str, part: str, n: int) -> np.ndarray:
    """Per seed: the per-step mean of a per-episode ``column`` (weighted by episode length) over
    the first ``n`` episodes ('early'), the last ``n`` ('late') or all of them ('all')."""
    out = []
    for values, lengths in zip(run.per_seed(column), run.per_seed("length")):
        sl = slice(0, n) if part == "early" else slice(-n, None) if part == "late" else slice(None)
        v, w = values[sl], lengths[sl]
        ok = np.isfinite(v)
        out.append(float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() and w[ok].sum() > 0 else np.nan)
    return np.array(out)


def truncated_fraction(run: RunData, n: int) -> np.ndarray:
    """Per seed: fraction of the last ``n`` episodes that ended at the time limit without success."""
    from conseq.envs import MAX_EPISODE_STEPS

    return np.array([((length[-n:] >= MAX_EPISODE_STEPS) & (succ[-n:] < 0.5)).mean()
                     for length, succ in zip(run.per_seed("length"), run.per_seed("is_success"))])


def _thin(t: int, max_points: int = MAX_POINTS) -> np.ndarray:
    return np.unique(np.linspace(0, t - 1, min(t, max_points)).round().astype(int))


def success_curve(run: RunData, length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Episode axis (1-based) and (seeds, T) rolling success rates (window 100), thinned."""
    m = run.matrix("is_success", length)
    curves = np.stack([metrics.rolling_success_rate(s) for s in m])
    idx = _thin(curves.shape[1])
    return idx + 1, curves[:, idx]


def rolling_curve(run: RunData, column: str, window: int = metrics.SUCCESS_WINDOW) -> tuple[np.ndarray, np.ndarray]:
    m = run.matrix(column)
    curves = S.rolling_mean(np.nan_to_num(m), window)
    idx = _thin(curves.shape[1])
    return idx + 1, curves[:, idx]


def eval_curves(run: RunData) -> tuple[np.ndarray, np.ndarray] | None:
    """Evaluation episodes and (seeds, E) deterministic success at the evaluations all seeds share."""
    if run.evals is None:
        return None
    table = run.evals.pivot_table(index="seed", columns="episode", values="eval_success", aggfunc="mean")
    table = table.dropna(axis=1)
    if table.shape[1] == 0:
        return None
    return table.columns.to_numpy(dtype=np.float64), table.to_numpy(dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


@dataclass
class Table:
    key: str
    title: str
    caption: str
    header: list[str]
    rows: list[list[str]]

    def markdown(self) -> str:
        def cell(x: str) -> str:
            return str(x).replace("|", "\\|")

        lines = [f"**{self.title}.** {self.caption}", "",
                 "| " + " | ".join(cell(h) for h in self.header) + " |",
                 "|" + "|".join("---" for _ in self.header) + "|"]
        lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in self.rows]
        return "\n".join(lines)

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in self.header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in self.rows)
        return (f'<table id="{self.key}"><caption><b>{html.escape(self.title)}.</b> {html.escape(self.caption)}'
                f"</caption><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")


@dataclass
class Figure:
    key: str
    file: str
    title: str
    caption: str


def _pct(e: S.Estimate) -> str:
    return e.format(100.0, 1, " %")


def _eps(e: S.Estimate) -> str:
    return e.format(1.0, 0)


class _Builder:
    """Collects the tables, figures and summary rows of one report."""

    def __init__(self, study: StudyData, out: Path, reps: int, seed: int) -> None:
        self.study = study
        self.out = out
        self.fig_dir = out / "figures"
        self.reps = reps
        self.rng = np.random.default_rng(seed)
        self.tables: list[Table] = []
        self.figures: list[Figure] = []
        self.skipped: list[str] = []
        self.summary: list[dict] = []

    # ----- statistics helpers --------------------------------------------------------------
    def ci(self, values: np.ndarray) -> S.Estimate:
        return S.bootstrap_ci(values, reps=self.reps, rng=self.rng)

    def diff_ci(self, x: np.ndarray, y: np.ndarray) -> S.Estimate:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        x, y = x[np.isfinite(x)], y[np.isfinite(y)]
        if not len(x) or not len(y):
            return S.NAN_ESTIMATE
        return S.stratified_bootstrap_ci(lambda a, b: float(a.mean() - b.mean()), x, y, reps=self.reps, rng=self.rng)

    def band(self, curves: np.ndarray) -> S.Band:
        return S.bootstrap_curve(curves, reps=self.reps, rng=self.rng)

    def record(self, table: str, task: str, variant: str, metric: str, e: S.Estimate) -> S.Estimate:
        self.summary.append({"table": table, "task": task, "variant": variant, "metric": metric,
                             "value": e.value, "low": e.low, "high": e.high, "n": e.n})
        return e

    def figure(self, key: str, file: str, title: str, caption: str, panels: list[Panel], xlabel: str,
               ylabel: str, sharey: bool = True) -> None:
        curve_figure(self.fig_dir / file, title, panels, xlabel, ylabel, sharey=sharey)
        self.figures.append(Figure(key, file, title, caption))

    def skip(self, what: str, why: str) -> None:
        self.skipped.append(f"{what}: {why}")

    # ----- tables ---------------------------------------------------------------------------
    def table_runs(self) -> None:
        rows = []
        for (task, variant), run in self.study.runs.items():
            target = run.config.get("episodes", "?")
            rows.append([run.name, task, VARIANT_LABELS.get(variant, variant), run.status or "–",
                         ", ".join(str(s) for s in run.seeds), f"{run.num_episodes} / {target}",
                         str(int(run.episodes["env_steps"].max()))])
        self.tables.append(Table("runs", "Runs", "The population runs of this study (one agent per seed).",
                                 ["run", "task", "variant", "status", "seeds", "episodes (all seeds) / planned",
                                  "population steps"], rows))

    def table_4_1(self) -> None:
        tasks = [t for t in self.study.tasks if self.study.get(t, "sac")]
        if not tasks:
            self.skip("Table 4.1", "no SAC runs")
            return
        rows = {k: [k] for k in ("Success rate", "Episodes before convergence", "Seeds converged",
                                  "Evaluation success (deterministic policy)", "Episodes run")}
        for task in tasks:
            run = self.study.get(task, "sac")
            conv = convergence(run)
            rows["Success rate"].append(_pct(self.record("4.1", task, "sac", "success_rate", self.ci(final_success(run)))))
            rows["Episodes before convergence"].append(
                _eps(self.record("4.1", task, "sac", "convergence_episode", self.ci(conv))))
            rows["Seeds converged"].append(converged_count(run, conv))
            rows["Evaluation success (deterministic policy)"].append(
                _pct(self.record("4.1", task, "sac", "eval_success", self.ci(final_eval_success(run)))))
            rows["Episodes run"].append(str(run.num_episodes))
        self.tables.append(Table(
            "table-4-1", "Table 4.1",
            "Success rate (final: mean over the last 10% of episodes) and episodes before convergence of SAC on "
            "each task; mean over seeds with 95% bootstrap interval. 'Seeds converged' counts the seeds whose "
            "convergence episode lies before the last 10% of the run (a later one means the run ended while the "
            "success rate was still rising).",
            ["", *[TASK_LABELS.get(t, t) for t in tasks]], list(rows.values())))

    def table_4_2(self) -> None:
        rows = []
        for task in self.study.tasks:
            sac = self.study.get(task, "sac")
            for variant in MAIN_VARIANTS:
                run = self.study.get(task, variant)
                if run is None or (variant != "sac" and sac is None):
                    continue
                n = early_late_episodes(run.num_episodes)
                succ, conv = final_success(run), convergence(run)
                row = [TASK_LABELS.get(task, task), VARIANT_LABELS[variant],
                       _pct(self.record("4.2", task, variant, "success_rate", self.ci(succ))),
                       _eps(self.record("4.2", task, variant, "convergence_episode", self.ci(conv))),
                       converged_count(run, conv),
                       _pct(self.record("4.2", task, variant, f"early_success_first_{n}", self.ci(early_success(run, n)))),
                       _pct(self.record("4.2", task, variant, "eval_success", self.ci(final_eval_success(run))))]
                if variant == "sac":
                    row += ["–", "–", "–"]
                else:
                    ns = early_late_episodes(sac.num_episodes)
                    m = min(n, ns)
                    d_succ = self.record("4.2", task, variant, "success_rate_minus_sac", self.diff_ci(succ, final_success(sac)))
                    d_conv = self.record("4.2", task, variant, "convergence_minus_sac", self.diff_ci(conv, convergence(sac)))
                    d_early = self.record("4.2", task, variant, f"early_success_minus_sac_first_{m}",
                                          self.diff_ci(early_success(run, m), early_success(sac, m)))
                    row += [d_succ.format(100.0, 1, " pp"), _eps(d_conv), d_early.format(100.0, 1, " pp")]
                rows.append(row)
        if not any(r[1] != "SAC" for r in rows):
            self.skip("Table 4.2", "no def1/def2 runs beside SAC")
            return
        self.tables.append(Table(
            "table-4-2", "Table 4.2",
            "Consequential action selection (definitions 1 and 2 with the exact fk approximator, definition 1 with "
            "the learned one) against SAC: final success rate, episodes before convergence, success over the first "
            "episodes (the first 500, or a third of a shorter run), the deterministic policy's success at the last "
            "evaluation, and the differences to SAC (pp: percentage points). Mean over seeds [95% bootstrap interval]; "
            "seeds converged as in Table 4.1.",
            ["task", "variant", "success rate", "convergence (episodes)", "seeds converged", "early success",
             "evaluation success", "Δ success vs SAC", "Δ convergence vs SAC", "Δ early success vs SAC"], rows))

    def table_iqm(self) -> None:
        variants = [v for v in MAIN_VARIANTS[1:] + TARGET_VARIANTS[1:] if self.study.has(v)]
        if not variants:
            self.skip("IQM / probability of improvement", "no variant beside SAC")
            return
        rows = []
        for variant in ["sac", *variants]:
            tasks = [t for t in self.study.tasks if self.study.get(t, variant) and self.study.get(t, "sac")]
            groups = [(TASK_LABELS.get(t, t), [t]) for t in tasks]
            if len(tasks) > 1:
                groups.append(("all tasks", tasks))
            for label, group in groups:
                row = [VARIANT_LABELS[variant], label]
                for metric, fn in (("final_success", final_success), ("mean_success", mean_success)):
                    x = _stack_tasks([fn(self.study.get(t, variant)) for t in group])
                    y = _stack_tasks([fn(self.study.get(t, "sac")) for t in group])
                    task_key = label if len(group) > 1 else group[0]
                    iqm = self.record("iqm", task_key, variant, f"iqm_{metric}",
                                      S.iqm_ci(x, reps=self.reps, rng=self.rng))
                    row.append(_pct(iqm))
                    if variant == "sac":
                        row.append("–")
                    else:
                        poi = self.record("iqm", task_key, variant, f"p_improvement_{metric}",
                                          S.probability_of_improvement_ci(x, y, reps=self.reps, rng=self.rng))
                        row.append(poi.format(1.0, 2))
                rows.append(row)
        self.tables.append(Table(
            "table-iqm", "Interquartile mean and probability of improvement",
            "IQM over seeds (and over tasks in 'all tasks') of the final success rate and of the mean success over "
            "all of training (area under the success curve, which rewards learning early), with 95% stratified "
            "bootstrap intervals; P(X > SAC) is the probability that a run of the variant scores higher than a run "
            "of SAC on the same task (ties count one half; 0.5 = no difference), averaged over tasks (rliable's "
            "definitions).",
            ["variant", "task", "IQM final success", "P(X > SAC) final success", "IQM mean success",
             "P(X > SAC) mean success"], rows))

    def table_brownian(self) -> None:
        rows = []
        for task in self.study.tasks:
            for variant in (*MAIN_VARIANTS, *TARGET_VARIANTS[1:]):
                run = self.study.get(task, variant)
                if run is None:
                    continue
                n = early_late_episodes(run.num_episodes)
                early = self.record("brownian", task, variant, f"brownian_first_{n}",
                                    self.ci(step_weighted(run, "brownian_fraction", "early", n)))
                late = self.record("brownian", task, variant, f"brownian_last_{n}",
                                   self.ci(step_weighted(run, "brownian_fraction", "late", n)))
                change = self.record("brownian", task, variant, "brownian_late_minus_early", self.ci(
                    step_weighted(run, "brownian_fraction", "late", n) - step_weighted(run, "brownian_fraction", "early", n)))
                rows.append([TASK_LABELS.get(task, task), VARIANT_LABELS[variant], str(n), _pct(early), _pct(late),
                             change.format(100.0, 1, " pp")])
        self.tables.append(Table(
            "table-brownian", "Brownian fraction early vs late",
            f"Fraction of steps whose flange travel is below {metrics.BROWNIAN_STEP} m (Brownian steps) over the "
            "first and the last n episodes of training; mean over seeds [95% bootstrap interval].",
            ["task", "variant", "n (episodes)", "first n", "last n", "change"], rows))

    def table_selection(self) -> None:
        rows = []
        for task in self.study.tasks:
            for variant in SELECTION_VARIANTS:
                run = self.study.get(task, variant)
                if run is None or "mean_draws" not in run.episodes.columns:
                    continue
                n = early_late_episodes(run.num_episodes)
                cells = [TASK_LABELS.get(task, task), VARIANT_LABELS[variant]]
                for column, part, fmt in (("mean_draws", "all", "draws"), ("mean_draws", "early", "draws"),
                                          ("mean_draws", "late", "draws"), ("no_qualified_fraction", "all", "pct"),
                                          ("no_qualified_fraction", "late", "pct"),
                                          ("mean_prediction_error", "all", "m")):
                    e = self.record("selection", task, variant, f"{column}_{part}",
                                    self.ci(step_weighted(run, column, part, n)))
                    cells.append(e.format(1.0, 2) if fmt == "draws" else _pct(e) if fmt == "pct" else e.format(1.0, 4, " m"))
                rows.append(cells)
        if not rows:
            self.skip("Selection statistics", "no selection runs")
            return
        self.tables.append(Table(
            "table-selection", "Selection statistics",
            "Rejection sampling of consequential actions: mean number of policy draws per step (K = 10 at most), "
            "the fraction of steps where no draw qualified (the largest predicted move is taken then), over all "
            "training, the first and the last n episodes (n as in the Brownian table), and the approximator's mean "
            "error on the executed action [m]. Mean over seeds [95% bootstrap interval].",
            ["task", "variant", "draws (all)", "draws (first n)", "draws (last n)", "no draw qualified (all)",
             "no draw qualified (last n)", "prediction error"], rows))

    def table_target(self) -> None:
        rows = []
        for task in self.study.tasks:
            if not any(self.study.get(task, v) for v in TARGET_VARIANTS[1:]):
                continue
            for variant in TARGET_VARIANTS:
                run = self.study.get(task, variant)
                if run is None:
                    continue
                sac_cfg = run.config.get("sac", {})
                n = early_late_episodes(run.num_episodes)
                rows.append([
                    TASK_LABELS.get(task, task), VARIANT_LABELS[variant],
                    "bootstrap through the goal" if sac_cfg.get("bootstrap_at_goal", True) else "goal is terminal",
                    "automatic" if sac_cfg.get("auto_alpha", False) else f"fixed {sac_cfg.get('alpha', 0.2)}",
                    _pct(self.record("target", task, variant, "success_rate", self.ci(final_success(run)))),
                    _eps(self.record("target", task, variant, "convergence_episode", self.ci(convergence(run)))),
                    _pct(self.record("target", task, variant, "eval_success", self.ci(final_eval_success(run)))),
                    _pct(self.record("target", task, variant, f"truncated_last_{n}", self.ci(truncated_fraction(run, n)))),
                    self.record("target", task, variant, f"length_last_{n}",
                                self.ci(step_weighted_length(run, n))).format(1.0, 1),
                ])
        if not rows:
            self.skip("Target semantics", "no sac_terminal / sac_auto_alpha runs")
            return
        self.tables.append(Table(
            "table-target", "Target semantics",
            "SAC with the goal as a non-terminal state for the critic (the default, bootstrap_at_goal=True) against "
            "the textbook terminal target, with fixed and automatic entropy coefficient α (SPEC section 4): final "
            "success rate, convergence, evaluation success, and over the last n episodes the fraction ending at the "
            "time limit without success (hovering near the goal) and the mean episode length [steps].",
            ["task", "variant", "TD target at the goal", "α", "success rate", "convergence (episodes)",
             "evaluation success", "timed out (last n)", "episode length (last n)"], rows))

    def table_thesis(self) -> None:
        rows = []
        for (variant, task), (success, conv) in THESIS.items():
            run = self.study.get(task, variant)
            name = f"{VARIANT_LABELS[variant]}, {TASK_LABELS.get(task, task)}"
            if run is None:
                rows.append([f"{name}: success rate", f"{success:.0%}", "not run", "–"])
                rows.append([f"{name}: episodes before convergence", f"{conv}", "not run", "–"])
                continue
            s = self.ci(final_success(run))
            c = self.ci(convergence(run))
            self.record("thesis", task, variant, "success_rate", s)
            self.record("thesis", task, variant, "convergence_episode", c)
            rows.append([f"{name}: success rate", f"{success:.0%}", _pct(s) + f" (n={s.n})", _inside(success, s)])
            note = "" if run.num_episodes >= conv else f" (runs of {run.num_episodes} episodes)"
            rows.append([f"{name}: episodes before convergence", f"{conv}", _eps(c) + f" (n={c.n}){note}", _inside(conv, c)])
        for model, data in self.study.approx.items():
            if data.errors is None:
                continue
            e = self.ci(data.errors)
            self.record("thesis", "reach", model, "approx_mean_error_m", e)
            thesis = f"{THESIS_MLP_ERROR} m" if model == "mlp" else "–"
            rows.append([f"{model} approximator: mean prediction error", thesis,
                         e.format(1.0, 4, " m") + f" ({e.n} test samples)",
                         _inside(THESIS_MLP_ERROR, e) if model == "mlp" else "–"])
        if not any(m == "mlp" for m in self.study.approx):
            rows.append(["MLP approximator: mean prediction error", f"{THESIS_MLP_ERROR} m", "not run", "–"])
        self.tables.append(Table(
            "table-thesis", "This study next to the thesis",
            "The thesis's headline numbers (SPEC section 7; one run each) next to this study's (mean over seeds "
            "[95% bootstrap interval]; for the approximator the interval is over test samples). The last column "
            "says whether the thesis's value lies inside this study's interval.",
            ["quantity", "thesis", "this study", "thesis inside interval"], rows))

    def table_blocks(self) -> None:
        rows = []
        width = 0
        for task in self.study.tasks:
            run = self.study.get(task, "sac")
            if run is None:
                continue
            blocks = run.num_episodes // BLOCK
            if blocks == 0:
                continue
            m = run.matrix("is_success", blocks * BLOCK).reshape(len(run.seeds), blocks, BLOCK).mean(axis=2)
            cells = []
            for b in range(blocks):
                e = self.record("blocks", task, "sac", f"success_block_{b + 1}", self.ci(m[:, b]))
                cells.append(e.format(1.0, 2))
            ref = [f"{x:.2f}" for x in SB3_BLOCKS.get(task, [])]
            width = max(width, blocks, len(ref))
            rows.append([TASK_LABELS.get(task, task), "this study", *cells])
            rows.append([TASK_LABELS.get(task, task), "SB3 reference (1 seed)", *ref])
        if not rows:
            self.skip("Success per block", f"no SAC run reached {BLOCK} episodes")
            return
        rows = [r + [""] * (width + 2 - len(r)) for r in rows]
        self.tables.append(Table(
            "table-blocks", f"SAC success per block of {BLOCK} episodes",
            "Training success rate of SAC in consecutive blocks of episodes, this study (mean over seeds [95% "
            "bootstrap interval]) next to the Stable-Baselines3 reference measured for SPEC section 7 (one seed).",
            ["task", "source", *[f"{b * BLOCK + 1}-{(b + 1) * BLOCK}" for b in range(width)]], rows))

    # ----- figures --------------------------------------------------------------------------
    def fig_4_1(self) -> None:
        task = "reach" if self.study.get("reach", "sac") else next(
            (t for t in self.study.tasks if self.study.get(t, "sac")), None)
        run = self.study.get(task, "sac") if task else None
        steps = run.steps() if run else None
        if steps is None or steps.empty:
            self.skip("Figure 4.1", "no SAC run with a step log")
            return
        steps = steps.sort_values(["seed", "episode", "step"], kind="stable")
        per_seed = {int(s): g["step_distance"].to_numpy(dtype=np.float64) for s, g in steps.groupby("seed")}
        seeds = sorted(per_seed)
        t = min(len(v) for v in per_seed.values())
        rolled = np.stack([S.rolling_mean(per_seed[s][:t], STEP_WINDOW) for s in seeds])
        idx = _thin(t)
        band = self.band(rolled[:, idx])
        raw = per_seed[seeds[0]][:t]
        pidx = _thin(t, 40_000)
        # Convergence episode of each seed -> that seed's step count when the episode began.
        starts = []
        for seed, conv, lengths in zip(run.seeds, convergence(run), run.per_seed("length")):
            starts.append(np.nan if not np.isfinite(conv) else float(np.concatenate([[0], np.cumsum(lengths)])[int(conv)]))
        c = self.ci(np.array(starts))
        markers = []
        if c.defined:
            markers.append(Marker(c.value, f"convergence (mean over seeds): step {c.value:.0f}", "red", ":", c.low, c.high))
        panel = Panel(f"SAC on {TASK_LABELS.get(task, task)}",
                      [Curve(f"rolling mean over {STEP_WINDOW} steps, mean over seeds", idx + 1, band, "#1f77b4")],
                      markers, points=(pidx + 1, raw[pidx], f"single steps of seed {seeds[0]}"),
                      hlines=[(metrics.BROWNIAN_STEP, f"Brownian threshold {metrics.BROWNIAN_STEP} m")],
                      ylim=(0, float(np.quantile(raw, 0.995)) * 1.05 or None))
        self.figure("fig-4-1", "fig_4_1_step_distance.png", "Figure 4.1: step distance per step",
                    f"Euclidean distance between consecutive flange positions at every training step of SAC on "
                    f"{task}; rolling mean over {STEP_WINDOW} steps, mean over {band.n} seeds with 95% bootstrap band; "
                    "grey: the single steps of one seed; red dotted line: convergence (shaded: its 95% interval over "
                    "seeds).", [panel], "training step of one agent", "step distance [m]")

    def fig_4_2(self) -> None:
        from scipy.stats import gaussian_kde

        panels = []
        for variant in ("sac", "def1_fk"):
            task = "reach"
            run = self.study.get(task, variant)
            steps = run.steps() if run else None
            if steps is None or steps.empty:
                continue
            n = early_late_episodes(run.num_episodes)
            groups = {}
            for seed, g in steps.groupby("seed"):
                last_episode = run.num_episodes
                groups[int(seed)] = (g.loc[g["episode"] < n, "step_distance"].to_numpy(np.float64),
                                     g.loc[(g["episode"] >= last_episode - n) & (g["episode"] < last_episode),
                                           "step_distance"].to_numpy(np.float64))
            top = max(float(np.quantile(np.concatenate([a for pair in groups.values() for a in pair if len(a)]), 0.995)), 1e-3)
            grid = np.linspace(0.0, top * 1.05, 300)
            curves = []
            for part, label, color in ((0, f"first {n} episodes", "#1f77b4"), (1, f"last {n} episodes", "#2ca02c")):
                dens = []
                for seed in sorted(groups):
                    x = groups[seed][part]
                    if len(x) > 20_000:
                        x = self.rng.choice(x, 20_000, replace=False)
                    if len(x) < 2 or np.std(x) == 0:
                        continue
                    dens.append(gaussian_kde(x)(grid))
                if dens:
                    curves.append(Curve(label, grid, self.band(np.stack(dens)), color))
            if curves:
                panels.append(Panel(f"{VARIANT_LABELS[variant]} on {TASK_LABELS[task]}", curves,
                                    [Marker(metrics.BROWNIAN_STEP, f"Brownian threshold {metrics.BROWNIAN_STEP} m",
                                            "#555555", "--")], xlim=(0, grid[-1])))
        if not panels:
            self.skip("Figure 4.2", "no reach run with a step log")
            return
        self.figure("fig-4-2", "fig_4_2_step_distance_density.png",
                    "Figure 4.2: density of step distances, early vs late training",
                    "Kernel density of the distance the flange travels per step in the first and in the last n "
                    "episodes of training (n = 500, or a third of a shorter run), mean over seeds with 95% bootstrap "
                    "band; dashed: the Brownian threshold.", panels, "step distance [m]", "density [1/m]")

    def fig_4_3(self) -> None:
        panels = []
        for model, data in self.study.approx.items():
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
            unit = "MSE of next xyz [m²]" if model == "mlp" else "MSE of normalised displacement" \
                if model == "learned" else "MSE loss"
            panels.append(Panel(f"{model} ({curves.shape[1]} batches)",
                                [Curve(f"rolling mean over {window} batches" + (f", mean over {len(smooth)} seeds" if len(smooth) > 1 else ""),
                                       x, self.band(smooth), "#1f77b4", show_n=False)],
                                points=points, yscale="log", ylabel=unit))
        if not panels:
            self.skip("Figure 4.3", "no approximator loss in approx/<model>/")
            return
        self.figure("fig-4-3", "fig_4_3_approx_loss.png", "Figure 4.3: approximator training loss",
                    "MSE training loss of the state approximators per batch (log scale); the mlp is the thesis's "
                    "network (loss on the raw next position), learned is this project's model (loss on the "
                    "normalised displacement, so the two scales differ).", panels, "training batch", "MSE loss",
                    sharey=False)

    def fig_4_4(self) -> None:
        from scipy.stats import gaussian_kde

        panels = []
        for model, data in self.study.approx.items():
            e = data.errors
            if e is None or len(e) < 2:
                continue
            top = max(float(np.quantile(e, 0.995)) * 1.1, 1e-6)
            grid = np.linspace(0.0, top, 400)
            curves = []
            if np.std(e) > 0:
                sample = e if len(e) <= 20_000 else self.rng.choice(e, 20_000, replace=False)
                curves.append(Curve("density", grid, S.Band(*(gaussian_kde(sample)(grid),) * 3, 1), "#1f77b4", show_n=False))
            mean = float(e.mean())
            markers = [Marker(mean, f"mean {mean:.4f} m", "red", ":")]
            if model == "mlp":
                markers.append(Marker(THESIS_MLP_ERROR, f"thesis MLP mean {THESIS_MLP_ERROR} m", "black", "-."))
            if metrics.BROWNIAN_STEP <= top:
                markers.append(Marker(metrics.BROWNIAN_STEP, f"Brownian threshold {metrics.BROWNIAN_STEP} m", "#555555", "--"))
            panels.append(Panel(f"{model} ({len(e)} test transitions)", curves, markers, xlim=(0, top)))
        if not panels:
            self.skip("Figure 4.4", "no approximator errors in approx/<model>/")
            return
        self.figure("fig-4-4", "fig_4_4_approx_error.png", "Figure 4.4: approximator prediction error",
                    "Kernel density of the Euclidean distance between the predicted and the actual next flange "
                    "position on held-out random-policy transitions; red dotted line: the mean.", panels,
                    "prediction error [m]", "density [1/m]", sharey=False)

    def _success_panels(self, variants: tuple[str, ...], difference: bool) -> list[Panel]:
        panels = []
        for task in self.study.tasks:
            sac = self.study.get(task, "sac")
            others = [v for v in variants if self.study.get(task, v)]
            if sac is None or not others:
                continue
            curves = []
            if difference:
                for v in others:
                    run = self.study.get(task, v)
                    t = min(run.num_episodes, sac.num_episodes)
                    x, a = success_curve(run, t)
                    _, b = success_curve(sac, t)
                    band = S.bootstrap_difference_curve(a, b, reps=self.reps, rng=self.rng)
                    curves.append(Curve(f"{VARIANT_LABELS[v]} − SAC", x, band, VARIANT_COLORS[v], VARIANT_STYLES.get(v, "-")))
                panels.append(Panel(TASK_LABELS.get(task, task), curves, zero_line=True))
            else:
                for v in ("sac", *others):
                    x, c = success_curve(self.study.get(task, v))
                    curves.append(Curve(VARIANT_LABELS[v], x, self.band(c), VARIANT_COLORS[v], VARIANT_STYLES.get(v, "-")))
                panels.append(Panel(TASK_LABELS.get(task, task), curves, ylim=(-0.02, 1.02)))
        return panels

    def fig_compare(self) -> None:
        window = metrics.SUCCESS_WINDOW
        specs = [("fig-4-6", "fig_4_6_def1_vs_sac.png", "Figure 4.6: SAC vs consequential action selection (definition 1)",
                  ("def1_fk", "def1_learned"), False),
                 ("fig-4-7", "fig_4_7_def1_minus_sac.png", "Figure 4.7: success rate difference, definition 1 − SAC",
                  ("def1_fk", "def1_learned"), True),
                 ("fig-D-1", "fig_D_1_def2_vs_sac.png", "Figure D.1: SAC vs consequential action selection (definition 2)",
                  ("def2_fk",), False),
                 ("fig-D-2", "fig_D_2_def2_minus_sac.png", "Figure D.2: success rate difference, definition 2 − SAC",
                  ("def2_fk",), True)]
        for key, file, title, variants, difference in specs:
            panels = self._success_panels(variants, difference)
            if not panels:
                self.skip(title.split(":")[0], f"no {' / '.join(variants)} run beside a SAC run")
                continue
            if difference:
                caption = (f"Difference of the rolling success rates (window {window} episodes) of consequential action "
                           "selection and SAC on each task; mean difference over seeds with a 95% bootstrap band (seeds "
                           "of the two variants resampled independently). Above zero: selection is better.")
                ylabel = "success rate difference"
            else:
                caption = (f"Rolling success rate (window {window} episodes) of SAC and of consequential action "
                           "selection on each task; mean over seeds with 95% bootstrap bands.")
                ylabel = f"success rate (rolling {window} episodes)"
            self.figure(key, file, title, caption, panels, "episode", ylabel)

    def fig_4_5(self) -> None:
        curves, markers = [], []
        for task in self.study.tasks:
            run = self.study.get(task, "sac")
            if run is None:
                continue
            x, c = success_curve(run)
            curves.append(Curve(TASK_LABELS.get(task, task), x, self.band(c), TASK_COLORS.get(task)))
            conv = self.ci(convergence(run))
            if conv.defined:
                markers.append(Marker(conv.value, f"convergence {TASK_LABELS.get(task, task)}: episode {conv.value:.0f}", TASK_COLORS.get(task, "k"), ":"))
        if not curves:
            self.skip("Figure 4.5", "no SAC runs")
            return
        self.figure("fig-4-5", "fig_4_5_sac_success.png", "Figure 4.5: success rate of SAC on the three tasks",
                    f"Rolling success rate (window {metrics.SUCCESS_WINDOW} episodes) of SAC on each task, mean over "
                    "seeds with 95% bootstrap bands; dotted lines: mean convergence episode.",
                    [Panel("SAC", curves, markers, ylim=(-0.02, 1.02))], "episode",
                    f"success rate (rolling {metrics.SUCCESS_WINDOW} episodes)")

    def fig_target(self) -> None:
        panels = []
        for task in self.study.tasks:
            variants = [v for v in TARGET_VARIANTS if self.study.get(task, v)]
            if len(variants) < 2:
                continue
            train_curves, eval_c = [], []
            for v in variants:
                run = self.study.get(task, v)
                x, c = success_curve(run)
                train_curves.append(Curve(VARIANT_LABELS[v], x, self.band(c), VARIANT_COLORS[v], VARIANT_STYLES.get(v, "-")))
                ev = eval_curves(run)
                if ev is not None:
                    eval_c.append(Curve(VARIANT_LABELS[v], ev[0], self.band(ev[1]), VARIANT_COLORS[v],
                                        VARIANT_STYLES.get(v, "-"), marker=_marker(v, ev[0])))
            panels.append(Panel(f"{TASK_LABELS.get(task, task)}: training episodes (rolling {metrics.SUCCESS_WINDOW})",
                                train_curves, ylim=(-0.02, 1.02)))
            if eval_c:
                panels.append(Panel(f"{TASK_LABELS.get(task, task)}: deterministic evaluation", eval_c, ylim=(-0.02, 1.02)))
        if not panels:
            self.skip("Target semantics figure", "no sac_terminal / sac_auto_alpha runs")
            return
        self.figure("fig-target", "fig_target_semantics.png",
                    "Target semantics: bootstrapping through the goal vs a terminal goal",
                    "Success rate of SAC with the default target (bootstrapping through the goal), with the goal as a "
                    "true terminal, and with automatic α; left: rolling training success, right: the deterministic "
                    "policy on the fixed evaluation episodes; mean over seeds with 95% bootstrap bands.",
                    panels, "episode", "success rate")

    def fig_brownian(self) -> None:
        panels = []
        for task in self.study.tasks:
            curves = []
            for v in MAIN_VARIANTS:
                run = self.study.get(task, v)
                if run is None:
                    continue
                x, c = rolling_curve(run, "brownian_fraction")
                curves.append(Curve(VARIANT_LABELS[v], x, self.band(c), VARIANT_COLORS[v], VARIANT_STYLES.get(v, "-")))
            if curves:
                panels.append(Panel(TASK_LABELS.get(task, task), curves, ylim=(-0.02, 1.02)))
        if not panels:
            self.skip("Brownian fraction figure", "no runs")
            return
        self.figure("fig-brownian", "fig_brownian_fraction.png", "Brownian fraction over training",
                    f"Fraction of steps per episode whose flange travel is below {metrics.BROWNIAN_STEP} m, rolling "
                    f"mean over {metrics.SUCCESS_WINDOW} episodes, mean over seeds with 95% bootstrap bands.",
                    panels, "episode", f"Brownian fraction (steps < {metrics.BROWNIAN_STEP} m)")

    def fig_eval(self) -> None:
        panels = []
        for task in self.study.tasks:
            curves = []
            for v in MAIN_VARIANTS:
                run = self.study.get(task, v)
                ev = eval_curves(run) if run else None
                if ev is not None:
                    curves.append(Curve(VARIANT_LABELS[v], ev[0], self.band(ev[1]), VARIANT_COLORS[v],
                                        VARIANT_STYLES.get(v, "-"), marker=_marker(v, ev[0])))
            if curves:
                panels.append(Panel(TASK_LABELS.get(task, task), curves, ylim=(-0.02, 1.02)))
        if not panels:
            self.skip("Evaluation figure", "no evaluations logged")
            return
        self.figure("fig-eval", "fig_eval_success.png", "Deterministic evaluation success over training",
                    "Success rate of each agent's deterministic policy (the mean action) on fixed evaluation episodes, "
                    "measured every few training episodes; mean over seeds with 95% bootstrap bands.",
                    panels, "training episode", "evaluation success rate")

    def fig_draws(self) -> None:
        panels = []
        for task in self.study.tasks:
            curves = []
            for v in SELECTION_VARIANTS:
                run = self.study.get(task, v)
                if run is None or "mean_draws" not in run.episodes.columns:
                    continue
                x, c = rolling_curve(run, "mean_draws")
                curves.append(Curve(VARIANT_LABELS[v], x, self.band(c), VARIANT_COLORS[v], VARIANT_STYLES.get(v, "-")))
            if curves:
                panels.append(Panel(TASK_LABELS.get(task, task), curves))
        if not panels:
            self.skip("Selection draws figure", "no selection runs")
            return
        self.figure("fig-draws", "fig_selection_draws.png", "Policy draws per step under consequential selection",
                    f"Mean number of policy draws per step needed to find a consequential action (at most K), rolling "
                    f"mean over {metrics.SUCCESS_WINDOW} episodes, mean over seeds with 95% bootstrap bands.",
                    panels, "episode", "draws per step")


def step_weighted_length(run: RunData, n: int) -> np.ndarray:
    return np.array([length[-n:].mean() for length in run.per_seed("length")])


def _marker(variant: str, x: np.ndarray) -> str | None:
    """Point markers on curves with few points (evaluations), so overlapping ones stay visible."""
    return VARIANT_MARKERS.get(variant) if len(x) <= 60 else None


def _stack_tasks(columns: list[np.ndarray]) -> np.ndarray:
    """(runs x tasks) from per-task score vectors (cut to the fewest runs so rows align)."""
    k = min(len(c) for c in columns)
    return np.stack([c[:k] for c in columns], axis=1)


def _inside(value: float, e: S.Estimate) -> str:
    if not e.defined:
        return "–"
    if e.n < 2:
        return "n/a (one run)"
    return "yes" if e.low <= value <= e.high else ("no (study higher)" if e.low > value else "no (study lower)")


# --------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------

_CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; max-width: 1200px; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 1em 0 2em; font-size: 0.92em; }
caption { caption-side: top; text-align: left; padding-bottom: 0.4em; max-width: 1100px; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; }
th { background: #f2f2f2; }
figure { margin: 1.5em 0 2.5em; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.92em; color: #333; max-width: 1100px; }
code { background: #f5f5f5; padding: 0 0.2em; }
"""


def _study_summary(study: StudyData) -> str:
    seeds = sorted({s for run in study.runs.values() for s in run.seeds})
    preset = study.meta.get("preset", {})
    name = preset.get("name") if isinstance(preset, dict) else None
    commits = sorted({str(r.config.get("git_commit")) for r in study.runs.values() if r.config.get("git_commit")})
    backend = sorted({str(r.config.get("backend", "?")) for r in study.runs.values()})
    parts = [f"Study directory: `{study.root}`" + (f" (preset `{name}`)" if name else "") + ".",
             f"{len(study.runs)} runs over tasks {', '.join(study.tasks)}; seeds {', '.join(map(str, seeds))} "
             f"({len(seeds)} per run at most); backend {', '.join(backend)}."]
    if commits:
        parts.append("Code commit(s) of the runs: " + ", ".join(f"`{c[:12]}`" for c in commits) + ".")
    return " ".join(parts)


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def build_report(study_dir: Path, out_dir: Path | None = None, reps: int = S.DEFAULT_REPS,
                 seed: int = S.DEFAULT_SEED) -> Path:
    """Write the report of the study in ``study_dir`` (to ``study_dir/report`` unless ``out_dir``);
    returns the path of ``report.md``. Raises :class:`StudyError` when there is no study."""
    study = load_study(Path(study_dir))
    out = Path(out_dir) if out_dir is not None else Path(study_dir) / "report"
    (out / "figures").mkdir(parents=True, exist_ok=True)
    b = _Builder(study, out, reps, seed)
    for step in (b.table_runs, b.table_4_1, b.table_4_2, b.table_iqm, b.table_brownian, b.table_selection,
                 b.table_target, b.table_thesis, b.table_blocks,
                 b.fig_4_1, b.fig_4_2, b.fig_4_3, b.fig_4_4, b.fig_4_5, b.fig_compare, b.fig_target,
                 b.fig_brownian, b.fig_eval, b.fig_draws):
        step()
    created = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    intro = (_study_summary(study) + " Every number is over seeds (one agent per seed): the mean with a 95% "
             f"percentile-bootstrap interval ({reps} resamples) in brackets; success rate = the final success rate, "
             "the mean success over the last 10% of a seed's episodes; convergence = the first episode from which "
             f"the rolling success rate (window {metrics.SUCCESS_WINDOW}) stays at or above 95% of the final rate "
             "(seeds with a final rate of 0 have none and are left out of its mean). See docs/report.md.")
    notes = [*study.problems, *[f"not produced — {s}" for s in b.skipped]]
    tables = {t.key: t for t in b.tables}
    order = ["table-thesis", "table-4-1", "table-4-2", "table-iqm", "table-blocks", "table-target",
             "table-brownian", "table-selection", "runs"]
    ordered = [tables[k] for k in order if k in tables]

    md = [f"# Study report: {study.root.name}", "", f"Generated {created}.", "", intro, ""]
    if notes:
        md += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    md += ["## Tables", ""]
    for t in ordered:
        md += [t.markdown(), ""]
    md += ["## Figures", ""]
    for f in b.figures:
        md += [f"### {f.title}", "", f"![{f.title}](figures/{f.file})", "", f.caption, ""]
    _write_text(out / "report.md", "\n".join(md))

    page = io.StringIO()
    page.write(f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Study report: "
               f"{html.escape(study.root.name)}</title><style>{_CSS}</style></head><body>")
    page.write(f"<h1>Study report: {html.escape(study.root.name)}</h1><p>Generated {created}.</p>"
               f"<p>{html.escape(intro)}</p>")
    if notes:
        page.write("<h2>Notes</h2><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>")
    page.write("<h2>Tables</h2>" + "".join(t.html() for t in ordered))
    page.write("<h2>Figures</h2>")
    for f in b.figures:
        page.write(f'<figure id="{f.key}"><h3>{html.escape(f.title)}</h3><img src="figures/{f.file}" '
                   f'alt="{html.escape(f.title)}"><figcaption>{html.escape(f.caption)}</figcaption></figure>')
    page.write("</body></html>\n")
    _write_text(out / "index.html", page.getvalue())

    summary = pd.DataFrame(b.summary, columns=["table", "task", "variant", "metric", "value", "low", "high", "n"])
    atomic_write(out / "summary.csv", lambda tmp: summary.to_csv(tmp, index=False))
    return out / "report.md"


def report_contents(report_md: Path) -> dict[str, list[str]]:
    """The tables (titles) and figure files a written report holds (for tests and tools)."""
    text = Path(report_md).read_text(encoding="utf-8")
    tables = [line.split("**")[1].rstrip(".") for line in text.splitlines() if line.startswith("**")]
    figures = [line.split("(figures/")[1].rstrip(")") for line in text.splitlines() if "](figures/" in line]
    return {"tables": tables, "figures": figures}


__all__ = ["StudyError", "build_report", "load_study", "report_contents"]
