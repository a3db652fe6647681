"""The bridge to a real arm (conseq.deploy.bridge, ``conseq bridge``), against the MuJoCo stand-in."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils import seeding
from typer.testing import CliRunner

from conseq.cli import app
from conseq.deploy import bridge
from conseq.deploy.policy import TrainedPolicy
from conseq.env.batch import TaskBatch
from conseq.run.config import load_config
from conseq.run.train import train

pytest.importorskip("mujoco")

TINY = [
    "episodes=3",
    'seeds="0"',
    "sac.hidden=[16]",
    "sac.warmup_steps=50",
    "eval_episodes=0",
    "tensorboard=false",
    "task_options.goal_relative=true",
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """Finished tiny runs: ``joint`` (velocity, the command in its observation), ``task`` (task
    space), and ``soft`` (``joint`` relabelled as trained on the soft servo)."""
    d = tmp_path_factory.mktemp("bridge")
    train(
        load_config(assignments=[*TINY, 'task="velocity"', "task_options.command_in_obs=true"]), d / "joint"
    )
    train(load_config(assignments=[*TINY, 'task_options.action_space="task"']), d / "task")
    shutil.copytree(d / "joint", d / "soft")
    config = json.loads((d / "soft" / "config.json").read_text())
    config.update(backend="mujoco", backend_options={"servo": "soft"})
    (d / "soft" / "config.json").write_text(json.dumps(config))
    return d


def _evaluate_flange(policy: TrainedPolicy, seed: int) -> np.ndarray:
    """The flange after each step of episode ``seed`` on the MuJoCo backend, as conseq evaluate runs it."""
    batch = TaskBatch(policy.task, 1, "mujoco", policy.task_options)
    batch.reset(np.array([0]), [seeding.np_random(seed)[0]])
    flange = [batch.ee_pos[0].copy()]
    for _ in range(50):
        _, terminated, _, _ = batch.step(np.clip(policy.act(batch.observation()), -1, 1).astype(np.float64))
        flange.append(batch.ee_pos[0].copy())
        if terminated[0]:
            break
    return np.array(flange)


def test_the_bridge_moves_the_stand_in_where_conseq_evaluate_would(runs):
    policy = TrainedPolicy(runs / "joint")
    config = json.loads((runs / "joint" / "config.json").read_text())
    stand_in = bridge.MujocoStandIn()
    episodes = bridge.drive(policy, config, stand_in, stand_in, [2_000_000, 2_000_001])
    for episode in episodes:
        expected = _evaluate_flange(policy, episode.seed)
        assert episode.flange.shape == expected.shape
        np.testing.assert_allclose(episode.flange, expected, atol=1e-6)
    assert stand_in.calls == 100 * sum(e.steps for e in episodes)  # one servoJ per 2 ms


def test_dry_run_prints_every_command_it_would_send(runs):
    res = CliRunner().invoke(app, ["bridge", str(runs / "joint"), "--dry-run"])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0].startswith("moveJ([") and lines[-2].startswith("servoStop(")
    steps = int(lines[-1].split(", ")[-1].split()[0])
    servo = [line for line in lines if line.startswith("servoJ([")]
    assert len(servo) == 100 * steps
    assert servo[0].endswith(", 0, 0, 0.002, 0.05, 500)") and len(servo[0].split("], ")[0].split(",")) == 6


@pytest.mark.parametrize(
    ("run", "extra", "message"),
    [
        ("task", [], "action_space='task'"),
        ("soft", [], "servo 'soft'"),
        ("joint", ["--dry-run", "--robot-ip", "10.0.0.2"], "not both"),
        ("joint", ["--gain", "50"], "gain"),
        ("joint", ["--lookahead-time", "0.5"], "lookahead_time"),
    ],
)
def test_the_bridge_refuses_what_it_does_not_send_in_one_line(runs, run, extra, message):
    res = CliRunner().invoke(app, ["bridge", str(runs / run), *extra])
    assert res.exit_code == 2
    assert res.output.count("\n") == 1 and res.output.startswith("error: ") and message in res.output


def test_a_protective_stop_ends_the_run_with_one_line(runs):
    policy = TrainedPolicy(runs / "joint")
    config = json.loads((runs / "joint" / "config.json").read_text())
    stand_in = bridge.MujocoStandIn()
    stand_in.isProtectiveStopped = lambda: True
    with pytest.raises(bridge.BridgeError, match="protective stop"):
        bridge.drive(policy, config, stand_in, stand_in, [0])
