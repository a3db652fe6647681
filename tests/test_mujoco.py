"""The MuJoCo backend: model kinematics, modes, determinism, reset, rendering, same task code."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import conseq
from conseq.env import robot
from conseq.env.envs import UR5eTaskEnv, UR5eTaskVectorEnv
from conseq.env.sim import make_backend
from conseq.env.sim.mujoco import SERVOS, MujocoBackend, load_model, rendering_unavailable
from conseq.env.tasks import distance, error, reach_reward

mujoco = pytest.importorskip("mujoco")


@pytest.fixture
def gl():
    """Skip a rendering test, with the one-line reason (what to install), where MuJoCo cannot render."""
    reason = rendering_unavailable()
    if reason is not None:
        pytest.skip(reason)


def _random_joints(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(robot.JOINT_LOW, robot.JOINT_HIGH, size=(n, 3))


def _rollout(env_id: str, seed: int, steps: int, **kwargs):
    env = gym.make(env_id, backend="mujoco", **kwargs)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        out.append(np.concatenate([obs, [reward, terminated, info["step_distance"]]]))
        if terminated or truncated:
            out.append(env.reset()[0])
    return np.concatenate(out)


@pytest.mark.parametrize("env_id", list(conseq.ENV_IDS.values()))
def test_check_env(env_id):
    env = gym.make(env_id, backend="mujoco")
    check_env(env.unwrapped, skip_render_check=True)


def test_site_matches_analytic_fk():
    model = load_model()
    data = mujoco.MjData(model)
    site = model.site("flange").id
    q = _random_joints(200)
    got = np.empty_like(q)
    for i, q_i in enumerate(q):
        data.qpos[:3], data.qpos[3:] = q_i, robot.WRIST_POSE
        mujoco.mj_kinematics(model, data)
        got[i] = data.site_xpos[site]
    assert np.abs(got - robot.flange_position(q)).max() < 1e-3  # in fact about 1e-15


def test_model_facts():
    model = load_model()
    assert model.opt.timestep == pytest.approx(0.002)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    masses = [model.body(n).mass[0] for n in ("shoulder_link", "upper_arm_link", "forearm_link")]
    assert masses == pytest.approx([3.761, 8.058, 2.846])
    assert model.actuator("shoulder_lift").gainprm[0] == SERVOS["ur5e"].kp == 8000
    assert model.actuator("shoulder_lift").biasprm[2] == -SERVOS["ur5e"].kd
    assert model.actuator("wrist_1").gainprm[0] == 500
    # Setpoints are integrated speeds, capped at the UR5e's pi rad/s.
    assert model.actuator("elbow").dyntype == mujoco.mjtDyn.mjDYN_INTEGRATOR
    assert model.actuator("elbow").ctrlrange[1] == pytest.approx(np.pi, abs=1e-4)


def test_reset_places_arm_at_rest():
    backend = MujocoBackend(3)
    q = _random_joints(3, seed=1)
    backend.reset(np.arange(3), q)
    np.testing.assert_allclose(backend.q, q, atol=1e-12)
    np.testing.assert_allclose(backend.ee_pos, robot.flange_position(q), atol=1e-9)
    for d in backend.data:
        assert np.all(d.qvel == 0) and d.time == 0


def test_reset_restores_full_state():
    backend = MujocoBackend(1)
    q0 = _random_joints(1, seed=2)
    backend.reset(np.array([0]), q0)
    fresh = backend.state(0)
    for _ in range(3):
        backend.move_to(robot.clip_joints(backend.q + 0.125))
    assert not np.array_equal(backend.state(0), fresh)
    backend.reset(np.array([0]), q0)
    np.testing.assert_array_equal(backend.state(0), fresh)


@pytest.mark.parametrize("env_id", list(conseq.ENV_IDS.values()))
def test_determinism_with_seed(env_id):
    a = _rollout(env_id, seed=7, steps=30)
    b = _rollout(env_id, seed=7, steps=30)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _rollout(env_id, seed=8, steps=30))


def test_settle_reaches_commanded_joints():
    backend = MujocoBackend(1, mode="settle")
    rng = np.random.default_rng(3)
    backend.reset(np.array([0]), robot.sample_joints([rng]))
    for _ in range(15):
        target = robot.clip_joints(backend.q + 0.125 * rng.uniform(-1, 1, (1, 3)))
        backend.move_to(target)
        assert np.linalg.norm(backend.ee_pos - robot.flange_position(target)) < 5e-3
        assert backend.last_step_time[0] < 2.0


def test_dynamic_mode_streams_commands_and_carries_them_out_once_moving():
    """The default servo: a step accumulates from the previous command and is streamed over the
    period; identical steps are carried out in full once moving (at least 95%), the first from
    rest about 3/4, and the arm trails the command by the servo's lag times the joint speed."""
    backend = MujocoBackend(1, mode="dynamic")
    assert backend.servo_name == "ur5e" and backend.servo.streamed
    q0 = np.array([[0.2, -1.2, 1.2]])
    backend.reset(np.array([0]), q0)
    np.testing.assert_array_equal(backend.step_origin, q0)
    steps = []
    for _ in range(6):
        previous = backend.q
        backend.move_to(backend.step_origin + 0.125)
        steps.append((backend.q - previous)[0] / 0.125)
    assert backend.last_step_time[0] == pytest.approx(0.2)
    np.testing.assert_allclose(backend.command, q0 + 6 * 0.125, atol=1e-12)
    np.testing.assert_array_equal(backend.step_origin, backend.command)
    assert np.all(steps[0] > 0.6) and np.all(steps[0] < 0.9)
    assert np.all(np.array(steps[1:]) >= 0.95)
    lag = backend.servo.lag * 0.125 / backend.control_period  # kd/kp times the joint speed [rad]
    np.testing.assert_allclose(backend.command - backend.q, lag, rtol=0.05)
    np.testing.assert_allclose(backend.ee_pos[0], backend.data[0].site_xpos[backend._flange])
    # Within the UR5e's limits: pi rad/s joint speed, 150 N m torque.
    assert np.abs(backend.data[0].qvel[:3]).max() < np.pi
    assert np.abs(backend.data[0].actuator_force[:3]).max() <= 150


def test_soft_servo_is_the_named_stress_setting_that_loses_a_third_of_every_step():
    backend = MujocoBackend(1, servo="soft")
    q0 = np.array([[0.2, -1.2, 1.2]])
    backend.reset(np.array([0]), q0)
    for _ in range(5):  # each period covers about 1 - exp(-T / (kd/kp)) of the commanded change
        previous = backend.q
        assert backend.step_origin is backend.q
        backend.move_to(backend.step_origin + 0.125)
    np.testing.assert_allclose(backend.q - previous, 0.125 * (1 - np.exp(-1)), atol=0.01)


def test_perturbations_change_the_response_as_named():
    """Latency delays the stream, a payload and softer gains add lag, joint noise is on q only."""

    def response(**options):
        b = MujocoBackend(1, **options)
        b.reset(np.array([0]), np.array([[0.2, -1.2, 1.2]]))
        b.move_to(b.step_origin + 0.125)
        return b

    base = response()
    assert (response(latency=4).q < base.q).all()
    assert (response(gain_scale=0.7).q < base.q).all()
    assert (response(gain_scale=1.3).q > base.q).all()
    heavy = response(payload=5.0)
    assert heavy.model.body("payload").mass[0] == 5.0 and not np.array_equal(heavy.q, base.q)
    noisy = response(joint_noise=1e-4)
    np.testing.assert_array_equal(noisy.command, base.command)
    np.testing.assert_array_equal(noisy.ee_pos, base.ee_pos)
    assert 0 < np.abs(noisy.q - base.q).max() < 1e-3


def test_move_to_returns_new_arrays():
    backend = make_backend("mujoco", 2, control_period=0.05)
    q, ee = backend.q, backend.ee_pos
    backend.move_to(robot.clip_joints(q + 0.1))
    assert backend.q is not q and backend.ee_pos is not ee


def test_bad_options():
    with pytest.raises(ValueError, match="mode"):
        MujocoBackend(1, mode="fast")
    with pytest.raises(ValueError, match="control_period"):
        MujocoBackend(1, control_period=0.003)
    for options, name in [
        ({"servo": "stiff"}, "servo"),
        ({"servo": 1}, "servo"),
        ({"latency": -1}, "latency"),
        ({"latency": 1.5}, "latency"),
        ({"latency": 100}, "latency"),
        ({"payload": 5.5}, "payload"),
        ({"payload": "1"}, "payload"),
        ({"gain_scale": True}, "gain_scale"),
        ({"joint_noise": -1e-3}, "joint_noise"),
    ]:
        with pytest.raises(ValueError, match=name):
            MujocoBackend(1, **options)


def test_same_task_code_on_both_backends():
    """Both backends run the one TaskBatch/Task code: same goals, rewards from reported positions."""
    kin = UR5eTaskEnv("reach", backend="kinematic")
    muj = UR5eTaskEnv("reach", backend="mujoco")
    assert type(kin.batch.task) is type(muj.batch.task)
    obs_k, _ = kin.reset(seed=11)
    obs_m, _ = muj.reset(seed=11)
    np.testing.assert_allclose(obs_m, obs_k, atol=1e-6)  # same start and goal, arm at rest
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs, reward, terminated, _, info = muj.step(rng.uniform(-1, 1, 3).astype(np.float32))
        goal = muj.batch.task.goal[0]
        np.testing.assert_allclose(obs[3:6], info["ee_pos"], atol=1e-6)
        expected = reach_reward(error(info["ee_pos"], goal), distance(info["ee_pos"], goal))
        assert reward == pytest.approx(float(expected))
        if terminated:
            break


def test_vector_env_matches_single_envs():
    vec = UR5eTaskVectorEnv(2, task="velocity", backend="mujoco")
    obs_v, _ = vec.reset(seed=5)
    singles = [UR5eTaskEnv("velocity", backend="mujoco") for _ in range(2)]
    obs_s = [env.reset(seed=5 + i)[0] for i, env in enumerate(singles)]
    np.testing.assert_array_equal(obs_v, np.stack(obs_s))
    actions = np.random.default_rng(1).uniform(-1, 1, (5, 2, 3)).astype(np.float32)
    for a in actions:
        obs_v, *_ = vec.step(a)
        obs_s = [env.step(a[i])[0] for i, env in enumerate(singles)]
        np.testing.assert_array_equal(obs_v, np.stack(obs_s))


@pytest.mark.parametrize("task", ["reach", "via_point"])
def test_render_frames(task, gl):
    env = UR5eTaskEnv(task, backend="mujoco", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for a in np.random.default_rng(0).uniform(-1, 1, (3, 3)):
        env.step(a.astype(np.float32))
    frame = env.render()
    for image in (first, frame):
        assert image.shape == (480, 480, 3) and image.dtype == np.uint8
        assert image.std() > 20  # not blank
    assert not np.array_equal(first, frame)  # the arm moved
    # the goal marker (green) is drawn
    green = (frame[..., 1].astype(int) - frame[..., 0] > 60) & (
        frame[..., 1].astype(int) - frame[..., 2] > 60
    )
    assert green.sum() > 20


def test_render_does_not_change_simulation(gl):
    a = UR5eTaskEnv("reach", backend="mujoco", render_mode="rgb_array")
    b = UR5eTaskEnv("reach", backend="mujoco")
    a.reset(seed=3), b.reset(seed=3)
    for action in np.random.default_rng(2).uniform(-1, 1, (4, 3)).astype(np.float32):
        a.render()
        np.testing.assert_array_equal(a.step(action)[0], b.step(action)[0])


@pytest.mark.parametrize("task", ["reach", "via_point", "velocity"])
def test_command_in_obs_is_the_same_on_both_backends_where_they_agree(task):
    """The task option appends the commanded joints: on the kinematic backend they are the joints;
    after a reset both backends give the same observation, and in MuJoCo's dynamic mode the
    command leads the measured joints by the servo's lag."""
    options = {"command_in_obs": True, **({"phase_in_obs": True} if task == "via_point" else {})}
    kin = UR5eTaskEnv(task, **options)
    muj = UR5eTaskEnv(task, backend="mujoco", **options)
    check_env(kin, skip_render_check=True)
    names = kin.batch.task.observation_names()
    assert kin.observation_space.shape == (len(names),) and names[-1] == "elbow command [rad]"
    obs_k, _ = kin.reset(seed=5)
    obs_m, _ = muj.reset(seed=5)
    np.testing.assert_allclose(obs_m, obs_k, atol=1e-6)
    action = np.array([1.0, -1.0, 0.5], dtype=np.float32)
    for _ in range(3):
        obs_k = kin.step(action)[0]
        obs_m = muj.step(action)[0]
    np.testing.assert_array_equal(obs_k[-3:], obs_k[:3])
    np.testing.assert_allclose(obs_m[-3:], obs_k[-3:], atol=1e-6)  # the same commands
    assert np.abs(obs_m[-3:] - obs_m[:3]).max() > 0.01  # the arm trails them
