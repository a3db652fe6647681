"""Shared machinery of the fitted (torch) approximators and their file format.

:class:`TorchApproximator` wraps a torch module with normalisation buffers: batched numpy
prediction, :meth:`~TorchApproximator.save` and the checks when a file's weights are loaded back.
A saved file is ``torch.save`` of a plain dict (``kind`` = :data:`FILE_KIND`, ``version``,
``name``, ``config``, ``fitted``, ``meta``, ``state_dict``, ``extra``), readable with
``weights_only=True``; :func:`conseq.approx.registry.load_approximator` reads it.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from conseq.approx.base import STATE_DIM, Approximator, check_inputs

#: Tag stored in every saved model file.
FILE_KIND = "conseq.approx"
FILE_VERSION = 1


class TorchApproximator(Approximator):
    """Shared machinery of the fitted models: a torch module, normalisation buffers, save/load."""

    trainable = True

    def __init__(self) -> None:
        self.module: nn.Module = self._build()
        self.module.eval()
        self.fitted = False

    # Subclasses -------------------------------------------------------------------------------
    @abstractmethod
    def _build(self) -> nn.Module: ...

    @abstractmethod
    def config(self) -> dict[str, Any]:
        """Constructor arguments, stored in saved files."""

    @abstractmethod
    def predict_torch(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Next flange position for float tensors (..., obs_dim) and (..., 3); module in eval mode."""

    def extra_state(self) -> dict[str, torch.Tensor]:
        """Tensors besides the module's parameters that a saved file must hold."""
        return {}

    def load_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        pass

    # Common -----------------------------------------------------------------------------------
    def predict(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        obs, action = check_inputs(obs, action)
        lead = obs.shape[:-1]
        o = torch.as_tensor(
            np.ascontiguousarray(obs[..., :STATE_DIM]).reshape(-1, STATE_DIM), dtype=torch.float32
        )
        a = torch.as_tensor(np.ascontiguousarray(action).reshape(-1, 3), dtype=torch.float32)
        self.module.eval()
        with torch.no_grad():
            out = self.predict_torch(o, a)
        return out.double().numpy().reshape(*lead, 3)

    def save(self, path: str | Path) -> Path:
        """Write the model: a dict of metadata, the module's state dict and extra tensors."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(
            {
                "kind": FILE_KIND,
                "version": FILE_VERSION,
                "name": self.name,
                "config": self.config(),
                "fitted": self.fitted,
                "meta": dict(getattr(self, "meta", {})),
                "state_dict": {k: v.detach().clone() for k, v in self.module.state_dict().items()},
                "extra": {k: v.detach().clone() for k, v in self.extra_state().items()},
            },
            path,
        )
        return path

    def _load_state(self, blob: dict, path: Path) -> None:
        own = self.module.state_dict()
        theirs = blob.get("state_dict")
        if not isinstance(theirs, dict):
            raise ValueError(f"{path}: no state dict in the model file")
        if set(own) != set(theirs) or any(own[k].shape != theirs[k].shape for k in own):
            want = {k: tuple(v.shape) for k, v in own.items()}
            got = {k: tuple(v.shape) for k, v in theirs.items() if isinstance(v, torch.Tensor)}
            raise ValueError(
                f"{path}: the weights do not fit a {self.name!r} model with config {self.config()}: "
                f"expected {want}, file has {got}"
            )
        self.module.load_state_dict(theirs)
        self.module.eval()
        extra = blob.get("extra", {})
        own_extra = self.extra_state()
        for k, v in own_extra.items():
            if k not in extra or not isinstance(extra[k], torch.Tensor) or extra[k].shape != v.shape:
                raise ValueError(f"{path}: missing or wrongly shaped tensor {k!r} for a {self.name!r} model")
        self.load_extra_state(extra)
        self.fitted = bool(blob.get("fitted", True))
        self.meta = dict(blob.get("meta", {}))


def torch_init(module: nn.Module, generator: torch.Generator) -> None:
    """Re-initialise every Linear like torch's default (Kaiming-uniform a=sqrt(5)) from ``generator``."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            bound = 1.0 / math.sqrt(m.in_features)
            with torch.no_grad():
                m.weight.copy_((torch.rand(m.weight.shape, generator=generator) * 2 - 1) * bound)
                m.bias.copy_((torch.rand(m.bias.shape, generator=generator) * 2 - 1) * bound)
