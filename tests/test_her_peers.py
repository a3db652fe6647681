"""The pieces that give SB3's hindsight peers the recipe's semantics: termination recomputed for
relabeled goals, and the goal relative to the flange computed from the goals."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from conseq import ENV_IDS
from conseq.deploy.her import RelativeGoalExtractor, TerminatingHerReplayBuffer
from conseq.env.wrappers import GoalDictWrapper


def _venv(task: str):
    return DummyVecEnv([lambda: GoalDictWrapper(gym.make(ENV_IDS[task]))])


def test_relabeled_transitions_terminate_where_the_new_goal_is_met():
    venv = _venv("reach")
    model = SAC(
        "MultiInputPolicy",
        venv,
        replay_buffer_class=TerminatingHerReplayBuffer,
        replay_buffer_kwargs={"goal_selection_strategy": "future", "n_sampled_goal": 4},
        learning_starts=400,
        seed=0,
        device="cpu",
    )
    model.learn(300)  # random steps only: the buffer fills, no update
    buffer = model.replay_buffer
    rng_batch = buffer.sample(512)
    assert rng_batch.dones.shape == (512, 1)
    # Relabeled with "future" goals, some transitions reach their new goal: they end there.
    indices = np.flatnonzero(buffer.ep_length[: buffer.pos, 0] > 0)[:200]
    samples = buffer._get_virtual_samples(indices, np.zeros_like(indices))
    achieved = buffer.next_observations["achieved_goal"][indices, 0]
    expected = venv.env_method("compute_terminated", achieved, buffer._relabeled_goals, None, indices=[0])[0]
    np.testing.assert_array_equal(samples.dones.numpy().ravel(), expected.astype(np.float32))
    assert 0 < expected.sum() < len(indices)
    stored = buffer.dones[indices, 0]
    assert (expected != stored).any()  # the stored done would have been wrong for some


def test_the_relative_goal_follows_the_goals():
    venv = _venv("via_point")
    extractor = RelativeGoalExtractor(venv.observation_space)
    assert extractor.points == 2
    obs = {key: torch.as_tensor(value, dtype=torch.float32) for key, value in venv.reset().items()}
    features = extractor(obs)
    assert features.shape == (1, extractor.features_dim)
    desired, achieved = obs["desired_goal"][0], obs["achieved_goal"][0]
    np.testing.assert_allclose(features[0, -6:-3], desired[:3] - achieved[:3], atol=1e-6)
    np.testing.assert_allclose(features[0, -3:], desired[3:6] - achieved[:3], atol=1e-6)
    moved = dict(obs, desired_goal=obs["desired_goal"] + torch.tensor([0.1, 0, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(extractor(moved)[0, -6] - features[0, -6], 0.1, atol=1e-6)
