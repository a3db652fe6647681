"""A batch of UR5e task episodes held as arrays: the engine under the single and vector envs.

:class:`TaskBatch` joins a simulation backend (where the arm goes) and a task (what the arm should
do). The single environment is a batch of one, the vector environment a batch of N, so both run
the same code and N vector environments reproduce N single ones exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from conseq.env import robot
from conseq.env.sim import Backend, make_backend
from conseq.env.tasks import Task, distance, make_task


def check_action(action: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Validate an action array and clip it to [-1, 1].

    Raises ValueError for a wrong shape or any NaN or infinite entry, naming the entries.
    Returns a new float64 array (never the caller's).
    """
    action = np.array(action, dtype=np.float64)  # a copy: it is clipped in place below
    if action.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {action.shape}")
    # A finite sum means finite entries; only otherwise (or on overflow) look entry by entry.
    if not math.isfinite(np.add.reduce(action, axis=None)):
        bad = ~np.isfinite(action)
        if bad.any():
            where = np.argwhere(bad)
            entries = ", ".join(f"{tuple(int(i) for i in idx)}={action[tuple(idx)]}" for idx in where)
            raise ValueError(f"action has non-finite entries: {entries}")
    np.maximum(action, _MINUS_ONE, out=action)
    return np.minimum(action, _ONE, out=action)


_ONE, _MINUS_ONE = np.array(1.0), np.array(-1.0)


class TaskBatch:
    """``num_envs`` independent episodes of one task on one backend.

    Attributes after :meth:`reset` or :meth:`step`: ``q`` (N, 3) joint angles [rad], ``ee_pos``
    (N, 3) flange positions [m], ``step_distance`` (N,) flange travel of the last step [m]
    (0 after a reset).
    """

    def __init__(
        self,
        task: str,
        num_envs: int = 1,
        backend: str | Backend = "kinematic",
        task_options: dict | None = None,
        backend_options: dict | None = None,
    ) -> None:
        self.num_envs = num_envs
        self.task: Task = make_task(task, num_envs, **(task_options or {}))
        #: The simulator by name (:func:`conseq.env.sim.make_backend`), or a backend object of
        #: ``num_envs`` arms (a real arm behind :class:`conseq.deploy.bridge.RtdeBackend`).
        self.backend: Backend = (
            make_backend(backend, num_envs, **(backend_options or {}))
            if isinstance(backend, str)
            else backend
        )
        self.step_distance = np.zeros(num_envs)
        #: The task option ``action_space``: "joint" or "task" (:data:`conseq.env.robot.ACTION_SPACES`).
        self.action_space = self.task.action_space
        self._joint_update = robot.JOINT_UPDATES[self.action_space]

    @property
    def q(self) -> np.ndarray:
        return self.backend.q

    @property
    def ee_pos(self) -> np.ndarray:
        return self.backend.ee_pos

    def reset(self, rows: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Start new episodes in ``rows``: targets first, then a valid start not at the goal."""
        self.task.reset(rows, rngs)
        start = robot.sample_joints(rngs, lambda r, q, p: self.task.accept_start(rows[r], q, p))
        self.backend.reset(rows, start)
        randomise = getattr(self.backend, "randomise", None)  # a backend with randomised dynamics
        if randomise is not None:
            randomise(rows, rngs)
        self.step_distance[rows] = 0.0

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply clipped actions (N, 3) to all arms: the new command c' =
        :func:`conseq.env.robot.joint_step` (c, a), or :func:`conseq.env.robot.task_step` in the task action
        space, from the backend's ``step_origin`` c (the previous command; the joints on the
        kinematic backend); the backend carries out those joint targets.

        Returns ``(reward, terminated, is_success, info)``, arrays of length N; ``info`` holds
        ``distance``, ``error``, ``step_distance``, ``ee_pos`` and the task's own keys.
        """
        backend = self.backend
        previous = backend.ee_pos.copy()  # a backend may update ee_pos in place
        backend.move_to(self._joint_update(backend.step_origin, action))
        ee_pos = backend.ee_pos
        self.step_distance = distance(ee_pos, previous)
        reward, terminated, success, info = self.task.evaluate(ee_pos, self.step_distance)
        info["step_distance"] = self.step_distance.copy()
        info["ee_pos"] = ee_pos.copy()
        return reward, terminated, success, info

    def observation(self) -> np.ndarray:
        """Observations (N, dim) float32: theta 1-3, flange xyz, the task's part, the goal-relative
        columns and, with the task option ``command_in_obs``, the commanded joints [rad]."""
        ee_pos = self.backend.ee_pos
        parts = [
            self.backend.q,
            ee_pos,
            *self.task.observation_parts(self.step_distance),
            *self.task.relative_parts(ee_pos),
            *([self.backend.command] if self.task.command_in_obs else []),
        ]
        return np.concatenate(parts, axis=1, dtype=np.float32)

    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Low and high bounds of one observation."""
        task_low, task_high = self.task.observation_bounds()
        rel_low, rel_high = self.task.relative_bounds()
        command = [robot.JOINT_LOW, robot.JOINT_HIGH] if self.task.command_in_obs else [[], []]
        low = [robot.JOINT_LOW, -robot.EE_BOUND, task_low, rel_low, command[0]]
        high = [robot.JOINT_HIGH, robot.EE_BOUND, task_high, rel_high, command[1]]
        return np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32)
