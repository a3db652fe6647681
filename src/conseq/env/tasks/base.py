"""What every task is: the :class:`Task` base class, the thresholds of the thesis (section 3.3),
the error measures and the episode clock.

A task holds the targets of ``num_envs`` environments as arrays and works on whole batches; the
environment classes run one (``num_envs=1``) or many. Each task is one module of this package
(reach.py, via_point.py, velocity.py) that holds all of it: its reward as a pure array function,
its termination, its observation, its goal layout for hindsight relabeling
(:class:`conseq.env.goals.GoalLayout`) and what the planner needs of it
(:class:`conseq.env.tasks.planning.PlanGuide`). :meth:`Task.relabel` scores stored transitions for
another goal with the reward (hindsight relabeling). Distances are metres.

Task options (keyword arguments of every task, recorded in a run's ``task_options``):
``goal_relative=True`` appends the vector from the flange to each of the task's points (goal;
for the via-point task goal, then via point) to the observation, 3 values each.
``action_space`` ("joint", the default, or "task": :data:`conseq.env.robot.ACTION_SPACES`) is what an
action means, a joint change or a flange displacement (docs/action_spaces.md); the batch applies it
(:meth:`conseq.env.batch.TaskBatch.step`), and rewards and observations do not depend on it.
``command_in_obs=True`` appends the commanded joints. The via-point task also takes ``phase_in_obs``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from conseq.env import robot
from conseq.env.array_state import ArrayState

#: Error e [m] below which the goal counts as reached (eq 3.6, 3.8, 3.11).
GOAL_TOLERANCE = 0.1
#: Episode length [steps]: an episode is truncated after this many steps.
MAX_EPISODE_STEPS = 50


class EpisodeClock:
    """Steps taken [steps] in each of N episodes, and the time limit that truncates them: the one
    place for the 50-step limit of the environments, the trainer and the evaluation rollouts."""

    def __init__(self, n: int, limit: int = MAX_EPISODE_STEPS) -> None:
        self.limit = limit
        #: Steps taken in each episode so far (N,).
        self.elapsed = np.zeros(n, dtype=np.int64)

    def tick(self) -> np.ndarray:
        """Count one step of every episode; returns which have reached the time limit (N,)."""
        self.elapsed += 1
        return self.elapsed >= self.limit

    def restart(self, rows: np.ndarray) -> None:
        """Start the episodes in ``rows`` again at step 0."""
        self.elapsed[rows] = 0


# The tolerance as a 0-d array: ufuncs take it faster than Python floats (hot path).
GOAL_TOL = np.array(GOAL_TOLERANCE)


_norm = robot.norm3
distance = robot.distance  # eq 3.4, defined with the robot so that selection needs no task


def _max_norm(diff: np.ndarray) -> np.ndarray:
    diff = np.abs(diff)
    return np.maximum(np.maximum(diff[..., 0], diff[..., 1]), diff[..., 2])


def error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Max-norm (Chebyshev) error e [m] over the last axis (eq 3.5)."""
    return _max_norm(a - b)


def distance_error(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`distance` and :func:`error` together (one subtraction); the same values."""
    diff = a - b
    return _norm(diff), _max_norm(diff)


class Task(ArrayState, ABC):
    """Targets, observation and reward of one task, for a batch of ``num_envs`` environments."""

    #: Short name used by the CLI and configs.
    name: ClassVar[str]
    #: Gymnasium id that importing conseq registers (None: no id, ``UR5eTaskEnv(task=name)`` only).
    env_id: ClassVar[str | None] = None
    #: How hindsight relabeling splits the observation into goal dictionaries: a
    #: :class:`conseq.env.goals.GoalLayout` subclass (which imports this module, not the reverse).
    goal_layout: ClassVar[type]
    #: What the planner (:mod:`conseq.env.planner`) needs of the task, targets and cost-to-go: a
    #: :class:`conseq.env.tasks.planning.PlanGuide` subclass.
    plan_guide: ClassVar[type]

    #: Observation columns of the final goal g1 (after :data:`conseq.env.robot.JOINTS` and
    #: :data:`conseq.env.robot.FLANGE`).
    goal_columns: slice = slice(6, 9)

    #: The arrays that make an episode's resumable state (what :meth:`get_state` returns).
    state_attributes: tuple[str, ...] = ("goal",)

    def __init__(
        self,
        num_envs: int,
        goal_relative: bool = False,
        action_space: str = "joint",
        command_in_obs: bool = False,
    ) -> None:
        self.num_envs = num_envs
        self.goal = np.zeros((num_envs, 3))
        self.goal_relative = bool(goal_relative)
        #: Whether the observation ends with the commanded joints [rad] (3 values): what a UR's
        #: controller knows (RTDE ``getTargetQ``), so that a lagging arm's state stays Markov; on
        #: the kinematic backend they equal the measured joints.
        self.command_in_obs = bool(command_in_obs)
        #: What an action means (:data:`conseq.env.robot.ACTION_SPACES`); ValueError lists the valid ones.
        self.action_space = robot.check_action_space(action_space)

    @property
    @abstractmethod
    def own_dim(self) -> int:
        """Length of the observation without the goal-relative columns."""

    @property
    def relative_goal_columns(self) -> slice:
        """Observation columns of goal - flange [m], the first goal-relative block (when on)."""
        return slice(self.own_dim, self.own_dim + 3)

    @property
    def observation_dim(self) -> int:
        """Length of the observation vector."""
        relative = 3 * len(self.points()) * self.goal_relative
        return self.own_dim + relative + 3 * self.command_in_obs

    def points(self) -> list[np.ndarray]:
        """The task's target points (N, 3) [m], the goal first; one goal-relative block each."""
        return [self.goal]

    #: Names of :meth:`points`, in order (the goal-relative blocks' names).
    point_names: tuple[str, ...] = ("goal",)

    def observation_names(self) -> list[str]:
        """The observation's columns by name, with units, in order (what
        :meth:`conseq.env.batch.TaskBatch.observation` concatenates)."""
        joints = [f"{joint} [rad]" for joint in robot.JOINT_NAMES]
        flange = [f"flange {c} [m]" for c in "xyz"]
        relative = [f"{name} - flange {c} [m]" for name in self.point_names for c in "xyz"]
        command = [f"{joint} command [rad]" for joint in robot.JOINT_NAMES]
        return [
            *joints,
            *flange,
            *self.part_names(),
            *(relative if self.goal_relative else []),
            *(command if self.command_in_obs else []),
        ]

    def relative_parts(self, ee_pos: np.ndarray) -> list[np.ndarray]:
        """The goal-relative observation columns: point - flange [m] per point (none if off)."""
        return [point - ee_pos for point in self.points()] if self.goal_relative else []

    def relative_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the goal-relative columns: a point in the workspace box minus a flange
        within :data:`conseq.env.robot.EE_BOUND` of the base."""
        if not self.goal_relative:
            return np.zeros(0), np.zeros(0)
        blocks = len(self.points())
        return (
            np.tile(robot.WORKSPACE_LOW - robot.EE_BOUND, blocks),
            np.tile(robot.WORKSPACE_HIGH + robot.EE_BOUND, blocks),
        )

    def relabel(
        self, obs: np.ndarray, next_obs: np.ndarray, phase: np.ndarray, goal: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Stored transitions as if the final goal had been ``goal`` (..., 3) [m].

        ``obs`` and ``next_obs`` (..., dim) are this task's observations, ``phase`` (...,) the
        via-point phase before the step (0 elsewhere). Returns new ``(obs, next_obs, reward,
        terminated)``: the goal columns (and goal-relative ones) rewritten, the reward and the
        termination recomputed by the task's own reward function from the flange position (and
        velocity, via point and phase) the transition reached.
        """
        obs, next_obs = self._with_goal(obs, goal), self._with_goal(next_obs, goal)
        reward, terminated = self.score(next_obs, goal, np.asarray(phase, dtype=bool))
        return obs, next_obs, reward, terminated

    def _with_goal(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        obs = obs.copy()
        obs[..., self.goal_columns] = goal
        if self.goal_relative:
            obs[..., self.relative_goal_columns] = goal - obs[..., robot.FLANGE]
        return obs

    @abstractmethod
    def score(
        self, next_obs: np.ndarray, goal: np.ndarray, phase: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Reward and termination of steps that ended in ``next_obs`` with final goal ``goal``."""

    @property
    def target(self) -> np.ndarray:
        """The position (N, 3) [m] the agent is heading for now (the via point, in its phase)."""
        return self.goal

    def reset(self, rows: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Draw new targets for the environments ``rows``, one generator each."""
        self.goal[rows] = robot.sample_valid(rngs)[1]

    def accept_start(self, rows: np.ndarray, q: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Whether candidate start positions p (m, B, 3) do not already meet the goal (e >= 0.1)."""
        return error(p, self.goal[rows, None, :]) >= GOAL_TOL

    def phase(self) -> np.ndarray:
        """The phase (N,) each episode is in: 1.0 once a via point is reached, else 0.0."""
        return np.zeros(self.num_envs)

    def reset_info(self) -> dict[str, np.ndarray]:
        """The task's own info keys for episodes that just began, arrays of length N."""
        return {}

    def markers(self, row: int) -> dict[str, np.ndarray]:
        """Named target points [m] of environment ``row``, for drawing."""
        return {"goal": self.goal[row]}

    @abstractmethod
    def outcome(
        self, rows: np.ndarray, p_prev: np.ndarray, p: np.ndarray, phase: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What candidate steps would give, for the planner: the flange moving from ``p_prev``
        to ``p`` (R, C, 3) [m] in episodes ``rows`` (R,), which are in via phase ``phase`` (R, C)
        (bool) before the step. Returns ``(success, terminated, phase_after)``, each (R, C), by
        the same rule as :meth:`evaluate`."""

    @abstractmethod
    def evaluate(
        self, ee_pos: np.ndarray, step_distance: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Score one step of all environments and advance any task phase.

        Returns ``(reward, terminated, is_success, info)`` where ``info`` holds ``distance`` and
        ``error`` to the step's target and the task's own keys, each an array of length N. All
        returned arrays are fresh (never the task's own buffers); ``is_success`` may be the same
        object as ``terminated``.
        """

    @abstractmethod
    def observation_parts(self, step_distance: np.ndarray) -> list[np.ndarray]:
        """The task's part of the observation, columns after (theta, x, y, z)."""

    @abstractmethod
    def part_names(self) -> list[str]:
        """Names of the columns of :meth:`observation_parts`, with units."""

    @abstractmethod
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Low and high bounds of the task's observation part."""


def goal_bounds() -> tuple[np.ndarray, np.ndarray]:
    """Bounds [m] of a target point in the observation: the workspace box."""
    return robot.WORKSPACE_LOW, robot.WORKSPACE_HIGH
