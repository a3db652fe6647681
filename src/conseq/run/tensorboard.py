"""Live training curves in TensorBoard: ``tensorboard --logdir runs/``.

A run writes one TensorBoard run per agent, ``<run dir>/tb/seed_<seed>/``, with the tag names
Stable-Baselines3 uses, so that the seeds of a run, several runs (a study's ``runs/``) and SB3 or
CleanRL runs overlay in one chart. The x axis is environment steps (every agent steps once per
lockstep step).

``rollout/success_rate``, ``rollout/ep_rew_mean``, ``rollout/ep_len_mean``,
``rollout/brownian_fraction`` and ``rollout/draws_per_step`` (runs with a selector) are means over
the agent's last 100 episodes, written at each of its episode ends (SB3's ``stats_window_size``);
``time/episodes`` counts them. ``train/critic_loss``, ``train/actor_loss`` and ``train/ent_coef``
(alpha) are means over the gradient steps since the last write, written every ``loss_every`` steps
and at checkpoints (so that a resumed run writes what an uninterrupted one does).
``eval/success_rate``, ``eval/mean_reward`` and ``eval/final_distance`` come from each evaluation.

On resume the writers start with ``purge_step`` just past the checkpoint's step: TensorBoard hides
what the interrupted run wrote after its last checkpoint, and the resumed run writes it again.
"""

from __future__ import annotations

import shutil
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

#: Episodes in the rolling means (SB3's default ``stats_window_size``).
WINDOW = 100
#: Gradient steps averaged into one loss point.
LOSS_EVERY = 1000

#: Episode-log column -> tag of its rolling mean.
EPISODE_TAGS = {
    "is_success": "rollout/success_rate",
    "return": "rollout/ep_rew_mean",
    "length": "rollout/ep_len_mean",
    "brownian_fraction": "rollout/brownian_fraction",
    "mean_draws": "rollout/draws_per_step",
}
#: Evaluation-log column -> tag.
EVAL_TAGS = {
    "eval_success": "eval/success_rate",
    "eval_return": "eval/mean_reward",
    "eval_final_distance": "eval/final_distance",
}
LOSS_TAGS = ("train/critic_loss", "train/actor_loss", "train/ent_coef")


class TrainingBoard:
    """Writes a population run's curves, one TensorBoard run per agent, under ``root``.

    Nothing is written (and ``root`` is not touched) until :meth:`start`; with ``enabled=False``
    every method does nothing.
    """

    def __init__(
        self,
        root: Path,
        seeds: Sequence[int],
        enabled: bool = True,
        loss_every: int = LOSS_EVERY,
        window: int = WINDOW,
    ) -> None:
        self.root = Path(root)
        self.seeds = [int(s) for s in seeds]
        self.enabled = enabled
        self.loss_every = loss_every
        self.window = window
        self.writers: list | None = None
        self._recent: list[dict[str, deque]] = []
        self._count = np.zeros(len(self.seeds), dtype=np.int64)
        self._loss_sum: torch.Tensor | None = None
        self._loss_steps = 0
        self._active = np.ones(len(self.seeds), dtype=bool)

    def start(self, step: int, episode_rows: Sequence[dict] = ()) -> None:
        """Open the writers at ``step`` (0: a new run, whose ``root`` is emptied first), with the
        rolling windows refilled from the episodes logged so far."""
        if not self.enabled:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # pragma: no cover - tensorboard is a dependency
            raise RuntimeError(
                "TensorBoard logging needs the tensorboard package: pip install tensorboard "
                "(or train with --no-tensorboard / tensorboard=false)"
            ) from None
        self.close()
        if step == 0 and self.root.exists():
            shutil.rmtree(self.root)
        # Everything up to ``step`` was written before the checkpoint; hide what came after it.
        purge = step + 1 if step else None
        self.writers = [
            SummaryWriter(str(self.root / f"seed_{s}"), purge_step=purge, flush_secs=30) for s in self.seeds
        ]
        self._recent = [{k: deque(maxlen=self.window) for k in EPISODE_TAGS} for _ in self.seeds]
        self._count[:] = 0
        for row in episode_rows:
            self._remember(row)
        self._loss_sum, self._loss_steps = None, 0

    def _remember(self, row: dict) -> None:
        i = int(row["agent"])
        self._count[i] += 1
        for key, recent in self._recent[i].items():
            if row.get(key) is not None:
                recent.append(float(row[key]))

    def episodes(self, rows: Sequence[dict]) -> None:
        """Episode-log rows just appended (columns of ``episodes.parquet``): each agent's rolling
        means at the row's ``env_steps``."""
        if self.writers is None:
            return
        for row in rows:
            self._remember(row)
            i, step = int(row["agent"]), int(row["env_steps"])
            writer = self.writers[i]
            for key, tag in EPISODE_TAGS.items():
                if row.get(key) is not None:
                    writer.add_scalar(tag, float(np.mean(self._recent[i][key])), step)
            writer.add_scalar("time/episodes", int(self._count[i]), step)

    def evals(self, rows: Sequence[dict]) -> None:
        """Evaluation-log rows just appended (columns of ``evals.parquet``)."""
        if self.writers is None:
            return
        for row in rows:
            writer, step = self.writers[int(row["agent"])], int(row["env_steps"])
            for key, tag in EVAL_TAGS.items():
                if key in row:
                    writer.add_scalar(tag, float(row[key]), step)

    def losses(
        self,
        step: int,
        critic_loss: torch.Tensor,
        actor_loss: torch.Tensor,
        alpha: torch.Tensor,
        active: np.ndarray,
    ) -> None:
        """One gradient step's per-agent (P,) losses and entropy coefficients; ``active`` marks the
        agents still training (finished ones get no further points). Kept on the device and summed;
        written every ``loss_every`` steps."""
        if self.writers is None:
            return
        values = torch.stack(
            (critic_loss.detach().float(), actor_loss.detach().float(), alpha.detach().float().reshape(-1))
        )
        self._loss_sum = values if self._loss_sum is None else self._loss_sum + values
        self._loss_steps += 1
        self._active = active
        if step % self.loss_every == 0:
            self._write_losses(step)

    def _write_losses(self, step: int) -> None:
        if not self._loss_steps:
            return
        means = (self._loss_sum / self._loss_steps).cpu().numpy()
        for i in np.flatnonzero(self._active):
            for tag, value in zip(LOSS_TAGS, means[:, i]):
                self.writers[i].add_scalar(tag, float(value), step)
        self._loss_sum, self._loss_steps = None, 0

    def flush(self, step: int) -> None:
        """At a checkpoint: write the losses so far and flush the files."""
        if self.writers is None:
            return
        self._write_losses(step)
        for writer in self.writers:
            writer.flush()

    def close(self, step: int | None = None) -> None:
        """Close the files; with ``step`` (the end of the run), write the losses so far first."""
        if self.writers is None:
            return
        if step is not None:
            self._write_losses(step)
        for writer in self.writers:
            writer.close()
        self.writers = None
