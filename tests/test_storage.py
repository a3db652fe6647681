"""Storage locations (paths and URIs): atomic copies, bad locations refused before training, a
study kept in storage while its jobs train in scratch, resumed from storage, and reported from it."""

import io
import json
import shutil
import threading

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from conseq.analysis.report import build_study_report
from conseq.approx import load_approximator
from conseq.cli import app
from conseq.run.rundir import json_bytes
from conseq.run.runstore import RunPusher
from conseq.run.storage import Storage, StorageError, join, open_storage
from conseq.run.study import (
    Placement,
    _fitted_files,
    expand_grid,
    fit_approximators,
    parse_preset,
    run_job,
    run_study,
)
from conseq.run.train import train

TINY = {
    "name": "tiny",
    "seeds": "0-1",
    "tasks": ["reach"],
    "variants": ["sac", "def1_learned"],
    "episodes": {"reach": 3},
    "approx": {"samples": 400, "test_samples": 100},
    "train": {
        "eval_episodes": 1,
        "eval_every": 2,
        "log_steps": False,
        "checkpoint_every": 40,
        "sac": {"hidden": [8], "warmup_steps": 60, "batch_size": 16},
    },
}


def _frames(root):
    return {name: pd.read_parquet(root / f"{name}.parquet") for name in ("episodes", "evals")}


def _same_runs(ours, theirs):
    for name, frame in _frames(theirs).items():
        pd.testing.assert_frame_equal(_frames(ours)[name], frame, check_exact=True, obj=name)


def test_writes_are_atomic_and_listings_skip_temporary_files(tmp_path):
    store = open_storage(f"file://{tmp_path}/s")
    assert store.local == tmp_path / "s" and not store.exists()
    store.write_bytes("a/b.json", b"{}")
    (tmp_path / "s" / "a" / ".c.json.1234.tmp").write_bytes(b"{")  # another writer's, midway
    (tmp_path / "s" / "a" / "owner.json").write_bytes(b"{}")
    store.write_bytes("a/b.json", b'{"x": 1}')
    assert store.files() == ["a/b.json"] and store.read_bytes("a/b.json") == b'{"x": 1}'
    assert store.child("a").location == f"file://{tmp_path}/s/a"
    assert sorted(p.name for p in (tmp_path / "s" / "a").iterdir()) == [
        ".c.json.1234.tmp",
        "b.json",
        "owner.json",
    ]


def test_locations_join_before_a_uris_options():
    assert join("s3://b/s?region=eu-west-1", "runs", "r") == "s3://b/s/runs/r?region=eu-west-1"
    assert join("gs://b/s/", "approx") == "gs://b/s/approx"
    assert join("/data/s", "runs") == "/data/s/runs"


@pytest.mark.parametrize(
    "location, message",
    [
        ("foo://bucket/study", "unknown storage scheme 'foo://' in 'foo://bucket/study'"),
        ("{tmp}/file.txt/study", "cannot write to storage '{tmp}/file.txt/study'"),
        ("hdfs://127.0.0.1:1/study", "cannot reach storage 'hdfs://127.0.0.1:1/study'"),
    ],
)
def test_bad_storage_is_one_line_before_anything_is_trained(tmp_path, location, message):
    (tmp_path / "file.txt").write_text("not a directory")
    location, message = location.format(tmp=tmp_path), message.format(tmp=tmp_path)
    with pytest.raises(StorageError, match=message.replace("(", r"\(")):
        open_storage(location).probe()
    preset = tmp_path / "tiny.toml"
    preset.write_text('seeds = "0"\ntasks = ["reach"]\n[episodes]\nreach = 1\n')
    result = CliRunner().invoke(app, ["study", "--preset", str(preset), "--out", location])
    assert result.exit_code == 2, result.output
    assert result.output.startswith(f"error: {message}") and len(result.output.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt", "tiny.toml"]


def test_a_study_in_storage_trains_in_scratch_and_equals_one_trained_in_place(tmp_path):
    """The jobs train in a scratch directory apart from the storage; a reader polling the storage
    meanwhile parses every file it finds; the runs equal those of a study trained in place."""
    preset = parse_preset({**TINY, "variants": ["def1_learned"]})
    run_study(preset, tmp_path / "here", workers=1, log=lambda _: None, progress_every_s=0)
    storage, scratch = tmp_path / "storage", tmp_path / "scratch"
    scratch.mkdir()
    seen, bad, stop = set(), [], threading.Event()

    def poll() -> None:
        store = open_storage(f"file://{storage}")
        while not stop.is_set():
            for name in store.files():
                try:
                    data = store.read_bytes(name)
                except FileNotFoundError:  # replaced between the listing and the read
                    continue
                try:
                    if name.endswith(".json"):
                        json.loads(data)
                    elif name.endswith(".parquet"):
                        pd.read_parquet(io.BytesIO(data))
                    elif name.endswith(".pt"):
                        torch.load(io.BytesIO(data), weights_only=True)
                except Exception as exc:
                    bad.append(f"{name}: {exc}")
                seen.add(name)

    reader = threading.Thread(target=poll, daemon=True)
    reader.start()
    logs = []
    try:
        run_study(
            preset,
            f"file://{storage}",
            workers=1,
            log=logs.append,
            progress_every_s=0,
            scratch=scratch,
        )
    finally:
        stop.set()
        reader.join()
    assert sorted(line.split()[0] for line in logs) == ["approx", "approx", "trained"]
    assert not bad, bad[:3]
    assert {
        "runs/reach__def1_learned/checkpoint.pt",
        "runs/reach__def1_learned/episodes.parquet",
        "approx/learned/model.pt",
        "study.json",
    } <= seen
    assert list(scratch.iterdir()) == []  # each job's scratch is removed when it ends
    learned = expand_grid(preset, f"file://{storage}")[0].config.selection.approx_path
    assert learned == f"file://{storage}/approx/learned/model.pt"  # what the workers load
    _same_runs(storage / "runs" / "reach__def1_learned", tmp_path / "here" / "runs" / "reach__def1_learned")
    assert build_study_report(f"file://{storage}", reps=10, fresh_episodes=0) == str(
        storage / "report" / "report.md"
    )


def test_the_report_of_a_study_in_remote_storage_is_built_from_a_copy_and_written_back(tmp_path, monkeypatch):
    preset = parse_preset({**TINY, "variants": ["sac"]})
    run_study(preset, tmp_path / "s", workers=1, log=lambda _: None, progress_every_s=0)
    monkeypatch.setattr(Storage, "local", property(lambda self: None))  # as if on an object store
    location = f"file://{tmp_path}/s"
    assert build_study_report(location, reps=10, fresh_episodes=0) == f"{location}/report/report.md"
    text = (tmp_path / "s" / "report" / "report.md").read_text()
    assert "reach" in text and any((tmp_path / "s" / "report" / "figures").iterdir())
    assert f"Study directory: `{location}`" in text  # named as given, not as the copy read


def test_a_job_cut_off_resumes_from_its_checkpoint_in_storage(tmp_path):
    preset = parse_preset({**TINY, "variants": ["sac"]})
    run_study(preset, tmp_path / "here", workers=1, log=lambda _: None, progress_every_s=0)
    storage = f"file://{tmp_path}/storage"
    job = expand_grid(preset, storage)[0]
    listing = {"preset": preset.raw, "runs": [job.listing()]}
    open_storage(storage).write_bytes("study.json", json_bytes(listing))  # as the driver wrote it
    run = open_storage(storage).child("runs", job.name)

    class Killed(Exception):
        pass

    def kill(trainer, _elapsed):
        if trainer.step_count == 100:
            raise Killed

    # the first attempt of the job, on some worker, pushed its checkpoint at step 80 and died
    with pytest.raises(Killed):
        train(job.config, tmp_path / "scratch-1" / "run", progress=kill, on_save=RunPusher(run))
    assert json.loads(run.read_bytes("status.json"))["state"] == "running"
    assert torch.load(io.BytesIO(run.read_bytes("checkpoint.pt")), weights_only=True)["step_count"] == 80
    logs = []
    (tmp_path / "scratch-2").mkdir()  # the retry, on another worker: pulls the run from storage
    run_study(
        preset,
        storage,
        workers=1,
        log=logs.append,
        progress_every_s=0,
        scratch=tmp_path / "scratch-2",
    )
    assert [line.split()[0] for line in logs] == ["resumed"]
    _same_runs(tmp_path / "storage" / "runs" / job.name, tmp_path / "here" / "runs" / job.name)


def test_a_worker_that_cannot_see_the_storage_returns_the_finished_run(tmp_path):
    preset = parse_preset({**TINY, "variants": ["sac"]})
    job = expand_grid(preset, tmp_path / "driver")[0]
    # the driver's study.json is on its own disk: this worker's view of the path lacks it
    placement = Placement(str(tmp_path / "driver"), str(tmp_path), study_digest="0" * 64)
    outcome, files = run_job(job.config.to_dict(), str(tmp_path / "driver" / "runs" / job.name), placement)
    assert outcome == "trained" and not (tmp_path / "driver").exists()
    assert "checkpoint.pt" not in files and list(files)[-1] == "status.json"
    assert json.loads(files["status.json"])["state"] == "finished"
    assert len(pd.read_parquet(io.BytesIO(files["episodes.parquet"]))) == 2 * 3


def test_a_worker_that_shares_nothing_gets_the_fitted_approximator_from_the_driver(tmp_path):
    """The driver fits the approximator on its own disk and sends its bytes with the job (through
    Ray's object store on a cluster); the worker, which cannot see that disk, trains the same run
    as one trained in place beside the approximator, and the run's config names its location."""
    preset = parse_preset({**TINY, "variants": ["def1_learned"]})
    run_study(preset, tmp_path / "here", workers=1, log=lambda _: None, progress_every_s=0)
    driver = open_storage(tmp_path / "driver")
    fit_approximators(preset, driver, log=lambda _: None)
    approximators = _fitted_files(preset, driver)
    assert list(approximators) == [str(tmp_path / "driver" / "approx" / "learned" / "model.pt")]
    job = expand_grid(preset, tmp_path / "driver")[0]
    shutil.rmtree(tmp_path / "driver")  # the worker's view of the driver's path: nothing there
    placement = Placement(str(tmp_path / "driver"), str(tmp_path), study_digest="0" * 64)
    location = str(tmp_path / "driver" / "runs" / job.name)
    outcome, files = run_job(job.config.to_dict(), location, placement, approximators)
    assert outcome == "trained" and not (tmp_path / "driver").exists()
    here = tmp_path / "here" / "runs" / job.name
    for name in ("episodes", "evals"):
        pd.testing.assert_frame_equal(
            pd.read_parquet(io.BytesIO(files[f"{name}.parquet"])),
            pd.read_parquet(here / f"{name}.parquet"),
            check_exact=True,
            obj=name,
        )
    config = json.loads(files["config.json"])
    assert config["selection"]["approx_path"] == str(tmp_path / "driver" / "approx" / "learned" / "model.pt")
    with pytest.raises(ValueError, match="no such model file"):  # nothing is left provided
        load_approximator(config["selection"]["approx_path"])
