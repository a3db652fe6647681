"""The peers' screening grid (benchmarks/peers_grid.toml) loads, and every configuration in it
builds its peer through SB3's (and sb3-contrib's) own constructor checks on the goal-dictionary
environment it screens on."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

BENCHMARKS = Path(__file__).parent.parent / "benchmarks"


@pytest.fixture(scope="module")
def peers():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        yield importlib.import_module("peers")
    finally:
        sys.path.remove(str(BENCHMARKS))


def test_the_grid_holds_eight_configurations_per_peer_and_the_starting_point(peers):
    grid = peers.load_grid()
    assert set(grid) == {"sac_her", "tqc_her"}
    for configs in grid.values():
        assert "zoo" in configs and len(configs) >= 9  # the starting point and 8 around it


def test_an_unknown_grid_key_is_named(peers, tmp_path):
    bad = tmp_path / "grid.toml"
    bad.write_text("[sac_her.x]\nlearning_rat = 1e-3\n")
    with pytest.raises(ValueError, match=r"\[sac_her.x\] has unknown key 'learning_rat'"):
        peers.load_grid(bad)


def test_every_configuration_builds_its_peer(peers):
    grid = peers.load_grid()
    for peer, configs in grid.items():
        for i, config in enumerate(configs):  # each task and hindsight semantics on half of them
            task = peers.SCREEN_TASKS[i % 2]
            her = peers.HER_SEMANTICS[(i // 2) % 2]
            job = peers.Job(task, peer, "relative", 0, 10, config, her)
            arguments = peers.model_arguments(job)
            raw = DummyVecEnv([lambda task=task: peers.make_env(task, "relative", 0)])
            venv = peers.normalizer(raw, job, arguments["gamma"])
            model = peers._model(job, venv, buffer_size=1000)  # the buffer's memory, not its kind
            assert model.gamma == arguments["gamma"] and model.batch_size == arguments["batch_size"]
            assert type(model.replay_buffer) is arguments["replay_buffer_class"]
            assert type(model.policy.actor.features_extractor).__name__ == "RelativeGoalExtractor", job.name
