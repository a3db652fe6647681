"""Goal dictionaries: compute_reward / compute_terminated equal the environment's own step, also
for relabeled goals (replayed in an environment given that goal), and SB3's HER runs on them."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.env_checker import check_env

import conseq
from conseq.deploy.sb3 import make_vec_env
from conseq.env import robot
from conseq.env.envs import UR5eTaskEnv
from conseq.env.goals import GOAL_KEYS
from conseq.env.tasks import FAST_STEP_DISTANCE
from conseq.env.wrappers import GoalDictWrapper

OPTIONS = [("reach", {}), ("via_point", {}), ("via_point", {"phase_in_obs": True}), ("velocity", {})]


def record(task, options, seed, steps, rng):
    """Episodes of a goal-dict env, every other one under half-greedy actions, the others under
    random ones: per episode the start joints, the
    actions, the goal dicts after each step and the step's reward, terminated and truncated."""
    env = GoalDictWrapper(gym.make(conseq.ENV_IDS[task], **options))
    obs, _ = env.reset(seed=seed)
    batch = env.unwrapped.batch
    episodes, episode = [], None
    for _ in range(steps):
        if episode is None:
            episode = {"q0": batch.q[0].copy(), "actions": [], "obs": [], "reward": [], "terminated": []}
            episode["truncated"], episode["first"] = [], obs
        desired = obs["desired_goal"]
        target = desired[3:6] if task == "via_point" and batch.task.phase()[0] == 0 else desired[:3]
        candidates = rng.uniform(-1, 1, size=(8, 3))
        best = np.argmin(np.linalg.norm(robot.step_flange(batch.q[0], candidates) - target, axis=1))
        action = candidates[best] if len(episodes) % 2 == 0 and rng.random() < 0.6 else rng.uniform(-1, 1, 3)
        action = action.astype(np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(
            ("actions", "obs", "reward", "terminated", "truncated"),
            (action, obs, reward, terminated, truncated),
        ):
            episode[key].append(value)
        if terminated or truncated:
            episodes.append(episode)
            episode = None
            obs, _ = env.reset()
    return env, episodes


def stacked(episode, key):
    return np.stack([o[key] for o in episode["obs"]])


@pytest.mark.parametrize(("task", "options"), OPTIONS)
def test_compute_reward_equals_the_steps_on_recorded_trajectories(task, options):
    env, episodes = record(task, options, seed=0, steps=600, rng=np.random.default_rng(0))
    assert (
        sum(e["terminated"][-1] for e in episodes) >= 3
        and sum(not e["terminated"][-1] for e in episodes) >= 2
    )
    for episode in episodes:
        achieved, desired = stacked(episode, "achieved_goal"), stacked(episode, "desired_goal")
        info = [{}] * len(achieved)
        np.testing.assert_array_equal(env.compute_reward(achieved, desired, info), episode["reward"])
        np.testing.assert_array_equal(env.compute_terminated(achieved, desired, info), episode["terminated"])
        assert not env.compute_truncated(achieved, desired, info).any()
        assert env.compute_reward(achieved[-1], desired[-1], {}) == episode["reward"][-1]  # one goal


def replay(task, options, episode, goal, via_reached):
    """The episode's actions again from its start, in an environment whose goal is ``goal`` (the
    same via point; ``via_reached``: start in the goal phase); rewards and terminations until it
    ends."""
    env = UR5eTaskEnv(task, **options)
    env.reset(seed=0)
    batch = env.batch
    batch.backend.reset(np.array([0]), episode["q0"][None])
    batch.task.goal[0] = goal
    if task == "via_point":
        batch.task.via[0] = episode["first"]["desired_goal"][3:6]
        batch.task.via_reached[0] = via_reached
    rewards, terminations = [], []
    for action in episode["actions"]:
        _, reward, terminated, _, _ = env.step(action)
        rewards.append(reward)
        terminations.append(terminated)
        if terminated:
            break
    return np.array(rewards), np.array(terminations)


@pytest.mark.parametrize(("task", "options"), OPTIONS)
def test_relabeled_rewards_equal_an_episode_with_that_goal(task, options):
    """HER's "future" goals: the achieved goal of step k as the desired goal of steps t <= k
    scores each step as the same actions score it in an episode that had that goal."""
    env, episodes = record(task, options, seed=1, steps=400, rng=np.random.default_rng(1))
    rng = np.random.default_rng(2)
    checked = {0.0: 0, 1.0: 0}
    for episode in episodes:
        achieved = stacked(episode, "achieved_goal")
        for k in rng.choice(len(achieved), size=min(3, len(achieved)), replace=False):
            goal = achieved[k].copy()
            if task == "velocity":
                goal[3] = FAST_STEP_DISTANCE  # the task's own threshold: an episode can have it
            via_required = task != "via_point" or goal[6] == 1.0
            rewards, terminations = replay(task, options, episode, goal[:3], via_reached=not via_required)
            relabeled = env.compute_reward(achieved[: len(rewards)], goal, {})
            np.testing.assert_array_equal(relabeled, rewards)
            np.testing.assert_array_equal(
                env.compute_terminated(achieved[: len(rewards)], goal, {}), terminations
            )
            assert terminations[-1] and len(rewards) <= k + 1  # the goal is met at step k at the latest
            if task == "via_point":
                checked[goal[6]] += 1
    if task == "via_point":  # goals achieved before and after passing the via point
        assert min(checked.values()) >= 3, checked


def test_velocity_goals_score_the_threshold_they_carry():
    env = GoalDictWrapper(gym.make(conseq.ENV_IDS["velocity"]))
    at = np.array([0.4, 0.1, 0.5])
    achieved = np.array([[*at, 0.05], [*at, 0.09], [*(at + 0.2), 0.09]])
    np.testing.assert_allclose(env.compute_reward(achieved, [*at, 0.07], {}), [1.0, 10.0, -np.sqrt(0.12)])
    np.testing.assert_array_equal(env.compute_reward(achieved, [*at, 0.04], {})[:2], [10.0, 10.0])
    np.testing.assert_array_equal(
        env.compute_reward(achieved, achieved, {})[:2], [1.0, 1.0]
    )  # not faster than itself
    np.testing.assert_array_equal(env.compute_terminated(achieved, [*at, 0.07], {}), [True, True, False])


@pytest.mark.parametrize(
    ("task", "achieved", "desired"),
    [
        ("reach", (5, 3), (5, 4)),
        ("via_point", (5, 3), (5, 3)),
        ("velocity", (3, 4), (5, 4)),
        ("reach", (2, 3), (3, 3)),
    ],
)
def test_wrong_shapes_name_the_shapes(task, achieved, desired):
    env = GoalDictWrapper(gym.make(conseq.ENV_IDS[task]))
    for method in (env.compute_reward, env.compute_terminated, env.compute_truncated):
        with pytest.raises(
            ValueError, match=rf"achieved_goal has shape \({achieved[0]},.*desired_goal shape \({desired[0]},"
        ):
            method(np.zeros(achieved), np.zeros(desired), {})


def test_bad_environments_are_refused():
    with pytest.raises(ValueError, match="goal_relative"):
        GoalDictWrapper(gym.make(conseq.ENV_IDS["reach"], goal_relative=True))
    with pytest.raises(ValueError, match="wraps conseq environments"):
        GoalDictWrapper(gym.make("Pendulum-v1"))


@pytest.mark.parametrize("task", list(conseq.ENV_IDS))
def test_goal_env_contract(task):
    """Gymnasium-Robotics' GoalEnv: its keys and methods; SB3's env checker (goal-env checks)."""
    robotics = pytest.importorskip("gymnasium_robotics.core")
    env = GoalDictWrapper(gym.make(conseq.ENV_IDS[task]))
    assert isinstance(env.observation_space, gym.spaces.Dict)
    assert set(GOAL_KEYS) <= set(env.observation_space.spaces)
    abstract = [n for n, v in vars(robotics.GoalEnv).items() if getattr(v, "__isabstractmethod__", False)]
    assert sorted(abstract) == ["compute_reward", "compute_terminated", "compute_truncated"]

    class Checked(robotics.GoalEnv):  # GoalEnv's own reset checks our observation space
        observation_space = env.observation_space
        compute_reward, compute_terminated, compute_truncated = (getattr(env, n) for n in sorted(abstract))

    Checked().reset(seed=0)
    assert env.observation_space["achieved_goal"] == env.observation_space["desired_goal"]
    check_env(env)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def _check_her_samples(model, env):
    """The replay's samples (real and relabeled) carry the rewards the goals give."""
    samples = model.replay_buffer.sample(256)
    rewards = env.env_method(
        "compute_reward",
        samples.next_observations["achieved_goal"].numpy(),
        samples.observations["desired_goal"].numpy(),
        [{}] * 256,
        indices=[0],
    )[0]
    np.testing.assert_allclose(samples.rewards.numpy()[:, 0], rewards, rtol=1e-6)
    return rewards


@pytest.mark.parametrize("task", list(conseq.ENV_IDS))
@pytest.mark.parametrize("vectorised", [False, True])
def test_sb3_her_runs_on_every_task(task, vectorised):
    n_envs = 4 if vectorised else 1
    if vectorised:
        env = make_vec_env(conseq.ENV_IDS[task], 4, seed=0, goal_dict=True)
    else:
        env = GoalDictWrapper(gym.make(conseq.ENV_IDS[task]))
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=55 * n_envs,  # HER samples complete episodes only: one ends by step 50
        batch_size=64,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
    )
    model.learn(total_timesteps=55 * n_envs + 100)
    assert model.num_timesteps == 55 * n_envs + 100
    rewards = _check_her_samples(model, model.get_env())
    assert (rewards >= 1.0).any()  # relabeled goals are reached


@pytest.mark.parametrize("task", list(conseq.ENV_IDS))
def test_sb3_contrib_tqc_her_runs(task):
    tqc = pytest.importorskip("sb3_contrib").TQC
    env = make_vec_env(conseq.ENV_IDS[task], 2, seed=0, goal_dict=True)
    model = tqc(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        learning_starts=110,
        batch_size=64,
        policy_kwargs={"net_arch": [32, 32], "n_critics": 2},
        seed=0,
    )
    model.learn(total_timesteps=200)
    assert model.num_timesteps == 200
    _check_her_samples(model, model.get_env())
