"""Two pieces for Stable-Baselines3's hindsight replay on conseq's goal dictionaries, so that a
peer (SAC or TQC + ``HerReplayBuffer``) gets what the strong recipe gets (docs/sb3.md):

- :class:`TerminatingHerReplayBuffer`: SB3's ``HerReplayBuffer`` keeps a transition's stored
  ``done`` when it relabels the goal. These tasks end on arrival, so a relabeled transition that
  reached its new goal would be bootstrapped past; this subclass asks the environment's
  ``compute_terminated`` for the relabeled goal instead, as conseq's own sampler does.
- :class:`RelativeGoalExtractor`: the goal relative to the flange (each target point of
  ``desired_goal`` minus the flange, ``achieved_goal[:3]``), computed inside the policy from the
  two goals, so that it follows a relabeled goal (in ``observation`` it would go stale).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.torch_layers import CombinedExtractor
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize


class TerminatingHerReplayBuffer(HerReplayBuffer):
    """``HerReplayBuffer`` whose relabeled transitions end where the relabeled goal is met
    (``env.compute_terminated(next achieved goal, new desired goal)``); real transitions keep
    their stored ``done``."""

    def _sample_goals(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        goals = super()._sample_goals(batch_indices, env_indices)
        self._relabeled_goals = goals
        return goals

    def _get_virtual_samples(
        self, batch_indices: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        samples = super()._get_virtual_samples(batch_indices, env_indices, env)
        achieved = self.next_observations["achieved_goal"][batch_indices, env_indices]
        terminated = self.env.env_method(
            "compute_terminated", achieved, self._relabeled_goals, None, indices=[0]
        )[0]
        dones = self.to_torch(np.asarray(terminated, dtype=np.float32).reshape(-1, 1))
        return samples._replace(dones=dones)


class RelativeGoalExtractor(CombinedExtractor):
    """SB3's ``CombinedExtractor`` (every key flattened and concatenated) plus the desired goal's
    target points relative to the flange: ``desired_goal[3k:3k+3] - achieved_goal[:3]`` for each
    of its ``goal_dim // 3`` points (reach and velocity: the goal; via point: goal, then via
    point) [m]. The goals must reach the policy unnormalised (``VecNormalize(norm_obs_keys=
    ["observation"])``) for the difference to be the flange's offset."""

    def __init__(self, observation_space: gym.spaces.Dict, **kwargs) -> None:
        super().__init__(observation_space, **kwargs)
        self.points = observation_space["desired_goal"].shape[0] // 3
        self._features_dim += 3 * self.points

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        desired = observations["desired_goal"][:, : 3 * self.points].reshape(-1, self.points, 3)
        relative = desired - observations["achieved_goal"][:, None, :3]
        return torch.cat([super().forward(observations), relative.flatten(1)], dim=1)
