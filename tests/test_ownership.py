"""One writer per run: a directory being written is refused to a second writer (exit 2, one line
naming the owner, nothing changed); a lock left by a killed process is taken over; another host's
lock is refused naming the host; the lock goes with its writer however it ends."""

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conseq.cli import app
from conseq.run import ownership
from conseq.run.config import load_config
from conseq.run.storage import Storage, open_storage
from conseq.run.study import run_job
from conseq.run.train import resume, train

#: A run of a few seconds: 12 episodes of at most 50 steps, gradient steps from step 50 on, a
#: checkpoint every 100 steps.
TINY = [
    "episodes=12",
    "sac.hidden=[8]",
    "sac.batch_size=16",
    "sac.warmup_steps=50",
    "checkpoint_every=100",
    "eval_episodes=0",
    "tensorboard=false",
]
#: No gradient steps at all: a second or so.
QUICK = ["episodes=2", "sac.warmup_steps=1000", "eval_episodes=0", "tensorboard=false"]


def _sets(items):
    return [a for item in items for a in ("--set", item)]


def _files(root: Path) -> dict[str, tuple[bytes, int]]:
    return {
        str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in root.rglob("*")
        if p.is_file()
    }


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _plant(directory: Path, **changes) -> ownership.Owner:
    """Write a lock into ``directory``: this process's record with ``changes``."""
    record = dataclasses.replace(ownership.Owner.this_process("conseq train"), **changes)
    directory.mkdir(parents=True, exist_ok=True)
    ownership.lock_path(directory).write_bytes(record.to_json())
    return record


def _one_error_line(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def test_a_live_writer_is_refused_and_a_killed_ones_lock_is_taken_over(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "conseq", "train", "--out", str(run), "--threads", "1", *_sets(TINY)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while not (run / "checkpoint.pt").exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before its first checkpoint"
        proc.send_signal(signal.SIGSTOP)  # alive, but writing nothing while we look
        owner = json.loads((run / "owner.json").read_text())
        assert owner["pid"] == proc.pid and owner["host"] == socket.gethostname()
        assert owner["command"] == "conseq train" and owner["since"]
        before = _files(run)
        for argv in (
            ["train", "--resume", str(run)],
            ["train", "--out", str(run), *_sets(TINY)],
            ["train", "--out", str(run), *_sets(TINY), "--force"],
        ):
            line = _one_error_line(CliRunner().invoke(app, argv))
            assert f"is being written by pid {proc.pid} on host {socket.gethostname()!r}" in line, line
            assert f"since {owner['since']}" in line
            assert _files(run) == before, argv
        proc.send_signal(signal.SIGKILL)  # no clean-up runs: the lock stays, stale
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert json.loads((run / "owner.json").read_text())["pid"] == proc.pid
    # plain train still says what the directory holds (a running run), and writes nothing
    line = _one_error_line(CliRunner().invoke(app, ["train", "--out", str(run), *_sets(TINY)]))
    assert "already holds a running run" in line and _files(run) == before
    result = CliRunner().invoke(app, ["train", "--resume", str(run)])
    assert result.exit_code == 0, result.output
    assert f"taking over {str(run)!r}: its owner, pid {proc.pid} on host" in result.stderr
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    assert sorted(p.name for p in run.iterdir() if "owner" in p.name) == []  # released, no leftovers


@pytest.fixture
def default_sigterm():
    """SIGTERM's handler as a fresh ``conseq`` process has it (a Ray driver started earlier in
    this test process installs its own), restored afterwards."""
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    signal.signal(signal.SIGTERM, previous)


def test_the_lock_is_held_while_writing_and_released_however_the_writer_ends(tmp_path, default_sigterm):
    run = tmp_path / "run"
    seen = []

    def look(trainer, _elapsed):
        if not seen:
            seen.append(ownership.owner(run))

    train(load_config(assignments=QUICK), run, progress=look)
    assert seen[0].pid == os.getpid() and seen[0].command == "conseq train"
    assert ownership.owner(run) is None

    def stop(exc):
        def progress(trainer, _elapsed):
            if trainer.step_count == 5:
                raise exc

        return progress

    for exc in (RuntimeError("boom"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            train(load_config(assignments=QUICK), run, force=True, progress=stop(exc))
        assert ownership.owner(run) is None
        with pytest.raises(type(exc)):
            resume(run, progress=stop(exc))
        assert ownership.owner(run) is None
    # SIGTERM becomes SystemExit while the lock is held (so that it is released), then the
    # handler is what it was
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL

    def terminate(trainer, _elapsed):
        if trainer.step_count == 5:
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(SystemExit) as info:
        resume(run, progress=terminate)
    assert info.value.code == 128 + signal.SIGTERM
    assert ownership.owner(run) is None and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    assert not [p.name for p in run.iterdir() if "owner" in p.name]


def test_stale_locks_are_taken_over_saying_so(tmp_path):
    logs = []
    for name, changes in {
        "dead pid": {"pid": _dead_pid()},
        "pid reused by a later process": {"process_start": 1},
        "host rebooted since": {"boot_id": "another-boot"},
    }.items():
        stale = _plant(tmp_path / "d", **changes)
        ownership.check(tmp_path / "d")  # stale: no refusal
        with ownership.own(tmp_path / "d", "test", log=logs.append) as me:
            assert ownership.owner(tmp_path / "d") == me and me.pid == os.getpid()
        assert ownership.owner(tmp_path / "d") is None, name
        assert logs[-1].startswith(f"conseq: taking over {str(tmp_path / 'd')!r}: its owner, pid {stale.pid}")
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == []
    # this very process, as recorded: alive
    _plant(tmp_path / "d")
    with pytest.raises(ownership.Owned, match=f"pid {os.getpid()} on host"):
        ownership.check(tmp_path / "d")


def test_another_hosts_lock_and_an_unreadable_one_are_refused_naming_them(tmp_path):
    run = tmp_path / "run"
    train(load_config(assignments=QUICK), run)
    (run / "status.json").write_text(json.dumps({"state": "running"}))  # as if killed
    _plant(run, host="elsewhere.example", pid=12345)
    before = _files(run)
    for argv in (
        ["train", "--resume", str(run)],
        ["train", "--out", str(run), *_sets(QUICK), "--force"],
    ):
        line = _one_error_line(CliRunner().invoke(app, argv))
        assert "is being written by pid 12345 on host 'elsewhere.example'" in line, line
        assert "which this host cannot check; if no process there writes it any more, remove" in line
        assert line.endswith(repr(str(run / "owner.json")))
        assert _files(run) == before
    # a container sharing this host's name numbers its processes apart: not checkable either
    _plant(run, pid=_dead_pid(), pid_namespace="pid:[1]")
    with pytest.raises(ownership.Owned, match=r"another pid namespace: a container\?\) cannot check"):
        ownership.check(run)
    (run / "owner.json").write_text("")
    line = _one_error_line(CliRunner().invoke(app, ["train", "--resume", str(run)]))
    assert f"{str(run / 'owner.json')!r} is not a readable lock" in line and "remove it" in line
    # removing the file is the override
    (run / "owner.json").unlink()
    assert CliRunner().invoke(app, ["train", "--resume", str(run)]).exit_code == 0


def test_a_study_being_written_refuses_a_second_study(tmp_path):
    preset = tmp_path / "p.toml"
    preset.write_text(
        'name = "t"\nseeds = "0"\ntasks = ["reach"]\nvariants = ["sac"]\n[episodes]\nreach = 2\n'
        "[train]\neval_episodes = 0\ntensorboard = false\n[train.sac]\nwarmup_steps = 1000\n"
    )
    study = tmp_path / "s"
    with ownership.own(study, "conseq study") as me:
        (study / "study.json").write_text("{}")  # what the owner wrote so far
        before = _files(study)
        result = CliRunner().invoke(app, ["study", "--preset", str(preset), "--out", str(study)])
        line = _one_error_line(result)
        assert f"{str(study)!r} is being written by pid {me.pid} on host {me.host!r} (conseq study" in line
        assert _files(study) == before
    assert ownership.owner(study) is None


@pytest.fixture
def object_store(tmp_path, monkeypatch):
    """A study location that is not a local directory: a ``file://`` URI seen as an object store
    (no local path, so no exclusive create), with a short settle pause."""
    monkeypatch.setattr(Storage, "local", property(lambda self: None))
    monkeypatch.setattr(ownership, "STORED_SETTLE_S", 0.05)
    return open_storage(f"file://{tmp_path}/s")


def test_a_study_in_an_object_store_has_one_writer(tmp_path, object_store):
    preset = tmp_path / "p.toml"
    preset.write_text(
        'name = "t"\nseeds = "0"\ntasks = ["reach"]\nvariants = ["sac"]\n[episodes]\nreach = 2\n'
        "[train]\neval_episodes = 0\ntensorboard = false\n[train.sac]\nwarmup_steps = 1000\n"
    )
    study = tmp_path / "s"
    with ownership.own_stored(object_store, "conseq study") as me:
        object_store.write_bytes("study.json", b"{}")  # what the owner wrote so far
        before = _files(study)
        result = CliRunner().invoke(app, ["study", "--preset", str(preset), "--out", object_store.location])
        line = _one_error_line(result)
        assert f"{object_store.location!r} is being written by pid {me.pid} on host {me.host!r}" in line
        assert _files(study) == before
        with pytest.raises(ownership.Owned, match="is being written by"):
            ownership.check_stored(object_store)
    assert not (study / "owner.json").exists()
    object_store.delete("study.json")
    # a driver killed mid-study left its lock: the next study takes it over, saying so
    _plant(study, pid=_dead_pid())
    result = CliRunner().invoke(app, ["study", "--preset", str(preset), "--out", object_store.location])
    assert result.exit_code == 0, result.output
    assert "taking over" in result.stderr and "is gone" in result.stderr
    assert not (study / "owner.json").exists()
    assert json.loads((study / "runs" / "reach__sac" / "status.json").read_text())["state"] == "finished"


def test_of_two_writers_starting_together_in_an_object_store_the_overwritten_one_gives_way(
    object_store, monkeypatch
):
    other = dataclasses.replace(ownership.Owner.this_process("conseq study"), pid=os.getppid())
    sleep = time.sleep

    def the_other_writes_meanwhile(seconds):
        object_store.write_bytes("owner.json", other.to_json())
        sleep(seconds)

    monkeypatch.setattr(ownership.time, "sleep", the_other_writes_meanwhile)
    with pytest.raises(ownership.Owned, match=rf"was taken by pid {other.pid} on host"):
        with ownership.own_stored(object_store, "conseq study"):
            pytest.fail("both went on")
    assert ownership._read_stored(object_store) == other  # the winner's lock stays


def test_a_study_worker_leaves_a_live_run_alone_and_takes_over_a_stale_one(tmp_path):
    """A study driver killed and restarted: its workers' runs may be still written (by workers
    outliving it) or stale (killed with it)."""
    config = load_config(assignments=QUICK)
    run = tmp_path / "runs" / "reach__sac"

    def interrupt(trainer, _elapsed):
        if trainer.step_count == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(config, run, progress=interrupt)
    with ownership.own(run, "conseq train"):
        before = _files(run)
        outcome = run_job(config.to_dict(), str(run))
        assert outcome.startswith(f"busy: {str(run)!r} is being written by pid {os.getpid()}")
        assert _files(run) == before
    _plant(run, pid=_dead_pid())
    assert run_job(config.to_dict(), str(run)) == "resumed"
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    assert ownership.owner(run) is None


def test_sigterm_stops_a_study_and_its_workers_releasing_every_lock(tmp_path):
    preset = tmp_path / "p.toml"
    preset.write_text(
        'name = "t"\nseeds = "0"\ntasks = ["reach"]\nvariants = ["sac", "sac_terminal"]\n'
        "[episodes]\nreach = 200\n[train]\neval_episodes = 0\ntensorboard = false\n"
        "[train.sac]\nhidden = [8]\nbatch_size = 16\nwarmup_steps = 50\n"
    )
    study = tmp_path / "s"
    cmd = [sys.executable, "-m", "conseq", "study", "--preset", str(preset), "--out", str(study)]
    proc = subprocess.Popen([*cmd, "--workers", "1", "--progress-every", "0"], stdout=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while not list(study.glob("runs/*/owner.json")) and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        (lock,) = study.glob("runs/*/owner.json")
        worker = json.loads(lock.read_text())["pid"]
        assert ownership.owner(study).pid == proc.pid and worker != proc.pid
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not [p for p in study.rglob("*") if "owner" in p.name]
    assert [p.name for p in study.glob("runs/*")] == [lock.parent.name]  # no next job was started
    assert _ends(worker, within_s=10), "the worker outlived its study"


def _ends(pid: int, within_s: float) -> bool:
    deadline = time.time() + within_s
    while time.time() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False
