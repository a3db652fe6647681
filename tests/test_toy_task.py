"""A fourth task written in one file (tests/toy_task.py) works everywhere a task is taken by name:
the environment checkers, hindsight relabeling, the planner and training."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env
from toy_task import BALL_BONUS, BallTask

from conseq.env.envs import UR5eTaskEnv, UR5eTaskVectorEnv
from conseq.env.planner import solve
from conseq.env.tasks import TASKS, make_task, register_task
from conseq.env.wrappers import GoalDictWrapper
from conseq.run.config import load_config
from conseq.run.train import train


@pytest.fixture
def ball(monkeypatch):
    monkeypatch.setitem(TASKS, "ball", BallTask)
    return "ball"


def test_register_task_refuses_a_taken_name(ball):
    assert register_task(BallTask) is BallTask  # the same class again: no change

    class Other(BallTask):
        name = "reach"

    with pytest.raises(ValueError, match="task name 'reach' is taken"):
        register_task(Other)


@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
def test_the_environment_checkers_pass(ball):
    check_env(UR5eTaskEnv(task=ball), skip_render_check=True)
    check_env(GoalDictWrapper(UR5eTaskEnv(task=ball)), skip_render_check=True)
    env = UR5eTaskVectorEnv(3, task=ball)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 9) and env.observation_space.contains(obs)


def test_goal_dictionaries_score_relabeled_goals_by_the_ball(ball):
    env = GoalDictWrapper(UR5eTaskEnv(task=ball))
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs, reward, terminated, _, info = env.step(rng.uniform(-1, 1, 3))
        assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        if terminated:
            break
    # A goal relabeled to the flange itself is inside the ball; one 0.2 m away is not.
    achieved = obs["achieved_goal"]
    away = achieved + np.array([0.2, 0.0, 0.0])
    desired = np.stack([achieved, away])
    np.testing.assert_allclose(env.compute_reward(achieved[None], desired, None), [BALL_BONUS, -0.2])
    np.testing.assert_array_equal(env.compute_terminated(achieved, desired, None), [True, False])


def test_the_trainers_relabeling_uses_the_tasks_reward(ball):
    task = make_task(ball, 2)
    task.reset(np.arange(2), [np.random.default_rng(i) for i in range(2)])
    obs = np.zeros((2, 9))
    next_obs = np.zeros((2, 9))
    next_obs[:, 3:6] = [[0.3, 0.1, 0.4], [0.3, 0.1, 0.4]]
    goal = np.array([[0.3, 0.1, 0.5], [0.3, 0.1, 0.8]])  # 0.1 m and 0.4 m from the flange
    _, new_next, reward, terminated = task.relabel(obs, next_obs, np.zeros(2), goal)
    np.testing.assert_array_equal(new_next[:, 6:9], goal)
    np.testing.assert_allclose(reward, [BALL_BONUS, -0.4])
    np.testing.assert_array_equal(terminated, [True, False])


def test_the_planner_solves_it(ball):
    result = solve(ball, 40, seed=2_000_000)
    assert result.success_rate >= 0.95
    last = result.actions[np.arange(40), result.steps - 1]
    assert np.isfinite(last).all()


def test_a_short_training_run_learns_it(ball, tmp_path):
    config = load_config(
        assignments=[
            f"task={ball}",
            "episodes=60",
            'seeds="0"',
            "sac.hidden=[64,64]",
            "sac.batch_size=64",
            "sac.warmup_steps=300",
            "sac.her_ratio=0.5",
            "eval_episodes=0",
            "log_steps=false",
            "tensorboard=false",
        ]
    )
    train(config, tmp_path / "run")
    episodes = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    assert len(episodes) == 60
    first, last = episodes.iloc[:20], episodes.iloc[-20:]
    # Random moves reach the 0.15 m ball in some episodes; a few hundred updates more often.
    assert last["final_distance"].mean() < first["final_distance"].mean()
