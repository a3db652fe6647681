"""Runs written by earlier versions keep working: ``tests/data/run_v0`` is a velocity run (strong
recipe, tiny networks, two agents) stopped at its first checkpoint, and ``tests/data/policy_v0.pt``
its policy after resuming, both written at commit ebb6497 (before the package's subpackages);
``run_v0_expected.json`` holds what resuming it and the policy gave there."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from conseq.deploy.policy import TrainedPolicy
from conseq.run.train import resume

DATA = Path(__file__).parent / "data"
EXPECTED = json.loads((DATA / "run_v0_expected.json").read_text())


def test_an_old_checkpoint_resumes_to_the_same_episodes(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(DATA / "run_v0", run)
    before = pd.read_parquet(run / "episodes.parquet")
    resume(run)
    episodes = pd.read_parquet(run / "episodes.parquet").sort_values(["seed", "episode"])
    assert len(episodes) == 12 and len(before) < 12
    np.testing.assert_allclose(episodes["return"], EXPECTED["returns"], rtol=1e-4)
    assert json.loads((run / "status.json").read_text())["state"] == "finished"


def test_an_old_policy_file_acts_as_it_did():
    policy = TrainedPolicy(DATA / "policy_v0.pt", seed=1)
    assert policy.task == "velocity"
    obs, _ = policy.make_env().reset(seed=7_000_000)
    actions = policy.act(np.stack([obs, obs * 0.9]))
    np.testing.assert_allclose(actions, EXPECTED["policy_seed1_reset7000000_actions"], atol=1e-5)


def test_the_public_import_paths_of_earlier_versions_still_work():
    import gymnasium as gym

    import conseq
    from conseq.deploy.policy import TrainedPolicy as Moved
    from conseq.deploy.sb3 import ConsequentialSAC as MovedSAC
    from conseq.policy import TrainedPolicy as Public
    from conseq.sb3 import ConsequentialSAC, make_vec_env

    assert Public is Moved and ConsequentialSAC is MovedSAC
    assert make_vec_env("conseq/UR5eReach-v0", 2, seed=0).reset().shape == (2, 9)
    for env_id in ("conseq/UR5eReach-v0", "conseq/UR5eViaPoint-v0", "conseq/UR5eVelocity-v0"):
        assert env_id in conseq.ENV_IDS.values() and gym.make(env_id).reset(seed=0)[0].ndim == 1
