"""The head-to-head's page: the peers' ``result.json`` files (benchmarks/peers.py) beside the strong
study's runs, one table per task, mean over seeds with a 95% bootstrap interval."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from conseq.analysis import stats as S
from conseq.analysis.peers import OBS_LABELS, PEER_LABELS, peer_results, sac_measures
from conseq.analysis.peers import converged_before_the_end as _converged
from conseq.analysis.reportparts import data_rng
from conseq.analysis.studydata import load_study

TASK_LABELS = {"reach": "task 1: reach", "via_point": "task 2: via point", "velocity": "task 3: velocity"}


def _cell(values, scale: float = 1.0, digits: int = 1) -> str:
    values = np.asarray(values, dtype=np.float64)
    if not np.isfinite(values).any():
        return "–"
    # the interval the report gives the same values (a NaN seed, one that never converged, dropped)
    e = S.bootstrap_ci(values, reps=S.DEFAULT_REPS, rng=data_rng(S.DEFAULT_SEED, values))
    return f"{e.value * scale:.{digits}f} [{e.low * scale:.{digits}f}, {e.high * scale:.{digits}f}]"


def strong_rows(strong_dir: Path, fresh_episodes: int = 1000) -> dict[str, dict]:
    """Per task: the strong study's SAC run measured as the report measures it
    (``analysis.peers.sac_measures``), with its number of seeds."""
    study = load_study(Path(strong_dir))
    out = {}
    for (task, variant), run in study.runs.items():
        if variant == "sac":
            out[task] = sac_measures(run, fresh_episodes)
            out[task]["seeds"] = len(out[task]["conv"])
    return out


def summary_markdown(out: Path, strong_dir: Path) -> str:
    peers = peer_results(out)  # conseq report STUDY --peers OUT puts the same in a study's report
    strong = strong_rows(strong_dir)
    lines = [
        "| task | learner | observation | seeds | final training success % | convergence episode "
        "| converged before the last 10% | deterministic, 1,000 fresh episodes % | env steps per agent "
        "| train wall per agent [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task in TASK_LABELS:
        if task in strong:
            s = strong[task]
            lines.append(
                f"| {TASK_LABELS[task]} | **strong recipe (conseq)** | strong recipe's | {s['seeds']} "
                f"| {_cell(s['final'], 100)} | {_cell(s['conv'], digits=0)} | {s['converged']} "
                f"| {_cell(s['fresh'], 100)} | {_cell(s['steps'], digits=0)} | see below |"
            )
        if peers.empty:
            continue
        for (peer, obs), g in peers[peers.task == task].groupby(["peer", "obs"], sort=True):
            conv, episodes = (g[c].to_numpy(np.float64) for c in ("convergence_episode", "episodes"))
            lines.append(
                f"| {TASK_LABELS[task]} | {PEER_LABELS.get(peer, peer)} | {OBS_LABELS.get(obs, obs)} "
                f"| {len(g)} | {_cell(g.final_success, 100)} | {_cell(g.convergence_episode, digits=0)} "
                f"| {_converged(conv, episodes)} "
                f"| {_cell(g.fresh_success, 100)} | {_cell(g.env_steps, digits=0)} "
                f"| {_cell(g.train_wall_s, digits=0)} |"
            )
    return "\n".join(lines)
