"""The thesis's three tasks (section 3.3): goal sampling, observations, rewards and termination.

A task holds the targets of ``num_envs`` environments as arrays and works on whole batches; the
environment classes run one (``num_envs=1``) or many. The rewards are pure array functions
(:func:`reach_reward`, :func:`via_point_reward`, :func:`velocity_reward`) so they can be tested
and reused on their own; :meth:`Task.relabel` scores stored transitions for another goal with
them (hindsight relabeling). Distances are metres.

Task options (keyword arguments of every task, recorded in a run's ``task_options``):
``goal_relative=True`` appends the vector from the flange to each of the task's points (goal;
for the via-point task goal, then via point) to the observation, 3 values each.
``action_space`` ("joint", the default, or "task": :data:`conseq.robot.ACTION_SPACES`) is what an
action means, a joint change or a flange displacement (docs/action_spaces.md); the batch applies it
(:meth:`conseq.batch.TaskBatch.step`), and rewards and observations do not depend on it.
The via-point task also takes ``phase_in_obs``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from conseq import robot
from conseq.array_state import ArrayState

#: Error e [m] below which the goal counts as reached (eq 3.6, 3.8, 3.11).
GOAL_TOLERANCE = 0.1
#: Error e [m] below which the via point counts as reached (eq 3.7).
VIA_TOLERANCE = 0.2
#: Allowed Euclidean distance [m] between via point and goal (section 3.3.2).
VIA_DISTANCE_RANGE = (0.2, 0.4)
#: Step distance [m] above which an arrival counts as fast (eq 3.11).
FAST_STEP_DISTANCE = 0.07
#: Episode length [steps]: an episode is truncated after this many steps.
MAX_EPISODE_STEPS = 50
#: Largest possible step distance [m]: every joint moving 0.125 rad at the arm's longest lever.
MAX_STEP_DISTANCE = 1.0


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


# The same thresholds as 0-d arrays: ufuncs take them faster than Python floats (hot path).
_GOAL_TOL = np.array(GOAL_TOLERANCE)
_VIA_TOL = np.array(VIA_TOLERANCE)
_FAST = np.array(FAST_STEP_DISTANCE)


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


def reach_reward(error_to_goal: np.ndarray, distance_to_goal: np.ndarray) -> np.ndarray:
    """Eq 3.6: 1 inside the goal region (e < 0.1), else the negative distance to the goal."""
    return np.where(error_to_goal < _GOAL_TOL, 1.0, -distance_to_goal)


def via_point_reward(
    ee_pos: np.ndarray, goal: np.ndarray, via: np.ndarray, via_reached: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eqs 3.7 and 3.8 for one step of the via-point task.

    ``via_reached`` is the phase before the step (False: heading for the via point). Returns
    ``(reward, via_reached_after, success, distance_to_target)``. The step that first reaches the
    via point (e < 0.2) earns 1; the goal phase starts with the next step, where e < 0.1 to the
    goal earns 10 and succeeds. ``distance_to_target`` is to the target this step was scored on.
    """
    points = np.stack(np.broadcast_arrays(via, goal), axis=-2)
    return _via_point_step(ee_pos, points, np.asarray(via_reached, dtype=bool))[:4]


# Per phase (index: via_reached): the tolerance of the phase's target and the reward for hitting it.
_PHASE_TOL = np.array([VIA_TOLERANCE, GOAL_TOLERANCE])
_PHASE_BONUS = np.array([1.0, 10.0])


def _via_point_step(ee_pos, points, via_reached):
    """:func:`via_point_reward` with the targets stacked, ``points[..., 0, :]`` the via point and
    ``points[..., 1, :]`` the goal; also returns the error to the target the step was scored on."""
    target = np.where(via_reached[..., None], points[..., 1, :], points[..., 0, :])
    d, e = distance_error(ee_pos, target)
    phase = via_reached.view(np.int8)  # 0: via phase, 1: goal phase
    hit = e < _PHASE_TOL.take(phase)  # via phase: e < 0.2 to g2; goal phase: e < 0.1 to g1
    reward = np.where(hit, _PHASE_BONUS.take(phase), -d)
    return reward, via_reached | hit, via_reached & hit, d, e


def velocity_reward(
    error_to_goal: np.ndarray,
    distance_to_goal: np.ndarray,
    velocity: np.ndarray,
    fast_step: np.ndarray | float = _FAST,
) -> np.ndarray:
    """Eq 3.11: 10 for a fast arrival (v > ``fast_step``, 0.07 m/step in the task), 1 for a slow
    one, else -d. Hindsight goals (:mod:`conseq.goals`) pass other thresholds."""
    at_goal = error_to_goal < _GOAL_TOL
    return np.where(at_goal, np.where(velocity > fast_step, 10.0, 1.0), -distance_to_goal)


class Task(ArrayState, ABC):
    """Targets, observation and reward of one task, for a batch of ``num_envs`` environments."""

    #: Short name used by the CLI and configs.
    name: str

    #: Observation columns of the final goal g1 (after :data:`conseq.robot.JOINTS` and
    #: :data:`conseq.robot.FLANGE`).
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
        #: What an action means (:data:`conseq.robot.ACTION_SPACES`); ValueError lists the valid ones.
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
        :meth:`conseq.batch.TaskBatch.observation` concatenates)."""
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
        within :data:`conseq.robot.EE_BOUND` of the base."""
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
        return error(p, self.goal[rows, None, :]) >= _GOAL_TOL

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


def _goal_bounds() -> tuple[np.ndarray, np.ndarray]:
    return robot.WORKSPACE_LOW, robot.WORKSPACE_HIGH


class ReachTask(Task):
    """Task 1: reach a goal (observation: theta 1-3, flange xyz, goal xyz; 9 values)."""

    name = "reach"

    @property
    def own_dim(self) -> int:
        return 9

    def score(self, next_obs, goal, phase):
        d, e = distance_error(next_obs[..., robot.FLANGE], goal)
        return reach_reward(e, d), e < _GOAL_TOL

    def evaluate(self, ee_pos, step_distance):
        d, e = distance_error(ee_pos, self.goal)
        done = e < _GOAL_TOL
        return reach_reward(e, d), done, done, {"distance": d, "error": e}

    def observation_parts(self, step_distance):
        return [self.goal]

    def part_names(self):
        return [f"goal {c} [m]" for c in "xyz"]

    def observation_bounds(self):
        return _goal_bounds()


class ViaPointTask(Task):
    """Task 2: pass a via point g2 (0.2-0.4 m from the goal), then reach the goal g1.

    Observation: theta 1-3, flange xyz, goal g1 xyz, via point g2 xyz (12 values), and with
    ``phase_in_obs=True`` a 13th value, 1.0 once the via point has been reached.
    """

    name = "via_point"
    state_attributes = ("_points", "via_reached")
    #: Observation columns of the via point g2.
    via_columns: slice = slice(9, 12)

    def __init__(
        self,
        num_envs: int,
        phase_in_obs: bool = False,
        goal_relative: bool = False,
        action_space: str = "joint",
        command_in_obs: bool = False,
    ) -> None:
        # Via point and goal side by side, so one step scores both at once; ``goal`` and ``via``
        # are views of it (assigning to them copies into it).
        self._points = np.zeros((num_envs, 2, 3))
        super().__init__(num_envs, goal_relative, action_space, command_in_obs)
        self.phase_in_obs = bool(phase_in_obs)
        self.via_reached = np.zeros(num_envs, dtype=bool)

    @property
    def goal(self) -> np.ndarray:
        """Final goal g1 (N, 3) [m]."""
        return self._points[:, 1]

    @goal.setter
    def goal(self, value: np.ndarray) -> None:
        self._points[:, 1] = value

    @property
    def via(self) -> np.ndarray:
        """Via point g2 (N, 3) [m]."""
        return self._points[:, 0]

    @via.setter
    def via(self, value: np.ndarray) -> None:
        self._points[:, 0] = value

    @property
    def own_dim(self) -> int:
        return 13 if self.phase_in_obs else 12

    point_names = ("goal", "via point")

    def points(self):
        return [self.goal, self.via]

    def score(self, next_obs, goal, phase):
        reward, _, success, _ = via_point_reward(
            next_obs[..., robot.FLANGE], goal, next_obs[..., self.via_columns], phase
        )
        return reward, success

    @property
    def target(self) -> np.ndarray:
        return np.where(self.via_reached[:, None], self.goal, self.via)

    def reset(self, rows, rngs):
        super().reset(rows, rngs)
        low, high = VIA_DISTANCE_RANGE

        def near_goal(rows_: np.ndarray, q: np.ndarray, p: np.ndarray) -> np.ndarray:
            d = distance(p, self.goal[rows[rows_], None, :])
            return (d >= low) & (d <= high)

        self.via[rows] = robot.sample_valid(rngs, near_goal)[1]
        self.via_reached[rows] = False

    def evaluate(self, ee_pos, step_distance):
        reward, self.via_reached, success, d, e = _via_point_step(ee_pos, self._points, self.via_reached)
        return (
            reward,
            success,
            success,
            {
                "distance": d,
                "error": e,
                "via_reached": self.via_reached.copy(),
            },
        )

    def phase(self):
        return self.via_reached.astype(np.float64)

    def reset_info(self):
        return {"via_reached": self.via_reached.copy()}

    def markers(self, row):
        return {"goal": self.goal[row], "via point": self.via[row]}

    def observation_parts(self, step_distance):
        parts = [self.goal, self.via]
        if self.phase_in_obs:
            parts.append(self.via_reached[:, None].astype(np.float64))
        return parts

    def part_names(self):
        names = [f"{point} {c} [m]" for point in ("goal", "via point") for c in "xyz"]
        return names + ["via reached (0 or 1)"] * self.phase_in_obs

    def observation_bounds(self):
        low, high = _goal_bounds()
        lows, highs = [low, low], [high, high]
        if self.phase_in_obs:
            lows.append(np.zeros(1))
            highs.append(np.ones(1))
        return np.concatenate(lows), np.concatenate(highs)


class VelocityTask(Task):
    """Task 3: reach the goal with a step distance v > 0.07 m (observation: theta, xyz, v, goal).

    Arriving in the goal region ends the episode either way (otherwise hovering would farm the
    +1 of a slow arrival); only a fast arrival counts as success.
    """

    name = "velocity"
    #: Observation column of the step distance v [m] of the step that led here.
    velocity_column: int = 6
    goal_columns = slice(7, 10)

    @property
    def own_dim(self) -> int:
        return 10

    def score(self, next_obs, goal, phase):
        d, e = distance_error(next_obs[..., robot.FLANGE], goal)
        velocity = next_obs[..., self.velocity_column]
        return velocity_reward(e, d, velocity), e < _GOAL_TOL

    def evaluate(self, ee_pos, step_distance):
        d, e = distance_error(ee_pos, self.goal)
        arrived = e < _GOAL_TOL
        fast = step_distance > _FAST
        # A copy: the caller keeps step_distance (the observation's v) and resets it in place.
        info = {"distance": d, "error": e, "velocity": step_distance.copy(), "fast": fast}
        return velocity_reward(e, d, step_distance), arrived, arrived & fast, info

    def reset_info(self):
        return {"velocity": np.zeros(self.num_envs), "fast": np.zeros(self.num_envs, dtype=bool)}

    def observation_parts(self, step_distance):
        return [step_distance[:, None], self.goal]

    def part_names(self):
        return ["step distance [m]", *(f"goal {c} [m]" for c in "xyz")]

    def observation_bounds(self):
        low, high = _goal_bounds()
        return np.concatenate([[0.0], low]), np.concatenate([[MAX_STEP_DISTANCE], high])


TASKS: dict[str, type[Task]] = {t.name: t for t in (ReachTask, ViaPointTask, VelocityTask)}


def make_task(name: str, num_envs: int, **options) -> Task:
    """Build a task by name ('reach', 'via_point', 'velocity')."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[name](num_envs, **options)
