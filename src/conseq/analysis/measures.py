"""Measures of a run per seed (success rates, convergence, step-weighted means) and its curves
(rolling success, evaluation success), the numbers the report's tables and figures bootstrap over seeds."""

from __future__ import annotations

import numpy as np

from conseq.analysis import metrics
from conseq.analysis import stats as S
from conseq.analysis.studydata import RunData

#: Episodes of the "first vs last" comparisons (the thesis's 500, fewer in shorter runs).
EARLY_LATE = 500
#: Most points a curve is drawn (and bootstrapped) at.
MAX_POINTS = 1200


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
    """Mean success over the first ``n`` episodes of every seed."""
    return np.array([s[:n].mean() for s in run.per_seed("is_success")])


def convergence(run: RunData) -> np.ndarray:
    """Convergence episode of every seed (NaN where it never succeeded)."""
    out = [metrics.convergence_episode(s) for s in run.per_seed("is_success")]
    return np.array([np.nan if c is None else float(c) for c in out])


def converged_count(run: RunData, conv: np.ndarray) -> str:
    """'k / n': seeds whose convergence episode lies before the last 10% of their run (a later one
    means the run ended while the success rate was still rising)."""
    cutoff = run.num_episodes - max(1, round(0.1 * run.num_episodes))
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
    from conseq.env.tasks import MAX_EPISODE_STEPS

    return np.array(
        [
            ((length[-n:] >= MAX_EPISODE_STEPS) & (succ[-n:] < 0.5)).mean()
            for length, succ in zip(run.per_seed("length"), run.per_seed("is_success"))
        ]
    )


def thin(t: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """At most ``max_points`` evenly spread indices of ``range(t)``, first and last included."""
    return np.unique(np.linspace(0, t - 1, min(t, max_points)).round().astype(int))


def success_curve(run: RunData, length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Episode axis (1-based) and (seeds, T) rolling success rates (window 100), thinned."""
    m = run.matrix("is_success", length)
    curves = np.stack([metrics.rolling_success_rate(s) for s in m])
    idx = thin(curves.shape[1])
    return idx + 1, curves[:, idx]


def rolling_curve(
    run: RunData, column: str, window: int = metrics.SUCCESS_WINDOW
) -> tuple[np.ndarray, np.ndarray]:
    m = run.matrix(column)
    curves = S.rolling_mean(np.nan_to_num(m), window)
    idx = thin(curves.shape[1])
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


def step_weighted_length(run: RunData, n: int) -> np.ndarray:
    """Per seed: the mean episode length [steps] over the last ``n`` episodes."""
    return np.array([length[-n:].mean() for length in run.per_seed("length")])
