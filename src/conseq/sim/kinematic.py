"""The default backend: joints go exactly where they are commanded; the flange follows by FK."""

from __future__ import annotations

import numpy as np

from conseq import robot


class KinematicBackend:
    """Exact kinematics for ``num_envs`` arms; deterministic to the bit."""

    name = "kinematic"

    def __init__(self, num_envs: int) -> None:
        self.q = np.zeros((num_envs, 3))
        self.ee_pos = robot.flange_position(self.q)

    def reset(self, rows: np.ndarray, q: np.ndarray) -> None:
        self.q[rows] = q
        self.ee_pos[rows] = robot.flange_position(q)

    def move_to(self, target: np.ndarray) -> None:
        self.q = target
        self.ee_pos = robot.flange_position(target)
