"""The peers' screening grid (benchmarks/peers_grid.toml) loads, and every configuration in it
builds its peer through SB3's (and sb3-contrib's, and sbx's where it is installed) own constructor
checks on the environment it screens on; the screen holds every peer's jobs; a job evaluated on
held-out episodes writes a result of its own."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pandas as pd
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

BENCHMARKS = Path(__file__).parent.parent / "benchmarks"
#: Each peer's starting point in the grid: the zoo's entries, sbx's defaults.
STARTS = {"sac_her": "zoo", "tqc_her": "zoo", "crossq": "sbx"}


@pytest.fixture(scope="module")
def peers():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        yield importlib.import_module("peers")
    finally:
        sys.path.remove(str(BENCHMARKS))


def test_the_grid_holds_eight_configurations_per_peer_and_the_starting_point(peers):
    grid = peers.load_grid()
    assert set(grid) == set(STARTS) == set(peers.PEERS)
    for peer, configs in grid.items():
        assert STARTS[peer] in configs and len(configs) >= 9  # the starting point and 8 around it
    assert grid["crossq"][STARTS["crossq"]] == {}  # sbx's defaults: peers.SBX_CROSSQ, as published


@pytest.mark.parametrize(
    ("peer", "line"),
    [
        ("sac_her", "learning_rat = 1e-3"),
        ("crossq", "n_sampled_goal = 8"),  # HER's, and CrossQ has no HER
        ("sac_her", "policy_delay = 2"),  # CrossQ's own
    ],
)
def test_an_unknown_grid_key_is_named(peers, tmp_path, peer, line):
    bad = tmp_path / "grid.toml"
    bad.write_text(f"[{peer}.x]\n{line}\n")
    key = line.split(" ")[0]
    with pytest.raises(ValueError, match=rf"\[{peer}.x\] has unknown key '{key}'"):
        peers.load_grid(bad)


def test_every_configuration_builds_its_peer(peers):
    grid = peers.load_grid()
    for peer, configs in grid.items():
        if not peers.PEERS[peer]["goal_dict"]:
            continue  # CrossQ: test_every_crossq_configuration_builds
        for i, config in enumerate(configs):  # each task and hindsight semantics on half of them
            task = peers.SCREEN_TASKS[i % 2]
            her = peers.HER_SEMANTICS[(i // 2) % 2]
            job = peers.Job(task, peer, "relative", 0, 10, config, her)
            arguments = peers.model_arguments(job)
            raw = DummyVecEnv([lambda task=task: peers.make_env(task, "relative", 0)])
            venv = peers.normalizer(raw, job, arguments["gamma"])
            model = peers._model(job, venv, buffer_size=1000)  # the buffer's memory, not its kind
            assert model.gamma == arguments["gamma"] and model.batch_size == arguments["batch_size"]
            assert type(model.replay_buffer) is arguments["replay_buffer_class"]
            assert type(model.policy.actor.features_extractor).__name__ == "RelativeGoalExtractor", job.name


def test_crossq_arguments_are_sbx_defaults_with_the_grid_changes(peers):
    grid = peers.load_grid()["crossq"]
    for config, changes in grid.items():
        arguments = peers.model_arguments(peers.Job("velocity", "crossq", "relative", 0, 10, config))
        policy = arguments.pop("policy_kwargs")
        assert "replay_buffer_class" not in arguments  # no HER
        policy_changes = {k: v for k, v in changes.items() if k in peers.POLICY_KEYS}
        assert policy == {**peers.SBX_CROSSQ_POLICY, **policy_changes}, config
        assert arguments == {**peers.SBX_CROSSQ, **{k: changes[k] for k in changes.keys() - policy_changes}}
    qf256 = peers.model_arguments(peers.Job("velocity", "crossq", "relative", 0, 10, "qf256"))
    assert qf256["policy_kwargs"]["net_arch"] == {"pi": [256, 256], "qf": [256, 256]}
    around_qf256 = {
        c for c, changes in grid.items() if changes.get("net_arch") == {"pi": [256, 256], "qf": [256, 256]}
    }
    assert len(around_qf256) >= 9 and grid.keys() - around_qf256 == {"sbx", "qf512"}  # the CPU anchor
    assert (
        peers.model_arguments(peers.Job("velocity", "crossq", "relative", 0, 10, "delay1"))["policy_delay"]
        == 1
    )


def test_crossq_sees_the_strong_recipes_flat_observation(peers):
    job = peers.Job("via_point", "crossq", "relative", 0, 10)
    assert job.task_options() == {"goal_relative": True, "phase_in_obs": True}
    assert peers.Job("via_point", "sac_her", "relative", 0, 10).task_options() == {"phase_in_obs": True}
    env = peers.make_env("via_point", "relative", 0, goal_dict=False)
    assert env.observation_space.shape is not None  # flat, not a goal dictionary
    with pytest.raises(ValueError, match="has no observation 'strong'"):
        peers.Job("via_point", "crossq", "strong", 0, 10)  # its relative is the recipe's own
    with pytest.raises(ValueError, match="--her terminating does not apply"):
        peers.Job("via_point", "crossq", "relative", 0, 10, "sbx", "terminating")


def test_the_screen_runs_crossq_once_per_configuration_task_and_seed(peers):
    grid = peers.load_grid()
    jobs = peers.screen_jobs(list(peers.PEERS), list(peers.HER_SEMANTICS))
    crossq = [j for j in jobs if j.peer == "crossq"]
    per_config = len(peers.SCREEN_TASKS) * len(peers.SCREEN_SEEDS)
    assert len(crossq) == len(grid["crossq"]) * per_config
    assert {j.her for j in crossq} == {"stored"} and not any("terminating" in j.name for j in crossq)
    assert {j.obs for j in jobs} == {"relative"}
    assert {(j.peer, j.her) for j in jobs if j.peer != "crossq"} == {
        (p, h) for p in ("sac_her", "tqc_her") for h in peers.HER_SEMANTICS
    }
    assert len({(j.name, j.seed) for j in jobs}) == len(jobs)


def test_the_screen_can_run_named_configurations_first(peers):
    jobs = peers.screen_jobs(["sac_her", "tqc_her"], ["stored"], configs=["zoo"])
    assert {(j.peer, j.config, j.her) for j in jobs} == {
        ("sac_her", "zoo", "stored"),
        ("tqc_her", "zoo", "stored"),
    }
    assert len(jobs) == 2 * len(peers.SCREEN_TASKS) * len(peers.SCREEN_SEEDS)
    with pytest.raises(ValueError, match="no peer of sac_her has a configuration 'sbx'"):
        peers.screen_jobs(["sac_her"], ["stored"], configs=["sbx"])
    via = peers.screen_jobs(["sac_her"], ["stored"], configs=["zoo"], tasks=("via_point",))
    assert {j.task for j in via} == {"via_point"} and len(via) == len(peers.SCREEN_SEEDS)
    with pytest.raises(ValueError, match="not 'reach'"):
        peers.screen_jobs(["sac_her"], ["stored"], tasks=("reach",))


def test_held_out_episodes_are_a_result_of_their_own(peers, tmp_path):
    screening = peers.Job("velocity", "crossq", "relative", 0, 10, "sbx")
    held_out = peers.Job("velocity", "crossq", "relative", 0, 10, "sbx", eval_seed=peers.HELD_OUT_SEED)
    assert screening.eval_seed == peers.FRESH_SEED and screening.result_file == "result.json"
    assert held_out.result_file == "result_eval7000000.json"
    assert held_out.episodes_file == "episodes_eval7000000.parquet"
    folder = screening.dir(tmp_path)
    folder.mkdir(parents=True)
    (folder / "result.json").write_text("{}")  # the screening result does not finish the held-out job
    assert peers.unfinished([screening, held_out], tmp_path) == [held_out]
    (folder / held_out.result_file).write_text("{}")
    assert peers.unfinished([screening, held_out], tmp_path) == []


def test_the_commands_pass_the_eval_seed_on(peers, tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(peers, "run_jobs", lambda jobs, out, workers: ran.extend(jobs))
    assert peers.main(["screen", "--peers", "crossq", "--eval-seed", "7000000", "--out", str(tmp_path)]) == 0
    assert peers.main(["grid", "--peers", "crossq", "--seeds", "0", "--out", str(tmp_path)]) == 0
    assert {j.eval_seed for j in ran if j.config} == {peers.HELD_OUT_SEED}
    assert {j.eval_seed for j in ran if not j.config} == {peers.FRESH_SEED}


def test_a_missing_sbx_is_one_line(peers, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "sbx", None)  # import sbx fails, find_spec finds none
    with pytest.raises(peers.PeerUnavailable, match="pip install sbx-rl"):
        peers.algorithm("crossq")
    assert peers.main(["screen", "--peers", "crossq", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install sbx-rl" in err
    assert not any(tmp_path.iterdir())  # nothing started


def test_every_crossq_configuration_builds(peers):
    pytest.importorskip("sbx")
    for i, config in enumerate(peers.load_grid()["crossq"]):
        job = peers.Job(peers.SCREEN_TASKS[i % 2], "crossq", "relative", 0, 10, config)
        arguments = peers.model_arguments(job)
        model = peers._model(job, peers.training_env(job, arguments["gamma"]), buffer_size=1000)
        assert model.gamma == arguments["gamma"] and model.batch_size == arguments["batch_size"]
        assert model.policy_delay == arguments["policy_delay"]
        assert model.policy.net_arch_qf == arguments["policy_kwargs"]["net_arch"]["qf"], config


@pytest.mark.parametrize("peer", ["sac_her", "crossq"])
def test_a_tiny_job_writes_its_result(peers, tmp_path, peer):
    if peer == "crossq":
        pytest.importorskip("sbx")
    config = {"sac_her": "zoo", "crossq": "qf256"}[peer]  # the small networks: seconds, not minutes
    job = peers.Job("via_point", peer, "relative", 0, 3, config, eval_seed=peers.HELD_OUT_SEED)
    peers.run_job(job, tmp_path, fresh_episodes=5)
    folder = job.dir(tmp_path)
    assert sorted(p.name for p in folder.iterdir()) == [job.episodes_file, job.result_file]
    result = json.loads((folder / job.result_file).read_text())
    assert result["eval_seed"] == peers.HELD_OUT_SEED and result["fresh_episodes"] == 5
    assert result["episodes"] == 3 and result["env_steps"] == 150  # 3 episodes of 50 steps
    assert 0.0 <= result["fresh_success"] <= 1.0
    hyperparameters = result["hyperparameters"]
    assert (
        hyperparameters["policy_kwargs"]["net_arch"]
        == peers.model_arguments(job)["policy_kwargs"]["net_arch"]
    )
    assert hyperparameters["normalize"].startswith("none" if peer == "crossq" else "VecNormalize")


def test_the_screen_takes_held_out_seeds_for_a_chosen_configuration(peers, tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(peers, "run_jobs", lambda jobs, out, workers: ran.extend(jobs))
    argv = ["screen", "--peers", "sac_her", "--configs", "zoo", "--her", "terminating", "--seeds", "25-29"]
    assert peers.main([*argv, "--eval-seed", "7000000", "--out", str(tmp_path)]) == 0
    assert {j.seed for j in ran} == set(range(25, 30)) and {j.eval_seed for j in ran} == {peers.HELD_OUT_SEED}
    assert {(j.config, j.her) for j in ran} == {("zoo", "terminating")}
    assert {j.seed for j in peers.screen_jobs(["sac_her"], ["stored"])} == set(peers.SCREEN_SEEDS)


def test_the_screen_table_and_the_learning_curves_read_the_jobs(peers, tmp_path, capsys):
    job = peers.Job("via_point", "sac_her", "relative", 0, 3, "zoo", "terminating")
    peers.run_job(job, tmp_path, fresh_episodes=5)
    result = json.loads((job.dir(tmp_path) / job.result_file).read_text())
    assert peers.main(["screen-table", "--out", str(tmp_path)]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if "| zoo |" in line]
    assert len(rows) == 1 and "termination recomputed" in rows[0]
    assert f"| {100 * result['fresh_success']:.1f} |" in rows[0]
    evaluation = tmp_path / "recipe.json"  # what conseq evaluate --json writes, in part
    agents = {"0": {"success": 1.0}, "1": {"success": 0.9}}
    evaluation.write_text(json.dumps({"task": "via_point", "eval_seed": 2_000_000, "modes": {
        "deterministic": {"agents": agents}}}))  # fmt: skip
    assert peers.main(["screen-table", "--out", str(tmp_path), "--recipe", str(evaluation)]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert "| 100.0 / 90.0 |" in next(r for r in rows if "**strong recipe" in r)
    peer_row = next(r for r in rows if "| zoo |" in r)
    assert f"| {100 * result['fresh_success'] - 95:+.1f} [" in peer_row  # the difference, in pp
    halves = [tmp_path / "recipe_seed0.json", tmp_path / "recipe_seed1.json"]  # two populations
    for half, seed in zip(halves, agents, strict=True):
        half.write_text(json.dumps({"task": "via_point", "eval_seed": 2_000_000, "modes": {
            "deterministic": {"agents": {seed: agents[seed]}}}}))  # fmt: skip
    assert peers.main(["screen-table", "--out", str(tmp_path), "--recipe", *map(str, halves[::-1])]) == 0
    assert capsys.readouterr().out.splitlines() == rows  # pooled, in seed order
    png = tmp_path / "curves.png"
    curves = ["curves", "--out", str(tmp_path), "--task", "via_point", "--png", str(png)]
    assert peers.main([*curves, "--pick", "sac_her:zoo:terminating"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    populations = []  # the recipe's runs as a study's populations write them, in part
    for name, seeds in (("pop0", [25, 26]), ("pop1", [27])):
        run = tmp_path / name
        run.mkdir()
        (run / "config.json").write_text(json.dumps({"task": "via_point"}))
        episodes = [{"seed": s, "episode": e, "is_success": e > 1} for s in seeds for e in range(4)]
        pd.DataFrame(episodes).to_parquet(run / "episodes.parquet")
        populations.append(str(run))
    png.unlink()
    pick = ["--pick", "sac_her:zoo:terminating"]
    assert peers.main([*curves, *pick, "--strong-run", populations[0], "--strong-run", populations[1]]) == 0
    assert png.is_file()
    bad = [
        [*curves, "--pick", "sac_her:zoo"],  # malformed
        [*curves, "--pick", "sac_her:net256:terminating"],  # not run
        [*curves, "--pick", "sac_her:zoo:terminating", "--strong-run", str(tmp_path / "none")],
        [*curves, *pick, "--strong-run", populations[0], "--strong-run", populations[0]],  # seeds twice
        ["screen-table", "--out", str(tmp_path / "missing")],
        ["screen-table", "--out", str(tmp_path), "--eval-seed", "7000000"],  # none held out
        ["screen-table", "--out", str(tmp_path), "--recipe", str(tmp_path / "curves.png")],
        ["screen-table", "--out", str(tmp_path), "--recipe", str(evaluation), str(halves[0])],  # seed 0 twice
        ["screen", "--seeds", "a-b", "--out", str(tmp_path)],
        ["grid", "--seeds", "3-1", "--out", str(tmp_path)],
    ]
    for argv in bad:
        with pytest.raises(SystemExit) as exit_:
            peers.main(argv)
        assert exit_.value.code == 2, argv
    assert len(capsys.readouterr().err.strip().splitlines()) == 2 * len(bad)  # usage and one line each


def test_the_curves_rolling_success_is_the_mean_of_the_last_episodes():
    from conseq.analysis.stats import rolling_mean  # what the learning curves draw

    got = rolling_mean([1, 0, 1, 1, 0], window=2)
    assert list(got) == [1.0, 0.5, 0.5, 1.0, 0.5]
