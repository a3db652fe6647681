"""The training pipeline: a real learning check, resume after SIGKILL, and bad input."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from conseq.cli import app
from conseq.run.config import ConfigError, load_config
from conseq.run.train import Trainer, TrainingDiverged, resume, train

TINY = [
    "episodes=30",
    'seeds="0-1"',
    "sac.hidden=[32,32]",
    "sac.batch_size=64",
    "sac.warmup_steps=100",
    "checkpoint_every=150",
    "eval_every=10",
    "eval_episodes=3",
]


def _frames(run):
    return {name: pd.read_parquet(run / f"{name}.parquet") for name in ("episodes", "steps", "evals")}


def test_run_directory_contents(tmp_path):
    trainer = train(load_config(assignments=TINY), tmp_path / "run")
    run = tmp_path / "run"
    config = json.loads((run / "config.json").read_text())
    assert config["task"] == "reach" and config["seeds"] == [0, 1] and "conseq_version" in config
    frames = _frames(run)
    episodes = frames["episodes"]
    assert sorted(episodes.groupby("seed").size().tolist()) == [30, 30]
    assert {
        "return",
        "length",
        "is_success",
        "final_distance",
        "mean_step_distance",
        "brownian_fraction",
    } <= set(episodes)
    steps = frames["steps"]
    assert len(steps) == episodes["length"].sum()
    # per-episode means agree with the per-step log
    agg = steps.groupby(["seed", "episode"]).step_distance.mean().reset_index()
    merged = episodes.merge(agg, on=["seed", "episode"], suffixes=("", "_steps"))
    assert np.allclose(merged["mean_step_distance"], merged["step_distance"], atol=1e-6)
    assert set(frames["evals"].episode) == {10, 20, 30}
    policy = torch.load(run / "policy.pt", weights_only=True)
    assert policy["seeds"] == [0, 1]
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    assert trainer.done.all()


def test_resume_after_sigkill_equals_uninterrupted(tmp_path):
    whole = tmp_path / "whole"
    train(load_config(assignments=TINY), whole)

    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "conseq", "train", "--out", str(killed), "--threads", "1"]
    for item in TINY:
        cmd += ["--set", item]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (killed / "checkpoint.pt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)  # let it run on past the checkpoint, then kill it mid-step
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert json.loads((killed / "status.json").read_text())["state"] == "running"
    assert json.loads((killed / "owner.json").read_text())["pid"] == proc.pid  # stale: taken over

    saved_at = torch.load(killed / "checkpoint.pt", weights_only=True)["step_count"]
    total = json.loads((whole / "status.json").read_text())["steps"]
    assert 0 < saved_at < total
    steps = []
    resume(killed, progress=lambda trainer, _: steps.append(trainer.step_count))
    # it went on from the checkpoint: only the steps after it ran (a restart would run them all)
    assert steps[0] == saved_at + 1 and len(steps) == total - saved_at
    assert not (killed / "owner.json").exists()
    for name, frame in _frames(whole).items():
        pd.testing.assert_frame_equal(frame, _frames(killed)[name], check_exact=True, obj=name)


def test_compiled_training_resumes_bitwise(tmp_path):
    """With ``compile``, a run stopped at a checkpoint and resumed writes the uninterrupted
    run's logs exactly (the compiled kernels are the same in both)."""
    config = load_config(assignments=[*TINY, "compile=true"])
    whole = tmp_path / "whole"
    train(config, whole)
    stopped = Trainer(config, tmp_path / "stopped")
    stopped.start()
    while stopped.step_count < 200:  # past the warm-up and the first checkpoint, mid-episode
        stopped.train_step()
    stopped.save()
    resume(tmp_path / "stopped")
    for name, frame in _frames(whole).items():
        pd.testing.assert_frame_equal(frame, _frames(tmp_path / "stopped")[name], check_exact=True, obj=name)


@pytest.mark.learning
def test_reach_shows_learning(tmp_path):
    """Two agents, 120 episodes (about 4,500 steps) with small networks.

    A random policy succeeds in about 10% of reach episodes. The bound: over the last 30
    episodes of both agents the success rate must be at least 0.45 and at least 0.25 above the
    first 30, and the deterministic policy must end at least 40% closer to the goal than at the
    first evaluation. Measured when written: first 0.12, last 0.7-0.9; distance 0.44 -> 0.15 m.
    """
    cfg = load_config(
        assignments=[
            "episodes=120",
            'seeds="0-1"',
            "sac.hidden=[64,64]",
            "sac.warmup_steps=500",
            "eval_every=20",
            "eval_episodes=20",
            "log_steps=false",
        ]
    )
    train(cfg, tmp_path / "learn")
    episodes = pd.read_parquet(tmp_path / "learn" / "episodes.parquet")
    first = episodes[episodes.episode < 30].is_success.mean()
    last = episodes[episodes.episode >= 90].is_success.mean()
    assert last >= 0.45 and last >= first + 0.25, (first, last)
    evals = (
        pd.read_parquet(tmp_path / "learn" / "evals.parquet").groupby("episode").eval_final_distance.mean()
    )
    assert evals.iloc[-1] <= 0.6 * evals.iloc[0], evals


def test_nan_loss_stops_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    from conseq.learn.sac import PopulationSAC

    real_update = PopulationSAC.update
    calls = {"n": 0}

    def poisoned(self, batch):
        out = real_update(self, batch)
        calls["n"] += 1
        if calls["n"] > 200:
            out["critic_loss"] = out["critic_loss"] * float("nan")
        return out

    monkeypatch.setattr(PopulationSAC, "update", poisoned)
    with pytest.raises(TrainingDiverged, match="NaN"):
        train(load_config(assignments=TINY), tmp_path / "run")
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert state["step_count"] <= 100 + 200
    assert json.loads((tmp_path / "run" / "status.json").read_text())["state"] == "running"


def test_finished_run_is_not_overwritten_unless_forced(tmp_path):
    quick = ["sac.warmup_steps=1000", "eval_episodes=0"]  # no gradient steps: seconds
    cfg = load_config(assignments=[*quick, "episodes=2"])
    run = tmp_path / "run"
    train(cfg, run)
    before = (run / "episodes.parquet").read_bytes()
    with pytest.raises(ConfigError, match="already holds a finished run"):
        train(cfg, run)
    assert (run / "episodes.parquet").read_bytes() == before
    # --force: the directory then holds the new run, as if it had been empty
    new = load_config(assignments=[*quick, "episodes=3", 'seeds="0-1"'])
    clean = train(new, tmp_path / "clean")
    forced = train(new, run, force=True)
    assert json.loads((run / "config.json").read_text())["episodes"] == 3
    assert json.loads((run / "status.json").read_text()) == {"state": "finished", "steps": clean.step_count}
    assert forced.step_count == clean.step_count
    for name, frame in _frames(tmp_path / "clean").items():
        pd.testing.assert_frame_equal(frame, _frames(run)[name], check_exact=True, obj=name)
    assert torch.load(run / "policy.pt", weights_only=True)["seeds"] == [0, 1]
    # a forced run killed before its first checkpoint resumes from its own start, not from the old
    # run's checkpoint
    train(cfg, run, force=True)
    assert (run / "checkpoint.pt").exists()

    class Killed(Exception):
        pass

    def kill(trainer, _elapsed):
        if trainer.step_count == 5:
            raise Killed

    with pytest.raises(Killed):
        train(new, run, force=True, progress=kill)
    assert not (run / "checkpoint.pt").exists()
    resume(run)
    for name, frame in _frames(tmp_path / "clean").items():
        pd.testing.assert_frame_equal(frame, _frames(run)[name], check_exact=True, obj=name)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--task", "fly"], "unknown task 'fly'"),
        (["--episodes", "0"], "episodes must be positive"),
        (["--episodes", "-3"], "episodes must be positive"),
        (["--seeds", "1-x"], "malformed seeds '1-x'"),
        (["--seeds", "5-2"], "malformed seeds '5-2'"),
        (["--set", "sac.learning=3"], "unknown config key 'sac.learning'"),
        (["--selection", "def9"], "unknown selection 'def9'"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["train", "--out", str(out), *args])
    assert result.exit_code == 2
    assert message in result.output
    assert not out.exists()


def test_config_file_that_does_not_parse(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("task = = reach\n")
    result = CliRunner().invoke(app, ["train", "--out", str(tmp_path / "run"), "--config", str(bad)])
    assert result.exit_code == 2 and "does not parse" in result.output
    good = tmp_path / "good.toml"
    good.write_text('task = "velocity"\nepisodes = 7\n[sac]\nlr = 0.001\n')
    cfg = load_config(good)
    assert (cfg.task, cfg.episodes, cfg.sac.lr) == ("velocity", 7, 0.001)


def test_trained_policy_loads_and_renders(tmp_path):
    from conseq.deploy.policy import TrainedPolicy

    trainer = train(
        load_config(
            assignments=TINY[:2] + ["episodes=3", "sac.hidden=[16]", "sac.warmup_steps=50", "eval_episodes=0"]
        ),
        tmp_path / "run",
    )
    obs = trainer.env.observation()
    trainer.sac.actor.load_state_dict(trainer.final_actor)  # each agent as it was when it finished
    for agent, seed in enumerate((0, 1)):
        policy = TrainedPolicy(tmp_path / "run", seed)
        mean, _ = trainer.sac.head.split(trainer.sac.actor(torch.from_numpy(obs)[:, None, :]))
        np.testing.assert_allclose(policy(obs[agent]), torch.tanh(mean[agent, 0]).detach().numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="seed 9 is not in"):
        TrainedPolicy(tmp_path / "run", 9)
    result = CliRunner().invoke(
        app,
        ["render", "--task", "reach", "--policy", str(tmp_path / "run"), "--out", str(tmp_path / "roll.png")],
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "roll.png").stat().st_size > 10_000


def test_cuda_without_a_gpu_is_a_clear_error(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    result = CliRunner().invoke(app, ["train", "--out", str(tmp_path / "run"), "--device", "cuda"])
    assert result.exit_code == 2 and "no CUDA device" in result.output
    assert not (tmp_path / "run").exists()


def test_progress_outside_a_terminal_is_plain_lines_not_a_redrawn_bar(tmp_path):
    """In a log (CliRunner's output is not a terminal) the progress is a few plain lines."""
    from typer.testing import CliRunner

    from conseq.cli import app

    args = ["train", "--task", "reach", "--episodes", "3", "--seeds", "0", "--out", str(tmp_path / "run")]
    for key in ("sac.hidden=[16]", "sac.warmup_steps=50", "eval_episodes=0", "tensorboard=false"):
        args += ["--set", key]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "\r" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("progress: ")]
    assert 1 <= len(lines) <= 3 and lines[-1].startswith("progress: 3/3 episodes, success ")
