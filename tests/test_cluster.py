"""A study on a real two-node Ray cluster on this machine (``ray start``, one CPU per node), with
its storage (a ``file://`` URI standing for a shared file system) apart from each node's scratch
directory: a driver killed mid-study, a Ray worker killed mid-job and a node that disappears all
end in runs identical, episode for episode, to an uninterrupted study's."""

import json
import os
import secrets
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


#: How long the cluster may take to come up [s]: a busy 2-core machine can take minutes.
STARTUP_S = 300.0
NODES_ALIVE = """
import sys, ray
ray.init(address=sys.argv[1], logging_level="ERROR", log_to_driver=False)
print(sum(bool(node["Alive"]) for node in ray.nodes()))
"""


def _alive_nodes(address: str, timeout_s: float) -> tuple[int, str]:
    """How many nodes the cluster's GCS counts alive (0 where it cannot tell yet), and what the
    query printed."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", NODES_ALIVE, address],
            capture_output=True,
            text=True,
            timeout=max(timeout_s, 1.0),
            env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
        )
    except subprocess.TimeoutExpired:
        return 0, f"the query took over {timeout_s:.0f} s"
    lines = done.stdout.strip().splitlines()
    count = int(lines[-1]) if done.returncode == 0 and lines and lines[-1].isdigit() else 0
    return count, (done.stdout + done.stderr)[-1500:]


def _ray_logs(temp_dir: Path) -> str:
    """The tail of the Ray processes' error logs under ``temp_dir``: Ray's own reason."""
    tails = []
    for log in sorted(temp_dir.glob("session_latest/logs/*.err")) + sorted(
        temp_dir.glob("session_latest/logs/raylet*.out")
    ):
        text = log.read_text(errors="replace").strip()
        if text:
            tails.append(f"--- {log.name}: {text[-800:]}")
    return "\n".join(tails[-6:])


def _start_node(
    args: list[str], env: dict, address: str, nodes: int, deadline: float, temp_dir: Path
) -> None:
    """``ray start`` with ``args``, then wait until the GCS counts ``nodes`` nodes alive, up to
    ``deadline`` (time.monotonic()). ``ray start`` gives up on a node that has not registered
    within its own 30 s, which a loaded machine can exceed while the node still comes up: the
    cluster's own count decides. The failure says why, with Ray's output and logs."""
    try:
        started = subprocess.run(
            [RAY, "start", *args],
            env=env,
            capture_output=True,
            text=True,
            timeout=max(deadline - time.monotonic(), 1.0),
        )
        said = (started.stdout + started.stderr)[-1500:]
    except subprocess.TimeoutExpired:
        said = "ray start did not return in time"
    last = ""
    while time.monotonic() < deadline:
        alive, last = _alive_nodes(address, deadline - time.monotonic())
        if alive >= nodes:
            return
        time.sleep(1.0)
    raise AssertionError(
        f"the Ray cluster did not reach {nodes} live nodes within {STARTUP_S:.0f} s\n"
        f"ray start {' '.join(args)}:\n{said}\nlast count:\n{last}\n{_ray_logs(temp_dir)}"
    )


@pytest.fixture(scope="module")
def cluster():
    """A head node and a second node, each with its own TMPDIR (the jobs' scratch); yields
    (address, {node: TMPDIR}) once both are alive. Every Ray process of the two is stopped at the
    end."""
    root = Path(tempfile.mkdtemp(prefix="rc", dir="/tmp"))  # short: Ray's socket paths have a limit
    port = _free_port()
    address = f"127.0.0.1:{port}"
    # Health checks every second find the node that disappears quickly; 10 missed checks in a row
    # (not Ray's 5) before a node counts as dead keep a busy machine's slow replies from it.
    # Ray 2.61 and newer refuse to start a cluster without an authentication token; every node and
    # client gets the same one (the drivers and queries copy os.environ: docs/scale_out.md).
    auth = pytest.MonkeyPatch()
    auth.setenv("RAY_AUTH_MODE", "token")
    auth.setenv("RAY_AUTH_TOKEN", secrets.token_hex(32))
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "RAY_health_check_period_ms": "1000",
        "RAY_health_check_failure_threshold": "10",
    }
    common = ["--num-cpus=1", "--object-store-memory=80000000", "--disable-usage-stats"]
    nodes = {"head": root / "head", "second": root / "second"}
    for scratch in nodes.values():
        scratch.mkdir()
    deadline = time.monotonic() + STARTUP_S
    try:
        head = ["--head", f"--port={port}", "--include-dashboard=false", f"--temp-dir={root}/ray", *common]
        _start_node(head, {**env, "TMPDIR": str(nodes["head"])}, address, 1, deadline, root / "ray")
        second = [f"--address={address}", *common]
        _start_node(second, {**env, "TMPDIR": str(nodes["second"])}, address, 2, deadline, root / "ray")
        yield address, nodes
    finally:
        subprocess.run([RAY, "stop", "--force"], capture_output=True, env=env)
        shutil.rmtree(root, ignore_errors=True)
        auth.undo()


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
