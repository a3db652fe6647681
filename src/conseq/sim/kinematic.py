"""The default backend: joints go exactly where they are commanded; the flange follows by FK."""

from __future__ import annotations

import numpy as np

from conseq import robot


class KinematicBackend:
    """Exact kinematics for ``num_envs`` arms; deterministic to the bit."""

    name = "kinematic"
    #: The arrays that make the arms' resumable state (what :meth:`get_state` returns).
    state_attributes: tuple[str, ...] = ("q", "ee_pos")

    def __init__(self, num_envs: int) -> None:
        self.q = np.zeros((num_envs, 3))
        self.ee_pos = robot.flange_position(self.q)

    @property
    def command(self) -> np.ndarray:
        """The last commanded joints [rad] (N, 3): where the arms are, exactly."""
        return self.q

    @property
    def step_origin(self) -> np.ndarray:
        """The joints [rad] (N, 3) a step's change is added to: the joints themselves."""
        return self.q

    def reset(self, rows: np.ndarray, q: np.ndarray) -> None:
        self.q[rows] = q
        self.ee_pos[rows] = robot.flange_position(q)

    def move_to(self, target: np.ndarray) -> None:
        self.q = target
        self.ee_pos = robot.flange_position(target)

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of the arms' state: the arrays named by :attr:`state_attributes` (checkpointed)."""
        return {k: np.array(getattr(self, k)) for k in self.state_attributes}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`get_state` returned (KeyError naming a missing entry)."""
        for k in self.state_attributes:
            if k not in state:
                raise KeyError(f"{type(self).__name__} state lacks {k!r}")
        for k in self.state_attributes:
            setattr(self, k, np.array(state[k]))
