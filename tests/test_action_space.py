"""Task-space actions (task option ``action_space="task"``): the inverse kinematics, the step, the
solver the planner shares, selection, trained policies, a short learning run, and physics."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

from conseq.approx import make_approximator
from conseq.deploy.evaluation import evaluate_run
from conseq.deploy.policy import TrainedPolicy
from conseq.env import robot
from conseq.env.batch import TaskBatch
from conseq.env.envs import UR5eTaskEnv, UR5eTaskVectorEnv
from conseq.env.planner import solve
from conseq.run.config import ConfigError, load_config
from conseq.run.train import train

SCALE = robot.TASK_ACTION_SCALE


def _valid_joints(n: int, seed: int) -> np.ndarray:
    """n joint vectors inside the limits whose flange lies in the workspace box (as the tasks draw)."""
    return robot.sample_joints([np.random.default_rng(seed + i) for i in range(n)])


def _solvable(q: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Whether ``target`` (N, 3) has a solution inside the limits on the IK branch of ``q`` (N, 3)."""
    _, ok = robot.inverse_kinematics(target)
    return ok[np.arange(len(q)), robot.ik_branch(q)]


# ---------------------------------------------------------------- inverse kinematics
def test_jacobian_is_the_derivative_of_the_flange_position():
    q = robot.JOINT_LOW + (robot.JOINT_HIGH - robot.JOINT_LOW) * np.random.default_rng(0).random((300, 3))
    h = 1e-6
    numeric = np.stack(
        [(robot.flange_position(q + h * e) - robot.flange_position(q - h * e)) / (2 * h) for e in np.eye(3)],
        axis=-1,
    )
    np.testing.assert_allclose(robot.flange_jacobian(q), numeric, rtol=0, atol=1e-8)


def test_inverse_kinematics_round_trips_with_forward_kinematics_over_the_workspace():
    q = _valid_joints(3000, 0)
    p = robot.flange_position(q)
    # From the joints themselves: their own solution; from a nearby reference on the same branch,
    # still a solution that reproduces p to 1e-9 m, inside the limits.
    np.testing.assert_allclose(robot.nearest_inverse_kinematics(p, q), q, rtol=0, atol=1e-9)
    near = robot.clip_joints(q + np.random.default_rng(1).normal(0.0, 0.05, q.shape))
    same = robot.ik_branch(near) == robot.ik_branch(q)
    assert same.mean() > 0.95
    solved = robot.nearest_inverse_kinematics(p[same], near[same])
    assert robot.distance(robot.flange_position(solved), p[same]).max() < 1e-9
    assert np.all((solved >= robot.JOINT_LOW) & (solved <= robot.JOINT_HIGH))
    # Both branches occur among the tasks' poses (the arm reaching forward and over its base).
    assert set(np.unique(robot.ik_branch(q))) == {0, 2}


def test_an_unreachable_target_takes_the_nearest_reachable_pose():
    # Targets a task-space step away (before the box clip) that the arm cannot reach.
    rng = np.random.default_rng(2)
    q0 = _valid_joints(3000, 3)
    target = robot.flange_position(q0) + 1.5 * SCALE * rng.uniform(-1, 1, q0.shape)
    out_of_reach = ~_solvable(q0, target)
    assert out_of_reach.sum() >= 100
    q0, target = q0[out_of_reach], target[out_of_reach]
    q = robot.nearest_inverse_kinematics(target, q0)
    assert np.isfinite(q).all() and np.all((q >= robot.JOINT_LOW) & (q <= robot.JOINT_HIGH))
    gap = robot.distance(robot.flange_position(q), target)
    assert np.all(gap <= robot.distance(robot.flange_position(q0), target) + 1e-12)  # never farther
    # First-order optimality on the joint box: no joint can move to bring the flange closer.
    gradient = np.einsum("nij,ni->nj", robot.flange_jacobian(q), target - robot.flange_position(q))
    at_low, at_high = q <= robot.JOINT_LOW + 1e-12, q >= robot.JOINT_HIGH - 1e-12
    free = np.where(at_low, np.maximum(gradient, 0), np.where(at_high, np.minimum(gradient, 0), gradient))
    assert np.abs(free).max() < 1e-6
    # No joint vector of a dense grid around it (+-0.3 rad) is nearer.
    offsets = np.array(list(itertools.product(np.linspace(-0.3, 0.3, 25), repeat=3)))
    for i in range(0, len(q), 5):
        grid = robot.clip_joints(q[i] + offsets)
        assert robot.distance(robot.flange_position(grid), target[i]).min() >= gap[i] - 1e-9


def test_a_target_outside_the_workspace_is_clipped_never_nan():
    # A flange just under the box's top face, commanded up: the target is clipped to the face.
    q0 = _valid_joints(500, 4)
    p0 = robot.flange_position(q0)
    lid = p0.copy()
    lid[:, 2] = robot.WORKSPACE_HIGH[2]
    near_top = (p0[:, 2] > robot.WORKSPACE_HIGH[2] - SCALE) & _solvable(q0, lid)
    assert near_top.any()
    i = np.flatnonzero(near_top)[0]
    q = robot.task_step(q0[i : i + 1], np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(robot.flange_position(q)[0], lid[i], rtol=0, atol=1e-9)
    # Pushed into every corner of the box, far past it: finite, inside the limits, never NaN.
    for corner in itertools.product((-1.0, 1.0), repeat=3):
        env = UR5eTaskEnv("reach", action_space="task")
        env.reset(seed=5)
        for _ in range(40):
            obs, reward, terminated, _, info = env.step(np.array(corner, dtype=np.float32) * 3)
            assert np.isfinite(obs).all() and np.isfinite(reward) and np.isfinite(info["step_distance"])
            assert env.observation_space.contains(obs)
            if terminated:
                env.reset()
        assert np.all((env.batch.q >= robot.JOINT_LOW) & (env.batch.q <= robot.JOINT_HIGH))


# ---------------------------------------------------------------- the step
def test_a_task_space_step_moves_the_flange_by_the_commanded_displacement():
    env = UR5eTaskVectorEnv(300, "via_point", action_space="task")
    env.reset(seed=0)
    rng = np.random.default_rng(6)
    checked = 0
    for _ in range(3):
        q0, p0 = env.batch.q.copy(), env.batch.ee_pos.copy()
        action = rng.uniform(-1, 1, (300, 3))
        target = p0 + SCALE * action
        free = robot.in_workspace(target) & _solvable(q0, target) & ~env._needs_reset
        obs, *_, info = env.step(action)
        moved = env.batch.ee_pos[free] - p0[free]
        np.testing.assert_allclose(moved, SCALE * action[free], rtol=0, atol=1e-9)
        np.testing.assert_allclose(info["step_distance"][free], robot.norm3(SCALE * action[free]), atol=1e-9)
        np.testing.assert_allclose(obs[free][:, robot.FLANGE], target[free], atol=1e-6)  # float32
        checked += free.sum()
    assert checked > 600  # most random steps clip nothing


def test_joint_space_step_is_unchanged():
    q = _valid_joints(50, 7)
    a = np.random.default_rng(8).uniform(-1, 1, q.shape)
    assert np.array_equal(robot.step_targets(q, a), robot.joint_step(q, a))
    assert np.array_equal(robot.step_targets(q, a, "joint"), robot.joint_step(q, a))
    assert np.array_equal(robot.step_targets(q, a, "task"), robot.task_step(q, a))
    assert UR5eTaskEnv("reach").batch.action_space == "joint"  # the default


def test_the_planner_and_the_task_space_step_share_one_solver(monkeypatch):
    calls = []
    closed_form = robot.inverse_kinematics

    def spy(p):
        calls.append(len(p))
        return closed_form(p)

    monkeypatch.setattr(robot, "inverse_kinematics", spy)
    env = UR5eTaskVectorEnv(4, "reach", action_space="task")
    env.reset(seed=0)
    env.step(np.full((4, 3), 0.5))
    assert calls == [4]
    assert solve("reach", 3, seed=0).success.all()
    assert calls[1:] == [3]  # the planner's goals, through the same function


def test_an_unknown_action_space_lists_the_valid_ones():
    message = r"^unknown action space 'ee'; valid action spaces: joint, task$"
    for make in (
        lambda: UR5eTaskEnv("velocity", action_space="ee"),
        lambda: UR5eTaskVectorEnv(2, "via_point", action_space="ee"),
        lambda: robot.step_targets(np.zeros(3), np.zeros(3), "ee"),
        lambda: make_approximator("fk", action_space="ee"),
    ):
        with pytest.raises(ValueError, match=message):
            make()
    with pytest.raises(ConfigError, match=r"task_options\.action_space: unknown action space 'ee'"):
        load_config(assignments=["task_options.action_space=ee"])


# ---------------------------------------------------------------- selection
def test_fk_predicts_the_task_space_step_and_fitted_models_refuse_it():
    batch = TaskBatch("velocity", 128, task_options={"action_space": "task"})
    batch.reset(np.arange(128), [np.random.default_rng(s) for s in range(128)])
    fk, joint_fk = make_approximator("fk", action_space="task"), make_approximator("fk")
    rng = np.random.default_rng(9)
    for _ in range(5):
        obs = batch.observation()
        action = rng.uniform(-1.5, 1.5, (128, 3))
        predicted = fk.predict(obs, action)
        batch.step(np.clip(action, -1, 1))
        np.testing.assert_allclose(predicted, batch.ee_pos, rtol=0, atol=1e-5)  # float32 theta
        assert robot.distance(joint_fk.predict(obs, action), batch.ee_pos).mean() > 0.01
    for name in ("mlp", "learned"):
        with pytest.raises(ValueError, match=f"approximator '{name}' is fitted on joint-space"):
            make_approximator(name, action_space="task")
    with pytest.raises(ConfigError, match="approximator 'learned' is fitted on joint-space"):
        load_config(
            assignments=[
                "task_options.action_space=task",
                "selection.name=def2",
                "selection.approx=learned",
                "selection.approx_path=model.pt",
            ]
        )


# ---------------------------------------------------------------- runs and policies
TINY = [
    "episodes=3",
    'seeds="0-1"',
    "sac.hidden=[16]",
    "sac.warmup_steps=50",
    "eval_episodes=2",
    "eval_every=3",
    "tensorboard=false",
    "task_options.action_space=task",
]


@pytest.fixture(scope="module")
def task_run(tmp_path_factory) -> Path:
    """A finished task-space run on reach with definition 1 (fk): seconds."""
    run = tmp_path_factory.mktemp("task_space") / "run"
    train(load_config(assignments=[*TINY, "selection.name=def1"]), run)
    return run


def test_a_task_space_run_records_its_action_space(task_run):
    config = json.loads((task_run / "config.json").read_text())
    assert config["task_options"] == {"action_space": "task"}
    episodes = pd.read_parquet(task_run / "episodes.parquet")
    # Definition 1 judged the task-space step: fk predicted where the flange went, so a step was
    # Brownian only where none of the draws qualified.
    assert episodes.mean_prediction_error.max() < 1e-5
    assert (episodes.brownian_fraction <= episodes.no_qualified_fraction + 1e-9).all()
    assert episodes.brownian_fraction.mean() < 0.2
    policy = TrainedPolicy(task_run, selection="def1")
    assert policy.action_space == "task" and policy.task_options == {"action_space": "task"}
    env = policy.make_env()
    assert env.unwrapped.batch.action_space == "task"
    policy.check_env(env)
    policy.check_env(gym.make_vec("conseq/UR5eReach-v0", 2, "vector_entry_point", action_space="task"))
    obs, _ = env.reset(seed=0)
    before = env.unwrapped.batch.ee_pos.copy()
    env.step(policy(obs))  # def1 at deployment predicts with the task-space step: it moves
    assert robot.distance(env.unwrapped.batch.ee_pos, before)[0] > 0.01


def test_a_policy_in_the_other_action_space_is_a_value_error_naming_the_option(task_run, tmp_path):
    policy = TrainedPolicy(task_run)
    with pytest.raises(
        ValueError, match=r"trained with task option action_space='task'.*action_space='joint'"
    ):
        policy.check_env(gym.make("conseq/UR5eReach-v0"))
    joint_run = tmp_path / "joint"
    train(load_config(assignments=[*TINY[:-1], "episodes=2"]), joint_run)
    joint = TrainedPolicy(joint_run)
    assert joint.action_space == "joint"
    with pytest.raises(
        ValueError, match=r"trained with task option action_space='joint'.*action_space='task'"
    ):
        joint.check_env(gym.make("conseq/UR5eReach-v0", action_space="task").unwrapped)
    with pytest.raises(ValueError, match="not a conseq environment"):
        joint.check_env(gym.make("Pendulum-v1"))


def test_a_policy_trained_on_the_kinematic_simulator_runs_on_mujoco(task_run):
    pytest.importorskip("mujoco")
    policy = TrainedPolicy(task_run)
    env = policy.make_env(backend="mujoco", backend_options={"mode": "settle"})
    policy.check_env(env)
    obs, _ = env.reset(seed=11)
    batch = env.unwrapped.batch
    moves = 0
    for _ in range(10):
        q0, p0 = batch.q.copy(), batch.ee_pos.copy()
        action = policy(obs)
        target = p0 + SCALE * np.clip(action, -1, 1)
        obs, _, terminated, truncated, _ = env.step(action)
        if robot.in_workspace(target)[0] and _solvable(q0, target)[0]:
            # The IK runs above the backend; settled servos land within a few millimetres.
            assert robot.distance(batch.ee_pos[0], target[0]) < 0.005
            moves += 1
        if terminated or truncated:
            obs, _ = env.reset()
    assert moves >= 5
    # conseq evaluate's loop on the MuJoCo backend, with the run's task options.
    out = evaluate_run(task_run, 2, modes=("deterministic",), backend="mujoco")
    rollouts = out["deterministic"]
    assert set(rollouts) == {0, 1} and all(np.isfinite(r.final_distance).all() for r in rollouts.values())


@pytest.mark.learning
def test_task_space_learns_reach(tmp_path):
    """Two agents, 50 episodes of reach in task space with small networks and hindsight goals.

    Bounds: the success rate over the last 15 episodes of both agents at least 0.5 and 0.3 above
    the first 20, and the deterministic policy ends at least 40% closer to the goal than at the first
    evaluation. Measured when written (seeds 0-1 and 2-3): first 0.15-0.2, last 0.8; distance
    0.38-0.42 -> 0.13-0.17 m; 25-50 s on 2 busy cores.
    """
    cfg = load_config(
        assignments=[
            "episodes=50",
            'seeds="0-1"',
            "sac.hidden=[64,64]",
            "sac.batch_size=128",
            "sac.warmup_steps=300",
            "sac.her_ratio=0.8",
            "eval_every=25",
            "eval_episodes=20",
            "log_steps=false",
            "tensorboard=false",
            "task_options.action_space=task",
            "task_options.goal_relative=true",
        ]
    )
    train(cfg, tmp_path / "learn")
    episodes = pd.read_parquet(tmp_path / "learn" / "episodes.parquet")
    first = episodes[episodes.episode < 20].is_success.mean()
    last = episodes[episodes.episode >= 35].is_success.mean()
    assert last >= 0.5 and last >= first + 0.3, (first, last)
    evals = (
        pd.read_parquet(tmp_path / "learn" / "evals.parquet").groupby("episode").eval_final_distance.mean()
    )
    assert evals.iloc[-1] <= 0.6 * evals.iloc[0], evals
    assert (
        torch.load(tmp_path / "learn" / "policy.pt", weights_only=True)["task_options"]["action_space"]
        == "task"
    )
