"""The measures of SPEC section 6 on plain arrays: success rate, convergence, Brownian motion."""

from __future__ import annotations

import numpy as np

#: Rolling window [episodes] of the training success rate.
SUCCESS_WINDOW = 100
#: Step distance [m] below which a step is Brownian (defined with the robot).
from conseq.env.robot import BROWNIAN_STEP  # noqa: E402


def rolling_success_rate(is_success: np.ndarray, window: int = SUCCESS_WINDOW) -> np.ndarray:
    """Trailing mean of per-episode success over ``window`` episodes (fewer at the start)."""
    x = np.asarray(is_success, dtype=np.float64)
    if x.size == 0:
        return x
    csum = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(1, x.size + 1)
    start = np.maximum(idx - window, 0)
    return (csum[idx] - csum[start]) / (idx - start)


def final_success_rate(is_success: np.ndarray, fraction: float = 0.1) -> float:
    """Mean success over the last ``fraction`` of the episodes (at least one episode)."""
    x = np.asarray(is_success, dtype=np.float64)
    if x.size == 0:
        return float("nan")
    n = max(1, round(x.size * fraction))
    return float(x[-n:].mean())


def convergence_episode(
    is_success: np.ndarray, window: int = SUCCESS_WINDOW, level: float = 0.95
) -> int | None:
    """First episode from which the rolling success rate stays >= ``level`` x the final success
    rate until the end; None when the final success rate is 0 (nothing to converge to)."""
    final = final_success_rate(is_success)
    if not final > 0:
        return None
    below = np.flatnonzero(rolling_success_rate(is_success, window) < level * final)
    return 0 if below.size == 0 else int(below[-1] + 1)


def brownian_fraction(step_distance: np.ndarray, threshold: float = BROWNIAN_STEP) -> float:
    """Fraction of steps whose flange travel [m] is below ``threshold`` (Brownian steps)."""
    x = np.asarray(step_distance, dtype=np.float64)
    return float((x < threshold).mean()) if x.size else float("nan")
