"""``conseq export``: the ONNX file runs in onnxruntime with torch and conseq unimportable and acts
as TrainedPolicy does (a Gaussian actor and a mixture one), its metadata, the deployment loop of
docs/deploy.md, and every bad input as one line, exit 2, nothing written."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

import conseq
from conseq.cli import app
from conseq.deploy.export import export_policy
from conseq.deploy.policy import TrainedPolicy
from conseq.env.tasks import make_task
from conseq.run.config import load_config
from conseq.run.train import train

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

REPO = Path(__file__).resolve().parents[1]

#: A run of 2 agents x 2 episodes with a few gradient steps: seconds.
TINY = [
    "episodes=2",
    'seeds="3-4"',
    "sac.hidden=[16]",
    "sac.warmup_steps=50",
    "eval_episodes=0",
    "tensorboard=false",
    "task_options.goal_relative=true",
]
#: The strong recipe's velocity actor (configs/strong.toml), tiny: a mixture of 4 Gaussians.
MIXTURE = [
    'task="velocity"',
    "sac.actor_components=4",
    "sac.mixture_floor=0.5",
    "sac.mixture_weight_penalty=0.1",
    "sac.mixture_weight_bound=1e-6",
    "sac.policy_average=0.002",
]

#: Run an ONNX file on saved observations in onnxruntime, with torch and conseq unimportable:
#: argv model, observations (.npy), actions out (.npy); prints the metadata and what was imported.
ONNX_ONLY = """
import json, sys

class Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("torch", "conseq"):
            raise ImportError(f"{name} is blocked in this test")

sys.meta_path.insert(0, Blocked())
import numpy as np
import onnxruntime as ort

session = ort.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
obs = np.load(sys.argv[2])
np.save(sys.argv[3], session.run(["action"], {"observation": obs})[0])
one = session.run(["action"], {"observation": obs[:1]})[0]
print(json.dumps({
    "meta": session.get_modelmeta().custom_metadata_map,
    "input": [session.get_inputs()[0].name, session.get_inputs()[0].shape],
    "one": one.tolist(),
    "imported": sorted(m for m in sys.modules if m.partition(".")[0] in ("torch", "conseq")),
}))
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """Finished runs ``gaussian`` (reach) and ``mixture`` (velocity), an unfinished copy, a file."""
    d = tmp_path_factory.mktemp("export")
    train(load_config(assignments=TINY), d / "gaussian")
    train(load_config(assignments=[*TINY, *MIXTURE]), d / "mixture")
    shutil.copytree(d / "gaussian", d / "running")
    (d / "running" / "status.json").write_text(json.dumps({"state": "running"}))
    (d / "existing.onnx").write_bytes(b"not replaced")
    (d / "a_file").write_text("")
    return d


def _clean_env() -> dict:
    """The environment of a child Python without this checkout on its path."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OMP_NUM_THREADS": "1"}


def _onnx_only(model: Path, obs: np.ndarray, tmp_path: Path) -> tuple[np.ndarray, dict]:
    np.save(tmp_path / "obs.npy", obs)
    done = subprocess.run(
        [sys.executable, "-c", ONNX_ONLY, str(model), str(tmp_path / "obs.npy"), str(tmp_path / "act.npy")],
        capture_output=True, text=True, env=_clean_env(), timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return np.load(tmp_path / "act.npy"), json.loads(done.stdout)


def _observations(policy: TrainedPolicy, n: int = 1000) -> np.ndarray:
    """``n`` observations drawn uniformly from the policy's environment's observation space."""
    env = policy.make_env()
    low, high = env.observation_space.low, env.observation_space.high
    return np.random.default_rng(0).uniform(low, high, (n, len(low))).astype(np.float32)


@pytest.mark.parametrize("kind, seed", [("gaussian", 4), ("mixture", 3)])
def test_onnx_acts_as_the_trained_policy_without_torch_or_conseq(runs, tmp_path, kind, seed):
    out = tmp_path / "policy.onnx"
    result = CliRunner().invoke(app, ["export", str(runs / kind), "--seed", str(seed), "--out", str(out)])
    assert result.exit_code == 0, (result.output, result.exception)
    assert f"agent seed {seed}" in result.stdout and f"-> {out}" in result.stdout
    assert [p.name for p in tmp_path.iterdir()] == ["policy.onnx"]  # no temporary file left
    policy = TrainedPolicy(runs / kind, seed)
    obs = _observations(policy)
    actions, child = _onnx_only(out, obs, tmp_path)
    expected = policy.act(obs)
    assert actions.shape == expected.shape == (1000, 3) and actions.dtype == np.float32
    np.testing.assert_allclose(actions, expected, rtol=0, atol=1e-5)
    np.testing.assert_allclose(child["one"], expected[:1], rtol=0, atol=1e-5)  # the batch is dynamic
    assert np.abs(actions).max() <= 1 and actions.std(axis=0).min() > 1e-3  # actions that vary
    assert child["imported"] == []
    assert child["input"] == ["observation", ["batch", policy.obs_dim]]
    meta = child["meta"]
    assert meta["env_id"] == conseq.ENV_IDS[policy.task] and meta["task"] == policy.task
    assert json.loads(meta["task_options"]) == policy.task_options == {"goal_relative": True}
    assert meta["seed"] == str(seed)
    layout = json.loads(meta["observation_layout"])
    assert layout == make_task(policy.task, 1, goal_relative=True).observation_names()
    assert len(layout) == policy.obs_dim
    space = json.loads(meta["action_space"])
    assert (space["shape"], space["low"], space["high"]) == ([3], -1.0, 1.0)
    assert meta["conseq_version"] == conseq.__version__
    assert meta["source_run"] == str((runs / kind).resolve())
    config = json.loads((runs / kind / "config.json").read_text())
    assert meta["source_commit"] == (config.get("git_commit") or "")
    if kind == "mixture":
        assert "heaviest of 4 mixture components" in meta["policy"]
        # the heaviest component differs between observations: the pick itself is exported
        with torch.no_grad():
            x = torch.zeros(2, len(obs), policy.obs_dim)
            x[policy.agent] = torch.from_numpy(obs)
            _, _, log_weights = policy.head.split(policy.actor(x)[policy.agent])
        assert len(log_weights.argmax(-1).unique()) > 1
    else:
        assert meta["policy"] == "deterministic: tanh of the Gaussian mean"


def test_the_metadata_says_what_an_action_means_in_each_action_space(runs, tmp_path):
    joint = json.loads(export_policy(runs / "gaussian", tmp_path / "j.onnx", seed=3)["action_space"])
    assert (
        joint["meaning"] == "joint change of shoulder_pan, shoulder_lift, elbow: 0.125 rad per unit, per step"
    )
    train(load_config(assignments=[*TINY, "task_options.action_space=task"]), tmp_path / "task")
    meta = export_policy(tmp_path / "task", tmp_path / "t.onnx", seed=3)
    assert json.loads(meta["task_options"])["action_space"] == "task"
    meaning = json.loads(meta["action_space"])["meaning"]
    assert meaning == "flange displacement along base_link x, y, z: 0.055 m per unit, per step"


def test_python_api_replaces_with_force_and_needs_a_seed_for_several_agents(runs, tmp_path):
    out = tmp_path / "deep" / "p.onnx"
    meta = export_policy(runs / "gaussian" / "policy.pt", out, seed=3)
    assert meta["seed"] == "3" and out.is_file()
    assert meta["source_run"] == str((runs / "gaussian").resolve())  # the run, not its policy.pt
    with pytest.raises(ValueError, match="exists already; replace it with --force"):
        export_policy(runs / "gaussian", out, seed=4)
    before = out.read_bytes()
    assert export_policy(runs / "gaussian", out, seed=4, force=True)["seed"] == "4"
    assert out.read_bytes() != before
    with pytest.raises(ValueError, match=r"holds 2 agents \(seeds 3, 4\); pick one with --seed"):
        export_policy(runs / "gaussian", tmp_path / "q.onnx")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["deep", "p.onnx"]


def test_the_deployment_loop_of_docs_deploy_md_runs(runs, tmp_path):
    """docs/deploy.md's Python example, as written, on a tiny run's export (with torch unimportable)."""
    text = (REPO / "docs" / "deploy.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 1
    result = CliRunner().invoke(
        app, ["export", str(runs / "gaussian"), "--seed", "3", "--out", str(tmp_path / "reach.onnx")]
    )
    assert result.exit_code == 0, result.output
    blocker = (
        "import sys\nclass Blocked:\n    def find_spec(self, name, path=None, target=None):\n"
        "        if name.partition('.')[0] == 'torch':\n            raise ImportError(name)\n"
        "sys.meta_path.insert(0, Blocked())\n"
    )
    env = _clean_env() | {"PYTHONPATH": str(REPO / "src")}
    done = subprocess.run(
        [sys.executable, "-c", blocker + blocks[0]], cwd=tmp_path, capture_output=True, text=True, env=env,
        timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert re.search(r"^episode 0: \d+ steps, success (True|False)$", done.stdout, re.M), done.stdout


BAD = [
    (["{d}/running", "--seed", "3"], "is not finished (status: running); export takes a finished run"),
    (["{d}/gaussian", "--seed", "7"], "seed 7 is not in '{d}/gaussian'; its seeds: 3, 4"),
    (["{d}/gaussian"], "holds 2 agents (seeds 3, 4); pick one with --seed"),
    (["{d}/nowhere", "--seed", "3"], "is not a directory (export takes a finished run directory)"),
    (
        ["{d}/gaussian", "--seed", "3", "--out", "{d}/existing.onnx"],
        "exists already; replace it with --force",
    ),
    (["{d}/gaussian", "--seed", "3", "--out", "{d}/a_file/p.onnx"], "'{d}/a_file' is a file, not a folder"),
    (["{d}/gaussian", "--seed", "3", "--out", "{d}"], "must end in .onnx"),
    (["{d}/gaussian", "--seed", "3", "--out", "{d}/p.txt"], "must end in .onnx"),
    (["{d}/gaussian", "--seed", "3", "--out", None], "Missing option '--out'"),
]


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))
    }


@pytest.mark.parametrize("args, message", BAD, ids=[" ".join(map(str, a)) for a, _ in BAD])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(runs, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    argv = [a.format(d=runs) for a in args if a is not None]
    if "--out" not in args:
        argv += ["--out", str(tmp_path / "p.onnx")]
    elif None in args:
        argv.remove("--out")
    before = _snapshot(runs)
    result = CliRunner().invoke(app, ["export", *argv])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output and result.stdout == ""
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert message.format(d=runs) in lines[0], lines[0]
    assert _snapshot(runs) == before and list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_folder_without_write_permission_is_one_line(runs, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    result = CliRunner().invoke(
        app, ["export", str(runs / "gaussian"), "--seed", "3", "--out", f"{locked}/p.onnx"]
    )
    assert result.exit_code == 2 and "is not writable" in result.stderr
    assert list(locked.iterdir()) == []


def test_a_write_that_fails_is_one_line_and_leaves_nothing(runs, tmp_path, monkeypatch):
    """A folder that passes the checks but refuses the file (a full disk, a read-only mount)."""

    def refuse(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("conseq.run.rundir.os.replace", refuse)
    result = CliRunner().invoke(
        app, ["export", str(runs / "gaussian"), "--seed", "3", "--out", str(tmp_path / "p.onnx")]
    )
    assert result.exit_code == 2, result.output
    assert result.stderr.strip() == f"error: cannot write '{tmp_path / 'p.onnx'}': No space left on device"
    assert list(tmp_path.iterdir()) == []


def test_a_missing_extra_is_one_line(runs, tmp_path):
    """Without onnxscript (the export extra not installed): what to install, exit 2."""
    script = (
        "import sys\nclass Blocked:\n    def find_spec(self, name, path=None, target=None):\n"
        "        if name.partition('.')[0] == 'onnxscript':\n            raise ImportError(name)\n"
        "sys.meta_path.insert(0, Blocked())\nfrom conseq.cli import main\nmain()\n"
    )
    out = tmp_path / "p.onnx"
    argv = [sys.executable, "-c", script, "export", str(runs / "gaussian"), "--seed", "3", "--out", str(out)]
    env = _clean_env() | {"PYTHONPATH": str(REPO / "src")}
    done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=120, check=False)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == (
        "error: exporting to ONNX needs the export extra (onnxscript missing here): "
        'pip install -e ".[export]" in the conseq checkout'
    )
    assert list(tmp_path.iterdir()) == []
