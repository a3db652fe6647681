"""The thesis's ``mlp`` approximator (Appendix C, Tables C.1 and C.2), reproduced with its flaws.

Input the 9 raw numbers (theta, xyz, a), hidden layers 50-25-5 with ReLU, dropout 0.1 after hidden
layers 2 and 3, 3 outputs through a ReLU (so a negative coordinate can never be predicted), Adam
(lr 1e-3), batch 256, 400 batches (one pass over ~100,000 transitions), MSE on the raw next
position.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from conseq.approx.base import STATE_DIM
from conseq.approx.data import Transitions
from conseq.approx.torch_model import TorchApproximator, torch_init


class ThesisMLP(nn.Module):
    """Table C.1: 9 -> 50 -> 25 -> 5 -> 3, ReLU everywhere (output included), dropout 0.1 after
    hidden layers 2 and 3. The table's 'ReLu' on the input layer is read by default as the
    Keras-style listing of the input (no weights, nothing applied to the raw inputs);
    ``input_relu=True`` applies a ReLU to the raw 9 inputs instead (the literal reading, which
    zeroes the always-negative shoulder angle)."""

    def __init__(self, dropout: float = 0.1, input_relu: bool = False) -> None:
        super().__init__()
        self.net = nn.Sequential(
            *([nn.ReLU()] if input_relu else []),
            nn.Linear(9, 50),
            nn.ReLU(),
            nn.Linear(50, 25),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(25, 5),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(5, 3),
            nn.ReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def _batches(n: int, batch_size: int, count: int, generator: torch.Generator):
    """``count`` index batches: successive shuffled passes over range(n)."""
    done = 0
    while done < count:
        perm = torch.randperm(n, generator=generator)
        for start in range(0, n - batch_size + 1, batch_size):
            yield perm[start : start + batch_size]
            done += 1
            if done >= count:
                return
        if n < batch_size:  # smaller than one batch: use everything
            yield perm
            done += 1


class MLPApproximator(TorchApproximator):
    """The thesis's Appendix C network, faithful including its flaws (see the module docstring).

    Inputs: the raw 9 numbers (theta, xyz, a) without normalisation; target: the raw next xyz.
    """

    name = "mlp"

    def __init__(
        self,
        lr: float = 1e-3,
        batch_size: int = 256,
        batches: int = 400,
        dropout: float = 0.1,
        input_relu: bool = False,
    ) -> None:
        self.lr, self.batch_size, self.batches, self.dropout = lr, batch_size, batches, dropout
        self.input_relu = input_relu
        self.meta: dict[str, Any] = {}
        super().__init__()

    def _build(self) -> nn.Module:
        return ThesisMLP(self.dropout, self.input_relu)

    def config(self) -> dict[str, Any]:
        return {
            "lr": self.lr,
            "batch_size": self.batch_size,
            "batches": self.batches,
            "dropout": self.dropout,
            "input_relu": self.input_relu,
        }

    def predict_torch(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.module(torch.cat([obs[..., :STATE_DIM], action], dim=-1))

    def fit(self, data: Transitions, seed: int = 0, **options: Any) -> np.ndarray:
        """Adam on MSE, ``batches`` mini-batches of ``batch_size`` (400 x 256: about one pass over
        100,000 transitions). Returns the MSE of every batch."""
        gen = torch.Generator().manual_seed(seed)
        torch_init(self.module, gen)
        x = torch.as_tensor(
            np.concatenate([data.obs[:, :STATE_DIM], data.action], axis=1), dtype=torch.float32
        )
        y = torch.as_tensor(data.next_ee_pos, dtype=torch.float32)
        opt = torch.optim.Adam(self.module.parameters(), lr=self.lr)
        self.module.train()
        losses = []
        with _dropout_generator(gen):
            for idx in _batches(len(x), self.batch_size, self.batches, gen):
                loss = nn.functional.mse_loss(self.module(x[idx]), y[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
        self.module.eval()
        self.fitted = True
        return np.asarray(losses)


class _dropout_generator:
    """Fork torch's global RNG for the duration of a fit, seeded from ``generator``.

    ``nn.Dropout`` draws from the global generator and takes no Generator argument; forking keeps
    the fit reproducible from its seed without disturbing anyone else's global RNG state.
    """

    def __init__(self, generator: torch.Generator) -> None:
        self.seed = int(torch.randint(0, 2**62, (1,), generator=generator))

    def __enter__(self):
        self._fork = torch.random.fork_rng(devices=[])
        self._fork.__enter__()
        torch.manual_seed(self.seed)

    def __exit__(self, *exc):
        return self._fork.__exit__(*exc)
