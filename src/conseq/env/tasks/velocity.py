"""Task 3, velocity (thesis section 3.3.3): reach the goal with a step distance v > 0.07 m.

Observation: theta 1-3 [rad], flange xyz [m], v [m] (the step distance of the step that led here,
0 after a reset), goal xyz [m] (10 values). Reward (eq 3.11): 10 for a fast arrival, 1 for a slow
one, else the negative distance to the goal. Arriving ends the episode either way (otherwise
hovering would farm the +1 of a slow arrival); only a fast arrival succeeds.

Goal dictionaries: desired = (goal, 0.07 m), achieved = (flange, the step's v): a relabeled goal's
threshold is the achieved step's own distance, so arriving there faster than that step did earns
10. The planner heads for *pre-points*, joint vectors one full-speed step before a fast entry,
and searches two steps deep.
"""

from __future__ import annotations

import itertools

import numpy as np

from conseq.env import robot
from conseq.env.goals import GoalLayout
from conseq.env.tasks.base import (
    GOAL_TOL,
    GOAL_TOLERANCE,
    Task,
    distance,
    distance_error,
    error,
    goal_bounds,
)
from conseq.env.tasks.planning import FAR, PlanGuide, grid_faces, nearest_steps

#: Step distance [m] above which an arrival counts as fast (eq 3.11).
FAST_STEP_DISTANCE = 0.07
FAST = np.array(FAST_STEP_DISTANCE)  # as a 0-d array: ufuncs take it faster (hot path)
#: Largest possible step distance [m]: every joint moving 0.125 rad at the arm's longest lever.
MAX_STEP_DISTANCE = 1.0
#: Margin [m] by which a planned fast entry clears each threshold (region, speed).
ENTRY_MARGIN = 0.005


def velocity_reward(
    error_to_goal: np.ndarray,
    distance_to_goal: np.ndarray,
    velocity: np.ndarray,
    fast_step: np.ndarray | float = FAST,
) -> np.ndarray:
    """Eq 3.11: 10 for a fast arrival (v > ``fast_step``, 0.07 m/step in the task), 1 for a slow
    one, else -d. Hindsight goals (:mod:`conseq.env.goals`) pass other thresholds."""
    at_goal = error_to_goal < GOAL_TOL
    return np.where(at_goal, np.where(velocity > fast_step, 10.0, 1.0), -distance_to_goal)


class VelocityGoals(GoalLayout):
    """desired = (goal, fast step distance 0.07 m), achieved = (flange, step distance v)."""

    goal_dim = 4

    def _extra_bounds(self):
        return [0.0], [MAX_STEP_DISTANCE]

    def desired(self, task):
        return np.concatenate([task.goal, np.full((task.num_envs, 1), FAST_STEP_DISTANCE)], axis=1)

    def achieved(self, ee_pos, step_distance, phase, desired):
        return np.concatenate([ee_pos, np.asarray(step_distance, dtype=np.float64)[:, None]], axis=1)

    def _score(self, achieved, desired):
        d, e = distance_error(achieved[..., :3], desired[..., :3])
        return velocity_reward(e, d, achieved[..., 3], desired[..., 3]), e < GOAL_TOLERANCE


class VelocityGuide(PlanGuide):
    """Heads for the nearest *pre-point*: a joint vector q_pre = q_land - 0.125 a outside the goal
    region, for a final action a with some joint at full speed, from which that step lands at
    q_land inside it faster than 0.07 m/step (each with :data:`ENTRY_MARGIN`). A step that would
    arrive slowly ends the episode without success, so the planner waits outside the region
    until its fast entry; the second search step finds entries that the pre-points miss."""

    lookahead = 2

    def __init__(self, task, start, settings):
        super().__init__(task, start, settings)
        self.pre_q = self._pre_points(start, settings.pre_points)

    def _pre_points(self, start: np.ndarray, keep: int) -> np.ndarray:
        """(N, keep, 3): the ``keep`` pre-points nearest to ``start`` (in steps), missing ones
        padded far away.

        First q_land runs through the goal's IK branches shifted back along a by 0 to 3/4 of a
        step; for episodes where that finds none (goals near the joint limits, where such lines
        leave the limits) q_land runs over a 7^3 grid of offsets within +-0.3 rad of the branches.
        """
        n = self.task.num_envs
        finals = grid_faces(self.settings.grid)  # (F, 3)
        move = self.settings.arrival_step * finals
        line = -np.array([0.0, 0.25, 0.5, 0.75])[:, None, None] * move  # (4, F, 3)
        pre, ok = self._pre_candidates(np.arange(n), line, move)
        chosen, found = self._nearest(start, pre, ok, keep)
        missing = np.flatnonzero(~found)
        if missing.size:
            box = np.linspace(-0.3, 0.3, 7)
            offsets = np.broadcast_to(
                np.array(list(itertools.product(box, repeat=3)))[:, None, :], (len(box) ** 3, len(finals), 3)
            )
            for i in missing:  # one episode at a time: 343 x F candidates per branch
                pre_i, ok_i = self._pre_candidates(np.array([i]), offsets, move)
                chosen[i], found[i] = (x[0] for x in self._nearest(start[[i]], pre_i, ok_i, keep))
        #: Episodes without any pre-point (N,).
        self.no_pre = ~found
        return chosen

    def _pre_candidates(self, rows: np.ndarray, offsets: np.ndarray, move: np.ndarray):
        """Landing points goal branch + offsets (O, F, 3) with final moves ``move`` (F, 3):
        pre-points (R, 4*O*F, 3) and whether each gives a fast entry from outside (R, 4*O*F)."""
        goal = self.task.goal[rows]
        r = len(rows)
        land = self.goal_q[rows][:, :, None, None, :] + offsets  # (R, 4, O, F, 3)
        pre = land - move
        land, pre = land.reshape(r, -1, 3), pre.reshape(r, -1, 3)
        valid = np.repeat(self.goal_q[rows][:, :, 0] < FAR / 10, offsets.shape[0] * offsets.shape[1], axis=1)
        for qq in (land, pre):
            valid &= np.all((qq >= robot.JOINT_LOW) & (qq <= robot.JOINT_HIGH), axis=-1)
        p_land, p_pre = robot.flange_position(land), robot.flange_position(pre)
        g = goal[:, None]
        ok = (
            valid
            & (error(p_land, g) < GOAL_TOLERANCE - ENTRY_MARGIN)
            & (error(p_pre, g) >= GOAL_TOLERANCE + ENTRY_MARGIN)
            & (distance(p_land, p_pre) > FAST_STEP_DISTANCE + ENTRY_MARGIN)
        )
        return pre, ok

    def _nearest(self, start: np.ndarray, pre: np.ndarray, ok: np.ndarray, keep: int):
        """The ``keep`` valid pre-points nearest to ``start`` per row (padded far away) and
        whether a row has any."""
        cost = np.where(ok, nearest_steps(start[:, None, :], pre[:, :, None, :], self.settings.step), np.inf)
        order = np.argsort(cost, axis=1)[:, :keep]
        chosen = np.take_along_axis(pre, order[..., None], axis=1)
        chosen_ok = np.take_along_axis(ok, order, axis=1)
        return np.where(chosen_ok[..., None], chosen, FAR), ok.any(axis=1)

    def targets(self, rows):
        return self.pre_q[rows]

    def cost_to_go(self, rows, q, phase_after):
        return nearest_steps(q, self.pre_q[rows][:, None], self.settings.step)

    def failure_note(self, row, timed_out):
        if self.no_ik[row]:
            return super().failure_note(row, timed_out)
        if self.no_pre[row]:
            return "no joint vector one step before the goal gives a fast (> 0.07 m) entry"
        return (
            "time limit: no fast entry found within 50 steps"
            if timed_out
            else "ended without success (slow arrival)"
        )


class VelocityTask(Task):
    """Task 3: reach the goal with a step distance v > 0.07 m (observation: theta, xyz, v, goal).

    Arriving in the goal region ends the episode either way (otherwise hovering would farm the
    +1 of a slow arrival); only a fast arrival counts as success.
    """

    name = "velocity"
    env_id = "conseq/UR5eVelocity-v0"
    goal_layout = VelocityGoals
    plan_guide = VelocityGuide
    #: Observation column of the step distance v [m] of the step that led here.
    velocity_column: int = 6
    goal_columns = slice(7, 10)

    @property
    def own_dim(self) -> int:
        return 10

    def score(self, next_obs, goal, phase):
        d, e = distance_error(next_obs[..., robot.FLANGE], goal)
        velocity = next_obs[..., self.velocity_column]
        return velocity_reward(e, d, velocity), e < GOAL_TOL

    def evaluate(self, ee_pos, step_distance):
        d, e = distance_error(ee_pos, self.goal)
        arrived = e < GOAL_TOL
        fast = step_distance > FAST
        # A copy: the caller keeps step_distance (the observation's v) and resets it in place.
        info = {"distance": d, "error": e, "velocity": step_distance.copy(), "fast": fast}
        return velocity_reward(e, d, step_distance), arrived, arrived & fast, info

    def outcome(self, rows, p_prev, p, phase):
        arrived = error(p, self.goal[rows][:, None, :]) < GOAL_TOL
        return arrived & (distance(p, p_prev) > FAST), arrived, phase

    def reset_info(self):
        return {"velocity": np.zeros(self.num_envs), "fast": np.zeros(self.num_envs, dtype=bool)}

    def observation_parts(self, step_distance):
        return [step_distance[:, None], self.goal]

    def part_names(self):
        return ["step distance [m]", *(f"goal {c} [m]" for c in "xyz")]

    def observation_bounds(self):
        low, high = goal_bounds()
        return np.concatenate([[0.0], low]), np.concatenate([[MAX_STEP_DISTANCE], high])
