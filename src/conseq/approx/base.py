"""The approximator interface f(s, a) -> next flange position, and the exact ``fk`` model.

:class:`Approximator` fixes the contract every model keeps (batched over any leading dimensions;
only the first :data:`STATE_DIM` observation entries are read); :class:`FKApproximator` is the
environment's own joint update followed by forward kinematics, with nothing to fit.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from conseq.approx.data import Transitions
from conseq.env import robot

#: Number of leading observation entries the approximators read: theta 1-3 and flange xyz
#: (:data:`conseq.env.robot.JOINTS`, :data:`conseq.env.robot.FLANGE`).
STATE_DIM = robot.FLANGE.stop


def check_inputs(obs: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``obs`` and ``action`` as arrays; ValueError unless they are (..., >= STATE_DIM) and (..., 3)."""
    obs = np.asarray(obs)
    action = np.asarray(action)
    if obs.ndim < 1 or obs.shape[-1] < STATE_DIM:
        raise ValueError(f"obs must have shape (..., >= {STATE_DIM}), got {obs.shape}")
    if action.shape[-1:] != (3,):
        raise ValueError(f"action must have shape (..., 3), got {action.shape}")
    if obs.shape[:-1] != action.shape[:-1]:
        raise ValueError(f"obs {obs.shape} and action {action.shape} differ in their leading dimensions")
    return obs, action


class Approximator(ABC):
    """f(s, a) -> next flange position. Subclasses implement :meth:`predict`."""

    #: Registry name.
    name: str = ""
    #: Whether :meth:`fit` does anything.
    trainable: bool = False

    @abstractmethod
    def predict(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Next flange position (..., 3) [m] float64 for obs (..., obs_dim) and actions (..., 3)."""

    def predict_displacement(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Predicted flange travel d(p, f(s, a)) (...,) [m], the quantity of eq 3.13."""
        obs, action = check_inputs(obs, action)
        current = obs[..., robot.FLANGE].astype(np.float64)
        return np.linalg.norm(self.predict(obs, action) - current, axis=-1)

    def fit(self, data: Transitions, seed: int = 0, **options: Any) -> np.ndarray:
        """Train on ``data``; returns the per-batch training loss. No-op for exact models."""
        return np.zeros(0)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def fk_next_position(theta: np.ndarray, action: np.ndarray, action_space: str = "joint") -> np.ndarray:
    """The environment's step from joints ``theta`` [rad] (..., 3) with actions (..., 3), clipped
    to [-1, 1], in ``action_space`` ("joint" or "task"): :func:`conseq.env.robot.step_flange`, the next
    flange position (..., 3) [m]."""
    theta = np.asarray(theta, dtype=np.float64)
    action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return robot.step_flange(theta, action, action_space)


class FKApproximator(Approximator):
    """Exact forward kinematics of the clipped joint update (100% accurate on the kinematic backend).

    ``action_space="task"``: of the task-space step instead (the same inverse kinematics the
    environment solves, :func:`conseq.env.robot.task_step`), so that definition 1 still judges the
    flange step. The joint angles come from the float32 observation, so predictions match the
    environment to float32 rounding of theta (about 1e-7 m), not to the bit.
    """

    name = "fk"

    def __init__(self, action_space: str = "joint") -> None:
        self.action_space = robot.check_action_space(action_space)

    def predict(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        obs, action = check_inputs(obs, action)
        return fk_next_position(obs[..., robot.JOINTS], action, self.action_space)

    def __repr__(self) -> str:
        return f"FKApproximator(action_space={self.action_space!r})"
