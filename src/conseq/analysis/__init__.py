"""Turning run logs into the thesis's measures, figures and tables."""

from conseq.analysis.metrics import (
    brownian_fraction,
    convergence_episode,
    final_success_rate,
    rolling_success_rate,
)

__all__ = ["brownian_fraction", "convergence_episode", "final_success_rate", "rolling_success_rate"]
