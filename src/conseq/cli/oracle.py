"""``conseq oracle``: the limit, a planner with exact forward kinematics (no learning)."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command(name="oracle")
    def oracle_command(
        task: str = typer.Option(..., help="reach, via_point or velocity."),
        episodes: int = typer.Option(1000, help="Episodes to plan (episode i is env.reset(seed=SEED + i))."),
        seed: int = typer.Option(0, help="Seed of episode 0."),
        out: Path = typer.Option(None, help="Also write the result (rate, failed episodes, timing) as JSON."),
        backend: str = typer.Option(
            "kinematic", help="Simulator the episodes run on: kinematic, or mujoco (physics)."
        ),
        backend_option: list[str] = typer.Option(
            [], help="A backend option, key=value: --backend-option mode=settle (repeatable)."
        ),
    ) -> None:
        """Solve episodes with a planner that knows the exact kinematics; print the success rate.
        On MuJoCo its model of a step carries out the fraction of a commanded joint change that
        the servos do (about 0.63 in dynamic mode): the bound for policies evaluated there."""
        from conseq.cli.common import backend_options
        from conseq.env.planner import solve
        from conseq.env.tasks import TASKS

        if task not in TASKS:
            typer.echo(f"error: unknown task {task!r}; valid tasks: {', '.join(TASKS)}", err=True)
            raise typer.Exit(2)
        if episodes < 1:
            typer.echo(f"error: --episodes must be a positive integer, got {episodes}", err=True)
            raise typer.Exit(2)
        options = backend_options(backend, backend_option)
        result = solve(task, episodes, seed, backend=backend, backend_options=options)
        ok = int(result.success.sum())
        where = "" if backend == "kinematic" else f" on {backend} {options}"
        typer.echo(
            f"{task}{where}: success {result.success_rate:.3f} ({ok}/{episodes}), episodes seeded {seed}.."
            f"{seed + episodes - 1}, mean {result.steps.mean():.1f} steps, {result.seconds:.1f} s"
        )
        if result.failures:
            typer.echo(
                "failed episodes: " + ", ".join(f"{i} ({result.notes.get(i, '?')})" for i in result.failures)
            )
        if out is not None:
            from conseq.run.rundir import atomic_write, provenance

            out.parent.mkdir(parents=True, exist_ok=True)
            data = {**provenance(), **result.to_dict()}
            atomic_write(out, lambda tmp: tmp.write_text(json.dumps(data, indent=2) + "\n"))
            typer.echo(f"-> {out}")
