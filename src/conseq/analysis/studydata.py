"""A study directory read into data classes: :func:`load_study` and what it returns.

A study directory holds ``study.json`` (listing the runs), ``runs/<name>/`` run directories written by
:mod:`conseq.run.train` (episode, evaluation and step logs of every seed) and optional ``approx/<model>/``
approximator outputs (training loss and test errors). The run directories of one task and variant
(a preset's ``[populations]`` splits a task's seeds over several) are read as one :class:`RunData`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from conseq.env.tasks import TASKS
from conseq.run.rundir import RunDir, RunDirError


class StudyError(ValueError):
    """The directory holds no study (or nothing the report can use)."""


@dataclass
class RunData:
    """One task and variant of the study: its config and logs, per seed, from one population run
    directory or from several that split its seeds (``roots``)."""

    name: str
    task: str
    variant: str
    roots: tuple[Path, ...]
    config: dict
    status: str | None
    episodes: pd.DataFrame
    evals: pd.DataFrame | None

    @property
    def seeds(self) -> list[int]:
        return sorted(int(s) for s in self.episodes["seed"].unique())

    def per_seed(self, column: str) -> list[np.ndarray]:
        """``column`` of every seed's episodes in episode order."""
        out = []
        for seed in self.seeds:
            rows = self.episodes[self.episodes["seed"] == seed].sort_values("episode")
            out.append(rows[column].to_numpy(dtype=np.float64))
        return out

    def matrix(self, column: str, length: int | None = None) -> np.ndarray:
        """(seeds, T) of ``column``, T the episodes every seed completed (or ``length`` if less)."""
        series = self.per_seed(column)
        t = min(len(s) for s in series)
        if length is not None:
            t = min(t, length)
        return np.stack([s[:t] for s in series])

    @property
    def finished(self) -> bool:
        """Whether the run has run all its episodes (only then do its final results stand against
        another run's; an unfinished one would be compared at another length)."""
        return self.status == "finished"

    @property
    def num_episodes(self) -> int:
        """Episodes completed by every seed."""
        return int(self.episodes.groupby("seed")["episode"].count().min())

    def steps(self) -> pd.DataFrame | None:
        """The step logs of its run directories together (None where none has one)."""
        paths = [RunDir(root).steps for root in self.roots]
        frames = [pd.read_parquet(path) for path in paths if path.exists()]
        return pd.concat(frames, ignore_index=True) if frames else None


@dataclass
class ApproxData:
    """An approximator's outputs: per-batch training loss and per-sample test errors [m]."""

    model: str
    loss: pd.DataFrame | None
    errors: np.ndarray | None
    info: dict


@dataclass
class StudyData:
    root: Path
    meta: dict
    runs: dict[tuple[str, str], RunData]
    approx: dict[str, ApproxData]
    problems: list[str] = field(default_factory=list)

    def get(self, task: str, variant: str) -> RunData | None:
        return self.runs.get((task, variant))

    @property
    def tasks(self) -> list[str]:
        present = {t for t, _ in self.runs}
        return [t for t in TASKS if t in present] + sorted(present - set(TASKS))

    def has(self, variant: str) -> bool:
        return any(v == variant for _, v in self.runs)


def _read_table(path: Path) -> pd.DataFrame | None:
    if path.suffix == ".csv":
        return pd.read_csv(path) if path.exists() else None
    return pd.read_parquet(path) if path.exists() else None


def load_approx(study_dir: Path) -> dict[str, ApproxData]:
    """``approx/<model>/``: ``loss.parquet`` or ``loss.csv`` (batch, loss[, seed]) and
    ``errors.parquet`` (column ``error_m`` or ``error`` [m]), with ``fit.json`` / ``eval.json``."""
    out: dict[str, ApproxData] = {}
    root = Path(study_dir) / "approx"
    if not root.is_dir():
        return out
    for folder in sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: (p.name != "mlp", p.name)):
        loss = _read_table(folder / "loss.parquet")
        if loss is None:
            loss = _read_table(folder / "loss.csv")
        errors = None
        frame = _read_table(folder / "errors.parquet")
        if frame is not None:
            column = (
                "error_m" if "error_m" in frame.columns else "error" if "error" in frame.columns else None
            )
            if column is not None:
                errors = frame[column].to_numpy(dtype=np.float64)
        info = {}
        for name in ("fit.json", "eval.json"):
            if (folder / name).exists():
                try:
                    info.update(json.loads((folder / name).read_text()))
                except json.JSONDecodeError:
                    pass
        if loss is not None and not {"loss"} <= set(loss.columns):
            loss = None
        if loss is not None or errors is not None:
            out[folder.name] = ApproxData(folder.name, loss, errors, info)
    return out


def _read_log(path: Path) -> pd.DataFrame:
    """A run's parquet log; StudyError naming the file when it cannot be read."""
    try:
        return pd.read_parquet(path)
    except Exception as exc:  # truncated or foreign files fail in pyarrow in several ways
        first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise StudyError(f"{str(path)!r} is not a readable log ({first})") from None


def _read_population(root: Path, name: str, task: str, variant: str, problems: list[str]) -> RunData | None:
    """The one run directory ``root`` (None, with a line in ``problems``, before its first
    episode)."""
    run = RunDir(root)
    if not run.episodes.exists():
        problems.append(f"run {name!r} has no episodes yet (not started)")
        return None
    episodes = _read_log(run.episodes)
    if episodes.empty:
        problems.append(f"run {name!r} has no completed episodes yet")
        return None
    try:
        config = run.read_config() if run.config.exists() else {}
        status = run.status()
    except RunDirError as exc:
        raise StudyError(str(exc)) from None
    if status != "finished":
        problems.append(
            f"run {name!r} is {status or 'not started'}: its unfinished curves are cut "
            "to the episodes every seed completed"
        )
    evals = _read_log(run.evals) if run.evals.exists() else None
    if evals is not None and evals.empty:
        evals = None
    return RunData(name, task, variant, (run.root,), config, status, episodes, evals)


def _joined(parts: list[RunData], listed: int) -> RunData:
    """The population runs of one task and variant (``listed`` of them in study.json, ``parts``
    those started) as one RunData: their seeds' logs together, the first one's config with every
    seed, finished when all listed are."""
    if len(parts) == 1 and listed == 1:
        return parts[0]
    seeds = [seed for p in parts for seed in p.config.get("seeds", [])]
    unfinished = [p.status for p in parts if p.status != "finished"] + [None] * (listed - len(parts))
    evals = [p.evals for p in parts if p.evals is not None]
    return RunData(
        " + ".join(p.name for p in parts),
        parts[0].task,
        parts[0].variant,
        tuple(root for p in parts for root in p.roots),
        {**parts[0].config, "seeds": seeds},
        unfinished[0] if unfinished else "finished",
        pd.concat([p.episodes for p in parts], ignore_index=True),
        pd.concat(evals, ignore_index=True) if evals else None,
    )


def load_study(study_dir: Path) -> StudyData:
    """Read a study directory; raise :class:`StudyError` when it holds no study."""
    root = Path(study_dir)
    marker = root / "study.json"
    if not marker.is_file():
        raise StudyError(f"{str(root)!r} holds no study (no study.json)")
    try:
        meta = json.loads(marker.read_text())
    except json.JSONDecodeError as exc:
        raise StudyError(f"{str(marker)!r} does not parse: {exc}") from None
    entries = meta.get("runs")
    if not isinstance(entries, list):
        raise StudyError(f"{str(marker)!r} lists no runs")
    populations: dict[tuple[str, str], list[RunData]] = {}
    listed: dict[tuple[str, str], int] = {}
    problems: list[str] = []
    for entry in entries:
        name, task, variant = entry.get("name"), entry.get("task"), entry.get("variant")
        listed[(task, variant)] = listed.get((task, variant), 0) + 1
        population = _read_population(root / "runs" / str(name), str(name), task, variant, problems)
        if population is not None:
            populations.setdefault((task, variant), []).append(population)
    runs = {key: _joined(parts, listed[key]) for key, parts in populations.items()}
    if not runs:
        raise StudyError(f"{str(root)!r} holds a study but no run has completed an episode yet")
    return StudyData(root, meta, runs, load_approx(root), problems)
