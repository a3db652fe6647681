"""The report's head-to-head table: the field's recipes (benchmarks/peers.py: SB3 SAC + HER and
sb3-contrib TQC + HER with the RL Zoo's settings, sbx's CrossQ with its own) beside the study's own
SAC runs.

Each peer job writes ``<peers>/<task>__<peer>__<obs>/seed<k>/result.json`` (its final training
success, convergence episode, deterministic success on fresh episodes ``FRESH_SEED + i``, env
steps and train wall time). ``conseq report STUDY --peers DIR`` reads them and puts them under the
study's SAC run of each task, whose deterministic policies are run on the same fresh episodes
(as many as the peers were: their ``fresh_episodes``). Off unless ``--peers`` is given.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from conseq.analysis.fresh import finished_with_policy
from conseq.analysis.measures import converged_count, convergence, final_success
from conseq.analysis.reportparts import ReportParts, Table
from conseq.analysis.tables import Recorder, percent, task_label
from conseq.deploy.evaluation import FRESH_SEED, evaluate_run

PEER_LABELS = {
    "sac_her": "SB3 SAC + HER (zoo)",
    "tqc_her": "sb3-contrib TQC + HER (zoo)",
    "crossq": "sbx CrossQ (sbx defaults)",
}
OBS_LABELS = {"zoo": "thesis observation", "strong": "strong recipe's observation"}
#: The fields every peer result.json holds.
RESULT_FIELDS = (
    "task",
    "peer",
    "obs",
    "seed",
    "episodes",
    "final_success",
    "convergence_episode",
    "fresh_success",
    "fresh_episodes",
    "env_steps",
    "train_wall_s",
)


class PeersError(ValueError):
    """A peers directory without results, or with a result that lacks a field."""


def peer_results(peers_dir: str | Path) -> pd.DataFrame:
    """One row per peer job under ``peers_dir``; PeersError (one line) where there is none or a
    result.json lacks one of :data:`RESULT_FIELDS`."""
    files = sorted(Path(peers_dir).glob("*/seed*/result.json"))
    if not files:
        raise PeersError(f"{str(peers_dir)!r} holds no peer results (*/seed*/result.json)")
    rows = []
    for path in files:
        try:
            row = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise PeersError(f"{str(path)!r} is not a readable peer result ({exc})") from None
        missing = [f for f in RESULT_FIELDS if f not in row] if isinstance(row, dict) else ["fields"]
        if missing:
            raise PeersError(f"{str(path)!r} is not a peer result (no {missing[0]!r})")
        rows.append(row)
    return pd.DataFrame(rows)


def _count(e) -> str:
    """An estimate of a count (episodes, steps) without decimals."""
    return e.format(1.0, 0, "")


def converged_before_the_end(conv: np.ndarray, episodes: np.ndarray) -> str:
    """'k / n' seeds whose convergence episode lies before the last 10% of their run."""
    cutoff = episodes - np.maximum(1, np.round(0.1 * episodes))
    return f"{int((np.isfinite(conv) & (conv < cutoff)).sum())} / {len(conv)}"


def sac_measures(run, fresh_episodes: int) -> dict[str, np.ndarray | str]:
    """A study run's side of the head-to-head, per seed: final training success (``final``),
    convergence episode (``conv``), seeds converged before the end (``converged``, 'k / n'), its
    deterministic policies' success on ``fresh_episodes`` episodes seeded ``FRESH_SEED + i``
    (``fresh``) and env steps (``steps``)."""
    fresh: list[float] = []
    for root in run.roots:
        results = evaluate_run(root, fresh_episodes, FRESH_SEED, modes=("deterministic",))
        fresh += [r.success_rate for r in results["deterministic"].values()]
    conv = convergence(run)
    return {
        "final": final_success(run),
        "conv": conv,
        "converged": converged_count(run, conv),
        "fresh": np.array(fresh),
        "steps": np.array([s.sum() for s in run.per_seed("length")], dtype=np.float64),
    }


def _ours(parts: ReportParts, task: str, fresh_episodes: int) -> list[str] | None:
    run = parts.study.get(task, "sac")
    if not finished_with_policy(run):
        return None
    rec = Recorder(parts, "peers", task, "sac")
    m = sac_measures(run, fresh_episodes)
    return [
        task_label(task),
        "**this study's SAC**",
        "its own",
        str(len(m["conv"])),
        percent(rec.ci("success_rate", m["final"])),
        _count(rec.ci("convergence_episode", m["conv"])),
        m["converged"],
        percent(rec.ci("fresh_success", m["fresh"])),
        _count(rec.ci("env_steps", m["steps"])),
    ]


def table_peers(parts: ReportParts) -> None:
    """The peers' measures beside the study's SAC run of each task (with ``parts.peers_dir``)."""
    if parts.peers_dir is None:
        return  # off unless asked for: not a skipped table
    peers = peer_results(parts.peers_dir)
    rows = []
    for task in parts.study.tasks:
        group = peers[peers.task == task]
        if group.empty:
            continue
        fresh_episodes = int(group.fresh_episodes.max())
        ours = _ours(parts, task, fresh_episodes)
        if ours is not None:
            rows.append(ours)
        for (peer, obs), g in group.groupby(["peer", "obs"], sort=True):
            rec = Recorder(parts, "peers", task, f"{peer}__{obs}")
            conv = g.convergence_episode.astype(np.float64).to_numpy()
            rows.append(
                [
                    task_label(task),
                    PEER_LABELS.get(peer, peer),
                    OBS_LABELS.get(obs, obs),
                    str(len(g)),
                    percent(rec.ci("success_rate", g.final_success.to_numpy(np.float64))),
                    _count(rec.ci("convergence_episode", conv)),
                    converged_before_the_end(conv, g.episodes.to_numpy(np.float64)),
                    percent(rec.ci("fresh_success", g.fresh_success.to_numpy(np.float64))),
                    _count(rec.ci("env_steps", g.env_steps.to_numpy(np.float64))),
                ]
            )
    if not rows:
        where = f"no peer result for a task of this study in {parts.peers_dir}"
        parts.skip("Against the field's recipes", where)
        return
    parts.tables.append(
        Table(
            "table-peers",
            "Against the field's recipes",
            "The recipes a user would pick instead (benchmarks/peers.py: SB3 SAC + HER and sb3-contrib "
            "TQC + HER with the RL Zoo's FetchReach settings, sbx's CrossQ with its own defaults), beside "
            "this study's SAC, at each run's "
            "episode budget: final training success, convergence (mean episode; seeds converged before "
            "the last 10% of their run), the deterministic policy on the peers' fresh episodes "
            f"(episode i seeded {FRESH_SEED} + i) and env steps per agent. Mean over seeds [95% "
            "bootstrap interval].",
            [
                "task",
                "learner",
                "observation",
                "seeds",
                "final success",
                "convergence",
                "converged before the last 10%",
                "deterministic, fresh episodes",
                "env steps per agent",
            ],
            rows,
        )
    )
