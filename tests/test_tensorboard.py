"""TensorBoard event files, read back with TensorBoard's own reader."""

import time

import numpy as np
import pandas as pd
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from typer.testing import CliRunner

from conseq.cli import app
from conseq.run.config import load_config
from conseq.run.train import resume, train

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


def _scalars(seed_dir) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(seed_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def _rolling(values: pd.Series) -> np.ndarray:
    return values.astype(float).rolling(100, min_periods=1).mean().to_numpy()


def test_event_files_hold_the_logged_curves(tmp_path):
    run = tmp_path / "run"
    train(load_config(assignments=[*TINY, "selection.name=def1"]), run)
    assert sorted(p.name for p in (run / "tb").iterdir()) == ["seed_0", "seed_1"]
    episodes = pd.read_parquet(run / "episodes.parquet")
    evals = pd.read_parquet(run / "evals.parquet")
    for seed in (0, 1):
        scalars = _scalars(run / "tb" / f"seed_{seed}")
        assert {
            "rollout/success_rate",
            "rollout/ep_rew_mean",
            "rollout/ep_len_mean",
            "rollout/brownian_fraction",
            "rollout/draws_per_step",
            "time/episodes",
            "train/critic_loss",
            "train/actor_loss",
            "train/ent_coef",
            "eval/success_rate",
            "eval/mean_reward",
            "eval/final_distance",
        } <= set(scalars)
        mine = episodes[episodes.seed == seed]
        # one point per episode, at its env step, equal to the rolling mean over episodes.parquet
        for column, tag in [
            ("is_success", "rollout/success_rate"),
            ("return", "rollout/ep_rew_mean"),
            ("length", "rollout/ep_len_mean"),
            ("mean_draws", "rollout/draws_per_step"),
            ("brownian_fraction", "rollout/brownian_fraction"),
        ]:
            steps, values = zip(*scalars[tag])
            assert list(steps) == mine.env_steps.tolist()
            np.testing.assert_allclose(values, _rolling(mine[column]), rtol=1e-6, err_msg=tag)
        assert scalars["time/episodes"][-1][1] == 30
        mine_evals = evals[evals.seed == seed]
        expected = list(zip(mine_evals.env_steps, mine_evals.eval_success.astype(np.float32)))
        assert scalars["eval/success_rate"] == expected
        # losses: a point per checkpoint and at the end, each finite; alpha is the fixed 0.2
        steps, values = zip(*scalars["train/critic_loss"])
        assert len(steps) >= 3 and steps[-1] <= mine.env_steps.max() and np.isfinite(values).all()
        assert all(v == pytest.approx(0.2, rel=1e-4) for _, v in scalars["train/ent_coef"])


def test_resumed_run_writes_what_an_uninterrupted_one_does(tmp_path):
    whole = tmp_path / "whole"
    train(load_config(assignments=TINY), whole)

    class Killed(Exception):
        pass

    def kill_after_checkpoint(trainer, seconds):
        if trainer.step_count == 330:  # past the checkpoint at 300: these events must be hidden
            trainer.board.close()  # as if the files had reached the disk before the kill
            raise Killed

    cut = tmp_path / "cut"
    with pytest.raises(Killed):
        train(load_config(assignments=TINY), cut, progress=kill_after_checkpoint)
    time.sleep(1.1)  # event file names carry the second they were opened; the reader sorts by name
    resume(cut)
    for seed in (0, 1):
        assert len(list((cut / "tb" / f"seed_{seed}").iterdir())) == 2
        expected, got = _scalars(whole / "tb" / f"seed_{seed}"), _scalars(cut / "tb" / f"seed_{seed}")
        assert expected.keys() == got.keys()
        for tag in expected:
            assert got[tag] == expected[tag], tag


def test_no_tensorboard_writes_none(tmp_path):
    out = tmp_path / "run"
    args = [
        "train",
        "--out",
        str(out),
        "--no-tensorboard",
        "--episodes",
        "2",
        "--seeds",
        "0",
        "--set",
        "sac.warmup_steps=1000",
        "--set",
        "eval_episodes=0",
        "--set",
        "log_steps=false",
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert (out / "episodes.parquet").exists() and not (out / "tb").exists()
    assert load_config(assignments=["tensorboard=false"]).tensorboard is False


def test_study_runs_write_event_files_unless_the_preset_says_not(tmp_path):
    from conseq.run.study import expand_grid, parse_preset, run_job

    raw = {
        "seeds": "0-1",
        "tasks": ["reach"],
        "variants": ["sac", "def1_fk"],
        "episodes": {"reach": 2},
        "train": {"eval_episodes": 0, "log_steps": False, "sac": {"warmup_steps": 1000}},
    }
    jobs = expand_grid(parse_preset(raw), tmp_path)
    assert all(job.config.tensorboard for job in jobs)
    assert run_job(jobs[1].config.to_dict(), str(tmp_path / "runs" / jobs[1].name)) == "trained"
    scalars = _scalars(tmp_path / "runs" / jobs[1].name / "tb" / "seed_1")
    assert len(scalars["rollout/success_rate"]) == 2 and len(scalars["rollout/draws_per_step"]) == 2
    off = expand_grid(parse_preset({**raw, "train": {**raw["train"], "tensorboard": False}}), tmp_path)
    assert not any(job.config.tensorboard for job in off)
