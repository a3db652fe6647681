"""Trained policies: load an agent's actor from a run's ``policy.pt`` and act with it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from conseq.robot import ACTION_DIM
from conseq.sac import StackedMLP


class TrainedPolicy:
    """The deterministic policy (tanh of the Gaussian mean) of one agent of a finished run.

    ``path`` is a run directory or its ``policy.pt``; ``seed`` picks the agent (default: the
    first). Call it with one observation (obs_dim,) to get an action (ACTION_DIM,).
    """

    def __init__(self, path: str | Path, seed: int | None = None) -> None:
        path = Path(path)
        if path.is_dir():
            path = path / "policy.pt"
        if not path.exists():
            raise ValueError(f"no trained policy at {str(path)!r} (a finished run writes policy.pt)")
        blob = torch.load(path, weights_only=True)
        seeds = list(blob["seeds"])
        if seed is not None and seed not in seeds:
            raise ValueError(f"seed {seed} is not in {str(path)!r}; its seeds: {seeds}")
        self.agent = seeds.index(seed) if seed is not None else 0
        self.obs_dim = int(blob["obs_dim"])
        sizes = (self.obs_dim, *blob["hidden"], 2 * ACTION_DIM)  # mean and log std
        self.actor = StackedMLP(len(seeds), sizes, [torch.Generator() for _ in seeds])
        self.actor.load_state_dict(blob["actor"])

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"observation must have shape ({self.obs_dim},), got {obs.shape}")
        x = torch.zeros(self.actor.weights[0].shape[0], 1, self.obs_dim)
        x[self.agent, 0] = torch.from_numpy(np.asarray(obs, dtype=np.float32))
        return torch.tanh(self.actor(x)[self.agent, 0, :ACTION_DIM]).numpy()
