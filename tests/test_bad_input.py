"""Every bad input to every command ends in one line on stderr (``error: ...``), exit status 2,
no traceback, and nothing written: no output directory created, no file changed.

The sweep is a table: :data:`COMMANDS` has one line per command (its arguments with a fresh
output path, and one of its integer options); every command gets the generic cases, and
:data:`CASES` adds each command's own. A new command is one line in COMMANDS.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conseq.cli import app
from conseq.run import ownership

#: command -> (its arguments, writing into the fresh path {out}; one of its integer options).
COMMANDS = {
    "train": (["train", "--out", "{out}"], "--episodes"),
    "approx fit": (["approx", "fit", "--out", "{out}"], "--samples"),
    "approx eval": (["approx", "eval", "--model", "fk", "--out", "{out}"], "--test-samples"),
    "study": (["study", "--out", "{out}"], "--workers"),
    "report": (["report", "{d}/empty", "--out", "{out}"], "--reps"),
    "render": (["render", "--out", "{out}.gif"], "--seed"),
    "demo": (["demo", "--out", "{out}"], "--seed"),
    "oracle": (["oracle", "--task", "reach", "--episodes", "1", "--out", "{out}.json"], "--seed"),
    "evaluate": (["evaluate", "{d}/run", "--episodes", "2", "--json", "{out}.json"], "--episodes"),
    "export": (["export", "{d}/run", "--out", "{out}.onnx"], "--seed"),
    "bridge": (["bridge", "{d}/run"], "--episodes"),
}

#: Bad inputs every command gets: (extra arguments, a fragment of the message). ``INT`` stands
#: for the command's integer option.
GENERIC = [
    (["--no-such-option"], "No such option: --no-such-option"),
    (["INT", "abc"], "'abc'"),
    (["INT", "1.5"], "'1.5'"),
    (["INT"], "requires an argument"),
]

#: Each command's own bad inputs: (command, extra arguments, a fragment of the message).
#: {d} is the folder of prepared inputs (see ``inputs``).
CASES = [
    # oracle: task and count
    ("oracle", ["--task", "fly"], "unknown task 'fly'; valid tasks: reach, via_point, velocity"),
    ("oracle", ["--episodes", "0"], "--episodes must be a positive integer, got 0"),
    ("oracle", ["--episodes", "-3"], "--episodes must be a positive integer, got -3"),
    # train: types and values of config keys, in --set, in a file, in options
    ("train", ["--set", "episodes=abc"], "config key 'episodes': expected an integer, got 'abc'"),
    ("train", ["--set", "sac.lr=fast"], "config key 'sac.lr': expected a finite number, got 'fast'"),
    ("train", ["--set", "sac.hidden=5"], "config key 'sac.hidden': expected a list of integers, got 5"),
    ("train", ["--set", "sac.hidden=[64, 0.5]"], "'sac.hidden': expected a list of integers"),
    ("train", ["--set", "sac.hidden=[0]"], "sac.hidden must list at least one positive layer width"),
    ("train", ["--set", "episodes=true"], "config key 'episodes': expected an integer, got True"),
    ("train", ["--set", "log_steps=1"], "config key 'log_steps': expected true or false, got 1"),
    ("train", ["--set", "sac.lr=1e999"], "config key 'sac.lr': expected a finite number, got inf"),
    ("train", ["--set", "sac.lr=-1"], "sac.lr must be positive"),
    ("train", ["--set", "sac.gamma=2"], "sac.gamma must be in (0, 1]"),
    ("train", ["--set", "sac.tau=0"], "sac.tau must be in (0, 1]"),
    ("train", ["--set", "sac.updates_per_step=0"], "sac.updates_per_step must be at least 1, got 0"),
    ("train", ["--set", "sac.n_step=0"], "sac.n_step must be at least 1, got 0"),
    ("train", ["--set", "sac.her_ratio=1.5"], "sac.her_ratio must be in [0, 1], got 1.5"),
    ("train", ["--set", "sac.noise_beta=-1"], "sac.noise_beta must not be negative"),
    # retired keys: their off value is read (old runs), any other names the tag that has them
    ("train", ["--set", "sac.quantiles=10"], "'sac.quantiles' = 10 was retired (only its off value 0"),
    ("train", ["--set", "sac.lr_end=0.1"], "it still exists at git commit ac20e7a"),
    ("train", ["--set", "task_options.corner_steps=true"], "'task_options.corner_steps' = True was retired"),
    ("train", ["--set", "sac.step_features=1"], "'sac.step_features' = 1 was retired"),
    ("train", ["--set", "sac.policy_average=1.5"], "sac.policy_average must be in [0, 1], got 1.5"),
    ("train", ["--set", "sac.mixture_floor=-1"], "sac.mixture_floor must not be negative, got -1.0"),
    (
        "train",
        ["--set", "sac.mixture_weight_penalty=-1"],
        "sac.mixture_weight_penalty must not be negative, got -1.0",
    ),
    ("train", ["--set", "sac.mixture_weight_bound=0"], "sac.mixture_weight_bound must be in (0, 1], got 0.0"),
    ("train", ["--set", "seeds=[0, 0.5]"], "config key 'seeds': expected a list of integers, got [0, 0.5]"),
    ("train", ["--set", "seeds=[-1]"], "seeds must be between 0 and"),
    ("train", ["--set", "sac=3"], "config key 'sac': expected a table of SACConfig keys, got 3"),
    ("train", ["--set", "task=3"], "config key 'task': expected a string, got 3"),
    ("train", ["--set", "task_options=[1]"], "config key 'task_options': expected a table, got [1]"),
    ("train", ["--set", "task_options.speed=1"], "unknown config key 'task_options.speed' for task 'reach'"),
    ("train", ["--set", "backend_options.speed=1"], "unknown config key 'backend_options.speed' for backend"),
    ("train", ["--set", "backend_options.lag=-1"], "backend 'kinematic': lag must be a number in [0, 0.2]"),
    (
        "train",
        ["--set", "task_options.action_space=cartesian"],
        "task_options.action_space: unknown action space 'cartesian'; valid action spaces: joint, task",
    ),
    (
        "train",
        ["--set", "task_options.action_space=task", "--set", "selection.name=def1"]
        + ["--set", "selection.approx=mlp", "--set", "selection.approx_path={d}/mlp.pt"],
        "approximator 'mlp' is fitted on joint-space transitions",
    ),
    (
        "train",
        ["--set", "selection.approx_path=3"],
        "'selection.approx_path': expected a string or null, got 3",
    ),
    ("train", ["--set", "selection.omega_start=2"], "selection.omega_start must be in [0, 1]"),
    ("train", ["--set", "sac.learning=3"], "unknown config key 'sac.learning'"),
    ("train", ["--set", "episodes"], "must look like key=value"),
    ("train", ["--seeds", "1-x"], "malformed seeds '1-x'"),
    ("train", ["--episodes", "0"], "episodes must be positive"),
    ("train", ["--task", "fly"], "unknown task 'fly'"),
    (
        "train",
        ["--config", "{d}/seeds.toml"],
        "config key 'seeds': expected a list of integers, got [0, 0.5]",
    ),
    ("train", ["--config", "{d}/list.json"], "must hold a table of keys"),
    ("train", ["--config", "{d}/missing.toml"], "does not exist"),
    (
        "train",
        ["--config", "strongest"],
        "config 'strongest' is neither a file nor a shipped config; shipped configs: strong",
    ),
    ("train", ["--config", "{d}/broken.toml"], "does not parse"),
    ("train", ["--selection", "def1", "--approx", "mlp", "--approx-path", "{d}/broken.toml"], "broken.toml"),
    # train --resume: run directories are input too
    ("train", ["--out", None, "--resume", "{d}/truncated"], "checkpoint.pt' cannot be read: truncated"),
    ("train", ["--out", None, "--resume", "{d}/garbage_config"], "config.json' is not valid JSON"),
    (
        "train",
        ["--out", None, "--resume", "{d}/foreign_config"],
        "config.json' is not a training run's config: unknown config key",
    ),
    ("train", ["--out", None, "--resume", "{d}/mismatch"], "checkpoint.pt' does not fit"),
    ("train", ["--out", None, "--resume", "{d}/bad_status"], "status.json' is not a run status"),
    ("train", ["--out", None, "--resume", "{d}/empty"], "holds no run to resume (no config.json)"),
    ("train", ["--out", None, "--resume", "{d}/study"], "it is a study directory"),
    ("train", ["--out", None, "--resume", "{d}/nowhere"], "is not a directory"),
    ("train", ["--out", None, "--resume", "{d}/run", "--episodes", "5"], "drop --episodes"),
    ("train", ["--out", "{d}/run"], "already holds a finished run"),
    # a run directory another process writes (live: this test's own process; or on another host)
    ("train", ["--out", None, "--resume", "{d}/live"], "'{d}/live' is being written by pid"),
    ("train", ["--out", "{d}/live"], "'{d}/live' is being written by pid"),
    ("train", ["--out", "{d}/live", "--force"], "'{d}/live' is being written by pid"),
    ("train", ["--out", None, "--resume", "{d}/elsewhere"], "on host 'elsewhere.example'"),
    ("train", ["--out", "{d}/elsewhere", "--force"], "which this host cannot check; if no process there"),
    # approx
    ("approx fit", ["--model", "fk"], "fk is exact: nothing to fit"),
    ("approx fit", ["--task", "fly"], "unknown task 'fly'"),
    ("approx fit", ["--samples", "0"], "must be positive"),
    ("approx fit", ["--seed", "-1"], "must be between 0 and"),
    ("approx fit", ["--epochs", "0"], "must be at least 1"),
    ("approx eval", ["--model", "mlp"], "--model takes only fk"),
    ("approx eval", ["--model-path", "{d}/run/policy.pt", "--model", None], "not a conseq approximator file"),
    ("approx eval", ["--model-path", "{d}/broken.toml", "--model", None], "not a loadable torch file"),
    # study: presets are config too
    (
        "study",
        ["--preset", "{d}/seeds_preset.toml"],
        "config key 'seeds': expected a list of integers, got [0, 0.5]",
    ),
    (
        "study",
        ["--preset", "{d}/episodes_preset.toml"],
        "config key 'episodes.reach': expected an integer, got 'many'",
    ),
    (
        "study",
        ["--preset", "{d}/train_preset.toml"],
        "config key 'sac.lr': expected a finite number, got 'fast'",
    ),
    ("study", ["--preset", "{d}/approx_preset.toml"], "config key 'approx.samples': expected an integer"),
    ("study", ["--preset", "{d}/broken.toml"], "does not parse"),
    ("study", ["--preset", "slow"], "preset 'slow' is neither a file nor a shipped preset; shipped presets:"),
    ("study", ["--preset", "{d}/missing.toml"], "does not exist"),
    ("study", ["--preset", "{d}/ok_preset.toml", "--executor", "mpi"], "unknown executor 'mpi'"),
    ("study", ["--preset", "{d}/ok_preset.toml", "--out", "{d}/run"], "not empty and holds no study"),
    ("study", ["--preset", "{d}/ok_preset.toml", "--out", "{d}/live"], "'{d}/live' is being written by pid"),
    ("study", ["--preset", "{d}/ok_preset.toml", "--out", "foo://b/s"], "unknown storage scheme 'foo://'"),
    ("study", ["--preset", "{d}/ok_preset.toml", "--out", "{d}/seeds.toml/s"], "cannot write to storage"),
    # report
    ("report", [], "holds no study (no study.json)"),
    ("report", ["--reps", "0"], "--reps must be at least 1"),
    ("report", ["--fresh-episodes", "-1"], "--fresh-episodes must not be negative, got -1"),
    ("report", ["--fresh-episodes", "many"], "Invalid value for '--fresh-episodes'"),
    ("report", ["{d}/broken_study"], "study.json' does not parse"),
    ("report", ["{d}/run"], "holds no study (no study.json)"),
    ("report", ["foo://b/s"], "unknown storage scheme 'foo://'"),
    # evaluate (its own cases: tests/test_evaluate.py)
    ("evaluate", ["--seed", "7"], "seed 7 is not in"),
    ("evaluate", ["--mode", "def3"], "unknown mode 'def3'"),
    # export (its own cases: tests/test_export.py)
    ("export", ["--seed", "7"], "seed 7 is not in"),
    ("export", ["--out", "{d}/seeds.toml"], "must end in .onnx"),
    # bridge (its own cases: tests/test_bridge.py)
    ("bridge", ["--seed", "7"], "seed 7 is not in"),
    ("bridge", ["--episodes", "0"], "'--episodes'"),
    ("bridge", ["--gain", "fast"], "'--gain'"),
    # render and demo
    ("render", ["--task", "fly"], "unknown task 'fly'"),
    ("render", ["--seed", "-1"], "--seed must be between 0 and"),
    ("render", ["--backend", "x"], "unknown backend 'x'"),
    ("render", ["--out", "{out}.txt"], "must end in .gif or .png"),
    ("render", ["--policy", "{d}/empty"], "no policy.pt in"),
    ("render", ["--policy", "{d}/truncated"], "no policy.pt in"),
    ("render", ["--policy", "{d}/bad_policy"], "policy.pt' is not a readable policy.pt"),
    ("render", ["--policy", "{d}/run", "--agent-seed", "7"], "seed 7 is not in"),
    ("render", ["--policy", "{d}/run", "--task", "velocity"], "pass the --task it was trained on"),
    (
        "render",
        ["--policy", "{d}/run", "--selection", "def3"],
        "unknown --selection 'def3'; valid: none, def1, critic",
    ),
    ("render", ["--selection", "def1"], "--selection def1 applies to a trained policy"),
    ("demo", ["--backend", "x"], "unknown backend 'x'"),
    ("demo", ["--seed", "-1"], "--seed must be between 0 and"),
    ("demo", ["--out", "{d}/seeds.toml"], "is a file"),
]

TINY = [
    "--episodes",
    "2",
    "--set",
    "sac.hidden=[8]",
    "--set",
    "sac.warmup_steps=50",
    "--set",
    "eval_episodes=0",
]


def _toml(path: Path, text: str) -> None:
    path.write_text(text)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """A folder of prepared inputs: a finished run, damaged copies of it, bad files."""
    d = tmp_path_factory.mktemp("inputs")
    result = CliRunner().invoke(app, ["train", "--out", str(d / "run"), *TINY])
    assert result.exit_code == 0, result.output
    run = d / "run"

    def copy(name: str) -> Path:
        shutil.copytree(run, d / name)
        (d / name / "status.json").write_text(json.dumps({"state": "running"}))
        return d / name

    checkpoint = copy("truncated") / "checkpoint.pt"
    checkpoint.write_bytes(checkpoint.read_bytes()[:1000])
    (d / "truncated" / "policy.pt").unlink()
    (copy("garbage_config") / "config.json").write_text("{garbage")
    (copy("foreign_config") / "config.json").write_text(json.dumps({"model": "mlp", "samples": 100}))
    config = json.loads((run / "config.json").read_text())
    config["sac"]["hidden"] = [16]
    (copy("mismatch") / "config.json").write_text(json.dumps(config))
    (copy("bad_status") / "status.json").write_text("[1]")
    me = ownership.Owner.this_process("conseq train")
    (copy("live") / "owner.json").write_bytes(me.to_json())
    (copy("elsewhere") / "owner.json").write_bytes(
        dataclasses.replace(me, host="elsewhere.example").to_json()
    )
    policy = copy("bad_policy") / "policy.pt"
    policy.write_bytes(policy.read_bytes()[:500])
    (d / "empty").mkdir()
    (d / "study").mkdir()
    (d / "study" / "study.json").write_text(json.dumps({"preset": {}, "runs": []}))
    (d / "broken_study").mkdir()
    (d / "broken_study" / "study.json").write_text("{")
    _toml(d / "seeds.toml", "seeds = [0, 0.5]\n")
    (d / "list.json").write_text("[1, 2]")
    _toml(d / "broken.toml", "task = = reach\n")
    preset = 'name = "t"\nseeds = "0-1"\ntasks = ["reach"]\nvariants = ["sac"]\n'
    _toml(d / "ok_preset.toml", preset + "[episodes]\nreach = 2\n")
    _toml(d / "seeds_preset.toml", preset.replace('"0-1"', "[0, 0.5]") + "[episodes]\nreach = 2\n")
    _toml(d / "episodes_preset.toml", preset + '[episodes]\nreach = "many"\n')
    _toml(d / "train_preset.toml", preset + '[episodes]\nreach = 2\n[train.sac]\nlr = "fast"\n')
    _toml(d / "approx_preset.toml", preset + "[episodes]\nreach = 2\n[approx]\nsamples = 1.5\n")
    return d


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else (-1, 0)
        for p in sorted(root.rglob("*"))
    }


def _argv(command: str, extra: list, d: Path, out: Path) -> list[str]:
    base, int_option = COMMANDS[command]
    argv = list(base)
    extra = list(extra)
    # ``"--model", None`` in a case drops that option (and its value) from the command's arguments.
    while None in extra:
        i = extra.index(None)
        name = extra[i - 1]
        j = argv.index(name)
        del argv[j : j + 2]
        del extra[i - 1 : i + 1]
    if command == "report" and extra and extra[0] != "INT" and not extra[0].startswith("-"):
        argv[1] = extra.pop(0)
    argv += [int_option if a == "INT" else a for a in extra]
    return [a.format(d=d, out=out) for a in argv]


SWEEP = [
    pytest.param(cmd, extra, msg, id=f"{cmd}:{' '.join(extra)}") for cmd in COMMANDS for extra, msg in GENERIC
]
SWEEP += [
    pytest.param(cmd, extra, msg, id=f"{cmd}:{' '.join(str(a) for a in extra)}") for cmd, extra, msg in CASES
]


@pytest.mark.parametrize("command, extra, message", SWEEP)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    inputs, tmp_path, monkeypatch, command, extra, message
):
    monkeypatch.chdir(tmp_path)  # default output folders (out/...) would appear here
    out = inputs / "new"
    before, cwd_before = _snapshot(inputs), _snapshot(tmp_path)
    result = CliRunner().invoke(app, _argv(command, extra, inputs, out))
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert message.format(d=inputs) in lines[0], lines[0]
    assert _snapshot(inputs) == before and _snapshot(tmp_path) == cwd_before
    assert not list(inputs.glob("new*"))


def test_every_command_is_swept():
    """A command added to the CLI must get its line in COMMANDS."""
    import typer.main

    group = typer.main.get_command(app)
    names = set()
    for name, cmd in group.commands.items():
        sub = getattr(cmd, "commands", None)
        names |= {f"{name} {s}" for s in sub} if sub else {name}
    assert names == set(COMMANDS)


def test_resume_of_a_finished_run_says_so_and_changes_nothing(inputs):
    before = _snapshot(inputs)
    result = CliRunner().invoke(app, ["train", "--resume", str(inputs / "run")])
    assert result.exit_code == 0, result.output
    assert "holds a finished run (1 agents x 2 episodes); nothing to resume" in result.stdout
    assert _snapshot(inputs) == before


@pytest.mark.parametrize("command", ["render", "demo"])
def test_mujoco_rendering_without_gl_is_one_line(inputs, tmp_path, monkeypatch, command):
    """Without a usable GL library (this machine without libosmesa6), ``--backend mujoco`` says
    what to install, exit 2, nothing written (not a RenderingUnavailable traceback)."""
    from conseq.env.sim.mujoco import rendering_unavailable

    if rendering_unavailable() is None:
        pytest.skip("this machine can render with MuJoCo")
    test_bad_input_is_one_line_exit_2_and_writes_nothing(
        inputs,
        tmp_path,
        monkeypatch,
        command,
        ["--backend", "mujoco"],
        "MuJoCo rendering needs an OpenGL library",
    )
