"""Simulation backends: they carry out commanded joint targets and report joints and flange.

A backend holds ``num_envs`` arms. ``reset(rows, q)`` places arms ``rows`` at joint angles q
[rad]; ``move_to(target)`` commands all arms to joint targets (N, 3) [rad], already clipped to the
limits. Afterwards ``q`` (N, 3) [rad] and ``ee_pos`` (N, 3) [m, base_link] hold what the arms
reached, ``command`` (N, 3) [rad] the joints last commanded (what a robot's controller knows) and
``step_origin`` the joints that the next step's change is added to: a UR5e streams each step from
its previous command, not from the measured joints. The kinematic backend reaches the target
exactly (all three agree) unless given a servo lag; a physics backend runs its controllers. A
backend with randomised dynamics also has ``randomise(rows, rngs)``, which the batch calls after
``reset`` with the episodes' own generators.
"""

from __future__ import annotations

import importlib
from typing import Protocol

import numpy as np


class Backend(Protocol):
    """What the environments need from a simulator."""

    name: str
    q: np.ndarray
    ee_pos: np.ndarray
    command: np.ndarray
    step_origin: np.ndarray

    def reset(self, rows: np.ndarray, q: np.ndarray) -> None: ...

    def move_to(self, target: np.ndarray) -> None: ...

    def get_state(self) -> dict[str, np.ndarray]: ...

    def set_state(self, state: dict[str, np.ndarray]) -> None: ...


#: Backend name -> (module, class): imported on first use (MuJoCo's needs the mujoco package).
_CLASSES = {
    "kinematic": ("conseq.env.sim.kinematic", "KinematicBackend"),
    "mujoco": ("conseq.env.sim.mujoco", "MujocoBackend"),
}


def backend_class(name: str) -> type:
    """The class of backend ``name``; its constructor's keyword parameters after ``num_envs`` are
    the backend's options (``backend_options``). Imports the backend's module."""
    if name not in _CLASSES:
        raise ValueError(f"unknown backend {name!r}; valid backends: {', '.join(_CLASSES)}")
    module, cls = _CLASSES[name]
    return getattr(importlib.import_module(module), cls)


def _kinematic(num_envs: int, **options) -> Backend:
    return backend_class("kinematic")(num_envs, **options)


def _mujoco(num_envs: int, **options) -> Backend:
    return backend_class("mujoco")(num_envs, **options)


BACKENDS = {"kinematic": _kinematic, "mujoco": _mujoco}


def make_backend(name: str, num_envs: int, **options) -> Backend:
    """Build a backend by name ('kinematic', 'mujoco') for ``num_envs`` arms."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; valid backends: {', '.join(BACKENDS)}")
    return BACKENDS[name](num_envs, **options)
