"""A population run's logs: per-episode rows, evaluation rows and the optional per-step log.

:class:`EpisodeLog` accumulates each agent's running episode (return, flange travel, Brownian
steps, selection draws), turns an ended episode into its ``episodes.parquet`` row, records
evaluations, writes the three files of the run directory, and saves and restores all of it with a
checkpoint (:meth:`state_dict`, loadable with ``weights_only=True``). The training loop
(:mod:`conseq.run.train`) decides when episodes end; this module only keeps the books.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch

from conseq.env.robot import BROWNIAN_STEP
from conseq.run.rundir import RunDir, write_parquet

#: Per-agent running sums of the current episode.
ACCUMULATORS = ("return", "step_distance", "brownian", "draws", "unqualified", "pred_error")
#: Columns of the per-step log, in its (steps, 5) array.
STEP_COLUMNS = ("agent", "episode", "step", "step_distance", "reward")
#: What :meth:`EpisodeLog.state_dict` saves.
STATE_KEYS = ("acc", "episode_rows", "eval_rows", "step_log")


class EpisodeLog:
    """The books of ``len(seeds)`` agents; ``with_selection`` adds the selection columns
    (draws, unqualified fraction, prediction error); ``log_steps`` keeps the per-step log."""

    def __init__(self, seeds: Sequence[int], with_selection: bool, log_steps: bool) -> None:
        self.seeds = [int(s) for s in seeds]
        self.with_selection = with_selection
        self.log_steps = log_steps
        self.acc = {k: np.zeros(len(self.seeds)) for k in ACCUMULATORS}
        self.episode_rows: list[dict] = []
        self.eval_rows: list[dict] = []
        self.step_log: list[np.ndarray] = []

    # ----- recording ----------------------------------------------------------------------
    def accumulate(
        self,
        reward: np.ndarray,
        step_distance: np.ndarray,
        draws: np.ndarray,
        qualified: np.ndarray,
        prediction_error: np.ndarray | None,
        live: np.ndarray,
        episode: np.ndarray,
        elapsed: np.ndarray,
    ) -> None:
        """Add one step of every agent; the step log keeps the ``live`` agents' rows (step
        ``elapsed - 1`` of episode ``episode``)."""
        a = self.acc
        a["return"] += reward
        a["step_distance"] += step_distance
        a["brownian"] += step_distance < BROWNIAN_STEP
        a["draws"] += draws
        a["unqualified"] += ~qualified
        if prediction_error is not None:
            a["pred_error"] += prediction_error
        if self.log_steps and live.any():
            rows = np.flatnonzero(live)
            self.step_log.append(
                np.stack([rows, episode[rows], elapsed[rows] - 1, step_distance[rows], reward[rows]], axis=1)
            )

    def end_episodes(
        self,
        rows: np.ndarray,
        logged: np.ndarray,
        episode: np.ndarray,
        length: np.ndarray,
        env_steps: int,
        success: np.ndarray,
        final_distance: np.ndarray,
    ) -> None:
        """Episodes of agents ``rows`` ended: a row for each of those in ``logged`` (agents not yet
        done), then their accumulators restart."""
        for i in rows:
            if not logged[i]:
                continue
            n = float(length[i])
            row = {
                "agent": int(i),
                "seed": self.seeds[i],
                "episode": int(episode[i]),
                "env_steps": env_steps,
                "return": float(self.acc["return"][i]),
                "length": int(n),
                "is_success": bool(success[i]),
                "final_distance": float(final_distance[i]),
                "mean_step_distance": self.acc["step_distance"][i] / n,
                "brownian_fraction": self.acc["brownian"][i] / n,
            }
            if self.with_selection:
                row.update(
                    mean_draws=self.acc["draws"][i] / n,
                    no_qualified_fraction=self.acc["unqualified"][i] / n,
                    mean_prediction_error=self.acc["pred_error"][i] / n,
                )
            self.episode_rows.append(row)
        for v in self.acc.values():
            v[rows] = 0.0

    def add_evaluation(
        self, agents: np.ndarray, episode: np.ndarray, env_steps: int, results: dict[str, np.ndarray]
    ) -> None:
        """Rows for ``agents`` from per-agent evaluation ``results`` (P,) each."""
        for i in agents:
            self.eval_rows.append(
                {
                    "agent": int(i),
                    "seed": self.seeds[i],
                    "episode": int(episode[i]),
                    "env_steps": env_steps,
                    **{k: float(v[i]) for k, v in results.items()},
                }
            )

    def rolling_success(self, window: int = 100) -> float:
        """Mean over agents of the success rate of their last ``window`` episodes (NaN before any)."""
        rows = self.episode_rows[-window * len(self.seeds) :]
        return float(np.mean([r["is_success"] for r in rows])) if rows else math.nan

    # ----- files --------------------------------------------------------------------------
    def step_array(self) -> np.ndarray:
        """The per-step log as one (steps, 5) array; joins the pieces once so saves don't repeat it."""
        if len(self.step_log) > 1:
            self.step_log = [np.concatenate(self.step_log)]
        return self.step_log[0] if self.step_log else np.zeros((0, len(STEP_COLUMNS)))

    def write(self, run: RunDir) -> None:
        """Write ``episodes.parquet``, ``evals.parquet`` and (with ``log_steps``) ``steps.parquet``."""
        write_parquet(run.episodes, pd.DataFrame(self.episode_rows))
        write_parquet(run.evals, pd.DataFrame(self.eval_rows))
        if self.log_steps:
            log = self.step_array()
            steps = pd.DataFrame(
                {
                    "agent": log[:, 0].astype(np.int16),
                    "seed": np.asarray(self.seeds)[log[:, 0].astype(int)],
                    "episode": log[:, 1].astype(np.int32),
                    "step": log[:, 2].astype(np.int16),
                    "step_distance": log[:, 3].astype(np.float32),
                    "reward": log[:, 4].astype(np.float32),
                }
            )
            write_parquet(run.steps, steps)

    # ----- checkpoints --------------------------------------------------------------------
    def state_dict(self) -> dict:
        """The entries :data:`STATE_KEYS` of a checkpoint."""
        return {
            "acc": {k: torch.from_numpy(v.copy()) for k, v in self.acc.items()},
            "episode_rows": _columns(self.episode_rows),
            "eval_rows": _columns(self.eval_rows),
            "step_log": torch.from_numpy(self.step_array()),
        }

    def load_state_dict(self, state: dict) -> None:
        self.acc = {k: v.numpy().copy() for k, v in state["acc"].items()}
        self.episode_rows = _rows(state["episode_rows"])
        self.eval_rows = _rows(state["eval_rows"])
        self.step_log = [state["step_log"].numpy()] if len(state["step_log"]) else []


def _columns(rows: list[dict]) -> dict:
    """Log rows as a dict of column lists (loadable with weights_only=True)."""
    keys = list(rows[0]) if rows else []
    return {"keys": keys, "values": [[_plain(r.get(k)) for r in rows] for k in keys]}


def _plain(value):
    """A numpy scalar as the Python scalar it holds."""
    return value.item() if isinstance(value, np.generic) else value


def _rows(columns: dict) -> list[dict]:
    return [dict(zip(columns["keys"], values)) for values in zip(*columns["values"])]
