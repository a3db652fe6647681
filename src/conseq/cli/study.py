"""``conseq study``: run the thesis's grid of experiments and write the report."""

from __future__ import annotations

from pathlib import Path

import typer

from conseq.config import ConfigError
from conseq.ownership import Owned


def register(app: typer.Typer) -> None:
    @app.command()
    def study(
        preset: str = typer.Option("quick", help="Built-in preset (quick, paper) or a path to a .toml file."),
        out: Path = typer.Option(None, help="Study directory (default: out/study-<preset>)."),
        executor: str = typer.Option("local", help="local (processes on this machine) or ray."),
        address: str = typer.Option(None, help="Ray cluster address (ray executor only)."),
        workers: int = typer.Option(0, help="Local worker processes (0: one per core)."),
        progress_every: float = typer.Option(120.0, help="Seconds between progress lines (0: none)."),
    ) -> None:
        """Run tasks x variants x seeds (resuming what an earlier call left), then the report."""
        from conseq.study import load_preset, run_study

        try:
            spec = load_preset(preset)
            target = out or Path("out") / f"study-{spec.name}"
            report = run_study(
                spec,
                target,
                executor=executor,
                address=address,
                workers=workers or None,
                log=typer.echo,
                progress_every_s=progress_every,
            )
        except (ConfigError, Owned) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"report: {report}")
