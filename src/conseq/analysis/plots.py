"""PNG figures of the study (matplotlib, Agg backend): curves over seeds with 95% bootstrap bands.

Every figure is made by :func:`curve_figure` from :class:`Panel` objects (one axes each) holding
:class:`Curve` objects (a mean line with its band, see :class:`conseq.analysis.stats.Band`), plus
vertical marker lines, shaded spans and optional raw points. The report (``report.py``) turns the
study's logs into panels; this module only draws. Files are written atomically.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from conseq.analysis.stats import Band
from conseq.run import variants as V
from conseq.run.rundir import atomic_write

#: Colours of the tasks (the thesis's Figure 4.5: task 1 green, task 2 blue, task 3 red).
TASK_COLORS = {"reach": "#2ca02c", "via_point": "#1f77b4", "velocity": "#d62728"}
#: Figure width [inches] per panel and height; saved at :data:`DPI`.
PANEL_WIDTH, HEIGHT, DPI = 6.2, 4.6, 110
MIN_WIDTH = 8.0
#: Panels per row; more panels wrap onto further rows.
MAX_COLUMNS = 2


@dataclass
class Curve:
    """A mean line over ``x`` with its band (drawn when the band has more than one run)."""

    label: str
    x: np.ndarray
    band: Band
    color: str | None = None
    linestyle: str = "-"
    show_n: bool = True
    marker: str | None = None


@dataclass
class Marker:
    """A vertical line at ``x`` (and an optional shaded interval [low, high] around it)."""

    x: float
    label: str
    color: str = "black"
    linestyle: str = ":"
    low: float | None = None
    high: float | None = None


@dataclass
class Panel:
    """One axes: curves, vertical markers, optional raw points (x, y) drawn faintly behind."""

    title: str
    curves: list[Curve] = field(default_factory=list)
    markers: list[Marker] = field(default_factory=list)
    points: tuple[np.ndarray, np.ndarray, str] | None = None
    xscale: str = "linear"
    yscale: str = "linear"
    ylim: tuple[float, float] | None = None
    xlim: tuple[float, float] | None = None
    zero_line: bool = False
    note: str | None = None
    hlines: list[tuple[float, str]] = field(default_factory=list)
    ylabel: str | None = None
    integer_x: bool = True  # integer ticks where the x axis counts something (episodes, steps, batches)


def variant_curve(
    variant: str, x: np.ndarray, band: Band, label: str | None = None, markers: bool = False
) -> Curve:
    """A curve drawn in the variant's colour and line style (its registry record), labelled with its
    report label unless ``label`` is given; with ``markers``, its point marker where ``x`` has few points
    (evaluations), so that overlapping curves stay visible."""
    record = V.display(variant)
    marker = record.marker if markers and len(x) <= 60 else None
    return Curve(
        record.label if label is None else label, x, band, record.color, record.linestyle, marker=marker
    )


def curve_figure(
    path: Path,
    title: str,
    panels: list[Panel],
    xlabel: str,
    ylabel: str,
    sharey: bool = True,
    caption_note: str | None = None,
) -> Path:
    """Draw ``panels`` side by side (one row) under ``title`` and save a PNG at ``path``."""
    n = max(1, len(panels))
    ncols = min(n, MAX_COLUMNS)
    nrows = -(-n // ncols)
    width = max(MIN_WIDTH, PANEL_WIDTH * ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(width, HEIGHT * nrows), sharey=sharey, squeeze=False, layout="constrained"
    )
    flat = list(axes.ravel())
    for ax in flat[: ncols * nrows : ncols]:
        ax.set_ylabel(ylabel)
    for ax, panel in zip(flat, panels):
        _draw_panel(ax, panel)
        ax.set_xlabel(xlabel)
    for ax in flat[len(panels) :]:
        ax.axis("off")
    if sharey:
        for ax in flat:
            ax.tick_params(labelleft=True)
    fig.suptitle(title, fontsize=13)
    if caption_note:
        fig.text(0.5, -0.01, caption_note, ha="center", va="top", fontsize=9, color="#444444", wrap=True)
    path = Path(path)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI, bbox_inches="tight"))
    plt.close(fig)
    return path


def _draw_panel(ax, panel: Panel) -> None:
    if panel.points is not None:
        px, py, plabel = panel.points
        ax.plot(px, py, ".", ms=1.2, color="#9e9e9e", alpha=0.35, rasterized=True, label=plabel, zorder=1)
    for c in panel.curves:
        (line,) = ax.plot(
            c.x,
            c.band.mean,
            c.linestyle,
            color=c.color,
            lw=1.8,
            zorder=3,
            marker=c.marker,
            ms=5,
            label=f"{c.label} (n={c.band.n})" if c.show_n else c.label,
        )
        if c.band.n > 1:
            ax.fill_between(c.x, c.band.low, c.band.high, color=line.get_color(), alpha=0.22, lw=0, zorder=2)
    for m in panel.markers:
        if m.low is not None and m.high is not None and m.high > m.low:
            ax.axvspan(m.low, m.high, color=m.color, alpha=0.10, lw=0, zorder=0)
        ax.axvline(m.x, color=m.color, linestyle=m.linestyle, lw=1.6, label=m.label, zorder=4)
    if panel.zero_line:
        ax.axhline(0.0, color="black", lw=0.8, zorder=1)
    for y, label in panel.hlines:
        ax.axhline(y, color="#555555", linestyle="--", lw=1.0, label=label, zorder=1)
    if panel.ylabel:
        ax.set_ylabel(panel.ylabel)
    ax.set_xscale(panel.xscale)
    ax.set_yscale(panel.yscale)
    span = max((float(np.ptp(c.x)) for c in panel.curves if len(c.x)), default=0.0)
    if panel.integer_x and panel.xscale == "linear" and span >= 2:  # counts (episodes, steps), not metres
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, steps=[1, 2, 5, 10]))
    if panel.ylim is not None:
        ax.set_ylim(*panel.ylim)
    if panel.xlim is not None:
        ax.set_xlim(*panel.xlim)
    ax.set_title(panel.title, fontsize=11)
    ax.grid(True, alpha=0.3)
    if panel.note:
        ax.text(
            0.02,
            0.98,
            panel.note,
            transform=ax.transAxes,
            va="top",
            fontsize=8.5,
            color="#333333",
            bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8, "edgecolor": "#cccccc"},
        )
    handles, _labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize=8.5, loc="best", framealpha=0.85)


def message_figure(path: Path, title: str, message: str) -> Path:
    """A figure that says why there is nothing to draw (kept so the report's layout is stable)."""
    fig, ax = plt.subplots(figsize=(MIN_WIDTH, 3.0), layout="constrained")
    ax.axis("off")
    ax.text(0.5, 0.5, message, ha="center", va="center", fontsize=12, wrap=True)
    fig.suptitle(title, fontsize=13)
    atomic_write(Path(path), lambda tmp: fig.savefig(tmp, format="png", dpi=DPI))
    plt.close(fig)
    return Path(path)
