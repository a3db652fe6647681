"""The Stable-Baselines3 adapter trains, and its exploration really avoids Brownian steps."""

import gymnasium as gym
import numpy as np
import pytest

import conseq  # noqa: F401  (registers the environments)
from conseq.approx import FKApproximator
from conseq.deploy.sb3 import ConsequentialSAC

SMALL = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 200, "batch_size": 64, "seed": 0}


def _consequential_fraction(model, n):
    buffer = model.replay_buffer
    obs, actions = buffer.observations[:n, 0], buffer.actions[:n, 0]
    predicted = FKApproximator().predict(obs.astype(np.float64), actions.astype(np.float64))
    return float((np.linalg.norm(predicted - obs[:, 3:6], axis=1) > 0.05).mean())


@pytest.mark.parametrize("selection", ["def1", "def2"])
def test_consequential_sac_trains_and_selects(selection):
    env = gym.make("conseq/UR5eReach-v0")
    model = ConsequentialSAC("MlpPolicy", env, selection=selection, approx="fk", **SMALL)
    model.learn(total_timesteps=400)
    assert model.num_timesteps == 400
    stats = model.selection_stats
    assert stats["steps"] == 400 and 400 <= stats["draws"] <= 4000
    if selection == "def1":
        plain = ConsequentialSAC("MlpPolicy", gym.make("conseq/UR5eReach-v0"), selection="none", **SMALL)
        plain.learn(total_timesteps=400)
        # the executed, stored actions: nearly all non-Brownian, clearly more than plain SAC's
        assert _consequential_fraction(model, 400) >= 0.95
        assert _consequential_fraction(model, 400) > _consequential_fraction(plain, 400) + 0.15
