"""``conseq evaluate RUN``: the numbers of a hand-written loop, the JSON file, another backend,
and every bad input as one line, exit 2, nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import conseq
from conseq.analysis import stats as S
from conseq.cli import app
from conseq.deploy.evaluation import FRESH_SEED, evaluate_run, parse_modes
from conseq.deploy.policy import TrainedPolicy
from conseq.run.config import load_config
from conseq.run.train import train

#: A run of 2 agents x 3 episodes with a few gradient steps: seconds.
TINY = [
    "episodes=3",
    'seeds="0-1"',
    "sac.hidden=[16]",
    "sac.warmup_steps=50",
    "eval_episodes=0",
    "tensorboard=false",
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A folder with a finished run (``run``) and broken copies of it."""
    d = tmp_path_factory.mktemp("evaluate")
    train(load_config(assignments=TINY), d / "run")

    def copy(name: str) -> Path:
        shutil.copytree(d / "run", d / name)
        return d / name

    (copy("running") / "status.json").write_text(json.dumps({"state": "running"}))
    (copy("no_policy") / "policy.pt").unlink()
    policy = copy("bad_policy") / "policy.pt"
    policy.write_bytes(policy.read_bytes()[:500])
    blob = torch.load(d / "run" / "policy.pt", weights_only=True)
    del blob["critic"]
    torch.save(blob, copy("no_critics") / "policy.pt")
    (copy("foreign") / "config.json").write_text(json.dumps({"model": "mlp"}))
    (d / "empty").mkdir()
    return d


def _evaluate(*args) -> CliRunner:
    result = CliRunner().invoke(app, ["evaluate", *map(str, args)])
    assert result.exit_code == 0, (result.output, result.exception)
    return result


def _by_hand(run: Path, seed: int, episodes: int, **make_kwargs) -> dict:
    """The deterministic policy of agent ``seed`` in ``gym.make`` episodes reset with
    ``FRESH_SEED + i``: successes, time-outs, steps, final distances."""
    policy = TrainedPolicy(run, seed)
    env = gym.make(conseq.ENV_IDS[policy.task], **policy.task_options, **make_kwargs)
    out = {"success": [], "timed_out": [], "steps": [], "final_distance": []}
    for i in range(episodes):
        obs, _ = env.reset(seed=FRESH_SEED + i)
        success, steps, terminated, truncated = False, 0, False, False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy(obs))
            success |= bool(info["is_success"])
            steps += 1
        out["success"].append(success)
        out["timed_out"].append(not terminated)
        out["steps"].append(steps)
        out["final_distance"].append(info["distance"])
    env.close()
    return {k: np.array(v) for k, v in out.items()}


def _check_against_hand(agent: dict, hand: dict) -> None:
    n = len(hand["success"])
    assert agent["episodes"] == n
    assert agent["successes"] == int(hand["success"].sum())
    assert agent["success"] == pytest.approx(hand["success"].mean())
    assert agent["timed_out"] == pytest.approx(hand["timed_out"].mean())
    assert agent["mean_steps"] == pytest.approx(hand["steps"].mean())
    assert agent["mean_final_distance"] == pytest.approx(hand["final_distance"].mean(), abs=1e-5)
    wilson = S.wilson_ci(agent["successes"], n)
    assert (agent["low"], agent["high"]) == pytest.approx((wilson.low, wilson.high))


def test_evaluate_gives_the_numbers_of_a_hand_written_loop(runs, tmp_path):
    out = tmp_path / "eval.json"
    result = _evaluate(runs / "run", "--episodes", 40, "--json", out)
    data = json.loads(out.read_text())
    assert list(data["modes"]) == ["deterministic"]  # the default mode
    agents = data["modes"]["deterministic"]["agents"]
    assert list(agents) == ["0", "1"]
    for seed in (0, 1):
        hand = _by_hand(runs / "run", seed, 40)
        _check_against_hand(agents[str(seed)], hand)
        a = agents[str(seed)]
        row = f"seed {seed}    {a['success']:.3f}  [{a['low']:.3f}, {a['high']:.3f}]"
        assert row in result.stdout, result.stdout
    mean = data["modes"]["deterministic"]["mean"]
    rates = [agents[s]["success"] for s in agents]
    over = S.bootstrap_ci(rates)
    assert (mean["success"], mean["low"], mean["high"]) == pytest.approx((over.value, over.low, over.high))
    assert mean["agents"] == 2
    assert "2 agents x 40 fresh episodes (seeded 2000000..2000039), backend kinematic" in result.stdout


def test_json_file_holds_every_mode_and_is_written_whole(runs, tmp_path):
    out = tmp_path / "deep" / "eval.json"
    _evaluate(runs / "run", "--episodes", 8, "--eval-seed", 5, "--seed", 1, "--mode", "all", "--json", out)
    data = json.loads(out.read_text())
    assert list(out.parent.iterdir()) == [out]  # no temporary file left beside it
    assert {k: data[k] for k in ("task", "backend", "trained_backend", "episodes", "eval_seed")} == {
        "task": "reach",
        "backend": "kinematic",
        "trained_backend": "kinematic",
        "episodes": 8,
        "eval_seed": 5,
    }
    assert list(data["modes"]) == [
        "deterministic",
        "stochastic",
        "deterministic + def1",
        "deterministic + critic",
    ]
    # the shared loop gives the same numbers, mode by mode (the report's table runs it too)
    direct = evaluate_run(runs / "run", 8, 5, modes=tuple(data["modes"]), agents=[1])
    for mode, per_agent in direct.items():
        got = data["modes"][mode]
        assert list(got["agents"]) == ["1"]
        rollout = per_agent[1]
        assert got["agents"]["1"]["successes"] == int(rollout.success.sum())
        assert got["agents"]["1"]["stalled_of_timed_out"] == pytest.approx(
            rollout.stalled.sum() / max(rollout.timed_out.sum(), 1)
        )
        assert got["mean"]["agents"] == 1 and got["mean"]["low"] is None
    # a second run replaces the file
    _evaluate(runs / "run", "--episodes", 2, "--json", out)
    assert json.loads(out.read_text())["episodes"] == 2


def test_modes_are_repeatable_comma_separated_and_short():
    full = ("deterministic", "stochastic", "deterministic + def1", "deterministic + critic")
    assert parse_modes(["def1,stochastic", "def1"]) == ("deterministic + def1", "stochastic")
    assert parse_modes(["none", "critic"]) == ("deterministic", "deterministic + critic")
    assert parse_modes(["all"]) == full
    assert parse_modes(["all"], full[:3]) == full[:3]
    with pytest.raises(ValueError, match="unknown mode 'def2'"):
        parse_modes(["def2"])


def test_wilson_interval():
    assert S.wilson_ci(0, 10).high == pytest.approx(0.2775, abs=1e-4)
    full = S.wilson_ci(1000, 1000)
    assert full.high == 1.0 and full.low == pytest.approx(0.99617, abs=1e-5)
    half = S.wilson_ci(50, 100)
    assert (half.low, half.high) == pytest.approx((0.4038, 0.5962), abs=1e-4)
    assert not S.wilson_ci(0, 0).defined


def test_mujoco_backend(runs, tmp_path):
    """The kinematic run's policy in physics: the numbers of gym.make(..., backend="mujoco")."""
    pytest.importorskip("mujoco")
    out = tmp_path / "mujoco.json"
    result = _evaluate(
        runs / "run", "--episodes", 2, "--seed", 0, "--backend", "mujoco", "--backend-option", "mode=dynamic",
        "--json", out,
    )  # fmt: skip
    assert "backend mujoco (mode=dynamic, servo=ur5e), trained on kinematic" in result.stdout
    data = json.loads(out.read_text())  # the result names its servo model, given or not
    assert (data["backend"], data["backend_options"]) == ("mujoco", {"mode": "dynamic", "servo": "ur5e"})
    hand = _by_hand(runs / "run", 0, 2, backend="mujoco", backend_options={"mode": "dynamic"})
    _check_against_hand(data["modes"]["deterministic"]["agents"]["0"], hand)


BAD = [
    (["{d}/running"], "is not finished (status: running)"),
    (["{d}/no_policy"], "no policy.pt in"),
    (["{d}/bad_policy"], "is not a readable policy.pt"),
    (["{d}/empty"], "holds no run (no config.json)"),
    (["{d}/nowhere"], "is not a directory"),
    (["{d}/foreign"], "config.json' is not a training run's config"),
    (["{d}/run", "--seed", "7"], "seed 7 is not in"),
    (["{d}/run", "--episodes", "0"], "--episodes must be a positive integer, got 0"),
    (["{d}/run", "--episodes", "-5"], "--episodes must be a positive integer, got -5"),
    (["{d}/run", "--episodes", "many"], "Invalid value for '--episodes'"),
    (["{d}/run", "--eval-seed", "-1"], "--eval-seed must be between 0 and"),
    (["{d}/run", "--mode", "fast"], "unknown mode 'fast'; valid modes: deterministic, none, stochastic"),
    (["{d}/run", "--mode", "def1,def2"], "unknown mode 'def2'"),
    (["{d}/no_critics", "--mode", "critic"], "mode critic needs the agents' critics"),
    (["{d}/run", "--backend", "bullet"], "unknown backend 'bullet'; valid: kinematic, mujoco"),
    (
        ["{d}/run", "--backend-option", "mode=settle"],
        "unknown config key 'backend_options.mode' for backend 'kinematic'; valid keys: lag, lag_max",
    ),
    (["{d}/run", "--backend-option", "lag=-0.01"], "lag must be a number in [0, 0.2]"),
    (["{d}/run", "--backend-option", "lag=0.05", "--backend-option", "lag_max=0.01"], "lag_max must be"),
    (["{d}/run", "--backend-option", "lag=fast"], "config key 'backend_options.lag': expected"),
    (["{d}/run", "--backend", "mujoco", "--backend-option", "mode=fast"], "unknown MuJoCo mode 'fast'"),
    (["{d}/run", "--backend", "mujoco", "--backend-option", "servo=stiff"], "unknown servo 'stiff'"),
    (["{d}/run", "--backend", "mujoco", "--backend-option", "latency=-1"], "latency must be an integer"),
    (
        ["{d}/run", "--backend", "mujoco", "--backend-option", "payload=7.5"],
        "payload must be a number in [0, 5]",
    ),
    (
        ["{d}/run", "--backend", "mujoco", "--backend-option", "speed=2"],
        "unknown config key 'backend_options.speed' for backend 'mujoco'",
    ),
    (
        ["{d}/run", "--backend", "mujoco", "--backend-option", "control_period=abc"],
        "config key 'backend_options.control_period': expected a finite number, got 'abc'",
    ),
    (["{d}/run", "--backend", "mujoco", "--backend-option", "mode"], "must look like key=value"),
    (["{d}/run", "--json", "{d}"], "is a folder"),
]


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))
    }


@pytest.mark.parametrize("args, message", BAD, ids=[" ".join(a[1:]) or a[0] for a, _ in BAD])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(runs, tmp_path, monkeypatch, args, message):
    if "mujoco" in args:
        pytest.importorskip("mujoco")
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out.json"
    argv = [a.format(d=runs) for a in args]
    if "--json" not in argv:
        argv += ["--json", str(out)]
    before = _snapshot(runs)
    if "--episodes" not in argv:
        argv += ["--episodes", "2"]
    result = CliRunner().invoke(app, ["evaluate", *argv])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output and result.stdout == ""
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert message in lines[0], lines[0]
    assert _snapshot(runs) == before and list(tmp_path.iterdir()) == []
