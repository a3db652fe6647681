"""Studies: a grid of population runs (tasks x variants, one population of seeds each), run on
an executor, resumable, ending in a report.

A study directory holds ``study.json`` (the preset it runs), ``approx/<model>/`` (fitted state
approximators with their loss curves and test errors) and ``runs/<task>__<variant>/`` (one run
directory each, see :mod:`conseq.run.rundir`). A task the preset splits over several populations
(``[populations]``) has one run directory per group of seeds, ``runs/<task>__<variant>__seeds<a>-<b>/``;
the report reads them as one run.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from conseq.env.tasks import TASKS
from conseq.learn import checks as ranges
from conseq.run import ownership
from conseq.run import variants as V
from conseq.run.config import (
    MAX_SEED,
    ConfigError,
    TrainConfig,
    build,
    check_type,
    config_from_dict,
    merge_values,
    parse_seeds,
    read_config_file,
)
from conseq.run.rundir import RunDir, json_bytes, parse_status
from conseq.run.shipped import find_shipped
from conseq.run.storage import Storage, join, open_storage

#: Approximators a study with fitted-approximator variants fits besides theirs (``Variant.fit``):
#: ``mlp``, the thesis's network, for the report's Figs 4.3/4.4.
APPROX_MODELS = ("mlp",)


@dataclass(frozen=True)
class Job:
    """One population run of the grid."""

    name: str
    task: str
    variant: str
    config: TrainConfig

    def listing(self) -> dict[str, Any]:
        """Its entry in ``study.json``'s ``runs``."""
        return {
            "name": self.name,
            "task": self.task,
            "variant": self.variant,
            "seeds": list(self.config.seeds),
        }


@dataclass(frozen=True)
class ApproxSettings:
    """A preset's ``[approx]`` table: how the study fits the approximators its variants need."""

    #: Random-policy transitions the models are fitted on.
    samples: int = field(default=20000, metadata=ranges.within(1, MAX_SEED))
    #: Held-out transitions they are evaluated on.
    test_samples: int = field(default=10000, metadata=ranges.within(1, MAX_SEED))
    seed: int = field(default=0, metadata=ranges.within(0, MAX_SEED))


@dataclass
class Preset:
    """A validated study preset (see ``presets/*.toml``): its keys are these fields, typed and
    checked by the same machinery as a training config (:func:`conseq.run.config.build`)."""

    name: str = "custom"
    seeds: tuple[int, ...] = field(default=(0,), metadata={"parse": parse_seeds})
    tasks: list[str] = field(default_factory=lambda: list(TASKS))
    variants: list[str] = field(default_factory=lambda: ["sac"])
    #: Task -> training episodes per agent; every task of the study needs one.
    episodes: dict[str, int] = field(default_factory=dict)
    #: A shipped config name (``strong``) or config file every run starts from, resolved per task.
    config: str | None = None
    #: Training-config keys over the config, for every run (checked when the grid is built).
    train: dict[str, Any] = field(default_factory=dict)
    approx: ApproxSettings = field(default_factory=ApproxSettings)
    #: Task -> how many population runs its seeds are split over (default 1: one population of all
    #: of them). One population is one process on one core; splitting a long task lets the local
    #: executor's workers share it (the strong study's velocity runs as 3 + 2 seeds on 2 cores).
    populations: dict[str, int] = field(default_factory=dict)
    #: The preset as written (``study.json`` keeps it; a study continues only the same preset).
    raw: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def validate(self) -> Preset:
        """Raise ConfigError naming the first bad value; return self. (Types were checked when
        the preset was built; these are the names and ranges across its keys.)"""
        for task in [*self.tasks, *self.episodes]:
            if task not in TASKS:
                raise ConfigError(f"unknown task {task!r} in preset; valid tasks: {', '.join(TASKS)}")
        for variant in self.variants:
            try:
                V.get(variant)
            except V.UnknownVariant as exc:
                raise ConfigError(f"{exc} (in preset)") from None
        missing = [t for t in self.tasks if t not in self.episodes]
        if missing:
            raise ConfigError(f"[episodes] needs a count for task {missing[0]!r}")
        for task, count in self.populations.items():
            if task not in self.tasks:
                raise ConfigError(f"[populations] names task {task!r}, which the preset does not run")
            if not 1 <= count <= len(self.seeds):
                raise ConfigError(
                    f"populations.{task} must be between 1 and the {len(self.seeds)} seeds, got {count}"
                )
        for message in ranges.problems(self):
            raise ConfigError(message)
        expand_grid(self, Path("."))  # builds every TrainConfig once: bad [train] keys fail here
        return self

    def needs_fit(self) -> bool:
        """Whether a variant of the study runs on a fitted state approximator."""
        return any(V.get(v).fit is not None for v in self.variants)

    def approx_models(self) -> tuple[str, ...]:
        """The approximators the study fits: :data:`APPROX_MODELS`, then those its variants need."""
        fits = [V.get(v).fit for v in self.variants if V.get(v).fit is not None]
        return tuple(dict.fromkeys([*APPROX_MODELS, *fits])) if fits else ()


def load_preset(name_or_path: str | Path) -> Preset:
    """A shipped preset by name (:func:`conseq.run.shipped.shipped_names`) or a user's TOML file."""
    path = find_shipped(name_or_path, "preset")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"preset file {str(path)!r} cannot be read ({type(exc).__name__})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"preset {str(name_or_path)!r} does not parse: {exc}") from None
    return parse_preset(raw)


def upgrade_preset(raw: dict[str, Any]) -> dict[str, Any]:
    """``raw`` with an older preset's ``reach_variants`` (variants run on reach only) moved into
    ``variants``: those variants now declare their tasks themselves (``Variant.tasks``)."""
    if "reach_variants" not in raw:
        return raw
    out = {k: v for k, v in raw.items() if k != "reach_variants"}
    extra = raw["reach_variants"]
    check_type(extra, list[str], "reach_variants")
    for name in extra:
        try:
            variant = V.get(name)
        except V.UnknownVariant as exc:
            raise ConfigError(f"{exc} (in reach_variants)") from None
        if variant.tasks != ("reach",):
            raise ConfigError(
                f"reach_variants lists {name!r}, which does not run on reach only; "
                "list it under variants (each variant declares its tasks)"
            )
    out["variants"] = list(raw.get("variants", ["sac"])) + [
        v for v in extra if v not in raw.get("variants", [])
    ]
    return out


def parse_preset(raw: dict[str, Any]) -> Preset:
    """Validate a preset's contents; ConfigError names the first bad key or value."""
    preset = build(Preset, upgrade_preset(raw)).validate()
    preset.raw = raw
    return preset


def approx_model_path(study_dir: str | Path, model: str) -> str:
    """Where the study at ``study_dir`` (a path or a storage URI) keeps fitted approximator ``model``."""
    return join(study_dir, "approx", model, "model.pt")


def split_seeds(seeds: tuple[int, ...], groups: int) -> list[tuple[int, ...]]:
    """``seeds`` in ``groups`` consecutive groups whose sizes differ by at most one, the larger
    first: (0, 1, 2, 3, 4) in 2 -> (0, 1, 2), (3, 4)."""
    size, extra = divmod(len(seeds), groups)
    out, start = [], 0
    for g in range(groups):
        end = start + size + (g < extra)
        out.append(seeds[start:end])
        start = end
    return out


def expand_grid(preset: Preset, study_dir: str | Path) -> list[Job]:
    """The study's runs: every task with every variant that runs on it (``Variant.tasks``), in the
    preset's order; run ``<task>__<variant>``, or ``<task>__<variant>__seeds<a>-<b>`` per group of
    seeds where ``[populations]`` splits the task. A run's config is the preset's ``config`` (for
    its task), then ``[train]``, then the variant's overrides."""
    jobs = []
    for task in preset.tasks:
        for name in preset.variants:
            variant = V.get(name)
            if not variant.runs_on(task):
                continue
            path = approx_model_path(study_dir, variant.fit) if variant.fit else None
            base = read_config_file(preset.config, task) if preset.config else {}
            values = merge_values(
                merge_values(base, preset.train), variant.config_overrides(approx_path=path)
            )
            values.update(task=task, episodes=int(preset.episodes[task]))
            groups = split_seeds(preset.seeds, preset.populations.get(task, 1))
            for seeds in groups:
                suffix = f"__seeds{seeds[0]}-{seeds[-1]}" if len(groups) > 1 else ""
                config = config_from_dict({**values, "seeds": list(seeds)})
                jobs.append(Job(f"{task}__{name}{suffix}", task, name, config))
    return jobs


# ----- running ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Placement:
    """Where a job trains when it does not write its storage in place: in a fresh directory under
    ``scratch`` on the worker ("": the worker's temporary directory), copied to the study's
    storage ``study`` at each checkpoint. ``study_digest`` is the SHA-256 of the ``study.json``
    the driver wrote there: a worker whose view of a local storage path lacks it (nodes that share
    no disk) trains without storage and returns the finished run to the driver instead."""

    study: str
    scratch: str = ""
    study_digest: str = ""


def run_job(
    config_dict: dict,
    run_dir: str,
    placement: Placement | None = None,
    approximators: dict[str, bytes] | None = None,
) -> str | tuple:
    """Train (or resume, or skip when finished) one population; executed by a worker. ``run_dir``
    is the run's location; with a ``placement`` the job trains in scratch (see :class:`Placement`),
    loading the fitted ``approximators`` (their location -> bytes, sent by the driver) from memory.
    Returns the outcome ('trained', 'resumed', 'skipped'; ``"busy: <who>"`` for a run that
    another live process writes in place), or, where the worker cannot see the storage,
    ``(outcome, files)``: the finished run's files (name -> bytes, without its checkpoint)."""
    from conseq.approx import provided_files
    from conseq.learn.process import prepare_cpu_process

    prepare_cpu_process()
    if placement is None:
        return _run_in_place(config_dict, Path(run_dir))
    with provided_files(approximators or {}):
        return _run_in_scratch(config_dict, run_dir, placement)


def _run_in_place(config_dict: dict, run_dir: Path) -> str:
    from conseq.run.train import resume, train

    run = RunDir(run_dir)
    try:
        ownership.check(run.root)
        state = run.status()
        if state == "finished":
            return "skipped"
        if state == "running":
            resume(run.root)
            return "resumed"
        train(config_from_dict(config_dict), run.root)
    except ownership.Owned as exc:
        return f"busy: {exc}"
    return "trained"


def _run_in_scratch(config_dict: dict, run_location: str, placement: Placement) -> str | tuple:
    import hashlib
    import shutil
    import tempfile

    from conseq.run.runstore import RunPusher, local_files, pull_run
    from conseq.run.train import resume, train

    study = open_storage(placement.study)
    shared = study.local is None or (
        study.is_file("study.json")
        and hashlib.sha256(study.read_bytes("study.json")).hexdigest() == placement.study_digest
    )
    store = open_storage(run_location)
    name = run_location.rstrip("/").rsplit("/", 1)[-1]
    scratch = Path(tempfile.mkdtemp(prefix=f"conseq-{name}-", dir=placement.scratch or None))
    try:
        state = pull_run(store, scratch / "run") if shared else None
        if state == "finished":
            return "skipped"
        push = RunPusher(store) if shared else None
        if state == "running":
            resume(scratch / "run", on_save=push)
            outcome = "resumed"
        else:
            train(config_from_dict(config_dict), scratch / "run", on_save=push)
            outcome = "trained"
        if push is not None:
            push(RunDir(scratch / "run"))  # what changed after the last save (TensorBoard's close)
            return outcome
        root = scratch / "run"
        return outcome, {n: (root / n).read_bytes() for n in local_files(root) if n != "checkpoint.pt"}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def fit_approximators(
    preset: Preset,
    study_dir: str | Path | Storage,
    models: tuple[str, ...] | None = None,
    log: Callable[[str], None] = print,
) -> None:
    """Fit the state approximators the study needs (default: ``preset.approx_models()``), skipping
    any already saved. Each is fitted in a temporary directory, then copied to the study's storage
    (atomically, file by file), where the workers read it."""
    import tempfile

    models = preset.approx_models() if models is None else models
    from conseq.approx import fit_and_evaluate

    store = study_dir if isinstance(study_dir, Storage) else open_storage(study_dir)
    opts = dataclasses.asdict(preset.approx)
    for model in models:
        saved = store.child("approx", model)
        if saved.is_file("model.pt") and saved.is_file("errors.parquet"):
            continue
        started = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="conseq-approx-") as tmp:
            out = Path(tmp)
            summary = fit_and_evaluate(
                model,
                "reach",
                out,
                samples=opts["samples"],
                test_samples=opts["test_samples"],
                seed=opts["seed"],
            )
            # each file atomically, model.pt last: its presence says the fit is complete
            names = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
            for name in sorted(names, key=lambda n: n == "model.pt"):
                saved.upload(out / name, name)
        log(
            f"approx {model}: mean error {summary['mean_error']:.4f} m "
            f"({time.perf_counter() - started:.0f} s)"
        )


def progress_line(study_dir: str | Path | Storage, jobs: list[Job]) -> str:
    """How far the study is, from what its runs last saved (in its storage): finished runs, and the
    episodes every seed of each started, unfinished run has completed, e.g.
    ``'2/14 runs finished; reach__def2_fk 812/1500, reach__sac_terminal 40/1500'``."""
    import io

    import pandas as pd

    store = study_dir if isinstance(study_dir, Storage) else open_storage(study_dir)
    finished, started = 0, []
    for job in jobs:
        run = store.child("runs", job.name)
        state = (
            parse_status(run.read_bytes("status.json"), run.location) if run.is_file("status.json") else None
        )
        if state == "finished":
            finished += 1
        elif state == "running":
            done = 0
            if run.is_file("episodes.parquet"):
                frame = pd.read_parquet(io.BytesIO(run.read_bytes("episodes.parquet")), columns=["seed"])
                counts = frame["seed"].value_counts()
                done = int(counts.min()) if len(counts) == len(job.config.seeds) else 0
            started.append(f"{job.name} {done}/{job.config.episodes}")
    return f"{finished}/{len(jobs)} runs finished" + ("; " + ", ".join(started) if started else "")


@contextmanager
def every(seconds: float, fn: Callable[[], None]) -> Iterator[None]:
    """Call ``fn`` every ``seconds`` from a background thread while the ``with`` block runs
    (never, for ``seconds`` <= 0)."""
    if seconds <= 0:
        yield
        return
    stop = threading.Event()

    def loop() -> None:
        while not stop.wait(seconds):
            fn()

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def _same_preset(stored: Any, raw: dict[str, Any]) -> bool:
    """Whether a study directory's stored preset is ``raw`` (up to the older ``reach_variants``
    spelling)."""
    if stored == raw:
        return True
    try:
        return isinstance(stored, dict) and upgrade_preset(stored) == upgrade_preset(raw)
    except ConfigError:
        return False


def run_study(
    preset: Preset,
    study_dir: str | Path,
    executor: str = "local",
    address: str | None = None,
    workers: int | None = None,
    log: Callable[[str], None] = print,
    progress_every_s: float = 120.0,
    scratch: str | Path | None = None,
) -> str | None:
    """Run (or continue) the study of ``preset`` in ``study_dir`` (a local path or a storage URI,
    see :mod:`conseq.run.storage`), logging a :func:`progress_line` every ``progress_every_s`` seconds
    [s] (0: never) when it changed; returns the study's location, whose report
    :func:`conseq.analysis.report.build_study_report` writes.

    The local executor trains in a local ``study_dir`` in place; elsewhere (a URI, the ray
    executor, or a ``scratch`` given) each job trains in a scratch directory on its worker, under
    ``scratch`` ("" or None: the worker's temporary directory), and keeps its run in storage (see
    :class:`Placement`). Storage of an unknown scheme, unreachable or not writable raises
    :class:`conseq.run.storage.StorageError` before anything is trained."""
    import hashlib

    from conseq.run.executors import make_executor

    store = open_storage(study_dir)
    local = store.local  # a local (or mounted) directory, or None: an object store (trains in scratch)
    store.check_reachable()
    ownership.check_stored(store)
    _check_study_dir(store, preset)
    store.probe()
    jobs = expand_grid(preset, store.location)
    pool = make_executor(executor, address=address, workers=workers)  # fails early on a bad address
    in_place = executor == "local" and local is not None and scratch is None
    with ownership.own_stored(store, "conseq study"):
        _check_study_dir(store, preset)  # again, now that no one else writes it
        listing = json_bytes({"preset": preset.raw, "runs": [j.listing() for j in jobs]})
        store.write_bytes("study.json", listing)
        placement = None
        if not in_place:
            digest = hashlib.sha256(listing).hexdigest()
            placement = Placement(store.location, str(scratch or ""), digest)
        approximators = None
        if preset.needs_fit():
            fit_approximators(preset, store, log=log)
            if not in_place:  # sent once (Ray's object store): workers may share no storage with us
                approximators = pool.share(_fitted_files(preset, store))
        started = time.perf_counter()
        last_progress = [""]

        def report_progress() -> None:
            try:
                line = progress_line(store, jobs)
            except (OSError, ValueError):  # a log being replaced as we read it: next time
                return
            if line != last_progress[0]:
                last_progress[0] = line
                log(f"progress {line}  ({time.perf_counter() - started:.0f} s)")

        # The longest runs first (episodes x seeds stands in for their cost), so that the short ones
        # fill the workers' time at the end rather than a long one starting last.
        queue = sorted(jobs, key=lambda j: -j.config.episodes * len(j.config.seeds))
        busy = []
        with every(progress_every_s, report_progress):
            for job, result in pool.map(
                run_job,
                [
                    (j.config.to_dict(), _run_location(store, j.name, in_place), placement, approximators)
                    for j in queue
                ],
                labels=[j.name for j in queue],
            ):
                outcome = result
                if isinstance(result, tuple):  # a worker that cannot see the storage sent the run
                    outcome, files = result
                    run = store.child("runs", job)
                    for name, data in files.items():  # in the order the run pushes them: status last
                        run.write_bytes(name, data)
                if outcome.startswith("busy: "):  # another process writes it: left to that one
                    busy.append(outcome.removeprefix("busy: "))
                    outcome = f"busy {job}: {busy[-1]}"
                    log(f"{outcome}  ({time.perf_counter() - started:.0f} s)")
                    continue
                log(f"{outcome:>8} {job}  ({time.perf_counter() - started:.0f} s)")
        if busy:
            raise ownership.Owned(
                f"{len(busy)} of the study's runs are being written by other processes ({busy[0]}); "
                "run the study again once they end"
            )
    return store.location


def _fitted_files(preset: Preset, store: Storage) -> dict[str, bytes]:
    """The fitted approximators the study's variants load: their location -> the file's bytes."""
    models = {V.get(v).fit for v in preset.variants} - {None}
    return {
        approx_model_path(store.location, m): store.child("approx", m).read_bytes("model.pt")
        for m in sorted(models)
    }


def _run_location(store: Storage, name: str, in_place: bool) -> str:
    """Where a job's run lives: a local path (trained in place) or a storage location."""
    run = store.child("runs", name)
    return str(run.local) if in_place else run.location


def _check_study_dir(store: Storage, preset: Preset) -> None:
    """ConfigError unless ``store`` is empty, missing or holds the study of ``preset``."""
    if store.is_file("study.json"):
        existing = json.loads(store.read_bytes("study.json"))
        if not _same_preset(existing.get("preset"), preset.raw):
            raise ConfigError(
                f"{store.location!r} holds another study (preset "
                f"{existing.get('preset', {}).get('name')!r}); "
                "choose another --out"
            )
    elif store.entries():
        raise ConfigError(f"{store.location!r} is not empty and holds no study; choose another --out")
