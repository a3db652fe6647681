"""Training and test data for the state approximators, as arrays.

:class:`Transitions` holds observations, actions and the flange position after each step
(:func:`conseq.approx.collect.collect_transitions` records them from the vector environment).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conseq.env import robot


@dataclass
class Transitions:
    """Environment transitions: ``obs`` (N, obs_dim) float32 as the env returns them, ``action``
    (N, 3) float32 as sent, ``next_ee_pos`` (N, 3) float64, the flange position after the step."""

    obs: np.ndarray
    action: np.ndarray
    next_ee_pos: np.ndarray
    task: str = "reach"

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def ee_pos(self) -> np.ndarray:
        """Flange position before the step, (N, 3) [m] (from the observation)."""
        return self.obs[:, robot.FLANGE].astype(np.float64)

    @property
    def displacement(self) -> np.ndarray:
        """Actual flange travel of each step, (N,) [m]."""
        return np.linalg.norm(self.next_ee_pos - self.ee_pos, axis=-1)

    def subset(self, index: np.ndarray | slice) -> Transitions:
        return Transitions(self.obs[index], self.action[index], self.next_ee_pos[index], self.task)
