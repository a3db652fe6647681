"""The Gymnasium environments: API checks, determinism, vector == single, bad input, rendering."""

import itertools
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import conseq
from conseq.env import robot
from conseq.env.envs import UR5eTaskEnv, UR5eTaskVectorEnv

TASK_IDS = list(conseq.ENV_IDS.items())
IDS = list(conseq.ENV_IDS.values())
DIMS = {"reach": 9, "via_point": 12, "velocity": 10}
COMMON_INFO = {"is_success", "distance", "error", "step_distance", "ee_pos"}
TASK_INFO = {"reach": set(), "via_point": {"via_reached"}, "velocity": {"velocity", "fast"}}


# ---------------------------------------------------------------- API checkers
@pytest.mark.parametrize(
    ("task", "options"),
    [(t, {}) for t in DIMS]
    + [("via_point", {"phase_in_obs": True})]
    + [(t, {"action_space": "task"}) for t in DIMS],
)
def test_checkers(task, options):
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(conseq.ENV_IDS[task], **options)
    dim = 13 if options.get("phase_in_obs") else DIMS[task]
    assert env.observation_space.shape == (dim,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (3,) and env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    assert env.spec.max_episode_steps == 50
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the gymnasium checker's warnings count as failures
        gym_check_env(env.unwrapped)
    sb3_check_env(env, warn=True)
    sb3_check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize(("task", "env_id"), TASK_IDS)
def test_reset_and_step_contents(task, env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (DIMS[task],)
    assert set(info) == COMMON_INFO | TASK_INFO[task]
    b = env.unwrapped.batch
    np.testing.assert_array_equal(obs[:3], b.q[0].astype(np.float32))
    np.testing.assert_array_equal(obs[3:6], b.ee_pos[0].astype(np.float32))
    np.testing.assert_array_equal(
        obs[6:9] if task != "velocity" else obs[7:10], b.task.goal[0].astype(np.float32)
    )
    assert info["step_distance"] == 0.0 and info["is_success"] is False
    np.testing.assert_array_equal(info["ee_pos"], b.ee_pos[0])
    q0 = b.q[0].copy()
    action = np.array([0.5, -0.25, 1.0], dtype=np.float32)
    obs, reward, terminated, truncated, info = env.step(action)
    assert isinstance(reward, float) and isinstance(terminated, bool) and truncated is False
    assert set(info) == COMMON_INFO | TASK_INFO[task]
    np.testing.assert_allclose(b.q[0], robot.clip_joints(q0 + 0.125 * action.astype(np.float64)))
    np.testing.assert_allclose(info["ee_pos"], robot.flange_position(b.q[0]))
    assert info["step_distance"] > 0
    if task == "velocity":
        assert obs[6] == np.float32(info["step_distance"]) and info["velocity"] == info["step_distance"]
    if task == "via_point":
        np.testing.assert_array_equal(obs[9:12], b.task.via[0].astype(np.float32))
        assert info["distance"] == pytest.approx(np.linalg.norm(info["ee_pos"] - b.task.via[0]))


def test_episode_truncates_at_50_steps():
    env = gym.make("conseq/UR5eReach-v0")
    env.reset(seed=0)
    for t in range(1, 51):
        _, _, terminated, truncated, _ = env.step(np.zeros(3, np.float32))  # stays away from the goal
        assert not terminated
        assert truncated == (t == 50)


# ---------------------------------------------------------------- determinism
def _greedy_actions(obs: np.ndarray, task: str, via_reached: np.ndarray) -> np.ndarray:
    """A deterministic controller: the action of {-1, 0, 1}^3 whose next flange lies nearest the target."""
    q = obs[..., :3].astype(np.float64)
    if task == "velocity":
        goal = obs[..., 7:10]
    elif task == "via_point":
        goal = np.where(via_reached[:, None], obs[..., 6:9], obs[..., 9:12])
    else:
        goal = obs[..., 6:9]
    cand = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=3)))
    nxt = robot.flange_position(robot.clip_joints(q[:, None, :] + 0.125 * cand))
    best = np.linalg.norm(nxt - goal[:, None, :].astype(np.float64), axis=-1).argmin(axis=1)
    return cand[best].astype(np.float32)


def _policy(obs, task, via_reached, rng):
    """Greedy for even envs, random for odd ones (so episodes end both ways)."""
    actions = rng.uniform(-1.5, 1.5, size=(len(obs), 3)).astype(np.float32)  # some out of range
    actions[::2] = _greedy_actions(obs[::2], task, via_reached[::2])
    return actions


def _assert_same_info(a: dict, b: dict):
    assert set(a) == set(b)
    for key in a:
        assert np.array_equal(a[key], b[key]), key


@pytest.mark.parametrize(("task", "env_id"), TASK_IDS)
def test_same_seed_same_trajectory(task, env_id):
    def run():
        env = gym.make(env_id)
        obs, info = env.reset(seed=11)
        rng = np.random.default_rng(0)
        out = [(obs, info)]
        for _ in range(120):
            action = _policy(obs[None], task, np.array([info.get("via_reached", False)]), rng)[0]
            obs, reward, terminated, truncated, info = env.step(action)
            out.append((obs, reward, terminated, truncated, info))
            if terminated or truncated:
                obs, info = env.reset()
                out.append((obs, info))
        return out

    first, second = run(), run()
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        for x, y in zip(a, b, strict=True):
            if isinstance(x, dict):
                _assert_same_info(x, y)
            else:
                assert np.array_equal(x, y)
    # and another seed gives another episode
    env = gym.make(env_id)
    assert not np.array_equal(env.reset(seed=11)[0], env.reset(seed=12)[0])


# ---------------------------------------------------------------- vector == single
N_VEC = 6


def _single_envs(env_id, seed, n=N_VEC, **options):
    envs = [gym.make(env_id, **options) for _ in range(n)]
    first = [env.reset(seed=seed + i) for i, env in enumerate(envs)]
    return envs, first


@pytest.mark.parametrize("space", robot.ACTION_SPACES)
@pytest.mark.parametrize(("task", "env_id"), TASK_IDS)
def test_vector_equals_single_next_step(task, env_id, space):
    seed = 100
    vec = gym.make_vec(env_id, num_envs=N_VEC, vectorization_mode="vector_entry_point", action_space=space)
    assert isinstance(vec.unwrapped, UR5eTaskVectorEnv) and vec.unwrapped.batch.action_space == space
    assert vec.observation_space.shape == (N_VEC, DIMS[task])
    envs, first = _single_envs(env_id, seed, action_space=space)
    obs, info = vec.reset(seed=seed)
    for i, (o, inf) in enumerate(first):
        assert np.array_equal(obs[i], o)
        _assert_same_info({k: v[i] for k, v in info.items()}, inf)
    rng = np.random.default_rng(1)
    needs_reset = np.zeros(N_VEC, dtype=bool)
    via = np.zeros(N_VEC, dtype=bool)
    counts = {"terminated": 0, "truncated": 0, "both": 0}
    for _ in range(160):
        actions = _policy(obs, task, via, rng)
        obs, reward, terminated, truncated, info = vec.step(actions)
        assert obs.dtype == np.float32 and reward.dtype == np.float64
        for i, env in enumerate(envs):
            if needs_reset[i]:  # NEXT_STEP: this step restarts env i and ignores its action
                o, inf = env.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, inf = env.step(actions[i])
            assert np.array_equal(obs[i], o)
            assert reward[i] == r and terminated[i] == te and truncated[i] == tr
            _assert_same_info({k: v[i] for k, v in info.items()}, inf)
            counts["terminated"] += te and not tr
            counts["truncated"] += tr and not te
            counts["both"] += te and tr
        needs_reset = terminated | truncated
        via = info.get("via_reached", via)
    assert counts["terminated"] > 0 and counts["truncated"] > 0  # both kinds of ending were checked


@pytest.mark.parametrize("space", robot.ACTION_SPACES)
@pytest.mark.parametrize(("task", "env_id"), TASK_IDS)
def test_vector_equals_single_same_step(task, env_id, space):
    seed = 7
    vec = gym.make_vec(
        env_id,
        num_envs=N_VEC,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP,
        action_space=space,
    )
    assert vec.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    envs, _ = _single_envs(env_id, seed, action_space=space)
    obs, info = vec.reset(seed=seed)
    rng = np.random.default_rng(2)
    via = np.zeros(N_VEC, dtype=bool)
    ended_seen = 0
    for _ in range(120):
        actions = _policy(obs, task, via, rng)
        obs, reward, terminated, truncated, info = vec.step(actions)
        ended = terminated | truncated
        if ended.any():
            np.testing.assert_array_equal(info["_final_obs"], ended)
            np.testing.assert_array_equal(info["_final_info"], ended)
        else:
            assert "final_obs" not in info
        for i, env in enumerate(envs):
            o, r, te, tr, inf = env.step(actions[i])
            assert reward[i] == r and terminated[i] == te and truncated[i] == tr
            if te or tr:
                ended_seen += 1
                assert np.array_equal(info["final_obs"][i], o)
                _assert_same_info({k: v[i] for k, v in info["final_info"].items()}, inf)
                o, inf = env.reset()
            assert np.array_equal(obs[i], o)
            _assert_same_info(
                {k: v[i] for k, v in info.items() if not k.startswith(("final", "_final"))}, inf
            )
        via = info.get("via_reached", via)
    assert ended_seen >= N_VEC


def test_vector_seed_list_and_unseeded_reset():
    vec = UR5eTaskVectorEnv(3, task="reach")
    obs, _ = vec.reset(seed=[5, 9, 2])
    for i, s in enumerate([5, 9, 2]):
        assert np.array_equal(obs[i], UR5eTaskEnv("reach").reset(seed=s)[0])
    with pytest.raises(ValueError, match="3 seeds"):
        vec.reset(seed=[1, 2])
    vec.reset()  # continues the generators, like a single env's reset() without a seed
    with pytest.raises(RuntimeError, match="reset"):
        UR5eTaskVectorEnv(2, task="reach").step(np.zeros((2, 3)))


# ---------------------------------------------------------------- joints, copies, bad input
def test_joint_clipping_at_limits():
    env = UR5eTaskEnv("reach")
    env.reset(seed=0)
    for sign in (1.0, -1.0):
        for _ in range(40):
            obs, *_ = env.step(np.full(3, sign, dtype=np.float32))
        limit = robot.JOINT_HIGH if sign > 0 else robot.JOINT_LOW
        np.testing.assert_array_equal(env.batch.q[0], limit)
        np.testing.assert_array_equal(obs[:3], limit.astype(np.float32))
        assert env.observation_space.contains(obs)
        _, _, _, _, info = env.step(np.full(3, sign, dtype=np.float32))
        assert info["step_distance"] == 0.0  # pushing against the limits does not move the arm


def test_observations_and_infos_are_copies():
    env = UR5eTaskEnv("velocity")
    obs, info = env.reset(seed=1)
    state = (env.batch.q.copy(), env.batch.ee_pos.copy(), env.batch.task.goal.copy())
    obs[:] = 0.0
    info["ee_pos"][:] = 0.0
    obs2, *_, info2 = env.step(np.zeros(3, np.float32))
    for before, now in zip(state, (env.batch.q, env.batch.ee_pos, env.batch.task.goal), strict=True):
        np.testing.assert_array_equal(before, now)
    assert not np.shares_memory(obs2, env.batch.q) and not np.shares_memory(info2["ee_pos"], env.batch.ee_pos)
    obs3, *_ = env.step(np.zeros(3, np.float32))
    obs2[:] = 1.0
    info2["ee_pos"][:] = 1.0
    assert np.array_equal(env.batch.observation()[0], obs3)

    vec = UR5eTaskVectorEnv(4, task="velocity")
    obs, info = vec.reset(seed=0)
    reference = UR5eTaskVectorEnv(4, task="velocity")
    reference.reset(seed=0)
    actions = np.full((4, 3), 0.7, dtype=np.float32)
    for _ in range(3):
        obs, reward, terminated, truncated, info = vec.step(actions)
        expected = reference.step(actions)
        for arr in (obs, reward, terminated, truncated, *info.values()):
            arr[...] = 0  # scribble over everything returned
        assert np.array_equal(vec.batch.observation(), reference.batch.observation())
        assert np.array_equal(vec.batch.step_distance, reference.batch.step_distance)
        assert expected[0].dtype == np.float32


@pytest.mark.parametrize("space", robot.ACTION_SPACES)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(bad, space):
    env = UR5eTaskEnv("reach", action_space=space)
    env.reset(seed=0)
    action = np.array([0.0, bad, 0.5], dtype=np.float32)
    with pytest.raises(ValueError, match=r"non-finite.*\(1,\)"):
        env.step(action)
    vec = UR5eTaskVectorEnv(2, task="reach", action_space=space)
    vec.reset(seed=0)
    actions = np.zeros((2, 3))
    actions[1, 2] = bad
    with pytest.raises(ValueError, match=r"\(1, 2\)"):
        vec.step(actions)


def test_wrong_action_shape_raises():
    env = UR5eTaskEnv("reach")
    env.reset(seed=0)
    for action in (np.zeros(2), np.zeros((1, 3)), np.zeros(4)):
        with pytest.raises(ValueError, match="shape"):
            env.step(action)
    vec = UR5eTaskVectorEnv(2, task="reach")
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 3)))


@pytest.mark.parametrize("space", robot.ACTION_SPACES)
def test_out_of_range_action_is_clipped(space):
    big = np.array([3.0, -7.0, 1.5], dtype=np.float32)
    a, b = UR5eTaskEnv("via_point", action_space=space), UR5eTaskEnv("via_point", action_space=space)
    a.reset(seed=4)
    b.reset(seed=4)
    for _ in range(5):
        out_a, out_b = a.step(big), b.step(np.clip(big, -1, 1))
        for x, y in zip(out_a[:4], out_b[:4], strict=True):
            assert np.array_equal(x, y)
        _assert_same_info(out_a[4], out_b[4])
    big_list = [2.0, 0.0, -2.0]  # plain lists work too, and are not modified
    a.step(big_list)
    assert big_list == [2.0, 0.0, -2.0]


def test_unknown_task_and_backend():
    with pytest.raises(ValueError, match="reach, via_point, velocity"):
        UR5eTaskEnv(task="x")
    with pytest.raises(ValueError, match="kinematic, mujoco"):
        UR5eTaskEnv(task="reach", backend="x")
    with pytest.raises(ValueError, match="reach, via_point, velocity"):
        UR5eTaskVectorEnv(2, task="x")
    with pytest.raises(ValueError, match="rgb_array"):
        UR5eTaskEnv(task="reach", render_mode="human")
    with pytest.raises(ValueError, match=r"^unknown action space 'ee'; valid action spaces: joint, task$"):
        gym.make("conseq/UR5eReach-v0", action_space="ee")


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        UR5eTaskEnv("reach").step(np.zeros(3, np.float32))
    with pytest.raises(gym.error.ResetNeeded):
        gym.make("conseq/UR5eReach-v0").step(np.zeros(3, np.float32))


# ---------------------------------------------------------------- rendering
def test_render_rgb_array():
    env = gym.make("conseq/UR5eViaPoint-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    image = env.render()
    assert image.shape == (480, 480, 3) and image.dtype == np.uint8
    assert image.min() < 100 and image.max() > 200  # not blank
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50
    plain = gym.make("conseq/UR5eReach-v0")
    plain.reset(seed=0)
    assert plain.render() is None  # no render_mode: nothing drawn
    env.close()


def test_render_cli(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from conseq.cli import app

    # Short episodes keep the test fast (drawing a frame takes about 0.15 s).
    monkeypatch.setattr(gym.spec("conseq/UR5eViaPoint-v0"), "max_episode_steps", 6)
    runner = CliRunner()
    for name in ("rollout.png", "rollout.gif"):
        out = tmp_path / name
        result = runner.invoke(app, ["render", "--task", "via_point", "--out", str(out), "--seed", "3"])
        assert result.exit_code == 0, result.output
        assert out.exists() and out.stat().st_size > 1000
    from PIL import Image

    with Image.open(tmp_path / "rollout.gif") as gif:
        assert gif.n_frames == 7 and gif.size == (480, 480)
    with Image.open(tmp_path / "rollout.png") as png:
        assert png.size == (6 * 480, 480)  # a strip of 6 frames
    bad = runner.invoke(app, ["render", "--task", "x", "--out", str(tmp_path / "x.gif")])
    assert bad.exit_code != 0


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_goal_reached_on_step_50_is_terminated_and_truncated(mode):
    """As gymnasium's TimeLimit does for the single env: the vector env truncates step 50 too."""
    single = gym.make("conseq/UR5eReach-v0")
    single.reset(seed=21)
    vec = UR5eTaskVectorEnv(2, task="reach", autoreset_mode=mode)
    vec.reset(seed=21)
    zero, last = np.zeros(3, np.float32), np.array([1.0, -1.0, 1.0], np.float32)
    for _ in range(49):
        assert not single.step(zero)[2]
        assert not vec.step(np.stack([zero, zero]))[2].any()
    # Put the goal where the 50th step lands (a hand-built goal; both envs alike).
    goal = robot.flange_position(robot.clip_joints(single.unwrapped.batch.q[0] + 0.125 * last))
    single.unwrapped.batch.task.goal[0] = goal
    vec.batch.task.goal[0] = goal
    _, reward, terminated, truncated, info = single.step(last)
    assert reward == 1.0 and terminated and truncated and info["is_success"]
    _, reward, terminated, truncated, info = vec.step(np.stack([last, zero]))
    np.testing.assert_array_equal(reward[:1], [1.0])
    np.testing.assert_array_equal(terminated, [True, False])
    np.testing.assert_array_equal(truncated, [True, True])
    if mode is AutoresetMode.SAME_STEP:
        assert info["final_info"]["is_success"][0] and not info["is_success"][0]
    else:
        assert info["is_success"][0]
