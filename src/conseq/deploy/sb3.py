"""Stable-Baselines3 adapter: ``ConsequentialSAC`` is SB3's SAC with consequential action selection.

Switching the method on is one line::

    from conseq.sb3 import ConsequentialSAC
    model = ConsequentialSAC("MlpPolicy", env, selection="def1", approx="fk")

Each environment step it draws K candidate actions (uniform during SB3's warm-up, the policy
afterwards), lets the same selectors as ``conseq train`` pick one, and stores the executed action
in the replay buffer. Everything else (updates, logging, saving) is SB3's own. The environment
must be a conseq environment (``conseq/UR5e*-v0``, or :func:`make_vec_env`'s native VecEnv):
definition 2 reads the current target from it.

:func:`make_vec_env` (from :mod:`conseq.deploy.sb3_vec`) builds an SB3 VecEnv over the native vector
environment, with goal dictionaries for HER on request (``goal_dict=True``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.noise import ActionNoise

from conseq.approx import make_approximator
from conseq.deploy.sb3_vec import ConseqVecEnv, make_vec_env
from conseq.env import robot
from conseq.learn.selection import SelectionContext, make_selector

__all__ = ["ConseqVecEnv", "ConsequentialSAC", "make_vec_env"]


class ConsequentialSAC(SAC):
    """SB3 SAC whose exploration picks consequential actions.

    Args:
        selection: 'def1', 'def2' or 'none'.
        approx: state approximator name ('fk', 'mlp', 'learned'); ``approx_path`` for fitted ones.
        num_draws: K, the most candidate draws per step.
        selection_options: further selector arguments (``threshold``; ``omega_start``, ...).
        *args, **kwargs: as for ``stable_baselines3.SAC``.
    """

    def __init__(
        self,
        *args: Any,
        selection: str = "def1",
        approx: str = "fk",
        approx_path: str | None = None,
        num_draws: int = 10,
        selection_options: dict | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        # The environment's action space (its task option action_space): fk predicts its step.
        space = self.env.get_attr("batch")[0].action_space if self.env is not None else "joint"
        approximator = (
            None if selection == "none" else make_approximator(approx, path=approx_path, action_space=space)
        )
        options = {} if selection == "none" else {"num_draws": num_draws, **(selection_options or {})}
        self.selector = make_selector(selection, approximator, **options)
        self.selection_stats = {"steps": 0, "draws": 0, "unqualified": 0}

    def _candidates(self, k: int, n_envs: int, warmup: bool) -> np.ndarray:
        if warmup:
            return np.array([[self.action_space.sample() for _ in range(k)] for _ in range(n_envs)])
        obs = torch.as_tensor(self._last_obs, device=self.device).repeat_interleave(k, dim=0)
        with torch.no_grad():
            actions = self.actor(obs, deterministic=False)
        return actions.cpu().numpy().reshape(n_envs, k, -1)

    def _targets(self) -> np.ndarray:
        """The current target (n_envs, 3) [m] of each environment (task 2: the via point in its phase)."""
        venv = self.env.unwrapped
        if isinstance(venv, ConseqVecEnv):  # one engine for all environments
            return venv.vector_env.batch.task.target
        return np.stack([b.task.target[0] for b in self.env.get_attr("batch")])

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        warmup = self.num_timesteps < learning_starts
        candidates = self._candidates(self.selector.num_draws, n_envs, warmup).astype(np.float64)
        if warmup:
            candidates = self.policy.scale_action(candidates)
        obs = np.asarray(self._last_obs, dtype=np.float64)
        target = self._targets()
        context = SelectionContext(obs, obs[:, robot.FLANGE], target, np.full(n_envs, self._episode_num))
        chosen = self.selector.select(candidates, context)
        self.selection_stats["steps"] += n_envs
        self.selection_stats["draws"] += int(chosen.draws.sum())
        self.selection_stats["unqualified"] += int((~chosen.qualified).sum())
        scaled = chosen.action.astype(np.float32)
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled), scaled
