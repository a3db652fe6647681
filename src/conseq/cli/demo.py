"""``conseq demo`` and ``conseq render``: rollouts (random or of a trained policy) as pictures."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import typer

import conseq
from conseq.env.render import rollout_frames, save_frames
from conseq.env.sim import BACKENDS
from conseq.run.config import MAX_SEED, ConfigError

#: Picture formats ``render --out`` writes.
FORMATS = (".gif", ".png")


def _check(seed: int, backend: str) -> None:
    if not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"--seed must be between 0 and {MAX_SEED}, got {seed}")
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")


def _check_rendering(backend: str) -> None:
    """The MuJoCo backend renders through OpenGL: without a usable GL library, one error line
    (what to install) before anything is written."""
    if backend != "mujoco":
        return
    from conseq.env.sim.mujoco import rendering_unavailable

    why = rendering_unavailable()
    if why is not None:
        raise ConfigError(why)


def _load_policy(path: Path, agent_seed: int | None, task: str, selection: str = "none"):
    """The trained policy at ``path`` (a run directory or its policy.pt), checked against ``task``;
    ``selection`` as for :class:`conseq.deploy.policy.TrainedPolicy`."""
    from conseq.deploy.policy import TrainedPolicy
    from conseq.run.rundir import RunDir

    file = path / "policy.pt" if path.is_dir() else path
    if path.is_dir() and not file.exists():
        run = RunDir(path)
        state = run.status() if run.config.exists() else None
        why = "its run is not finished" if state == "running" else "it holds no finished run"
        raise ConfigError(f"no policy.pt in {str(path)!r}: {why} (--policy takes a finished run directory)")
    try:
        policy = TrainedPolicy(path, agent_seed, selection=selection)
    except ValueError as exc:  # a missing, damaged or foreign policy file, a seed it lacks
        raise ConfigError(str(exc)) from None
    if policy.task is not None and policy.task != task:
        raise ConfigError(
            f"{str(file)!r} was trained on task {policy.task!r}, not {task!r}: pass the --task it was "
            f"trained on (--task {policy.task})"
        )
    obs_dim = gym.make(conseq.ENV_IDS[task], **policy.task_options).observation_space.shape[0]
    if policy.obs_dim != obs_dim:
        raise ConfigError(
            f"{str(file)!r} takes observations of {policy.obs_dim} values, task {task!r} gives "
            f"{obs_dim}: pass the --task it was trained on"
        )
    return policy


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        out: Path = typer.Option(Path("out/demo"), help="Folder for the pictures."),
        seed: int = typer.Option(0, help="Seed of the rollouts."),
        backend: str = typer.Option("kinematic", help="Simulator: kinematic or mujoco."),
    ) -> None:
        """Random-policy rollout on each task: a summary line and a PNG strip per task."""
        _check(seed, backend)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {str(out)!r} is a file; give a folder for the pictures")
        _check_rendering(backend)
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
        policy: Path = typer.Option(
            None, help="A finished run directory (or its policy.pt): render its policy."
        ),
        agent_seed: int = typer.Option(None, help="Which agent of the run (its seed; default the first)."),
        selection: str = typer.Option(
            "none",
            help="With --policy: none (the mean action), def1 (definition 1 at deployment) or "
            "critic (the candidate the agent's critics value most).",
        ),
    ) -> None:
        """Save a rollout of one task (random, or a trained policy) as a GIF or a PNG strip."""
        from conseq.deploy.policy import DEPLOYMENT_SELECTIONS

        if task not in conseq.ENV_IDS:
            raise ConfigError(f"unknown task {task!r}; valid: {', '.join(conseq.ENV_IDS)}")
        if selection not in DEPLOYMENT_SELECTIONS:
            raise ConfigError(f"unknown --selection {selection!r}; valid: {', '.join(DEPLOYMENT_SELECTIONS)}")
        if selection != "none" and policy is None:
            raise ConfigError(f"--selection {selection} applies to a trained policy: pass --policy RUN_DIR")
        _check(seed, backend)
        if out.suffix.lower() not in FORMATS:
            raise ConfigError(f"--out {str(out)!r} must end in {' or '.join(FORMATS)}")
        if out.is_dir():
            raise ConfigError(
                f"--out {str(out)!r} is a folder; give a file name ending in {' or '.join(FORMATS)}"
            )
        act = _load_policy(policy, agent_seed, task, selection) if policy is not None else None
        _check_rendering(backend)
        options = act.task_options if act is not None else None
        frames, summary = rollout_frames(conseq.ENV_IDS[task], seed, backend, act, options)
        typer.echo(f"{summary['steps']} steps, success {summary['success']} -> {save_frames(frames, out)}")
