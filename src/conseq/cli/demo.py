"""``conseq demo`` and ``conseq render``: random rollouts on each task, a summary and pictures."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import typer

import conseq
from conseq.render import save_frames


def rollout_frames(env_id: str, seed: int, backend: str = "kinematic") -> tuple[list[np.ndarray], dict]:
    """Frames and a summary of one random-policy episode of ``env_id``."""
    env = gym.make(env_id, backend=backend, render_mode="rgb_array")
    env.reset(seed=seed)
    env.action_space.seed(seed)
    frames, total, steps, info = [env.render()], 0.0, 0, {}
    done = False
    while not done:
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        frames.append(env.render())
        total, steps, done = total + reward, steps + 1, terminated or truncated
    env.close()
    return frames, {"return": total, "steps": steps, "success": info["is_success"], "final_distance": info["distance"]}


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        out: Path = typer.Option(Path("out/demo"), help="Folder for the pictures."),
        seed: int = typer.Option(0, help="Seed of the rollouts."),
        backend: str = typer.Option("kinematic", help="Simulator: kinematic or mujoco."),
    ) -> None:
        """Random-policy rollout on each task: a summary line and a PNG strip per task."""
        for task, env_id in conseq.ENV_IDS.items():
            frames, summary = rollout_frames(env_id, seed, backend)
            path = save_frames(frames, out / f"{task}.png")
            typer.echo(
                f"{env_id}: {summary['steps']} steps, return {summary['return']:.2f}, "
                f"success {summary['success']}, final distance {summary['final_distance']:.3f} m -> {path}"
            )

    @app.command()
    def render(
        task: str = typer.Option("reach", help="reach, via_point or velocity."),
        out: Path = typer.Option(Path("out/rollout.gif"), help="Output .gif (animation) or .png (strip)."),
        seed: int = typer.Option(0),
        backend: str = typer.Option("kinematic"),
    ) -> None:
        """Save a random-policy rollout of one task as a GIF or a PNG strip."""
        if task not in conseq.ENV_IDS:
            raise typer.BadParameter(f"unknown task {task!r}; valid: {', '.join(conseq.ENV_IDS)}")
        frames, _ = rollout_frames(conseq.ENV_IDS[task], seed, backend)
        typer.echo(save_frames(frames, out))
