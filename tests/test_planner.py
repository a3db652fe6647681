"""The planner with exact kinematics: it solves seeded episodes of the real environments, and
``conseq oracle`` rejects bad input with one line and exit 2."""

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

import conseq
from conseq.cli import app
from conseq.env.batch import TaskBatch
from conseq.env.planner import _Planner, fastest_entries, plan_episode, solve, step_fraction
from conseq.env.tasks import FAST_STEP_DISTANCE

SEED = 100


@pytest.mark.parametrize("task", list(conseq.ENV_IDS))
def test_planner_solves_seeded_episodes_of_the_real_env(task):
    result = solve(task, 6, SEED)
    assert result.success.all(), result.failures
    env = gym.make(conseq.ENV_IDS[task])
    for i in range(6):
        env.reset(seed=SEED + i)
        actions = result.actions[i, : result.steps[i]]
        assert not np.isnan(actions).any() and np.isnan(result.actions[i, result.steps[i] :]).all()
        for t, a in enumerate(actions):
            _, _, terminated, truncated, info = env.step(a.astype(np.float32))
            if t < len(actions) - 1:
                assert not (terminated or truncated)
        assert terminated and info["is_success"]
    env.close()


def test_plan_episode_is_solve_of_one():
    one = plan_episode("velocity", SEED + 3)
    many = solve("velocity", 4, SEED)
    np.testing.assert_array_equal(one.actions[0], many.actions[3])


def test_solve_rejects_bad_input():
    with pytest.raises(ValueError, match="valid tasks"):
        solve("bogus", 3)
    with pytest.raises(ValueError, match="positive"):
        solve("reach", 0)


def test_cli_prints_rate_and_writes_only_when_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["oracle", "--task", "reach", "--episodes", "3", "--seed", "5"])
    assert res.exit_code == 0, res.output
    assert "success 1.000 (3/3)" in res.output
    assert list(tmp_path.iterdir()) == []
    out = tmp_path / "r.json"
    res = CliRunner().invoke(app, ["oracle", "--task", "via_point", "--episodes", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert data["success_rate"] == 1.0 and data["episodes"] == 2 and data["failures"] == []


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--task", "bogus"], "unknown task 'bogus'; valid tasks: reach, via_point, velocity"),
        (["--task", "reach", "--episodes", "0"], "--episodes must be a positive integer, got 0"),
        (["--task", "reach", "--episodes", "-4"], "--episodes must be a positive integer, got -4"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(args, needle):
    res = CliRunner().invoke(app, ["oracle", *args])
    assert res.exit_code == 2
    assert res.output.strip() == f"error: {needle}"


def test_cli_bad_input_in_a_real_process():
    """No traceback, exit 2: our own one-line error, and typer's for a count that is no integer."""
    cmd = [sys.executable, "-m", "conseq", "oracle", "--task"]
    proc = subprocess.run(cmd + ["bogus"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "'bogus'" in proc.stderr
    proc = subprocess.run(cmd + ["reach", "--episodes", "many"], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--episodes" in proc.stderr


def test_on_mujoco_the_planner_models_the_servo_lag_and_runs_there():
    """The streamed servo carries out about 3/4 of a step from rest (its lag trails by a quarter
    of a step at speed); the soft servo about 63%. The planner's model and the episodes follow the
    backend, and every episode it solves under the soft servo admits a fast entry under that step
    model (the ceiling bounds it from above), while at the full step every episode does."""
    pytest.importorskip("mujoco")
    assert step_fraction() == 1.0
    assert 0.7 < step_fraction("mujoco", {"mode": "dynamic"}) < 0.85
    soft = {"mode": "dynamic", "servo": "soft"}
    fraction = step_fraction("mujoco", soft)
    assert 0.55 < fraction < 0.72
    result = solve("velocity", 12, 0, backend="mujoco", backend_options=soft)
    assert result.backend == "mujoco" and result.step_fraction == fraction
    assert result.to_dict()["backend_options"] == soft
    fastest = fastest_entries(12, 0, fraction, points=500)
    assert np.all(fastest[result.success] > FAST_STEP_DISTANCE)
    assert np.all(fastest_entries(12, 0, 1.0, points=500) > FAST_STEP_DISTANCE)
    assert np.all(fastest_entries(12, 0, 0.3, points=500) <= fastest)


@pytest.mark.parametrize("servo", ["ur5e", "soft"])
def test_the_planners_step_model_matches_the_backends_response(servo):
    """From the backend's step origin, the model's measured joints after a step are within a few
    milliradians of the arm's, at rest and in motion, for random actions."""
    pytest.importorskip("mujoco")
    options = {"mode": "dynamic", "servo": servo}
    batch = TaskBatch("reach", 8, "mujoco", backend_options=options)
    batch.reset(np.arange(8), [np.random.default_rng(i) for i in range(8)])
    planner = _Planner(batch, 3, 1, 4, step_fraction("mujoco", options))
    rng = np.random.default_rng(0)
    action = rng.uniform(-1, 1, (8, 3))
    worst = 0.0
    for t in range(10):
        if t % 3 == 0:
            action = rng.uniform(-1, 1, (8, 3))
        origin, predicted = planner._moved(batch.backend.step_origin, action)
        batch.step(action)
        if servo == "ur5e":  # the next step starts from the command, which the model knows
            np.testing.assert_allclose(origin, batch.backend.step_origin, atol=1e-12)
        worst = max(worst, float(np.abs(predicted - batch.q).max()))
    assert worst < 0.006


def test_on_the_streamed_servo_the_planner_solves_every_task():
    pytest.importorskip("mujoco")
    for task in ("reach", "via_point", "velocity"):
        assert solve(task, 10, 2_000_000, backend="mujoco").success_rate == 1.0


def test_cli_runs_the_planner_on_another_backend_and_refuses_bad_options():
    pytest.importorskip("mujoco")
    res = CliRunner().invoke(app, ["oracle", "--task", "reach", "--episodes", "3", "--backend", "mujoco"])
    assert res.exit_code == 0, res.output
    assert "reach on mujoco {'mode': 'dynamic', 'servo': 'ur5e'}: success 1.000 (3/3)" in res.output
    res = CliRunner().invoke(
        app, ["oracle", "--task", "reach", "--backend", "mujoco", "--backend-option", "mode=fast"]
    )
    assert res.exit_code == 2 and res.output.strip().startswith("error: ") and "'fast'" in res.output
