"""The study report: statistics on hand-made data, and a report built from a tiny real study."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from typer.testing import CliRunner

from conseq.analysis import stats as S
from conseq.analysis.report import StudyError, build_report, report_contents
from conseq.analysis.reportparts import ReportParts
from conseq.analysis.studydata import StudyData
from conseq.cli import app
from conseq.run.config import load_config
from conseq.run.train import train

# ----- statistics on hand-made data ---------------------------------------------------------


def test_bootstrap_ci_covers_the_true_mean():
    """95% intervals of the mean of 10 normal samples cover the true mean about 95% of the time
    (percentile bootstrap is a little narrow for n = 10, so allow 85%)."""
    rng = np.random.default_rng(0)
    covered = 0
    trials = 200
    for _ in range(trials):
        e = S.bootstrap_ci(rng.normal(3.0, 2.0, size=10), reps=500, rng=rng)
        assert e.low <= e.value <= e.high and e.n == 10
        covered += e.low <= 3.0 <= e.high
    assert covered / trials > 0.85


def test_bootstrap_ci_edge_cases_and_reproducibility():
    assert S.bootstrap_ci([]).n == 0 and not S.bootstrap_ci([]).defined
    assert S.bootstrap_ci([np.nan, 4.0]) == S.Estimate(4.0, 4.0, 4.0, 1)
    x = np.arange(10.0)
    assert S.bootstrap_ci(x, rng=7) == S.bootstrap_ci(x, rng=7)
    assert S.bootstrap_ci(x, rng=np.random.default_rng(7)) == S.bootstrap_ci(x, rng=7)
    e = S.bootstrap_ci(x, statistic=np.median, reps=300)
    assert e.value == 4.5 and e.low <= 4.5 <= e.high
    assert S.Estimate(0.5, 0.25, 0.75, 3).format(100, 1, " %") == "50.0 [25.0, 75.0] %"


def test_bootstrap_curve_band():
    rng = np.random.default_rng(1)
    curves = rng.normal(0.0, 1.0, size=(8, 50)) + np.linspace(0, 1, 50)
    band = S.bootstrap_curve(curves, reps=500, rng=rng)
    assert band.mean.shape == band.low.shape == band.high.shape == (50,)
    np.testing.assert_allclose(band.mean, curves.mean(axis=0))
    assert np.all(band.low <= band.mean + 1e-12) and np.all(band.mean <= band.high + 1e-12)
    assert np.all(band.high - band.low > 0)
    single = S.bootstrap_curve(curves[:1])
    np.testing.assert_array_equal(single.low, single.high)
    diff = S.bootstrap_difference_curve(curves + 5.0, curves, reps=300, rng=rng)
    np.testing.assert_allclose(diff.mean, 5.0)
    assert np.all(diff.low < 5.0) and np.all(diff.high > 5.0)


def test_iqm_of_known_arrays():
    assert S.iqm(np.arange(8)) == pytest.approx(3.5)  # mean of 2, 3, 4, 5
    assert S.iqm(np.array([0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 100.0])) == pytest.approx(
        1.0
    )  # outliers trimmed
    assert S.iqm(np.arange(12).reshape(4, 3)) == pytest.approx(5.5)  # over all runs and tasks
    e = S.iqm_ci(np.arange(20.0), reps=300)
    assert e.value == pytest.approx(9.5) and e.low < 9.5 < e.high


def test_probability_of_improvement():
    rng = np.random.default_rng(2)
    better, worse = rng.normal(1.0, 0.1, size=10), rng.normal(0.0, 0.1, size=10)
    assert S.probability_of_improvement(better, worse) > 0.99
    assert S.probability_of_improvement(worse, better) < 0.01
    assert S.probability_of_improvement(better, better) == 0.5
    # Ties count one half: [1, 0] vs [0, 0] -> (1 + 0.5 + 0.5 + 0.5) / 4... per pair
    assert S.probability_of_improvement(np.array([1.0, 0.0]), np.array([0.0, 0.0])) == pytest.approx(0.75)
    e = S.probability_of_improvement_ci(better, worse, reps=300)
    assert e.value > 0.99 and e.low > 0.9
    # The vectorised form used in the bootstrap equals rliable's.
    x, y = rng.random((6, 3)), rng.random((5, 3))
    assert S._pairwise_improvement(x[None], y[None])[0] == pytest.approx(S.probability_of_improvement(x, y))


def test_report_intervals_depend_only_on_their_data(tmp_path):
    """The same numbers get the same interval wherever they appear in a report."""
    parts = ReportParts(StudyData(tmp_path, {}, {}, {}), tmp_path, reps=500, seed=7)
    values = np.random.default_rng(1).normal(size=12)
    first, again = parts.ci(values), parts.ci(values)
    assert (first.low, first.high) == (again.low, again.high)
    assert parts.diff_ci(values, values[:6]) == parts.diff_ci(values, values[:6])
    assert ReportParts(StudyData(tmp_path, {}, {}, {}), tmp_path, reps=500, seed=8).ci(values) != first


def test_rolling_mean():
    np.testing.assert_allclose(S.rolling_mean(np.array([1.0, 2.0, 3.0, 4.0]), 2), [1.0, 1.5, 2.5, 3.5])


# ----- a tiny real study -----------------------------------------------------------------------

VARIANTS = {
    "sac": [],
    "def1_fk": ["selection.name=def1", "selection.approx=fk"],
    "def2_fk": ["selection.name=def2", "selection.approx=fk"],
    "sac_terminal": ["sac.bootstrap_at_goal=false"],
    "sac_auto_alpha": ["sac.bootstrap_at_goal=false", "sac.auto_alpha=true"],
}
GRID = [("reach", v) for v in VARIANTS] + [("via_point", "sac"), ("velocity", "sac")]

FIGURES = [
    "fig_4_1_step_distance.png",
    "fig_4_2_step_distance_density.png",
    "fig_4_3_approx_loss.png",
    "fig_4_4_approx_error.png",
    "fig_4_5_sac_success.png",
    "fig_4_6_def1_vs_sac.png",
    "fig_4_7_def1_minus_sac.png",
    "fig_D_1_def2_vs_sac.png",
    "fig_D_2_def2_minus_sac.png",
    "fig_target_semantics.png",
    "fig_brownian_fraction.png",
    "fig_eval_success.png",
    "fig_selection_draws.png",
]
TABLES = [
    "This study next to the thesis",
    "Table 4.1",
    "Table 4.2",
    "Interquartile mean and probability of improvement",
    "Target semantics",
    "Brownian fraction early vs late",
    "Selection statistics",
    "Fresh episodes",
    "Runs",
]


@pytest.fixture(scope="session")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    runs = []
    for task, variant in GRID:
        name = f"{task}__{variant}"
        cfg = load_config(
            assignments=[
                f"task={task}",
                "episodes=8",
                "seeds=0-1",
                "sac.hidden=[16]",
                "sac.warmup_steps=100",
                "sac.batch_size=32",
                "eval_every=4",
                "eval_episodes=2",
                *VARIANTS[variant],
            ]
        )
        train(cfg, root / "runs" / name)
        runs.append({"name": name, "task": task, "variant": variant})
    (root / "study.json").write_text(json.dumps({"runs": runs}))
    # Approximator outputs as `conseq approx fit/eval` write them (hand-made numbers).
    rng = np.random.default_rng(0)
    mlp = root / "approx" / "mlp"
    mlp.mkdir(parents=True)
    pd.DataFrame({"batch": np.arange(1, 401), "loss": 0.1 * np.exp(-np.arange(400) / 100) + 0.01}).to_csv(
        mlp / "loss.csv", index=False
    )
    pd.DataFrame({"error_m": rng.gamma(4.0, 0.014, size=2000)}).to_parquet(mlp / "errors.parquet")
    return root


@pytest.fixture(scope="session")
def report(study):
    return build_report(study, reps=200)


def test_report_has_every_figure_and_table(report):
    out = report.parent
    assert report.name == "report.md" and (out / "index.html").exists() and (out / "summary.csv").exists()
    contents = report_contents(report)
    assert sorted(contents["figures"]) == sorted(FIGURES)
    for title in TABLES:
        assert title in contents["tables"], title
    text = report.read_text()
    skipped = [line for line in text.splitlines() if line.startswith("- not produced")]
    assert len(skipped) == 1 and "Success per block" in skipped[0], skipped  # runs shorter than a block
    page = (out / "index.html").read_text()
    for name in FIGURES:
        assert f'src="figures/{name}"' in page
    for key in (
        "table-4-1",
        "table-4-2",
        "table-iqm",
        "table-thesis",
        "table-target",
        "table-brownian",
        "table-selection",
        "table-fresh",
    ):
        assert f'id="{key}"' in page
    # Thesis numbers appear beside the study's.
    assert "1000" in text and "1250" in text and "0.0564 m" in text and "97%" in text


def test_figures_are_readable_pngs(report):
    for name in FIGURES:
        path = report.parent / "figures" / name
        assert path.stat().st_size > 10_000, name
        with Image.open(path) as image:
            image.verify()
        with Image.open(path) as image:
            assert image.format == "PNG" and image.width >= 600 and image.height >= 250, (name, image.size)


def test_summary_holds_the_table_numbers(report):
    summary = pd.read_csv(report.parent / "summary.csv")
    assert set(summary.columns) == {"table", "task", "variant", "metric", "value", "low", "high", "n"}
    sac = summary[(summary.table == "4.1") & (summary.metric == "success_rate")]
    assert sorted(sac.task) == ["reach", "velocity", "via_point"]
    assert (sac.n == 2).all() and sac.value.between(0, 1).all()
    assert ((sac.low <= sac.value + 1e-12) & (sac.value <= sac.high + 1e-12)).all()
    # The table text shows the summary's numbers.
    row = re.search(r"\| Success rate \| ([0-9.]+)", report.read_text())
    assert float(row.group(1)) == pytest.approx(100 * sac.set_index("task").loc["reach", "value"], abs=0.06)
    assert {"4.2", "iqm", "brownian", "selection", "target", "thesis"} <= set(summary.table)
    poi = summary[(summary.table == "iqm") & summary.metric.str.startswith("p_improvement")]
    assert poi.value.between(0, 1).all() and len(poi) > 0


def test_report_without_approximator_outputs_skips_4_3_and_4_4(study, tmp_path):
    (tmp_path / "runs").mkdir()
    for name in ("reach__sac", "reach__def1_fk"):
        (tmp_path / "runs" / name).symlink_to(study / "runs" / name)
    (tmp_path / "study.json").write_text(
        json.dumps(
            {
                "runs": [
                    {"name": "reach__sac", "task": "reach", "variant": "sac"},
                    {"name": "reach__def1_fk", "task": "reach", "variant": "def1_fk"},
                    {"name": "reach__def2_fk", "task": "reach", "variant": "def2_fk"},
                ]
            }
        )
    )  # listed but not started
    path = build_report(tmp_path, reps=50)
    figures = report_contents(path)["figures"]
    assert "fig_4_3_approx_loss.png" not in figures and "fig_4_4_approx_error.png" not in figures
    assert "fig_4_6_def1_vs_sac.png" in figures and "fig_D_1_def2_vs_sac.png" not in figures
    text = path.read_text()
    assert "Figure 4.3" in text and "not started" in text  # the notes say what is missing and why


def test_unfinished_runs_are_not_compared_at_another_length(study, tmp_path):
    for name in ("reach__sac", "reach__def1_fk"):
        shutil.copytree(study / "runs" / name, tmp_path / "runs" / name)
    unfinished = tmp_path / "runs" / "reach__def1_fk"
    episodes = pd.read_parquet(unfinished / "episodes.parquet")
    episodes[episodes.episode < 5].to_parquet(unfinished / "episodes.parquet")
    (unfinished / "status.json").write_text(json.dumps({"state": "running"}))
    (tmp_path / "study.json").write_text(
        json.dumps(
            {
                "runs": [
                    {"name": "reach__sac", "task": "reach", "variant": "sac"},
                    {"name": "reach__def1_fk", "task": "reach", "variant": "def1_fk"},
                ]
            }
        )
    )
    path = build_report(tmp_path, reps=50)
    summary = pd.read_csv(path.parent / "summary.csv")
    def1 = set(summary[(summary.table == "4.2") & (summary.variant == "def1_fk")].metric)
    assert "success_rate_minus_sac" not in def1 and "convergence_minus_sac" not in def1
    assert any(m.startswith("early_success_minus_sac") for m in def1)  # the first episodes both ran
    assert not ((summary.table == "iqm") & (summary.variant == "def1_fk")).any()
    text = path.read_text()
    assert "unfinished: 5 vs 8 episodes" in text and "reach__def1_fk: unfinished" in text


def test_cli_report(study, tmp_path):
    runner = CliRunner()
    result = runner.invoke(app, ["report", str(study), "--out", str(tmp_path / "r"), "--reps", "50"])
    assert result.exit_code == 0, result.output
    assert result.output.strip().endswith("report.md") and (tmp_path / "r" / "report.md").exists()
    assert f"Study directory: `{study}`" in (tmp_path / "r" / "report.md").read_text()
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["report", str(empty)])
    assert result.exit_code == 2 and "no study" in result.output
    with pytest.raises(StudyError):
        build_report(empty)


@pytest.mark.parametrize(
    "damage, message",
    [
        (
            lambda run: (run / "episodes.parquet").write_bytes((run / "episodes.parquet").read_bytes()[:100]),
            "episodes.parquet' is not a readable log",
        ),
        (
            lambda run: (run / "evals.parquet").write_text("not parquet"),
            "evals.parquet' is not a readable log",
        ),
        (lambda run: (run / "config.json").write_text("{not json"), "config.json"),
        (lambda run: (run / "config.json").write_text("[1, 2]"), "config.json' is not a run's config"),
        (
            lambda run: (run / "status.json").write_text('{"state": "gone"}'),
            "status.json' is not a run status",
        ),
    ],
)
def test_report_on_a_damaged_run_is_one_line_naming_the_file(study, tmp_path, damage, message):
    shutil.copytree(study / "runs" / "reach__sac", tmp_path / "s" / "runs" / "reach__sac")
    (tmp_path / "s" / "study.json").write_text(
        json.dumps({"runs": [{"name": "reach__sac", "task": "reach", "variant": "sac"}]})
    )
    damage(tmp_path / "s" / "runs" / "reach__sac")
    result = CliRunner().invoke(
        app, ["report", str(tmp_path / "s"), "--out", str(tmp_path / "r"), "--reps", "50"]
    )
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not (tmp_path / "r").exists()


def _table_rows(report_md, title):
    """The rows (lists of cells) of the table titled ``title`` in a report.md."""
    lines = report_md.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"**{title}.**"))
    rows = []
    for line in lines[start + 4 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def test_fresh_episode_table_shows_def1_beside_the_deterministic_policy_and_the_planner(report):
    from conseq.deploy.evaluation import FRESH_SEED, evaluate_run

    rows = _table_rows(report, "Fresh episodes")
    planner_rows = [r for r in rows if r[1] == "planner with exact kinematics"]
    assert [r[0] for r in planner_rows] == ["task 1: reach", "task 2: via point", "task 3: velocity"]
    for row in planner_rows:  # the planner solves (nearly) every fresh episode of every task
        assert float(row[2].split("%")[0]) >= 99.0, row
    summary = pd.read_csv(report.parent / "summary.csv")
    fresh = summary[summary.table == "fresh"]
    # The deterministic success of reach SAC is the mean over its agents of a direct evaluation.
    run = report.parent.parent / "runs" / "reach__sac"
    direct = evaluate_run(run, 200, FRESH_SEED, modes=("deterministic",))["deterministic"]
    got = fresh[
        (fresh.task == "reach") & (fresh.variant == "sac") & (fresh.metric == "fresh_success_deterministic")
    ]
    assert got.value.item() == pytest.approx(np.mean([r.success_rate for r in direct.values()]))
    assert {
        "fresh_success_deterministic",
        "fresh_success_deterministic_def1",
        "fresh_success_deterministic_critic",
    } <= set(fresh.metric)


def test_ablation_runs_get_the_section_solving_the_tasks(tmp_path):
    runs = []
    for variant, extra in (("sac", []), ("one_update", ["sac.updates_per_step=1"])):
        cfg = load_config(
            "strong",
            assignments=[
                "task=reach", "episodes=6", "seeds=0-1", "sac.hidden=[16]", "sac.warmup_steps=100",
                "sac.batch_size=32", "sac.updates_per_step=2", "eval_every=3", "eval_episodes=2", *extra,
            ],
        )  # fmt: skip
        train(cfg, tmp_path / "runs" / f"reach__{variant}")
        runs.append({"name": f"reach__{variant}", "task": "reach", "variant": variant})
    (tmp_path / "study.json").write_text(json.dumps({"runs": runs}))
    path = build_report(tmp_path, reps=50, fresh_episodes=5)
    text = path.read_text()
    assert "## Solving the tasks" in text
    assert (path.parent / "figures" / "fig_recipe_success.png").stat().st_size > 10_000
    assert text.index("## Solving the tasks") < text.index("## Tables")
    rows = _table_rows(path, "Solving the tasks")
    assert [r[1] for r in rows] == ["full recipe", "- 2 updates per step (1)"]
    assert rows[0][-1] == "–" and " pp" in rows[1][-3]
    fresh = _table_rows(path, "Fresh episodes")
    assert [r[1] for r in fresh] == ["SAC", "- 2 updates per step (1)", "planner with exact kinematics"]


def test_runs_table_says_which_precision_each_run_trained_in(report):
    rows = _table_rows(report, "Runs")
    assert rows and {row[-1] for row in rows} == {"float32"}  # the tiny runs' default, recorded


def test_physics_table_runs_the_policies_on_mujoco_settle_and_dynamic(tmp_path):
    from conseq.deploy.evaluation import FRESH_SEED, evaluate_run

    cfg = load_config(
        "strong",
        assignments=[
            "task=reach", "episodes=4", "seeds=0-1", "sac.hidden=[16]", "sac.warmup_steps=100",
            "sac.batch_size=32", "eval_every=2", "eval_episodes=2",
        ],
    )  # fmt: skip
    train(cfg, tmp_path / "runs" / "reach__sac")
    (tmp_path / "study.json").write_text(
        json.dumps({"runs": [{"name": "reach__sac", "task": "reach", "variant": "sac"}]})
    )
    assert "Trained policies in physics" not in build_report(tmp_path, reps=20, fresh_episodes=0).read_text()
    path = build_report(tmp_path, reps=20, fresh_episodes=0, physics_episodes=3)
    rows = _table_rows(path, "Trained policies in physics")
    assert len(rows) == 1 and rows[0][:2] == ["task 1: reach", "SAC"] and len(rows[0]) == 5
    summary = pd.read_csv(path.parent / "summary.csv")
    physics = summary[summary.table == "physics"].set_index("metric")
    assert set(physics.index) == {"success_trained", "success_mujoco_settle", "success_mujoco_dynamic"}
    direct = evaluate_run(
        tmp_path / "runs" / "reach__sac", 3, FRESH_SEED, modes=("deterministic",),
        backend="mujoco", backend_options={"mode": "dynamic"},
    )["deterministic"]  # fmt: skip
    assert physics.loc["success_mujoco_dynamic", "value"] == pytest.approx(
        np.mean([r.success_rate for r in direct.values()])
    )
    result = CliRunner().invoke(app, ["report", str(tmp_path), "--physics-episodes", "-1"])
    assert result.exit_code == 2 and "--physics-episodes must not be negative" in result.output


def test_action_space_table_sets_task_space_beside_joint_space(tmp_path):
    runs = []
    for variant, extra in (("sac", []), ("sac_task", ["task_options.action_space=task"])):
        cfg = load_config(
            "strong",
            assignments=[
                "task=reach", "episodes=4", "seeds=0-1", "sac.hidden=[16]", "sac.warmup_steps=100",
                "sac.batch_size=32", "eval_every=3", "eval_episodes=2", *extra,
            ],
        )  # fmt: skip
        train(cfg, tmp_path / "runs" / f"reach__{variant}")
        runs.append({"name": f"reach__{variant}", "task": "reach", "variant": variant})
    (tmp_path / "study.json").write_text(json.dumps({"runs": runs}))
    path = build_report(tmp_path, reps=50, fresh_episodes=0)
    rows = _table_rows(path, "Joint space against task space")
    assert [r[2] for r in rows] == ["joint", "task", "task − joint"]
    summary = pd.read_csv(path.parent / "summary.csv")
    table = summary[summary.table == "action_space"]
    first = table[table.metric == "brownian_first_1"].set_index("variant")["value"]
    assert first["sac_task-minus-sac"] == pytest.approx(first["sac_task"] - first["sac"])
    contents = report_contents(path)
    assert "fig_4_1_step_distance_task_space.png" in contents["figures"]
    assert "fig_4_2_step_distance_density_action_space.png" in contents["figures"]


def _peer_result(root, peer, seed, final, fresh, convergence):
    """A result.json as benchmarks/peers.py writes it (the fields the report reads)."""
    job = root / f"reach__{peer}__zoo" / f"seed{seed}"
    job.mkdir(parents=True)
    result = {
        "task": "reach", "peer": peer, "obs": "zoo", "seed": seed, "episodes": 8,
        "final_success": final, "convergence_episode": convergence, "fresh_success": fresh,
        "fresh_episodes": 3, "env_steps": 300 + seed, "train_wall_s": 1.0,
    }  # fmt: skip
    (job / "result.json").write_text(json.dumps(result))


def test_peers_table_sets_the_field_s_recipes_beside_the_study_s_sac(study, tmp_path):
    from conseq.deploy.evaluation import FRESH_SEED, evaluate_run

    peers = tmp_path / "peers"
    _peer_result(peers, "tqc_her", 0, 0.5, 0.4, 6)
    _peer_result(peers, "tqc_her", 1, 0.7, 0.6, None)
    path = build_report(study, out_dir=tmp_path / "r", reps=20, fresh_episodes=0, peers_dir=peers)
    rows = _table_rows(path, "Against the field's recipes")
    assert [r[:4] for r in rows] == [
        ["task 1: reach", "**this study's SAC**", "its own", "2"],
        ["task 1: reach", "sb3-contrib TQC + HER (zoo)", "thesis observation", "2"],
    ]
    assert rows[1][4].startswith("60.0 [") and rows[1][7].startswith("50.0 [") and rows[1][6] == "1 / 2"
    summary = pd.read_csv(path.parent / "summary.csv")
    ours = summary[(summary.table == "peers") & (summary.variant == "sac")].set_index("metric")
    direct = evaluate_run(study / "runs" / "reach__sac", 3, FRESH_SEED, modes=("deterministic",))
    assert ours.loc["fresh_success", "value"] == pytest.approx(
        np.mean([r.success_rate for r in direct["deterministic"].values()])
    )  # on the peers' fresh episodes
    (peers / "reach__tqc_her__zoo" / "seed1" / "result.json").write_text('{"task": "reach"}')
    for bad, message in ((peers, "is not a peer result (no 'peer')"), (tmp_path / "none", "holds no peer")):
        args = ["report", str(study), "--out", str(tmp_path / "x"), "--peers", str(bad)]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2 and message in result.stderr and not (tmp_path / "x").exists()


def test_the_bootstrap_on_every_resample_at_once_is_the_loop_over_resamples():
    """iqm_ci and probability_of_improvement_ci against the plain bootstrap: draw each resample in
    turn (set by set), compute rliable's statistic on it, take the percentiles. The same draws, so
    the same intervals up to float rounding (a trimmed mean of tied scores may sum its middle in
    another order)."""
    from rliable import metrics as rly

    def reference(statistic, *sets, reps, seed):
        gen = np.random.default_rng(seed)
        boots = []
        for _ in range(reps):
            picks = [gen.integers(0, s.shape[0], size=s.shape) for s in sets]
            boots.append(statistic(*(np.take_along_axis(s, pick, axis=0) for s, pick in zip(sets, picks))))
        return tuple(np.quantile(boots, [0.025, 0.975]))

    rng = np.random.default_rng(5)
    for runs_x, runs_y, tasks in ((3, 3, 3), (5, 4, 1), (2, 6, 2)):
        x, y = np.round(rng.random((runs_x, tasks)), 1), rng.random((runs_y, tasks))  # ties in x
        iqm = S.iqm_ci(x, reps=300, rng=11)
        iqm_reference = reference(rly.aggregate_iqm, x, reps=300, seed=11)
        assert (iqm.low, iqm.high) == pytest.approx(iqm_reference, abs=1e-12)
        assert iqm.value == pytest.approx(rly.aggregate_iqm(x), abs=1e-12)
        poi = S.probability_of_improvement_ci(x, y, reps=300, rng=12)
        poi_reference = reference(lambda a, b: rly.probability_of_improvement(a, b), x, y, reps=300, seed=12)
        assert (poi.low, poi.high) == pytest.approx(poi_reference, abs=1e-12)
