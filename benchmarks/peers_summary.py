"""The head-to-head's page: the peers' ``result.json`` files (benchmarks/peers.py) beside the strong
study's runs, one table per task, mean over seeds with a 95% bootstrap interval."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from conseq.analysis import measures
from conseq.analysis import stats as S
from conseq.analysis.studydata import load_study

TASK_LABELS = {"reach": "task 1: reach", "via_point": "task 2: via point", "velocity": "task 3: velocity"}
PEER_LABELS = {"sac_her": "SB3 SAC + HER (zoo)", "tqc_her": "sb3-contrib TQC + HER (zoo)"}
OBS_LABELS = {"zoo": "thesis observation", "strong": "strong recipe's observation"}


def _cell(values, scale: float = 1.0, digits: int = 1) -> str:
    values = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if not len(values):
        return "–"
    e = S.bootstrap_ci(values * scale, reps=2000, rng=0)
    return f"{e.value:.{digits}f} [{e.low:.{digits}f}, {e.high:.{digits}f}]"


def peer_results(out: Path) -> pd.DataFrame:
    rows = [json.loads(p.read_text()) for p in sorted(Path(out).glob("*/seed*/result.json"))]
    return pd.DataFrame(rows)


def strong_rows(strong_dir: Path) -> dict[str, dict]:
    """Per task: the strong study's per-seed final success, convergence, fresh deterministic success
    (its report's summary.csv, when the report was built with fresh episodes) and env steps."""
    study = load_study(Path(strong_dir))
    summary_path = Path(strong_dir) / "report" / "summary.csv"
    summary = pd.read_csv(summary_path) if summary_path.exists() else None
    out = {}
    for (task, variant), run in study.runs.items():
        if variant != "sac":
            continue
        steps = [int(s.sum()) for s in run.per_seed("length")]
        fresh = None
        if summary is not None:
            hit = summary[
                (summary.table == "fresh")
                & (summary.task == task)
                & (summary.metric == "fresh_success_deterministic")
            ]
            if len(hit):
                fresh = hit.iloc[0]
        out[task] = {
            "final": measures.final_success(run),
            "conv": measures.convergence(run),
            "fresh": fresh,
            "steps": np.array(steps, dtype=np.float64),
            "seeds": len(steps),
        }
    return out


def summary_markdown(out: Path, strong_dir: Path) -> str:
    peers = peer_results(out)
    strong = strong_rows(strong_dir)
    lines = [
        "| task | learner | observation | seeds | final training success % | convergence episode "
        "| deterministic, 1,000 fresh episodes % | env steps per agent | train wall per agent [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for task in TASK_LABELS:
        if task in strong:
            s = strong[task]
            fresh = s["fresh"]
            fresh_cell = (
                "–"
                if fresh is None
                else f"{100 * fresh.value:.1f} [{100 * fresh['low']:.1f}, {100 * fresh['high']:.1f}]"
            )
            lines.append(
                f"| {TASK_LABELS[task]} | **strong recipe (conseq)** | strong recipe's | {s['seeds']} "
                f"| {_cell(s['final'], 100)} | {_cell(s['conv'], digits=0)} | {fresh_cell} "
                f"| {_cell(s['steps'], digits=0)} | see below |"
            )
        if peers.empty:
            continue
        for (peer, obs), g in peers[peers.task == task].groupby(["peer", "obs"], sort=True):
            lines.append(
                f"| {TASK_LABELS[task]} | {PEER_LABELS.get(peer, peer)} | {OBS_LABELS.get(obs, obs)} "
                f"| {len(g)} | {_cell(g.final_success, 100)} | {_cell(g.convergence_episode, digits=0)} "
                f"| {_cell(g.fresh_success, 100)} | {_cell(g.env_steps, digits=0)} "
                f"| {_cell(g.train_wall_s, digits=0)} |"
            )
    return "\n".join(lines)
