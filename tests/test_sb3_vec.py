"""The SB3 VecEnv over the native vector env steps what SB3's DummyVecEnv over the same Gymnasium
envs steps, and SB3's learners (and ConsequentialSAC) run on it."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

import conseq
from conseq.deploy.sb3 import ConsequentialSAC, make_vec_env
from conseq.env import robot
from conseq.env.wrappers import GoalDictWrapper

SMALL = {"policy_kwargs": {"net_arch": [32, 32]}, "learning_starts": 100, "batch_size": 64, "seed": 0}


def scripted_actions(obs, targets, rng, k=16, explore=0.3):
    """Random actions in the first half of the rows, the best of k random ones towards
    ``targets`` in the others (a random one with probability ``explore``), so that episodes both
    reach their goals and time out."""
    q = obs[:, robot.JOINTS].astype(np.float64)
    candidates = rng.uniform(-1, 1, size=(len(obs), k, 3))
    reached = robot.step_flange(q[:, None, :], candidates)
    best = np.argmin(np.linalg.norm(reached - targets[:, None, :], axis=-1), axis=1)
    actions = candidates[np.arange(len(obs)), best]
    random_rows = (rng.random(len(obs)) < explore) | (np.arange(len(obs)) < len(obs) // 2)
    actions[random_rows] = rng.uniform(-1, 1, size=(int(random_rows.sum()), 3))
    return actions.astype(np.float32)


def targets_of(task, obs, via_reached):
    """The target the scripted policy heads for: the goal, or (via point) g2 until reached."""
    if task == "velocity":
        return obs[:, 7:10].astype(np.float64)
    if task == "via_point":
        return np.where(via_reached[:, None], obs[:, 6:9], obs[:, 9:12]).astype(np.float64)
    return obs[:, 6:9].astype(np.float64)


def dummy(env_id, n, seed, wrap=None, **options):
    def make():
        env = gym.make(env_id, **options)
        return wrap(env) if wrap else env

    venv = DummyVecEnv([make for _ in range(n)])
    venv.seed(seed)
    return venv


def assert_same_info(a, b):
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], dict):
            assert_same_info(a[key], b[key])
        else:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("task", list(conseq.ENV_IDS))
def test_steps_equal_dummy_vec_env(task):
    env_id, n, seed = conseq.ENV_IDS[task], 8, 3
    ours = make_vec_env(env_id, n, seed=seed, monitor=False)
    theirs = dummy(env_id, n, seed)
    obs, reference = ours.reset(), theirs.reset()
    np.testing.assert_array_equal(obs, reference)
    for a, b in zip(ours.reset_infos, theirs.reset_infos):
        assert_same_info(a, b)
    rng = np.random.default_rng(0)
    via_reached = np.zeros(n, dtype=bool)
    counts = {"terminated": 0, "timeouts": 0}
    for _ in range(300):
        actions = scripted_actions(obs, targets_of(task, obs, via_reached), rng)
        obs, reward, done, infos = ours.step(actions)
        obs_ref, reward_ref, done_ref, infos_ref = theirs.step(actions)
        np.testing.assert_array_equal(obs, obs_ref)
        np.testing.assert_array_equal(reward, reward_ref)
        assert reward.dtype == reward_ref.dtype and done.dtype == done_ref.dtype
        np.testing.assert_array_equal(done, done_ref)
        for a, b in zip(infos, infos_ref):
            assert_same_info(a, b)
        for a, b in zip(ours.reset_infos, theirs.reset_infos):
            assert_same_info(a, b)
        counts["timeouts"] += sum(i["TimeLimit.truncated"] for i in infos)
        counts["terminated"] += sum(d and not i["TimeLimit.truncated"] for d, i in zip(done, infos))
        via_reached = np.array([i.get("via_reached", False) and not d for i, d in zip(infos, done)])
    # both ways of ending an episode were compared
    assert counts["terminated"] >= 5 and counts["timeouts"] >= 5, counts


def test_goal_dict_steps_equal_dummy_vec_env_over_the_wrapper():
    env_id, n, seed = conseq.ENV_IDS["via_point"], 6, 11
    ours = make_vec_env(env_id, n, seed=seed, goal_dict=True, monitor=False, phase_in_obs=True)
    theirs = dummy(env_id, n, seed, wrap=GoalDictWrapper, phase_in_obs=True)
    assert ours.observation_space == theirs.observation_space
    obs, reference = ours.reset(), theirs.reset()
    assert_same_info(obs, reference)
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(250):
        flat_goal = np.concatenate([obs["desired_goal"][:, :6]], axis=1)
        targets = np.where(obs["observation"][:, 6:7] > 0.5, flat_goal[:, :3], flat_goal[:, 3:6])
        actions = scripted_actions(obs["observation"], targets, rng)
        obs, reward, done, infos = ours.step(actions)
        obs_ref, reward_ref, done_ref, infos_ref = theirs.step(actions)
        assert_same_info(obs, obs_ref)
        np.testing.assert_array_equal(reward, reward_ref)
        np.testing.assert_array_equal(done, done_ref)
        for a, b in zip(infos, infos_ref):
            assert_same_info(a, b)
        ended += int(done.sum())
    assert ended >= 10


def test_seed_reseeds_and_reset_returns_observations_only():
    venv = make_vec_env(conseq.ENV_IDS["reach"], 4, seed=5, monitor=False)
    first = venv.reset()
    assert isinstance(first, np.ndarray) and first.shape == (4, 9) and first.dtype == np.float32
    venv.step(np.zeros((4, 3), dtype=np.float32))
    assert venv.seed(5) == [5, 6, 7, 8]
    np.testing.assert_array_equal(venv.reset(), first)
    unseeded = venv.reset()  # no seed: the generators go on
    assert not np.array_equal(unseeded, first)


def test_attributes_methods_and_wrappers():
    venv = make_vec_env(conseq.ENV_IDS["velocity"], 3, seed=0, goal_dict=True, monitor=False)
    venv.reset()
    assert venv.get_attr("max_episode_steps") == [50, 50, 50]
    assert venv.get_attr("max_episode_steps", indices=[1]) == [50]
    assert venv.has_attr("batch") and not venv.has_attr("no_such_attribute")
    venv.set_attr("max_episode_steps", 20)
    assert venv.get_attr("max_episode_steps", indices=0) == [20]
    with pytest.raises(ValueError, match="share one engine"):
        venv.set_attr("max_episode_steps", 10, indices=[0])
    assert venv.env_is_wrapped(gym.Wrapper) == [False, False, False]
    goals = np.zeros((5, 4))
    rewards = venv.env_method("compute_reward", goals, goals, [{}] * 5, indices=[0])
    assert len(rewards) == 1 and rewards[0].shape == (5,) and (rewards[0] == 1.0).all()  # slow arrivals


def test_vec_check_nan_and_spaces():
    for task, env_id in conseq.ENV_IDS.items():
        for goal_dict in (False, True):
            venv = VecCheckNan(make_vec_env(env_id, 16, seed=1, goal_dict=goal_dict), raise_exception=True)
            obs = venv.reset()
            rng = np.random.default_rng(0)
            for _ in range(120):
                actions = rng.uniform(-1, 1, size=(16, 3)).astype(np.float32)
                obs, reward, done, infos = venv.step(actions)
                assert len(infos) == 16 and reward.shape == (16,) and done.shape == (16,)
                for i in range(16):
                    row = {k: v[i] for k, v in obs.items()} if goal_dict else obs[i]
                    assert venv.observation_space.contains(row), (task, goal_dict)
                    if done[i]:
                        assert venv.observation_space.contains(infos[i]["terminal_observation"])
                        assert "episode" in infos[i]  # VecMonitor's episode statistics
            assert done.dtype == bool and reward.dtype == np.float32


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ((("conseq/UR5eNope-v0", 4), {}), "unknown env id 'conseq/UR5eNope-v0'"),
        ((("conseq/UR5eReach-v0", 0), {}), "n_envs must be an integer >= 1, got 0"),
        ((("conseq/UR5eReach-v0", 2.5), {}), "n_envs must be an integer >= 1, got 2.5"),
        ((("conseq/UR5eReach-v0", 2), {"phase_in_obs": True}), "'task_options.phase_in_obs'"),
        ((("conseq/UR5eReach-v0", 2), {"seed": -1}), "seed must be a non-negative integer"),
        ((("conseq/UR5eReach-v0", 2), {"goal_dict": True, "goal_relative": True}), "goal_relative"),
    ],
)
def test_bad_input(arguments, message):
    args, kwargs = arguments
    with pytest.raises(ValueError, match=message):
        make_vec_env(*args, **kwargs)


def _terminal_observations_stored(model, n_envs):
    """Whether SB3 stored each ended episode's last observation (not the new episode's first) as
    the transition's next observation: the flange there is one action step from the one before."""
    size = model.replay_buffer.pos
    obs = model.replay_buffer.observations[:size]
    nxt = model.replay_buffer.next_observations[:size]
    actions = model.replay_buffer.actions[:size]
    predicted = robot.step_flange(obs[..., robot.JOINTS].astype(np.float64), actions.astype(np.float64))
    return np.abs(predicted - nxt[..., robot.FLANGE]).max() < 1e-4


def test_sb3_sac_and_ppo_run():
    venv = make_vec_env(conseq.ENV_IDS["reach"], 8, seed=0)
    sac = SAC("MlpPolicy", venv, train_freq=1, gradient_steps=1, **SMALL)
    sac.learn(total_timesteps=800)
    assert sac.num_timesteps == 800 and len(sac.ep_info_buffer) >= 8
    assert sac.replay_buffer.dones[:100].any()  # 100 steps of 8 envs: episodes ended...
    assert _terminal_observations_stored(sac, 8)  # ...and their last observations were stored
    ppo = PPO(
        "MlpPolicy",
        venv,
        n_steps=64,
        batch_size=128,
        n_epochs=1,
        seed=0,
        policy_kwargs={"net_arch": [32, 32]},
    )
    ppo.learn(total_timesteps=1024)
    assert ppo.num_timesteps == 1024


def test_consequential_sac_runs_on_it():
    venv = make_vec_env(conseq.ENV_IDS["via_point"], 4, seed=0)
    model = ConsequentialSAC("MlpPolicy", venv, selection="def2", approx="fk", **SMALL)
    model.learn(total_timesteps=400)
    assert model.num_timesteps == 400 and model.selection_stats["steps"] == 400
    # the targets it selects for are each environment's own (task 2: the via point in its phase)
    task = venv.unwrapped.vector_env.batch.task
    np.testing.assert_array_equal(model._targets(), task.target)
    assert len(np.unique(model._targets(), axis=0)) == 4
