"""The kinematic backend's servo lag: the closed-form model, its match to MuJoCo, randomisation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

from conseq.env import robot
from conseq.env.batch import TaskBatch
from conseq.env.sim.kinematic import CONTROL_PERIOD, UR5E_LAG, KinematicBackend

Q0 = np.array([[0.2, -1.2, 1.2]])


def _steps(backend: KinematicBackend, n: int) -> np.ndarray:
    """Shares of n identical commanded steps of 0.125 rad carried out, (n, 3)."""
    backend.reset(np.array([0]), Q0)
    out = []
    for _ in range(n):
        previous = backend.q
        backend.move_to(backend.step_origin + 0.125)
        out.append((backend.q - previous)[0] / 0.125)
    return np.array(out)


def test_no_lag_is_exact_kinematics():
    backend = KinematicBackend(1)
    assert backend.exact and backend.state_attributes == ("q", "ee_pos")
    np.testing.assert_allclose(_steps(backend, 3), 1.0, rtol=1e-12)
    assert backend.command is backend.q and backend.step_origin is backend.q


def test_lag_carries_out_a_ramp_in_full_once_moving_and_trails_it():
    """First step from rest 1 - (lag/T)(1 - exp(-T/lag)), then at least 95% of each identical
    step, and a steady offset of lag times the joint speed."""
    backend = KinematicBackend(1, lag=UR5E_LAG)
    shares = _steps(backend, 6)
    share = UR5E_LAG / CONTROL_PERIOD
    np.testing.assert_allclose(shares[0], 1 - share * (1 - np.exp(-1 / share)))
    assert np.all(shares[1:] >= 0.95)
    np.testing.assert_allclose(backend.command, Q0 + 6 * 0.125, atol=1e-12)
    np.testing.assert_allclose(backend.command - backend.q, UR5E_LAG * 0.125 / CONTROL_PERIOD, rtol=1e-3)
    np.testing.assert_allclose(backend.ee_pos, robot.flange_position(backend.q))


def test_ur5e_lag_follows_the_mujoco_ur5e_servo():
    """Random actions, the same commands on both: the flanges agree to 1 mm (mean well under)."""
    pytest.importorskip("mujoco")
    from conseq.env.sim.mujoco import MujocoBackend

    physics, model = MujocoBackend(1), KinematicBackend(1, lag=UR5E_LAG)
    rng = np.random.default_rng(1)
    gaps = []
    for i in range(200):
        if i % 40 == 0:
            q = robot.sample_joints([rng])
            physics.reset(np.array([0]), q)
            model.reset(np.array([0]), q)
        action = rng.uniform(-1, 1, (1, 3))
        physics.move_to(robot.joint_step(physics.step_origin, action))
        model.move_to(robot.joint_step(model.step_origin, action))
        np.testing.assert_allclose(model.command, physics.command, atol=1e-12)
        gaps.append(np.linalg.norm(model.ee_pos - physics.ee_pos))
    assert np.mean(gaps) < 0.5e-3 and np.max(gaps) < 1.5e-3, (np.mean(gaps), np.max(gaps))


def test_randomised_lag_is_drawn_per_episode_from_its_own_generator():
    options = {"lag": 0.035, "lag_max": 0.085}
    batch = TaskBatch("velocity", 64, backend_options=options)
    batch.reset(np.arange(64), [seeding.np_random(100 + i)[0] for i in range(64)])
    lags = batch.backend.lags
    assert lags.min() >= 0.035 and lags.max() <= 0.085 and lags.std() > 0.01
    again = TaskBatch("velocity", 1, backend_options=options)
    again.reset(np.array([0]), [seeding.np_random(100 + 5)[0]])
    assert again.backend.lags[0] == lags[5]
    np.testing.assert_array_equal(again.task.goal[0], batch.task.goal[5])
    # A single lag draws nothing: the episodes are those of the exact simulator.
    fixed = TaskBatch("velocity", 1, backend_options={"lag": 0.05})
    fixed.reset(np.array([0]), [seeding.np_random(105)[0]])
    exact = TaskBatch("velocity", 1)
    exact.reset(np.array([0]), [seeding.np_random(105)[0]])
    np.testing.assert_array_equal(fixed.q, exact.q)
    np.testing.assert_array_equal(fixed.task.goal, exact.task.goal)


def test_lagged_state_resumes_exactly():
    batch = TaskBatch("velocity", 3, backend_options={"lag": 0.035, "lag_max": 0.085})
    batch.reset(np.arange(3), [seeding.np_random(i)[0] for i in range(3)])
    rng = np.random.default_rng(0)
    batch.step(rng.uniform(-1, 1, (3, 3)))
    saved = batch.backend.get_state()
    assert set(saved) == {"q", "ee_pos", "setpoint", "offset", "lags"}
    action = rng.uniform(-1, 1, (3, 3))
    batch.step(action)
    after = batch.backend.get_state()
    batch.backend.set_state(saved)
    batch.step(action)
    for key, value in batch.backend.get_state().items():
        np.testing.assert_array_equal(value, after[key])


@pytest.mark.parametrize("task", ["reach", "velocity"])
def test_env_checker_passes_with_lag(task):
    env_id = {"reach": "conseq/UR5eReach-v0", "velocity": "conseq/UR5eVelocity-v0"}[task]
    env = gym.make(env_id, backend_options={"lag": 0.035, "lag_max": 0.085}, command_in_obs=True)
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize(
    "options, name",
    [
        ({"lag": -0.01}, "lag"),
        ({"lag": 0.3}, "lag"),
        ({"lag": "0.05"}, "lag"),
        ({"lag": True}, "lag"),
        ({"lag": 0.05, "lag_max": 0.04}, "lag_max"),
        ({"lag_max": 0.05}, "lag"),
    ],
)
def test_bad_lag_options_name_the_option(options, name):
    with pytest.raises(ValueError, match=name):
        KinematicBackend(1, **options)
