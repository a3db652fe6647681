"""``conseq demo`` and ``conseq render``: rollouts (random or of a trained policy) as pictures."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import typer

import conseq
from conseq.render import save_frames


def rollout_frames(env_id: str, seed: int, backend: str = "kinematic",
                   policy: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[list[np.ndarray], dict]:
    """Frames and a summary of one episode of ``env_id`` with ``policy`` (random when None)."""
    env = gym.make(env_id, backend=backend, render_mode="rgb_array")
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
        seed: int = typer.Option(0, help="Seed of the episode."),
        backend: str = typer.Option("kinematic", help="Simulator: kinematic or mujoco."),
        policy: Path = typer.Option(None, help="A finished run directory (or its policy.pt): render its policy."),
        agent_seed: int = typer.Option(None, help="Which agent of the run (its seed; default the first)."),
    ) -> None:
        """Save a rollout of one task (random, or a trained policy) as a GIF or a PNG strip."""
        if task not in conseq.ENV_IDS:
            raise typer.BadParameter(f"unknown task {task!r}; valid: {', '.join(conseq.ENV_IDS)}")
        act = None
        if policy is not None:
            from conseq.policy import TrainedPolicy

            try:
                act = TrainedPolicy(policy, agent_seed)
            except ValueError as exc:
                raise typer.BadParameter(str(exc)) from None
        frames, summary = rollout_frames(conseq.ENV_IDS[task], seed, backend, act)
        typer.echo(f"{summary['steps']} steps, success {summary['success']} -> {save_frames(frames, out)}")
