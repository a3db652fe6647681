"""Gymnasium wrappers for the conseq environments.

:class:`GoalDictWrapper` gives one task environment Gymnasium-Robotics' goal-env interface, for
hindsight relabeling (SB3's ``HerReplayBuffer``)::

    env = GoalDictWrapper(gym.make("conseq/UR5eViaPoint-v0", phase_in_obs=True))

The layouts of the goals and why they hold what they do: :mod:`conseq.env.goals`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from conseq.env.envs import UR5eTaskEnv
from conseq.env.goals import GoalLayout, make_goal_layout


class GoalDictWrapper(gym.Wrapper):
    """A conseq task environment with ``Dict(observation, achieved_goal, desired_goal)``
    observations and the goal-env methods ``compute_reward``, ``compute_terminated`` and
    ``compute_truncated`` (vectorised over leading axes; see :mod:`conseq.env.goals`).

    Rewards, terminations and infos are the wrapped environment's own; for every step
    ``reward == compute_reward(obs["achieved_goal"], obs["desired_goal"], info)`` and likewise for
    ``terminated``; ``compute_truncated`` is False (the time limit is ``TimeLimit``'s).

    Args:
        env: a conseq environment (``gym.make("conseq/UR5e...-v0", ...)`` or ``UR5eTaskEnv``),
            without ``goal_relative`` (ValueError).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, UR5eTaskEnv):
            raise ValueError(f"GoalDictWrapper wraps conseq environments, got {type(base).__name__}")
        self._batch = base.batch
        #: The task's goal layout (what the goal vectors hold).
        self.goals: GoalLayout = make_goal_layout(self._batch.task)
        self.observation_space = self.goals.spaces(env.observation_space)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._observe(obs, np.zeros(1)), info

    def step(self, action):
        phase = self._batch.task.phase()  # the phase this step is scored in
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(obs, phase), reward, terminated, truncated, info

    def _observe(self, obs: np.ndarray, phase: np.ndarray) -> dict[str, np.ndarray]:
        batch = self._batch
        goals = self.goals.observe(
            obs[None], batch.ee_pos, batch.step_distance, phase, self.goals.desired(batch.task)
        )
        return {key: value[0] for key, value in goals.items()}

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """See :meth:`conseq.env.goals.GoalLayout.compute_reward`."""
        return self.goals.compute_reward(achieved_goal, desired_goal, info)

    def compute_terminated(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """See :meth:`conseq.env.goals.GoalLayout.compute_terminated`."""
        return self.goals.compute_terminated(achieved_goal, desired_goal, info)

    def compute_truncated(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> np.ndarray:
        """See :meth:`conseq.env.goals.GoalLayout.compute_truncated`."""
        return self.goals.compute_truncated(achieved_goal, desired_goal, info)
