"""Task 1, reach (thesis section 3.3.1): bring the flange within 0.1 m (max-norm) of a goal.

Observation: theta 1-3 [rad], flange xyz [m], goal xyz [m] (9 values). Reward (eq 3.6): 1 inside
the goal region, else the negative distance to the goal; arriving ends the episode and succeeds.
Goal dictionaries: desired = goal xyz, achieved = flange xyz. The planner heads for the goal's
inverse-kinematics branches (the base :class:`~conseq.env.tasks.planning.PlanGuide`).
"""

from __future__ import annotations

import numpy as np

from conseq.env import robot
from conseq.env.goals import GoalLayout
from conseq.env.tasks.base import GOAL_TOL, GOAL_TOLERANCE, Task, distance_error, error, goal_bounds
from conseq.env.tasks.planning import PlanGuide


def reach_reward(error_to_goal: np.ndarray, distance_to_goal: np.ndarray) -> np.ndarray:
    """Eq 3.6: 1 inside the goal region (e < 0.1), else the negative distance to the goal."""
    return np.where(error_to_goal < GOAL_TOL, 1.0, -distance_to_goal)


class ReachGoals(GoalLayout):
    """desired = goal xyz, achieved = flange xyz."""

    goal_dim = 3

    def desired(self, task):
        return task.goal.copy()

    def achieved(self, ee_pos, step_distance, phase, desired):
        return np.array(ee_pos, dtype=np.float64)

    def _score(self, achieved, desired):
        d, e = distance_error(achieved, desired)
        return reach_reward(e, d), e < GOAL_TOLERANCE


class ReachTask(Task):
    """Task 1: reach a goal (observation: theta 1-3, flange xyz, goal xyz; 9 values)."""

    name = "reach"
    env_id = "conseq/UR5eReach-v0"
    goal_layout = ReachGoals
    plan_guide = PlanGuide

    @property
    def own_dim(self) -> int:
        return 9

    def score(self, next_obs, goal, phase):
        d, e = distance_error(next_obs[..., robot.FLANGE], goal)
        return reach_reward(e, d), e < GOAL_TOL

    def evaluate(self, ee_pos, step_distance):
        d, e = distance_error(ee_pos, self.goal)
        done = e < GOAL_TOL
        return reach_reward(e, d), done, done, {"distance": d, "error": e}

    def outcome(self, rows, p_prev, p, phase):
        done = error(p, self.goal[rows][:, None, :]) < GOAL_TOL
        return done, done, phase

    def observation_parts(self, step_distance):
        return [self.goal]

    def part_names(self):
        return [f"goal {c} [m]" for c in "xyz"]

    def observation_bounds(self):
        return goal_bounds()
