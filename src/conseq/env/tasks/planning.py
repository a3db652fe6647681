"""What a task tells the planner (:mod:`conseq.env.planner`): where to head in joint space, and how far
it still is.

The planner is task-blind: it tries a grid of actions, scores each with the task's own
:meth:`~conseq.env.tasks.base.Task.outcome` and, where the episode goes on, with the cost-to-go of the
task's :class:`PlanGuide`. The base guide heads for the goal's inverse-kinematics branches, which
is all a task with one target needs; a task with more (the via point first, or a pre-point before
a fast entry) subclasses it in its own module.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from conseq.env import robot

if TYPE_CHECKING:
    from conseq.env.tasks.base import Task

#: Joint vector [rad] that stands in for a missing inverse-kinematics branch: far from everything.
FAR = 1e3


def action_grid(n: int) -> np.ndarray:
    """The n^3 actions with n evenly spaced values in [-1, 1] per joint, shape (n^3, 3)."""
    values = np.linspace(-1.0, 1.0, n)
    return np.array(list(itertools.product(values, repeat=3)))


def grid_faces(grid: np.ndarray) -> np.ndarray:
    """The actions of ``grid`` (:func:`action_grid`) with some joint at full speed, shape (F, 3)."""
    return grid[np.abs(grid).max(axis=1) == 1.0]


def step_costs(q: np.ndarray, targets: np.ndarray, step: float = robot.ACTION_SCALE) -> np.ndarray:
    """Joint-space distance in steps from q (..., 3) to each of targets (..., K, 3): the Chebyshev
    norm over the joint change of one full step (``step`` [rad]), plus a small Euclidean
    tie-break. Shape (..., K)."""
    diff = np.abs(q[..., None, :] - targets)
    return diff.max(axis=-1) / step + 1e-3 * np.sqrt((diff * diff).sum(axis=-1))


def nearest_steps(q: np.ndarray, targets: np.ndarray, step: float = robot.ACTION_SCALE) -> np.ndarray:
    """:func:`step_costs` to the nearest of the K targets. Shape (...)."""
    return step_costs(q, targets, step).min(axis=-1)


def joint_targets(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse-kinematics branches (N, 4, 3) [rad] of points (N, 3) [m], missing ones
    :data:`FAR` away, and whether a point has any (N,)."""
    q, ok = robot.inverse_kinematics(points)
    return np.where(ok[..., None], q, FAR), ok.any(axis=1)


@dataclass(frozen=True)
class PlanSettings:
    """The planner's model of a step and its search, as the guides need them."""

    #: Joint change [rad] of a step of unit action, as the arm carries it out.
    step: float
    #: Joint change [rad] per unit action of a last step taken at speed (a streamed servo that
    #: keeps its action carries out all of it).
    arrival_step: float
    #: The search's actions (G, 3) (:func:`action_grid`).
    grid: np.ndarray
    #: Pre-points kept per episode, for tasks whose guide lists them.
    pre_points: int = 16


class PlanGuide:
    """Joint-space targets and cost-to-go of one task's episodes, set up at reset.

    The base guide heads for the nearest inverse-kinematics branch of the goal; the cost-to-go is
    the joint-space Chebyshev distance to it in steps (:func:`nearest_steps`).
    """

    #: Search depth [steps]: one step suffices to follow a cost-to-go to the goal.
    lookahead: ClassVar[int] = 1

    def __init__(self, task: Task, start: np.ndarray, settings: PlanSettings) -> None:
        """``start``: the episodes' joints [rad] (N, 3) at reset."""
        self.task = task
        self.settings = settings
        self.goal_q, found = joint_targets(task.goal)
        #: Episodes where a target has no inverse-kinematics solution (N,).
        self.no_ik = ~found

    def targets(self, rows: np.ndarray) -> np.ndarray:
        """The joint vectors (R, K, 3) [rad] that episodes ``rows`` head for now: the straight
        move to the nearest is one of the search's candidates."""
        return self.goal_q[rows]

    def cost_to_go(self, rows: np.ndarray, q: np.ndarray, phase_after: np.ndarray) -> np.ndarray:
        """Steps still to go (R, C) after candidate steps to joints ``q`` (R, C, 3) [rad] in
        episodes ``rows`` that leave them in via phase ``phase_after`` (R, C)."""
        return nearest_steps(q, self.goal_q[rows][:, None], self.settings.step)

    def failure_note(self, row: int, timed_out: bool) -> str:
        """Why episode ``row`` ended without success (``timed_out``: it was still running at
        the time limit)."""
        if self.no_ik[row]:
            return "no inverse-kinematics solution found for a target"
        return "time limit: not solved within 50 steps" if timed_out else "ended without success"
