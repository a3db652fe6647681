"""A study on a real two-node Ray cluster on this machine (``ray start``, one CPU per node), with
its storage (a ``file://`` URI standing for a shared file system) apart from each node's scratch
directory: a driver killed mid-study, a Ray worker killed mid-job and a node that disappears all
end in runs identical, episode for episode, to an uninterrupted study's."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import pytest

from conseq.run.study import parse_preset, run_study

#: One xdist worker runs every test that starts Ray: the cluster's ``ray stop --force`` ends them all.
pytestmark = [pytest.mark.long, pytest.mark.xdist_group("ray")]
ray = pytest.importorskip("ray")

#: Two jobs (one per node), each long enough to be caught between its first checkpoint and its end.
TINY = {
    "name": "tiny",
    "seeds": "0-1",
    "tasks": ["reach"],
    "variants": ["sac", "def1_fk"],
    "episodes": {"reach": 10},
    "train": {
        "eval_episodes": 1,
        "eval_every": 5,
        "log_steps": False,
        "tensorboard": False,
        "checkpoint_every": 50,
        "sac": {"hidden": [8], "warmup_steps": 60, "batch_size": 16},
    },
}
RUNS = ("reach__sac", "reach__def1_fk")
RAY = str(Path(sys.executable).parent / "ray")
DRIVER = """
import json, sys
from conseq.run.study import parse_preset, run_study
run_study(parse_preset(json.loads(sys.argv[3])), sys.argv[1], executor="ray", address=sys.argv[2],
          log=lambda s: print(s, flush=True), progress_every_s=0)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    """A head node and a second node, each with its own TMPDIR (the jobs' scratch); yields
    (address, {node: TMPDIR}). Every Ray process of the two is stopped at the end."""
    root = Path(tempfile.mkdtemp(prefix="rc", dir="/tmp"))  # short: Ray's socket paths have a limit
    port = _free_port()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RAY_health_check_period_ms": "1000"}
    common = ["--num-cpus=1", "--object-store-memory=80000000", "--disable-usage-stats"]
    nodes = {"head": root / "head", "second": root / "second"}
    for scratch in nodes.values():
        scratch.mkdir()
    try:
        subprocess.run(
            [RAY, "start", "--head", f"--port={port}", "--include-dashboard=false", f"--temp-dir={root}/ray"]
            + common,
            env={**env, "TMPDIR": str(nodes["head"])},
            check=True,
            capture_output=True,
        )
        subprocess.run(
            [RAY, "start", f"--address=127.0.0.1:{port}", *common],
            env={**env, "TMPDIR": str(nodes["second"])},
            check=True,
            capture_output=True,
        )
        yield f"127.0.0.1:{port}", nodes
    finally:
        subprocess.run([RAY, "stop", "--force"], capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The study trained in place by the local executor, without faults."""
    out = tmp_path_factory.mktemp("uninterrupted")
    run_study(parse_preset(TINY), out, workers=1, log=lambda _: None, progress_every_s=0)
    return out


def _processes(tmpdir: Path | None = None, title: str = "") -> list[int]:
    """Pids of processes whose command line starts with ``title`` (and, if given, whose TMPDIR is
    ``tmpdir``: the node that started them)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            environ = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if cmdline.startswith(title) and (tmpdir is None or f"TMPDIR={tmpdir}".encode() in environ):
            pids.append(int(proc.name))
    return pids


def _driver(storage: str, address: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", DRIVER, storage, address, json.dumps(TINY)],
        cwd=Path(__file__).parent.parent,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


def _mid_job(
    storage: Path, driver: subprocess.Popen, node: Path | None = None, timeout_s: float = 300.0
) -> None:
    """Wait until the runs have a checkpoint in storage and are not finished: the run that trains on
    ``node`` (the one whose scratch is under that node's TMPDIR), or else every run that has not
    finished, at least one (the driver's output in the failure if it ended first). Ray may start
    one node's worker well after the other's, so the other job may be done by then."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if driver.poll() is not None:
            out, err = driver.communicate()
            ended = f"the driver ended (exit {driver.returncode}) first"
            raise AssertionError(f"{ended}: {out[-1000:]} {err[-2000:]}")
        runs = RUNS if node is None else _runs_on(node)
        status = [storage / "runs" / r / "status.json" for r in runs]
        checkpointed = runs and all(
            (storage / "runs" / r / "checkpoint.pt").exists() and s.exists() for r, s in zip(runs, status)
        )  # a checkpoint is uploaded before its status
        if checkpointed:
            finished = ['"finished"' in _read_if_there(s) for s in status]
            if node is not None and any(finished):
                raise AssertionError(f"the job on {node.name} finished before it could be caught")
            if not all(finished):
                return
        time.sleep(0.05)
    raise AssertionError("the jobs never checkpointed")


def _read_if_there(path: Path) -> str:
    """The file's text, or "" where it was replaced between the check and the read."""
    try:
        return path.read_text()
    except FileNotFoundError:
        return ""


def _runs_on(node: Path) -> tuple[str, ...]:
    """The runs whose jobs train in ``node``'s scratch now (``conseq-<run>-*`` directories)."""
    return tuple(r for r in RUNS if any(node.glob(f"conseq-{r}-*")))


def _finish(driver: subprocess.Popen) -> list[str]:
    out, err = driver.communicate(timeout=600)  # generous: Ray starts slowly on a loaded machine
    assert driver.returncode == 0, err[-2000:]
    words = [line.split()[0] for line in out.splitlines() if line.strip()]
    return [w for w in words if w in ("trained", "resumed", "skipped")]  # not Ray's own messages


def _same_as(storage: Path, uninterrupted: Path, nodes: dict) -> None:
    for run in RUNS:
        for name in ("episodes", "evals"):
            pd.testing.assert_frame_equal(
                pd.read_parquet(storage / "runs" / run / f"{name}.parquet"),
                pd.read_parquet(uninterrupted / "runs" / run / f"{name}.parquet"),
                check_exact=True,
                obj=f"{run}/{name}",
            )
    for scratch in nodes.values():  # the jobs trained in their node's scratch, not in storage
        assert not any(storage in p.parents for p in scratch.rglob("*"))


def test_a_driver_killed_mid_study_continues_when_the_study_runs_again(cluster, uninterrupted, tmp_path):
    address, nodes = cluster
    storage = tmp_path / "storage"
    driver = _driver(f"file://{storage}", address)
    _mid_job(storage, driver)
    driver.kill()
    driver.wait()
    deadline = time.monotonic() + 60
    while _processes(title="ray::_call") and time.monotonic() < deadline:  # Ray ends the job's tasks
        time.sleep(0.1)
    outcomes = _finish(_driver(f"file://{storage}", address))
    assert "resumed" in outcomes and "trained" not in outcomes, outcomes
    _same_as(storage, uninterrupted, nodes)


def test_a_worker_killed_mid_job_is_retried_and_resumes_from_storage(cluster, uninterrupted, tmp_path):
    address, nodes = cluster
    storage = tmp_path / "storage"
    driver = _driver(f"file://{storage}", address)
    _mid_job(storage, driver, nodes["second"])
    workers = _processes(nodes["second"], "ray::_call")
    assert len(workers) == 1, workers
    os.kill(workers[0], signal.SIGKILL)
    outcomes = _finish(driver)
    assert sorted(outcomes) == ["resumed", "trained"], outcomes
    _same_as(storage, uninterrupted, nodes)


def test_a_node_that_disappears_mid_job_is_like_a_killed_worker(cluster, uninterrupted, tmp_path):
    address, nodes = cluster
    storage = tmp_path / "storage"
    driver = _driver(f"file://{storage}", address)
    _mid_job(storage, driver, nodes["second"])
    second = _processes(nodes["second"])  # its raylet, object store, agents and workers
    assert any(p in second for p in _processes(title="ray::_call")), "a job runs on the second node"
    for pid in second:
        os.kill(pid, signal.SIGKILL)
    outcomes = _finish(driver)
    assert sorted(outcomes) == ["resumed", "trained"], outcomes
    _same_as(storage, uninterrupted, nodes)
