"""Headless drawings of the arm (matplotlib Agg): the links, the flange path, targets and box; and
one rolled-out episode as frames (:func:`rollout_frames`, what ``conseq demo`` and ``conseq render``
save)."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from conseq.env import robot

_MARKER_STYLE = {
    "goal": {"color": "tab:green", "marker": "*", "s": 220},
    "via point": {"color": "tab:orange", "marker": "D", "s": 90},
}


def _box_edges(low: np.ndarray, high: np.ndarray):
    corners = np.array(list(itertools.product(*zip(low, high))))
    for a, b in itertools.combinations(range(8), 2):
        if np.count_nonzero(corners[a] != corners[b]) == 1:
            yield corners[[a, b]]


def draw_scene(
    q: np.ndarray,
    path: np.ndarray,
    markers: dict[str, np.ndarray],
    title: str | None = None,
    size_px: int = 480,
) -> np.ndarray:
    """RGB image (size_px, size_px, 3) uint8 of the arm at joints ``q`` [rad].

    ``path`` (T, 3) is the flange trajectory so far [m]; ``markers`` maps names ('goal',
    'via point') to positions [m]. The grey wireframe is the workspace box of Table A.1.
    """
    dpi = 100
    fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    ax = fig.add_subplot(projection="3d")
    for edge in _box_edges(robot.WORKSPACE_LOW, robot.WORKSPACE_HIGH):
        ax.plot(*edge.T, color="0.7", lw=0.8)
    frames = robot.frame_positions(q)
    ax.plot(*frames.T, color="tab:blue", lw=4, marker="o", ms=5, label="arm")
    if len(path) > 1:
        ax.plot(*np.asarray(path).T, color="tab:red", lw=1.5, label="flange path")
    for name, point in markers.items():
        style = _MARKER_STYLE.get(name, {"color": "k", "marker": "x", "s": 80})
        ax.scatter(*point, label=name, depthshade=False, **style)
    ax.set(
        xlim=(-0.4, 0.9), ylim=(-0.4, 0.9), zlim=(0.0, 1.1), xlabel="x [m]", ylabel="y [m]", zlabel="z [m]"
    )
    ax.set_box_aspect((1.3, 1.3, 1.1), zoom=0.88)
    ax.view_init(elev=22, azim=-50)
    ax.legend(loc="upper left", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    # tight_layout does not see the 3D axis labels; leave a fixed margin so the z label fits.
    fig.subplots_adjust(left=0.0, right=0.94, bottom=0.02, top=0.92 if title else 0.98)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def save_frames(frames: list[np.ndarray], out: Path, fps: int = 10, strip_frames: int = 6) -> Path:
    """Save frames as an animated GIF (``.gif``) or a PNG strip of evenly spaced frames."""
    from PIL import Image

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".gif":
        images = [Image.fromarray(f) for f in frames]
        images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        return out
    picks = np.unique(np.linspace(0, len(frames) - 1, min(strip_frames, len(frames))).round().astype(int))
    Image.fromarray(np.concatenate([frames[i] for i in picks], axis=1)).save(out)
    return out


def rollout_frames(
    env_id: str,
    seed: int,
    backend: str = "kinematic",
    policy: Callable[[np.ndarray], np.ndarray] | None = None,
    task_options: dict | None = None,
) -> tuple[list[np.ndarray], dict]:
    """Frames and a summary of one episode of ``env_id`` (made with ``task_options``, those the
    policy was trained with) with ``policy`` (random when None)."""
    env = gym.make(env_id, backend=backend, render_mode="rgb_array", **(task_options or {}))
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    act = policy or (lambda _: env.action_space.sample())
    frames, total, steps, info = [env.render()], 0.0, 0, {}
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        frames.append(env.render())
        total, steps, done = total + reward, steps + 1, terminated or truncated
    env.close()
    return frames, {
        "return": total,
        "steps": steps,
        "success": info["is_success"],
        "final_distance": info["distance"],
    }
