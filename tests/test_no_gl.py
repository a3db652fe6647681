"""MuJoCo physics without any GL library: import, build and step never need OpenGL (issue 13).

A fresh machine without libosmesa6 used to fail at ``import conseq.env.sim.mujoco``: the module set
``MUJOCO_GL=osmesa`` and ``import mujoco`` then died inside PyOpenGL. Each case runs in a fresh
interpreter whose ``ctypes`` cannot open OSMesa (as on a machine without the library, whether or
not this one has it) and no display.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import conseq

_CHILD = r"""
import ctypes

_open = ctypes.CDLL.__init__


def _no_osmesa(self, name, *args, **kwargs):  # PyOpenGL dlopens libOSMesa.so* through ctypes.CDLL
    if name is not None and "osmesa" in str(name).lower():
        raise OSError(f"{name}: cannot open shared object file: No such file or directory")
    _open(self, name, *args, **kwargs)


ctypes.CDLL.__init__ = _no_osmesa

import numpy as np

from conseq.env import robot
from conseq.env.envs import UR5eTaskEnv
from conseq.env.sim.mujoco import MujocoBackend, RenderingUnavailable, rendering_unavailable

backend = MujocoBackend(2)
start = backend.ee_pos.copy()
for _ in range(3):
    backend.move_to(robot.clip_joints(backend.q + 0.1))
assert np.all(np.linalg.norm(backend.ee_pos - start, axis=1) > 0.01), "the arms did not move"
env = UR5eTaskEnv("reach", backend="mujoco", render_mode="rgb_array")
env.reset(seed=0)
env.step(np.zeros(3, dtype=np.float32))

reason = rendering_unavailable()
assert reason is not None and "libosmesa6" in reason and "MUJOCO_GL" in reason, reason
try:
    env.render()
except RenderingUnavailable as exc:
    message = str(exc)
else:
    raise AssertionError("render() without OSMesa did not raise RenderingUnavailable")
assert "\n" not in message and "libosmesa6" in message and "MUJOCO_GL" in message, message
print("physics ok without OSMesa;", message)
"""


@pytest.mark.parametrize("mujoco_gl", [None, "osmesa"], ids=["MUJOCO_GL unset", "MUJOCO_GL=osmesa"])
def test_physics_without_osmesa(mujoco_gl):
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM")
    }
    if mujoco_gl is not None:
        env["MUJOCO_GL"] = mujoco_gl
    src = str(Path(conseq.__file__).resolve().parents[1])  # the conseq this test imports
    env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [env.get("PYTHONPATH")])])
    env["OMP_NUM_THREADS"] = "1"
    result = subprocess.run(
        [sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "physics ok without OSMesa" in result.stdout
