"""Resumable state held as named NumPy arrays: what backends and tasks give the trainer's checkpoints."""

from __future__ import annotations

import numpy as np


class ArrayState:
    """Mixin: :meth:`get_state` and :meth:`set_state` over the arrays named by ``state_attributes``."""

    #: The attributes (NumPy arrays) that make the object's resumable state.
    state_attributes: tuple[str, ...] = ()

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of the arrays named by :attr:`state_attributes` (checkpointed)."""
        return {k: np.array(getattr(self, k)) for k in self.state_attributes}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`get_state` returned (KeyError naming a missing entry, nothing set)."""
        for k in self.state_attributes:
            if k not in state:
                raise KeyError(f"{type(self).__name__} state lacks {k!r}")
        for k in self.state_attributes:
            setattr(self, k, np.array(state[k]))
