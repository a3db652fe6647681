"""Studies: presets, the grid, resuming, executors (local processes and a local Ray instance)."""

import json
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import replace

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from conseq.analysis.report import build_report
from conseq.analysis.studydata import load_study
from conseq.cli import app
from conseq.run import variants as V
from conseq.run.config import ConfigError
from conseq.run.study import (
    every,
    expand_grid,
    load_preset,
    parse_preset,
    progress_line,
    run_study,
    split_seeds,
)
from conseq.run.train import train

TINY = {
    "name": "tiny",
    "seeds": "0-1",
    "tasks": ["reach", "velocity"],
    "variants": ["sac", "def1_fk", "sac_terminal"],
    "episodes": {"reach": 3, "velocity": 2},
    "train": {
        "eval_episodes": 1,
        "eval_every": 2,
        "log_steps": False,
        "sac": {"hidden": [8], "warmup_steps": 60, "batch_size": 16},
    },
}


def test_builtin_presets_expand_to_the_thesis_grid(tmp_path):
    for name in ("quick", "paper"):
        preset = load_preset(name)
        jobs = expand_grid(preset, tmp_path)
        names = {j.name for j in jobs}
        assert len(jobs) == 3 * 4 + 2
        assert {"reach__sac_terminal", "reach__sac_auto_alpha", "velocity__def2_fk"} <= names
        assert "velocity__sac_terminal" not in names
    paper = {j.name: j.config for j in expand_grid(load_preset("paper"), tmp_path)}
    assert paper["reach__sac"].sac.hidden == (512, 256, 64) and paper["reach__sac"].seeds == (0, 1, 2, 3, 4)
    assert paper["velocity__sac"].episodes == 5000
    assert paper["reach__sac_terminal"].sac.bootstrap_at_goal is False
    assert paper["reach__sac_auto_alpha"].sac.auto_alpha is True
    assert paper["via_point__def2_fk"].selection.name == "def2"
    assert paper["reach__def1_learned"].selection.approx_path == str(
        tmp_path / "approx" / "learned" / "model.pt"
    )


def test_the_selection_preset_asks_the_thesis_question_with_ten_seeds_on_the_strong_learner(tmp_path):
    from conseq.run.config import load_config

    jobs = {j.name: j.config for j in expand_grid(load_preset("selection"), tmp_path)}
    variants = ("sac", "def1_fk", "def2_fk", "def1_decay")
    assert set(jobs) == {f"{t}__{v}" for t in ("reach", "via_point", "velocity") for v in variants}
    episodes = {"reach": 150, "via_point": 500, "velocity": 1500}
    for name, config in jobs.items():
        task = name.split("__")[0]
        assert config.seeds == tuple(range(10)) and config.episodes == episodes[task]
        # The base learner is the strong recipe for that task; only the selection differs.
        strong = load_config("strong", {"task": task})
        assert config.sac == strong.sac and config.task_options == strong.task_options, name
        assert config.precision == strong.precision
    assert jobs["reach__sac"].selection.name == "none"
    assert jobs["velocity__def2_fk"].selection.name == "def2"
    decay = jobs["via_point__def1_decay"].selection
    assert decay.name == "def1" and decay.threshold_decay_episodes == 100


@pytest.mark.parametrize(
    "change, message",
    [
        ({"colour": "red"}, "unknown config key 'colour'; valid keys: name, seeds, tasks"),
        ({"approx": {"samples": 0}}, r"approx.samples must be in \[1, "),
        ({"approx": {"size": 1}}, "unknown config key 'approx.size'; valid keys: samples, test_samples"),
        ({"tasks": ["reach", "swim"]}, "unknown task 'swim'"),
        ({"variants": ["sac", "def7"]}, "unknown variant 'def7'"),
        ({"episodes": {"reach": 3}}, "needs a count for task 'velocity'"),
        ({"train": {"sac": {"lr_typo": 1}}}, "unknown config key 'sac.lr_typo'"),
        ({"populations": {"via_point": 2}}, "names task 'via_point', which the preset does not run"),
        ({"populations": {"reach": 3}}, r"populations.reach must be between 1 and the 2 seeds, got 3"),
        ({"populations": {"reach": 0}}, r"populations.reach must be between 1 and the 2 seeds, got 0"),
        ({"populations": {"reach": True}}, "'populations.reach': expected an integer, got True"),
        ({"populations": 2}, "'populations': expected a table"),
    ],
)
def test_bad_presets_name_the_bad_value(change, message):
    with pytest.raises(ConfigError, match=message):
        parse_preset({**TINY, **change})


def test_unknown_preset_name_lists_the_builtins():
    names = "ablation, action_space, paper, quick, selection, strong"
    with pytest.raises(ConfigError, match=f"shipped presets: {names}"):
        load_preset("slow")


def test_study_runs_resumes_and_skips_finished(tmp_path):
    # checkpoints every 80 steps, so that a run can be interrupted mid-way after one
    preset = parse_preset({**TINY, "train": {**TINY["train"], "checkpoint_every": 80}})
    logs = []
    run_study(preset, tmp_path / "s", workers=2, log=logs.append, progress_every_s=0)
    assert sorted(line.split()[0] for line in logs) == ["trained"] * 5
    study = json.loads((tmp_path / "s" / "study.json").read_text())
    assert {r["name"] for r in study["runs"]} == {j.name for j in expand_grid(preset, tmp_path / "s")}
    episodes = pd.read_parquet(tmp_path / "s" / "runs" / "velocity__def1_fk" / "episodes.parquet")
    assert len(episodes) == 2 * 2 and "mean_draws" in episodes
    # a second call finds everything finished
    logs.clear()
    run_study(preset, tmp_path / "s", workers=2, log=logs.append, progress_every_s=0)
    assert [line.split()[0] for line in logs] == ["skipped"] * 5
    # a run interrupted mid-way, after its checkpoint at step 80, is resumed and ends the same
    jobs = expand_grid(preset, tmp_path / "s")
    job = {j.name: j for j in jobs}["reach__sac"]
    run = tmp_path / "s" / "runs" / "reach__sac"
    whole = {name: pd.read_parquet(run / f"{name}.parquet") for name in ("episodes", "evals")}
    whole_steps = json.loads((run / "status.json").read_text())["steps"]
    shutil.rmtree(run)

    class Interrupted(Exception):
        pass

    def interrupt(trainer, _elapsed):
        if trainer.step_count == 100:  # killed 20 steps after the checkpoint: those are lost
            raise Interrupted

    with pytest.raises(Interrupted):
        train(job.config, run, progress=interrupt)
    assert json.loads((run / "status.json").read_text())["state"] == "running"
    checkpoint = torch.load(run / "checkpoint.pt", weights_only=True)
    warmup = TINY["train"]["sac"]["warmup_steps"]
    assert warmup < checkpoint["step_count"] == 80 < whole_steps  # mid-run, past the warm-up
    assert len(pd.read_parquet(run / "episodes.parquet")) == 2  # each seed's first episode
    assert progress_line(tmp_path / "s", jobs) == "4/5 runs finished; reach__sac 1/3"
    config_file = (run / "config.json").stat()
    # as if the study's driver and this run's worker had been killed: their locks are stale (a
    # process that started after the driver and ended), and the restarted study takes them over
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    stale = json.dumps({"host": socket.gethostname(), "pid": gone.pid, "since": "then", "command": "x"})
    for directory in (tmp_path / "s", run):
        (directory / "owner.json").write_text(stale)
    logs.clear()
    run_study(preset, tmp_path / "s", workers=1, log=logs.append, progress_every_s=0)
    assert not (tmp_path / "s" / "owner.json").exists() and not (run / "owner.json").exists()
    assert sorted(line.split()[0] for line in logs) == ["resumed"] + ["skipped"] * 4
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished" and status["steps"] == whole_steps
    # continued from the checkpoint, not started again (starting rewrites config.json)
    assert (run / "config.json").stat().st_ino == config_file.st_ino
    assert (run / "config.json").stat().st_mtime_ns == config_file.st_mtime_ns
    for name, frame in whole.items():
        pd.testing.assert_frame_equal(
            frame, pd.read_parquet(run / f"{name}.parquet"), check_exact=True, obj=name
        )


def test_split_seeds_gives_consecutive_groups_the_larger_first():
    assert split_seeds((0, 1, 2, 3, 4), 2) == [(0, 1, 2), (3, 4)]
    assert split_seeds((0, 1, 2, 3, 4), 5) == [(0,), (1,), (2,), (3,), (4,)]
    assert split_seeds((7, 3, 9), 1) == [(7, 3, 9)]


def test_a_task_split_over_populations_trains_the_same_agents_and_reports_as_one_run(tmp_path):
    one = {**TINY, "seeds": "0-2", "tasks": ["reach"], "variants": ["sac"]}
    split = {**one, "populations": {"reach": 2}}
    assert [j.name for j in expand_grid(parse_preset(split), tmp_path)] == [
        "reach__sac__seeds0-1",
        "reach__sac__seeds2-2",
    ]
    for name, raw in (("one", one), ("split", split)):
        run_study(parse_preset(raw), tmp_path / name, workers=2, log=lambda _: None)
    listing = json.loads((tmp_path / "split" / "study.json").read_text())["runs"]
    assert [r["seeds"] for r in listing] == [[0, 1], [2]]
    # an agent's numbers do not depend on which agents share its population
    whole = pd.read_parquet(tmp_path / "one" / "runs" / "reach__sac" / "episodes.parquet")
    parts = [pd.read_parquet(tmp_path / "split" / "runs" / r["name"] / "episodes.parquet") for r in listing]
    together = pd.concat(parts)
    for seed in (0, 1, 2):  # (column "agent" is the index within the population)
        ours = together.loc[together.seed == seed].drop(columns="agent").reset_index(drop=True)
        theirs = whole.loc[whole.seed == seed].drop(columns="agent").reset_index(drop=True)
        pd.testing.assert_frame_equal(ours, theirs, check_exact=True)
    study = load_study(tmp_path / "split")
    run = study.get("reach", "sac")
    assert list(study.runs) == [("reach", "sac")] and run.finished
    assert run.seeds == [0, 1, 2] and run.config["seeds"] == [0, 1, 2] and len(run.roots) == 2
    # the fresh-episode table evaluates the agents of both populations
    report = build_report(tmp_path / "split", fresh_episodes=3)
    summary = pd.read_csv(report.parent / "summary.csv")
    fresh = summary[(summary.table == "fresh") & (summary.variant == "sac")]
    assert set(fresh.n) == {3}


def test_a_split_task_with_a_population_not_started_is_not_finished(tmp_path):
    raw = {**TINY, "seeds": "0-2", "tasks": ["reach"], "variants": ["sac"], "populations": {"reach": 2}}
    preset = parse_preset(raw)
    first = expand_grid(preset, tmp_path)[0]
    train(first.config, tmp_path / "runs" / first.name)
    listing = [j.listing() for j in expand_grid(preset, tmp_path)]
    (tmp_path / "study.json").write_text(json.dumps({"preset": raw, "runs": listing}))
    study = load_study(tmp_path)
    run = study.get("reach", "sac")
    assert run.seeds == [0, 1] and not run.finished
    assert any("reach__sac__seeds2-2" in line and "not started" in line for line in study.problems)


def test_every_calls_periodically_until_the_block_ends():
    calls = []
    deadline = time.monotonic() + 10
    with every(0.01, lambda: calls.append(1)):
        while len(calls) < 3 and time.monotonic() < deadline:
            time.sleep(0.005)
    after = len(calls)
    with every(0, lambda: calls.append(1)):
        pass
    assert after >= 3 and len(calls) == after


def test_output_directory_holding_another_study_is_refused(tmp_path):
    run_study(
        parse_preset({**TINY, "tasks": ["reach"], "variants": ["sac"]}),
        tmp_path / "s",
        workers=1,
        log=lambda _: None,
    )
    before = (tmp_path / "s" / "study.json").read_text()
    result = CliRunner().invoke(app, ["study", "--preset", "quick", "--out", str(tmp_path / "s")])
    assert result.exit_code == 2 and "holds another study" in result.output
    assert (tmp_path / "s" / "study.json").read_text() == before


@pytest.mark.xdist_group("ray")  # beside tests/test_cluster.py, whose `ray stop --force` would end it
def test_ray_executor_on_a_local_instance(tmp_path):
    """A study on a fitted approximator, whose bytes reach the Ray tasks through the object store."""
    ray = pytest.importorskip("ray")
    small_fit = {"samples": 400, "test_samples": 100}
    preset = parse_preset({**TINY, "tasks": ["reach"], "variants": ["def1_learned"], "approx": small_fit})
    logs = []
    try:
        run_study(preset, tmp_path / "s", executor="ray", log=logs.append, progress_every_s=0)
    finally:
        ray.shutdown()
    assert [line.split()[0] for line in logs] == ["approx", "approx", "trained"]
    run = tmp_path / "s" / "runs" / "reach__def1_learned"
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    assert len(pd.read_parquet(run / "episodes.parquet")) == 2 * 3


def test_unreachable_ray_address_is_a_clear_error(tmp_path):
    pytest.importorskip("ray")
    result = CliRunner().invoke(
        app,
        [
            "study",
            "--preset",
            "quick",
            "--executor",
            "ray",
            "--address",
            "127.0.0.1:1",
            "--out",
            str(tmp_path / "s"),
        ],
    )
    assert result.exit_code == 2 and "cannot reach Ray at '127.0.0.1:1'" in result.output
    assert not (tmp_path / "s" / "study.json").exists()


def test_each_variant_trains_what_its_name_says(tmp_path):
    """Each variant's run differs from plain SAC on the same task exactly where its name says."""
    names = ["sac", "def1_fk", "def2_fk", "def1_learned", "sac_terminal", "sac_auto_alpha", "def1_decay"]
    assert set(names) <= set(V.names())
    preset = parse_preset({**TINY, "tasks": ["reach"], "variants": names})
    configs = {j.variant: j.config for j in expand_grid(preset, tmp_path)}
    base = configs["sac"]
    assert (
        base.selection.name == "none" and base.sac.bootstrap_at_goal is True and base.sac.auto_alpha is False
    )
    learned = str(tmp_path / "approx" / "learned" / "model.pt")
    expected = {
        "sac": base,
        "def1_fk": replace(base, selection=replace(base.selection, name="def1", approx="fk")),
        "def2_fk": replace(base, selection=replace(base.selection, name="def2", approx="fk")),
        "def1_learned": replace(
            base, selection=replace(base.selection, name="def1", approx="learned", approx_path=learned)
        ),
        "sac_terminal": replace(base, sac=replace(base.sac, bootstrap_at_goal=False)),
        "sac_auto_alpha": replace(base, sac=replace(base.sac, bootstrap_at_goal=False, auto_alpha=True)),
        "def1_decay": replace(
            base, selection=replace(base.selection, name="def1", approx="fk", threshold_decay_episodes=100)
        ),
    }
    for name in names:
        assert configs[name] == expected[name], name


def test_recipe_variants_take_out_one_ingredient_of_the_strong_config(tmp_path):
    """The ablation's variants differ from the strong recipe (the preset's config, resolved per
    task) exactly in their own ingredient; every other variant registered is in a known group."""
    recipe = V.in_group("recipe")
    tiny = {**TINY, "episodes": {"reach": 3, "via_point": 2, "velocity": 2}}
    preset = parse_preset({**tiny, "tasks": ["via_point"], "config": "strong", "variants": ["sac", *recipe]})
    configs = {j.variant: j.config for j in expand_grid(preset, tmp_path)}
    base = configs["sac"]
    assert base.task_options == {"goal_relative": True, "phase_in_obs": True}
    assert (
        base.sac.her_ratio > 0
        and base.sac.n_step > 1
        and base.sac.auto_alpha
        and not base.sac.bootstrap_at_goal
    )
    expected = {
        "no_her": {"sac": {"her_ratio": 0.0}},
        "no_n_step": {"sac": {"n_step": 1}},
        "no_layer_norm": {"sac": {"critic_layer_norm": False}},
        "fixed_alpha": {"sac": {"auto_alpha": False}},
        "bootstrap_goal": {"sac": {"bootstrap_at_goal": True}},
        "plus_pink_noise": {"sac": {"noise_beta": 1.0}},
        "one_update": {"sac": {"updates_per_step": 1}},  # via point's 2 (reach and velocity take 1)
        "entropy_3": {"sac": {"target_entropy": -3.0}},
        "no_goal_relative": {"task_options": {"goal_relative": False, "phase_in_obs": True}},
        "no_phase_flag": {"task_options": {"goal_relative": True, "phase_in_obs": False}},
    }
    velocity_variants = {
        "no_mixture": {
            "sac": {
                "actor_components": 1,
                "mixture_floor": 0.0,
                "mixture_weight_penalty": 0.0,
                "mixture_weight_bound": 1.0,
            }
        },
        "no_policy_average": {"sac": {"policy_average": 0.0}},
    }
    velocity_variants["two_updates"] = {"sac": {"updates_per_step": 2}}  # also on reach
    assert set(recipe) == set(expected) | set(velocity_variants)
    assert not set(velocity_variants) & set(configs)  # none runs on via point
    velocity = parse_preset(
        {
            **tiny,
            "tasks": ["velocity"],
            "config": "strong",
            "variants": ["sac", *recipe],
        }
    )
    velocity_configs = {j.variant: j.config for j in expand_grid(velocity, tmp_path)}
    velocity_base = velocity_configs["sac"]
    assert velocity_base.sac.actor_components == 2 and velocity_base.sac.policy_average > 0
    for name, change in velocity_variants.items():
        want = replace(velocity_base, sac=replace(velocity_base.sac, **change["sac"]))
        assert velocity_configs[name] == want, name
    for name, change in expected.items():
        want = replace(
            base,
            sac=replace(base.sac, **change.get("sac", {})),
            task_options=change.get("task_options", base.task_options),
        )
        assert configs[name] == want, name
    reach = {
        j.variant
        for j in expand_grid(
            parse_preset({**tiny, "tasks": ["reach"], "config": "strong", "variants": ["sac", *recipe]}),
            tmp_path,
        )
    }
    assert "no_phase_flag" not in reach and "no_her" in reach
    assert "two_updates" in reach and "one_update" not in reach


def test_a_variant_registered_in_one_place_runs_in_a_preset_and_has_its_report_style(tmp_path):
    """Adding a variant is one record in conseq.run.variants: a preset can list it, the grid runs it on
    its tasks with its overrides (and its fitted approximator), and the report names and draws it."""
    import numpy as np

    from conseq.analysis import stats as S
    from conseq.analysis.plots import variant_curve
    from conseq.analysis.reportparts import selection_variants, variant_label

    record = V.Variant(
        "slow_def1",
        {"sac": {"lr": 1e-4}, "selection": {"name": "def1", "num_draws": 4}},
        "def. 1, slow",
        "#123456",
        ":",
        "x",
        fit="learned",
        tasks=("reach",),
        group="selection",
    )
    V.register(record)
    try:
        with pytest.raises(ValueError, match="already registered"):
            V.register(record)
        preset = parse_preset({**TINY, "variants": ["sac", "slow_def1"]})
        jobs = {j.name: j for j in expand_grid(preset, tmp_path)}
        assert set(jobs) == {"reach__sac", "reach__slow_def1", "velocity__sac"}
        cfg = jobs["reach__slow_def1"].config
        assert cfg.sac.lr == 1e-4 and cfg.sac.hidden == (
            8,
        )  # the variant's overrides over the preset's [train]
        assert (cfg.selection.name, cfg.selection.num_draws, cfg.selection.approx) == ("def1", 4, "learned")
        assert cfg.selection.approx_path == str(tmp_path / "approx" / "learned" / "model.pt")
        assert preset.needs_fit() and preset.approx_models() == ("mlp", "learned")
        assert variant_label("slow_def1") == "def. 1, slow" and "slow_def1" in selection_variants()
        x = np.arange(3.0)
        curve = variant_curve("slow_def1", x, S.Band(x, x, x, 2), markers=True)
        assert (curve.label, curve.color, curve.linestyle, curve.marker) == (
            "def. 1, slow",
            "#123456",
            ":",
            "x",
        )
    finally:
        V.unregister("slow_def1")
    with pytest.raises(ConfigError, match="unknown variant 'slow_def1'; valid variants: sac, def1_fk"):
        parse_preset({**TINY, "variants": ["slow_def1"]})
    assert (
        variant_label("slow_def1") == "slow_def1"
    )  # an old study's run of a removed variant still gets a label


def test_older_presets_with_reach_variants_mean_the_same_grid(tmp_path):
    from conseq.run.study import _same_preset

    new = load_preset("quick")
    old_raw = {**new.raw, "variants": new.variants[:4], "reach_variants": ["sac_terminal", "sac_auto_alpha"]}
    old = parse_preset(old_raw)
    assert expand_grid(old, tmp_path) == expand_grid(new, tmp_path)
    assert _same_preset(old_raw, new.raw) and not _same_preset({**old_raw, "seeds": "0-4"}, new.raw)
    with pytest.raises(ConfigError, match="does not run on reach only"):
        parse_preset({**old_raw, "reach_variants": ["def1_fk"]})


def test_the_action_space_preset_puts_joint_and_task_space_side_by_side(tmp_path):
    from conseq.run.config import TrainConfig, load_config

    jobs = {j.name: j.config for j in expand_grid(load_preset("action_space"), tmp_path)}
    strong_variants = ("sac", "def1_fk", "sac_task", "def1_fk_task")
    expected = {f"{t}__{v}" for t in ("reach", "via_point") for v in strong_variants}
    expected |= {f"velocity__{v}__seeds{s}" for v in strong_variants for s in ("0-2", "3-4")}
    assert set(jobs) == expected | {"reach__thesis_sac", "reach__thesis_sac_task"}
    for name, config in jobs.items():
        task, variant = name.split("__")[:2]
        space = config.task_options.get("action_space", "joint")
        assert space == ("task" if variant.endswith("_task") else "joint"), name
        assert config.selection.name == ("def1" if variant.startswith("def1") else "none"), name
        if not variant.startswith("thesis"):  # the strong recipe for the task, in either space
            strong = load_config("strong", {"task": task})
            assert config.sac == strong.sac, name
            assert {**config.task_options, "action_space": "joint"} == {
                **strong.task_options,
                "action_space": "joint",
            }
    # The thesis's SAC is the paper preset's learner: the TrainConfig defaults.
    for name in ("reach__thesis_sac", "reach__thesis_sac_task"):
        assert jobs[name].sac == TrainConfig().sac and jobs[name].episodes == 1500
        assert jobs[name].task_options.get("goal_relative", False) is False
    assert jobs["reach__sac"].task_options == {"goal_relative": True}
    assert jobs["reach__def1_fk_task"].selection.approx == "fk"
