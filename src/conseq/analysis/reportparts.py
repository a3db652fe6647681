"""What the report's tables and figures are made of: the report's names for tasks and variants, the
:class:`Table` and :class:`Figure` entries, and :class:`ReportParts`, which collects them with the
summary rows and gives each bootstrap interval a generator keyed by its data."""

from __future__ import annotations

import html
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from conseq.analysis import stats as S
from conseq.analysis.plots import Panel, curve_figure
from conseq.analysis.studydata import StudyData
from conseq.run import variants as V

TASK_LABELS = {"reach": "task 1: reach", "via_point": "task 2: via point", "velocity": "task 3: velocity"}


def variant_label(variant: str) -> str:
    """The variant's name as the report writes it (its registry record's label)."""
    return V.display(variant).label


def selection_variants() -> tuple[str, ...]:
    """Variants that compare consequential action selection with SAC (Table 4.2, Figures 4.6/4.7, D.1/D.2)."""
    return V.in_group("selection")


def main_variants() -> tuple[str, ...]:
    """SAC, then the selection variants."""
    return (*V.in_group("baseline"), *selection_variants())


def target_variants() -> tuple[str, ...]:
    """SAC, then the variants that change its TD target at the goal or its alpha."""
    return (*V.in_group("baseline"), *V.in_group("target"))


@dataclass
class Table:
    """One table of the report, written as Markdown or HTML."""

    key: str
    title: str
    caption: str
    header: list[str]
    rows: list[list[str]]

    def markdown(self) -> str:
        def cell(x: str) -> str:
            return str(x).replace("|", "\\|")

        lines = [
            f"**{self.title}.** {self.caption}",
            "",
            "| " + " | ".join(cell(h) for h in self.header) + " |",
            "|" + "|".join("---" for _ in self.header) + "|",
        ]
        lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in self.rows]
        return "\n".join(lines)

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in self.header)
        body = "".join(
            "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in self.rows
        )
        return (
            f'<table id="{self.key}"><caption><b>{html.escape(self.title)}.</b> {html.escape(self.caption)}'
            f"</caption><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
        )


@dataclass
class Figure:
    """One figure of the report: its PNG under ``figures/`` and its caption."""

    key: str
    file: str
    title: str
    caption: str


def data_rng(seed: int, *data: np.ndarray) -> np.random.Generator:
    """A generator that depends only on ``seed`` and on ``data`` (its values and shapes): the same
    values get the same bootstrap interval wherever they are shown."""
    key = 0
    for a in data:
        a = np.ascontiguousarray(a, dtype=np.float64)
        key = zlib.crc32(a.tobytes(), zlib.crc32(str(a.shape).encode(), key))
    return np.random.default_rng([seed, key])


class ReportParts:
    """Collects the tables, figures and summary rows of one report (figures are drawn into
    ``out/figures``).

    Every interval is bootstrapped with a generator seeded by ``seed`` and by the data it
    resamples (:meth:`rng_for`), so a quantity that appears in two tables gets the same interval
    in both, and adding or reordering tables changes no other interval."""

    def __init__(
        self,
        study: StudyData,
        out: Path,
        reps: int,
        seed: int,
        fresh_episodes: int = 0,
        physics_episodes: int = 0,
        peers_dir: Path | None = None,
    ) -> None:
        self.study = study
        #: The head-to-head's results (benchmarks/peers.py), or None: no such table.
        self.peers_dir = peers_dir
        #: Fresh episodes per agent of the fresh-episode table (0: no such table).
        self.fresh_episodes = fresh_episodes
        #: Fresh episodes per agent of the physics table (0: no such table).
        self.physics_episodes = physics_episodes
        self.fig_dir = out / "figures"
        self.reps = reps
        self.seed = seed
        self.tables: list[Table] = []
        self.figures: list[Figure] = []
        self.skipped: list[str] = []
        self.summary: list[dict] = []

    # ----- statistics helpers --------------------------------------------------------------
    def rng_for(self, *data: np.ndarray) -> np.random.Generator:
        """A generator that depends only on the report's seed and on ``data`` (:func:`data_rng`)."""
        return data_rng(self.seed, *data)

    def ci(self, values: np.ndarray) -> S.Estimate:
        return S.bootstrap_ci(values, reps=self.reps, rng=self.rng_for(values))

    def diff_ci(self, x: np.ndarray, y: np.ndarray) -> S.Estimate:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        x, y = x[np.isfinite(x)], y[np.isfinite(y)]
        if not len(x) or not len(y):
            return S.NAN_ESTIMATE

        def mean_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return a.mean(axis=(1, 2)) - b.mean(axis=(1, 2))

        return S.stratified_bootstrap_ci(mean_difference, x, y, reps=self.reps, rng=self.rng_for(x, y))

    def band(self, curves: np.ndarray) -> S.Band:
        return S.bootstrap_curve(curves, reps=self.reps, rng=self.rng_for(curves))

    def record(self, table: str, task: str, variant: str, metric: str, e: S.Estimate) -> S.Estimate:
        self.summary.append(
            {
                "table": table,
                "task": task,
                "variant": variant,
                "metric": metric,
                "value": e.value,
                "low": e.low,
                "high": e.high,
                "n": e.n,
            }
        )
        return e

    def figure(
        self,
        key: str,
        file: str,
        title: str,
        caption: str,
        panels: list[Panel],
        xlabel: str,
        ylabel: str,
        sharey: bool = True,
    ) -> None:
        curve_figure(self.fig_dir / file, title, panels, xlabel, ylabel, sharey=sharey)
        self.figures.append(Figure(key, file, title, caption))

    def skip(self, what: str, why: str) -> None:
        self.skipped.append(f"{what}: {why}")
