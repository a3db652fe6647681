"""Task 2, via point (thesis section 3.3.2): pass a via point g2, 0.2-0.4 m from the goal g1,
then reach g1.

Observation: theta 1-3 [rad], flange xyz [m], goal g1 xyz, via point g2 xyz [m] (12 values), with
``phase_in_obs=True`` a 13th, 1.0 once g2 has been reached. Reward (eqs 3.7, 3.8): in the via
phase 1 for the step that reaches g2 (e < 0.2), in the goal phase 10 for reaching g1 (e < 0.1),
else the negative distance to the phase's target; reaching g1 in the goal phase ends the episode
and succeeds.

Goal dictionaries: desired = (g1, g2, via required 1.0), achieved = (flange, g2, the step's via
phase). g2 is constant over an episode, so a relabeled goal keeps it and only g1 moves; a goal
achieved before g2 was passed (phase 0.0) means "via point not required" and is scored in the goal
phase throughout. The planner heads for g2's inverse-kinematics branches, then g1's.
"""

from __future__ import annotations

import numpy as np

from conseq.env import robot
from conseq.env.goals import GoalLayout
from conseq.env.tasks.base import GOAL_TOLERANCE, Task, distance, distance_error, goal_bounds
from conseq.env.tasks.planning import PlanGuide, joint_targets, nearest_steps, step_costs

#: Error e [m] below which the via point counts as reached (eq 3.7).
VIA_TOLERANCE = 0.2
#: Allowed Euclidean distance [m] between via point and goal (section 3.3.2).
VIA_DISTANCE_RANGE = (0.2, 0.4)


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


class ViaPointGoals(GoalLayout):
    """desired = (g1, g2, via required), achieved = (flange, g2, phase of the step)."""

    goal_dim = 7

    def _point_columns(self, task):
        return [task.goal_columns, task.via_columns]

    def _extra_bounds(self):
        return [0.0], [1.0]

    def desired(self, task):
        return np.concatenate([task.goal, task.via, np.ones((task.num_envs, 1))], axis=1)

    def achieved(self, ee_pos, step_distance, phase, desired):
        return np.concatenate([ee_pos, desired[:, 3:6], np.asarray(phase, dtype=np.float64)[:, None]], axis=1)

    def _score(self, achieved, desired):
        # The goal phase: g2 reached before the step, or a goal that does not require it.
        goal_phase = (achieved[..., 6] > 0.5) | (desired[..., 6] < 0.5)
        reward, _, success, _ = via_point_reward(
            achieved[..., :3], desired[..., :3], desired[..., 3:6], goal_phase
        )
        return reward, success


class ViaPointGuide(PlanGuide):
    """Heads for the nearest via-point branch (and from it on to the goal), then for the goal."""

    def __init__(self, task, start, settings):
        super().__init__(task, start, settings)
        self.via_q, found = joint_targets(task.via)
        self.no_ik |= ~found
        #: Steps from each via branch to the nearest goal branch (N, 4).
        self.via_to_goal = nearest_steps(self.via_q, self.goal_q[:, None], settings.step)

    def targets(self, rows):
        return np.where(self.task.via_reached[rows][:, None, None], self.goal_q[rows], self.via_q[rows])

    def cost_to_go(self, rows, q, phase_after):
        to_goal = super().cost_to_go(rows, q, phase_after)
        to_via = step_costs(q, self.via_q[rows][:, None], self.settings.step)
        via_cost = (to_via + self.via_to_goal[rows][:, None]).min(axis=-1)
        return np.where(phase_after, to_goal, via_cost + 1.0)


class ViaPointTask(Task):
    """Task 2: pass a via point g2 (0.2-0.4 m from the goal), then reach the goal g1.

    Observation: theta 1-3, flange xyz, goal g1 xyz, via point g2 xyz (12 values), and with
    ``phase_in_obs=True`` a 13th value, 1.0 once the via point has been reached.
    """

    name = "via_point"
    env_id = "conseq/UR5eViaPoint-v0"
    goal_layout = ViaPointGoals
    plan_guide = ViaPointGuide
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

    def outcome(self, rows, p_prev, p, phase):
        points = self._points[rows][:, None]  # (R, 1, 2, 3)
        _, reached, success, _, _ = _via_point_step(p, points, np.asarray(phase, dtype=bool))
        return success, success, reached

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
        low, high = goal_bounds()
        lows, highs = [low, low], [high, high]
        if self.phase_in_obs:
            lows.append(np.zeros(1))
            highs.append(np.ones(1))
        return np.concatenate(lows), np.concatenate(highs)
