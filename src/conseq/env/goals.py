"""Goal dictionaries for hindsight relabeling (HER): each task's observation split into
Gymnasium-Robotics' ``observation``, ``achieved_goal`` and ``desired_goal``, and its reward as
vectorised ``compute_reward(achieved_goal, desired_goal, info)`` (with ``compute_terminated`` and
``compute_truncated``) that equal what the environment's own step returns.

HER (SB3's ``HerReplayBuffer``) replaces a stored desired goal by an achieved goal of a later
step of the same episode and scores the transition with ``compute_reward(next achieved goal, new
desired goal)`` alone (SB3 passes empty infos by default). So both goals have one layout, and the
achieved goal carries everything else the task's reward depends on:

=========  =============================================  ============================================
task       desired_goal (what the task asks)              achieved_goal (after a step)
=========  =============================================  ============================================
reach      goal xyz [m] (3)                               flange xyz [m] (3)
via_point  goal g1 xyz, via point g2 xyz [m], via         flange xyz, the episode's via point g2 xyz
           required (1.0) (7)                             [m], via phase of the step (1.0 if g2 was
                                                          reached before it, else 0.0) (7)
velocity   goal xyz [m], step distance an arrival must    flange xyz [m], the step's distance v [m]
           exceed, 0.07 m (4)                             (0 after a reset) (4)
=========  =============================================  ============================================

Each task's layout is a :class:`GoalLayout` subclass in the task's own module (its class's
``goal_layout``). With the task's own desired goals the rewards are eqs 3.6, 3.7-3.8 and 3.11
exactly. Relabeled goals extend each task to a family that the same rules score:

* via point: g2 is constant over an episode, so a relabeled goal keeps it and only g1 moves; the
  phase depends on g2 alone, so the stored phases stay true. The last entry is the relabeled
  step's phase: a goal achieved after passing g2 (1.0) is the task with g1 moved; one achieved
  before (0.0) means "via point not required", scored in the goal phase throughout (10 at g1,
  else -d to g1);
* velocity: the threshold becomes the achieved step's own distance, so arriving at that point
  faster than that step did earns 10 (the step itself, not faster than itself, earns 1).

``compute_truncated`` is False everywhere, as in Gymnasium-Robotics' Fetch: the one truncation is
the 50-step time limit, which no goal changes. The dictionary's ``observation`` is the task's flat
observation without its target points (goal; via point), which the goals carry; the via phase
flag (``phase_in_obs``) stays. ``goal_relative`` observations are refused: their columns would
not follow relabeled goals. Goals are float64 (as Fetch's), so rewards equal the step's bitwise.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np

from conseq.env import robot

if TYPE_CHECKING:
    from conseq.env.tasks.base import Task

#: The keys of a goal dictionary, as Gymnasium-Robotics' GoalEnv requires them.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


class GoalLayout(ABC):
    """One task's goal dictionaries over a batch of N environments (see the module docstring)."""

    #: Length of the achieved and desired goal vectors.
    goal_dim: ClassVar[int]

    def __init__(self, task: Task) -> None:
        if task.goal_relative:
            raise ValueError(
                "goal dictionaries do not combine with goal_relative=True: its columns would not "
                "follow relabeled goals (the goals are in desired_goal)"
            )
        self.task_name = task.name
        keep = np.ones(task.observation_dim, dtype=bool)
        for columns in self._point_columns(task):
            keep[columns] = False
        #: Columns of the flat observation that make the dictionary's ``observation``.
        self.observation_columns = np.flatnonzero(keep)

    def _point_columns(self, task: Task) -> list[slice]:
        return [task.goal_columns]

    def goal_space(self) -> gym.spaces.Box:
        """The Box both goals lie in (float64): flange bounds for points, then the extra entries."""
        low, high = self._extra_bounds()
        points = (self.goal_dim - len(low)) // 3
        return gym.spaces.Box(
            np.concatenate([np.tile(-robot.EE_BOUND, points), low]),
            np.concatenate([np.tile(robot.EE_BOUND, points), high]),
            dtype=np.float64,
        )

    def _extra_bounds(self) -> tuple[list[float], list[float]]:
        return [], []

    def spaces(self, observation_space: gym.spaces.Box) -> gym.spaces.Dict:
        """The goal-dictionary space of a task whose flat observation space is ``observation_space``."""
        cols = self.observation_columns
        observation = gym.spaces.Box(
            observation_space.low[cols], observation_space.high[cols], dtype=observation_space.dtype
        )
        goal = self.goal_space()
        return gym.spaces.Dict({"observation": observation, "achieved_goal": goal, "desired_goal": goal})

    @abstractmethod
    def desired(self, task: Task) -> np.ndarray:
        """The desired goals (N, goal_dim) of the task's current episodes (a fresh array)."""

    @abstractmethod
    def achieved(
        self, ee_pos: np.ndarray, step_distance: np.ndarray, phase: np.ndarray, desired: np.ndarray
    ) -> np.ndarray:
        """Achieved goals (N, goal_dim) after a step to flange ``ee_pos`` (N, 3) [m] covering
        ``step_distance`` (N,) [m], scored in via phase ``phase`` (N,) (1.0: g2 reached before the
        step) in episodes with desired goals ``desired``."""

    def observe(
        self,
        observation: np.ndarray,
        ee_pos: np.ndarray,
        step_distance: np.ndarray,
        phase: np.ndarray,
        desired: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """The goal dictionary of N flat observations (N, dim) (arguments as for :meth:`achieved`)."""
        return {
            "observation": observation[:, self.observation_columns],
            "achieved_goal": self.achieved(ee_pos, step_distance, phase, desired),
            "desired_goal": desired,
        }

    def _goals(self, name: str, achieved_goal: Any, desired_goal: Any) -> tuple[np.ndarray, np.ndarray]:
        achieved = np.asarray(achieved_goal, dtype=np.float64)
        desired = np.asarray(desired_goal, dtype=np.float64)
        k = self.goal_dim
        try:
            ok = achieved.shape[-1:] == (k,) and desired.shape[-1:] == (k,)
            np.broadcast_shapes(achieved.shape, desired.shape)
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(
                f"{name}: achieved_goal has shape {achieved.shape} and desired_goal shape "
                f"{desired.shape}; {self.task_name} goals have shape (..., {k}) with broadcastable batch "
                "dimensions"
            )
        return achieved, desired

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """The task's reward of steps that reached ``achieved_goal`` while asked for
        ``desired_goal`` (..., goal_dim); float64 (...,). ``info`` is not needed (the goals carry
        everything); ValueError for goals of the wrong shape."""
        return self._score(*self._goals("compute_reward", achieved_goal, desired_goal))[0]

    def compute_terminated(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """Whether those steps end the episode by completing the task (bool (...,))."""
        return self._score(*self._goals("compute_terminated", achieved_goal, desired_goal))[1]

    def compute_truncated(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """False (...,): no goal truncates an episode (the time limit is the wrappers')."""
        achieved, desired = self._goals("compute_truncated", achieved_goal, desired_goal)
        return np.zeros(np.broadcast_shapes(achieved.shape, desired.shape)[:-1], dtype=bool)

    @abstractmethod
    def _score(self, achieved: np.ndarray, desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reward and termination of checked goal arrays."""


def make_goal_layout(task: Task) -> GoalLayout:
    """The goal layout of ``task`` (its class's ``goal_layout``; ValueError for goal_relative
    observations)."""
    return task.goal_layout(task)
