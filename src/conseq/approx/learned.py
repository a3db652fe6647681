"""This project's ``learned`` approximator: a small ensemble of SiLU MLPs.

Features (theta scaled to the joint range, sin/cos of theta, xyz, a), targets the normalised
displacement (next - current xyz), no output activation, members averaged, AdamW with a cosine
learning-rate schedule over several epochs. See ``docs/approximators.md`` for the design and
measurements.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import torch
from torch import nn

from conseq.approx.base import STATE_DIM
from conseq.approx.data import Transitions
from conseq.approx.torch_model import TorchApproximator, torch_init
from conseq.env import robot


class EnsembleMLP(nn.Module):
    """``members`` independent SiLU MLPs with the layer ``sizes`` (input, hidden..., output).

    ``forward`` maps (B, in) to (members, B, out); :meth:`member` gives one network.
    """

    def __init__(self, members: int, sizes: list[int], generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.members = members
        self.sizes = list(sizes)
        nets = []
        for _ in range(members):
            layers: list[nn.Module] = []
            for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
                layers.append(nn.Linear(fan_in, fan_out))
                if i < len(sizes) - 2:
                    layers.append(nn.SiLU())
            net = nn.Sequential(*layers)
            if generator is not None:
                torch_init(net, generator)
            nets.append(net)
        self.nets = nn.ModuleList(nets)

    def member(self, i: int) -> nn.Module:
        return self.nets[i]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([net(x) for net in self.nets])


def _features(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Learned-model input: theta scaled to [-1, 1] over the joint range, sin/cos theta, xyz, a."""
    theta = obs[..., robot.JOINTS]
    low = torch.as_tensor(robot.JOINT_LOW, dtype=obs.dtype)
    high = torch.as_tensor(robot.JOINT_HIGH, dtype=obs.dtype)
    scaled = 2.0 * (theta - low) / (high - low) - 1.0
    a = torch.clamp(action, -1.0, 1.0)
    return torch.cat([scaled, torch.sin(theta), torch.cos(theta), obs[..., robot.FLANGE], a], dim=-1)


FEATURE_DIM = 15


class LearnedApproximator(TorchApproximator):
    """This project's approximator: an ensemble of SiLU MLPs predicting the normalised displacement.

    Args:
        members: ensemble size (predictions are averaged).
        hidden: width of each hidden layer; ``layers`` hidden layers.
        epochs: passes over the training data; ``batch_size`` transitions per step.
        lr, weight_decay: AdamW; the learning rate follows a cosine from ``lr`` to ~0 after a short
            linear warm-up.
    """

    name = "learned"

    def __init__(
        self,
        members: int = 3,
        hidden: int = 128,
        layers: int = 3,
        epochs: int = 40,
        batch_size: int = 512,
        lr: float = 3e-3,
        weight_decay: float = 1e-5,
    ) -> None:
        self.members, self.hidden, self.layers = members, hidden, layers
        self.epochs, self.batch_size, self.lr, self.weight_decay = epochs, batch_size, lr, weight_decay
        self.meta: dict[str, Any] = {}
        self.x_mean = torch.zeros(FEATURE_DIM)
        self.x_std = torch.ones(FEATURE_DIM)
        self.y_mean = torch.zeros(3)
        self.y_std = torch.ones(3)
        super().__init__()

    def _build(self) -> nn.Module:
        return EnsembleMLP(self.members, [FEATURE_DIM] + [self.hidden] * self.layers + [3])

    def config(self) -> dict[str, Any]:
        return {
            "members": self.members,
            "hidden": self.hidden,
            "layers": self.layers,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "lr": self.lr,
            "weight_decay": self.weight_decay,
        }

    def extra_state(self) -> dict[str, torch.Tensor]:
        return {"x_mean": self.x_mean, "x_std": self.x_std, "y_mean": self.y_mean, "y_std": self.y_std}

    def load_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        self.x_mean, self.x_std = state["x_mean"].float(), state["x_std"].float()
        self.y_mean, self.y_std = state["y_mean"].float(), state["y_std"].float()

    def predict_torch(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[:-1]
        x = (_features(obs.reshape(-1, obs.shape[-1]), action.reshape(-1, 3)) - self.x_mean) / self.x_std
        delta = self.module(x).mean(dim=0) * self.y_std + self.y_mean
        return (obs.reshape(-1, obs.shape[-1])[:, robot.FLANGE] + delta).reshape(*lead, 3)

    def fit(self, data: Transitions, seed: int = 0, **options: Any) -> np.ndarray:
        """Train the members one after another on MSE of the normalised displacement, each from its
        own initialisation and shuffle.

        Returns the per-batch loss (mean over members), in normalised units.
        """
        gen = torch.Generator().manual_seed(seed)
        self.module = EnsembleMLP(self.members, self.module.sizes, generator=gen)
        obs = torch.as_tensor(data.obs[:, :STATE_DIM], dtype=torch.float32)
        act = torch.as_tensor(data.action, dtype=torch.float32)
        x = _features(obs, act)
        y = torch.as_tensor(data.next_ee_pos - data.ee_pos, dtype=torch.float32)
        self.x_mean, self.x_std = x.mean(0), x.std(0).clamp_min(1e-6)
        self.y_mean, self.y_std = y.mean(0), y.std(0).clamp_min(1e-6)
        x = (x - self.x_mean) / self.x_std
        y = (y - self.y_mean) / self.y_std
        n = len(x)
        bs = min(self.batch_size, n)
        per_epoch = max(1, n // bs)
        total = per_epoch * self.epochs
        warmup = max(1, total // 50)

        def schedule(s: int) -> float:
            return min(1.0, (s + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(s, total) / total))

        self.module.train()
        losses = np.zeros(total)
        for member in range(self.members):
            net = self.module.member(member)
            opt = torch.optim.AdamW(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
            sched = torch.optim.lr_scheduler.LambdaLR(opt, schedule)
            step = 0
            for _ in range(self.epochs):
                perm = torch.randperm(n, generator=gen)
                for b in range(per_epoch):
                    idx = perm[b * bs : (b + 1) * bs]
                    loss = nn.functional.mse_loss(net(x[idx]), y[idx])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    sched.step()
                    losses[step] += loss.item() / self.members
                    step += 1
        self.module.eval()
        self.fitted = True
        return losses
