"""The approximator study's figures: training loss (Figure 4.3) and error density (Figure 4.4).

Drawn with matplotlib's Agg backend (imported on first use) and written as PNG files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def save_loss_figure(losses: np.ndarray, path: Path, title: str, ylabel: str) -> Path:
    """Per-batch training loss, log scale, with a rolling mean (Figure 4.3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    batches = np.arange(1, len(losses) + 1)
    ax.plot(batches, losses, color="tab:blue", lw=0.8, alpha=0.45, label="per batch")
    window = max(1, len(losses) // 50)
    if window > 1:
        smooth = np.convolve(losses, np.ones(window) / window, mode="valid")
        ax.plot(batches[window - 1 :], smooth, color="tab:blue", lw=2, label=f"rolling mean ({window})")
    ax.set_yscale("log")
    ax.set_xlabel("training batch")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def density(values: np.ndarray, grid: np.ndarray, max_points: int = 20_000) -> np.ndarray:
    """Gaussian kernel density of ``values`` on ``grid`` (Scott's bandwidth)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) > max_points:
        values = values[np.linspace(0, len(values) - 1, max_points).astype(int)]
    bandwidth = max(1.06 * values.std() * len(values) ** -0.2, 1e-12)
    z = (grid[:, None] - values[None, :]) / bandwidth
    return np.exp(-0.5 * z * z).sum(axis=1) / (len(values) * bandwidth * np.sqrt(2 * np.pi))


def save_error_figure(errors_m: np.ndarray, path: Path, title: str) -> Path:
    """Density of the Euclidean prediction error [mm] with a red dotted mean line (Figure 4.4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mm = np.asarray(errors_m) * 1000.0
    top = float(np.percentile(mm, 99.5)) * 1.1 or 1.0
    grid = np.linspace(0.0, top, 400)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    ax.fill_between(grid, density(mm, grid), color="tab:blue", alpha=0.3)
    ax.plot(grid, density(mm, grid), color="tab:blue", lw=1.5)
    mean, median, p95 = mm.mean(), np.median(mm), np.percentile(mm, 95)
    ax.axvline(mean, color="red", ls=":", lw=2, label=f"mean {mean:.3g} mm")
    ax.axvline(median, color="gray", ls="--", lw=1, label=f"median {median:.3g} mm")
    ax.axvline(p95, color="gray", ls="-.", lw=1, label=f"95th pct {p95:.3g} mm")
    ax.set_xlim(0, top)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("Euclidean error of the predicted next flange position [mm]")
    ax.set_ylabel("density [1/mm]")
    ax.set_title(title)
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
