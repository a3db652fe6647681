"""How good an approximator is: per-sample errors and definition-1 agreement with ``fk``.

:func:`evaluate` predicts a test set's next flange positions and returns an :class:`Evaluation`:
the Euclidean error of every sample (Figure 4.4) and how often the model's definition-1 decision
(predicted displacement above :data:`DEF1_THRESHOLD`) equals the exact ``fk`` model's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from conseq.approx.base import Approximator, FKApproximator
from conseq.approx.data import Transitions
from conseq.env import robot

#: Definition 1 threshold [m] (eq 3.13): an action is non-Brownian if it moves the flange further.
DEF1_THRESHOLD = robot.BROWNIAN_STEP


@dataclass
class Evaluation:
    """Per-sample Euclidean errors [m] and definition-1 decisions on a test set."""

    errors: np.ndarray
    predicted_displacement: np.ndarray
    fk_displacement: np.ndarray
    threshold: float = DEF1_THRESHOLD
    predict_seconds: float = 0.0
    summary: dict[str, float] = field(init=False)

    def __post_init__(self) -> None:
        mine = self.predicted_displacement > self.threshold
        exact = self.fk_displacement > self.threshold
        self.summary = {
            "n": len(self.errors),
            "mean": float(np.mean(self.errors)),
            "median": float(np.median(self.errors)),
            "p95": float(np.percentile(self.errors, 95)),
            "max": float(np.max(self.errors)),
            "def1_agreement": float(np.mean(mine == exact)),
            "def1_rate_model": float(np.mean(mine)),
            "def1_rate_fk": float(np.mean(exact)),
            "predict_seconds": float(self.predict_seconds),
        }


def evaluate(model: Approximator, data: Transitions, threshold: float = DEF1_THRESHOLD) -> Evaluation:
    """Euclidean error of ``model``'s predictions against the actual next positions, and how often
    its definition-1 decision (predicted displacement > ``threshold``) equals ``fk``'s."""
    start = time.perf_counter()
    pred = model.predict(data.obs, data.action)
    seconds = time.perf_counter() - start
    errors = np.linalg.norm(pred - data.next_ee_pos, axis=-1)
    current = data.ee_pos
    exact = FKApproximator().predict(data.obs, data.action)
    return Evaluation(
        errors,
        np.linalg.norm(pred - current, axis=-1),
        np.linalg.norm(exact - current, axis=-1),
        threshold,
        seconds,
    )
