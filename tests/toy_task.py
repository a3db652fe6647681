"""A fourth task in one file, as a user would add one: reach a ball.

Bring the flange within 0.15 m (Euclidean, not the thesis's max-norm box) of a goal; the reward is
2 inside the ball, else the negative distance. Everything the package needs of a task is here: the
reward, the termination, the observation, the goal layout for hindsight relabeling and what the
planner needs (the base guide: the goal's inverse-kinematics branches). Nothing else is edited;
:func:`conseq.env.tasks.register_task` makes it known by name.
"""

from __future__ import annotations

import numpy as np

from conseq.env import robot
from conseq.env.goals import GoalLayout
from conseq.env.tasks import Task, distance
from conseq.env.tasks.base import goal_bounds
from conseq.env.tasks.planning import PlanGuide

#: Radius [m] of the goal ball.
BALL_RADIUS = 0.15
#: Reward for a step that ends inside the ball.
BALL_BONUS = 2.0


def ball_reward(distance_to_goal: np.ndarray) -> np.ndarray:
    """BALL_BONUS inside the ball (d < 0.15 m), else -d."""
    return np.where(distance_to_goal < BALL_RADIUS, BALL_BONUS, -distance_to_goal)


class BallGoals(GoalLayout):
    """desired = goal xyz, achieved = flange xyz."""

    goal_dim = 3

    def desired(self, task):
        return task.goal.copy()

    def achieved(self, ee_pos, step_distance, phase, desired):
        return np.array(ee_pos, dtype=np.float64)

    def _score(self, achieved, desired):
        d = distance(achieved, desired)
        return ball_reward(d), d < BALL_RADIUS


class BallTask(Task):
    """Reach a ball (observation: theta 1-3, flange xyz, goal xyz; 9 values)."""

    name = "ball"
    goal_layout = BallGoals
    plan_guide = PlanGuide

    @property
    def own_dim(self) -> int:
        return 9

    def score(self, next_obs, goal, phase):
        d = distance(next_obs[..., robot.FLANGE], goal)
        return ball_reward(d), d < BALL_RADIUS

    def evaluate(self, ee_pos, step_distance):
        d = distance(ee_pos, self.goal)
        done = d < BALL_RADIUS
        return ball_reward(d), done, done, {"distance": d, "error": d}

    def outcome(self, rows, p_prev, p, phase):
        done = distance(p, self.goal[rows][:, None, :]) < BALL_RADIUS
        return done, done, phase

    def accept_start(self, rows, q, p):
        return distance(p, self.goal[rows, None, :]) >= BALL_RADIUS

    def observation_parts(self, step_distance):
        return [self.goal]

    def part_names(self):
        return [f"goal {c} [m]" for c in "xyz"]

    def observation_bounds(self):
        return goal_bounds()
