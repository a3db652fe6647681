"""Trained policies: the environment they expect, selection at deployment, and bad input."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch

import conseq
from conseq.deploy.policy import TrainedPolicy
from conseq.env.batch import TaskBatch
from conseq.env.rollout import rollout


def _write_policy(path, task="via_point", task_options=None, hidden=(8,), scale=0.0, bias=None):
    """A policy.pt whose actor outputs ``bias`` (mean, log std) everywhere when ``scale`` is 0."""
    options = task_options or {}
    obs_dim = TaskBatch(task, 1, task_options=options).observation().shape[1]
    sizes = (obs_dim, *hidden, 6)
    weights = {}
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        weights[f"weights.{i}"] = (
            torch.randn(2, fan_in, fan_out, generator=torch.Generator().manual_seed(i)) * scale
        )
        weights[f"biases.{i}"] = torch.zeros(2, 1, fan_out)
    if bias is not None:
        weights[f"biases.{len(sizes) - 2}"][:] = torch.tensor(bias, dtype=torch.float32)
    torch.save(
        {
            "actor": weights,
            "obs_dim": obs_dim,
            "act_dim": 3,
            "hidden": list(hidden),
            "seeds": [0, 1],
            "task": task,
            "task_options": options,
        },
        path,
    )
    return path


def test_policy_records_and_makes_its_environment(tmp_path):
    options = {"phase_in_obs": True, "goal_relative": True}
    policy = TrainedPolicy(_write_policy(tmp_path / "policy.pt", task_options=options), seed=1)
    assert policy.task == "via_point" and policy.task_options == options
    env = policy.make_env()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (policy.obs_dim,) == (19,)
    same = gym.make(conseq.ENV_IDS["via_point"], **options)
    assert same.observation_space == env.observation_space
    assert policy(obs).shape == (3,)


def test_observation_of_the_wrong_size_names_the_missing_option(tmp_path):
    policy = TrainedPolicy(_write_policy(tmp_path / "policy.pt", task_options={"phase_in_obs": True}))
    plain_obs, _ = gym.make(conseq.ENV_IDS["via_point"]).reset(seed=0)  # 12 values, the thesis's layout
    with pytest.raises(ValueError, match=r"12 values.*takes 13.*phase_in_obs=True"):
        policy(plain_obs)
    with pytest.raises(ValueError, match="phase_in_obs=True"):
        policy.act(plain_obs[None])


def test_unknown_deployment_selection_names_the_valid_ones(tmp_path):
    path = _write_policy(tmp_path / "policy.pt")
    with pytest.raises(ValueError, match="unknown deployment selection 'def3'; valid: none, def1, critic"):
        TrainedPolicy(path, selection="def3")


def test_def1_at_deployment_never_stalls_a_policy_whose_mean_never_moves(tmp_path):
    """Mean 0 everywhere: the deterministic policy stands still and times out in every episode;
    with definition 1 at deployment it draws moving samples and never stalls."""
    path = _write_policy(tmp_path / "policy.pt", task="reach")
    still = rollout(TrainedPolicy(path).act, "reach", 8, 0)
    assert still.timed_out.all() and still.stalled.all() and not still.success.any()
    moving = rollout(TrainedPolicy(path, selection="def1").act, "reach", 8, 0)
    assert not moving.stalled.any()


def test_def1_at_deployment_keeps_a_consequential_mean_action(tmp_path):
    """A mean action that moves the arm (all joints at +0.8 after tanh) is executed unchanged."""
    mean = float(np.arctanh(0.8))
    path = _write_policy(tmp_path / "policy.pt", task="reach", bias=[mean, mean, mean, 0.0, 0.0, 0.0])
    env = TaskBatch("reach", 16)
    env.reset(np.arange(16), [np.random.default_rng(s) for s in range(16)])
    obs = env.observation()
    plain = TrainedPolicy(path).act(obs)
    selected = TrainedPolicy(path, selection="def1").act(obs)
    from conseq.approx import make_approximator

    moves = make_approximator("fk").predict_displacement(obs, plain.astype(np.float64)) >= 0.05
    assert moves.sum() >= 8
    np.testing.assert_allclose(selected[moves], plain[moves], atol=1e-6)
    assert not np.allclose(selected[~moves], plain[~moves])


def test_render_runs_a_policy_in_the_environment_it_was_trained_for_with_def1(tmp_path):
    from typer.testing import CliRunner

    from conseq.cli import app

    options = {"phase_in_obs": True, "goal_relative": True}
    run = tmp_path / "run"
    run.mkdir()
    _write_policy(run / "policy.pt", task_options=options)
    out = tmp_path / "roll.png"
    args = ["render", "--task", "via_point", "--policy", str(run), "--out", str(out)]
    result = CliRunner().invoke(app, [*args, "--selection", "def1"])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 10_000
    wrong = CliRunner().invoke(app, [*args[:2], "reach", *args[3:]])
    assert wrong.exit_code == 2 and "trained on task 'via_point'" in wrong.output


def _trained_run(tmp_path, *extra):
    from conseq.run.config import load_config
    from conseq.run.train import train

    config = load_config(
        assignments=[
            "task=velocity",
            "episodes=4",
            "seeds=[0, 1]",
            "sac.hidden=[16,16]",
            "sac.batch_size=16",
            "sac.warmup_steps=20",
            "eval_episodes=0",
            "log_steps=false",
            "tensorboard=false",
            *extra,
        ]
    )
    train(config, tmp_path / "run")
    return tmp_path / "run"


@pytest.mark.parametrize("extra", [[], ["sac.actor_components=2"]])
def test_critic_selection_takes_the_candidate_its_critics_value_most(tmp_path, extra):
    """The pick is never worse, by the agent's own critics, than the mean action (candidate 0),
    and is better where a sample is; the critics are each agent's own, saved with its actor."""
    run = _trained_run(tmp_path, *extra)
    blob = torch.load(run / "policy.pt", weights_only=True)
    assert blob["critic"]["weights.0"].shape[0] == 4  # 2 agents x twin critics
    env = TaskBatch("velocity", 32)
    env.reset(np.arange(32), [np.random.default_rng(s) for s in range(32)])
    obs = env.observation()
    plain = TrainedPolicy(run, seed=1)
    picked = TrainedPolicy(run, seed=1, selection="critic", num_draws=16)
    mean_action, choice = torch.from_numpy(plain.act(obs)), torch.from_numpy(picked.act(obs))
    values = picked.critic_values(obs, torch.stack([mean_action, choice], dim=1)).detach()
    assert (values[:, 1] >= values[:, 0] - 1e-6).all()
    assert (values[:, 1] > values[:, 0] + 1e-4).any()
    assert not torch.allclose(mean_action, choice)


def test_critic_selection_needs_a_policy_saved_with_its_critics(tmp_path):
    path = _write_policy(tmp_path / "policy.pt")  # the layout before critics were saved
    with pytest.raises(ValueError, match="holds no critics"):
        TrainedPolicy(path, selection="critic")
