"""``conseq study``: run the thesis's grid of experiments and write the report."""

from __future__ import annotations

from pathlib import Path

import typer

from conseq.run.config import ConfigError
from conseq.run.ownership import Owned
from conseq.run.shipped import shipped_names


def register(app: typer.Typer) -> None:
    @app.command()
    def study(
        preset: str = typer.Option(
            "quick", help=f"Built-in preset ({', '.join(shipped_names('preset'))}) or a path to a .toml file."
        ),
        out: str = typer.Option(
            None,
            help="Study directory or storage URI (file://, s3://, gs://, hdfs://) that every worker "
            "reaches (default: out/study-<preset>).",
        ),
        executor: str = typer.Option("local", help="local (processes on this machine) or ray."),
        address: str = typer.Option(None, help="Ray cluster address (ray executor only)."),
        workers: int = typer.Option(0, help="Local worker processes (0: one per core)."),
        scratch: str = typer.Option(
            None,
            help="Directory on each worker where runs train before they are copied to --out "
            "(default: in place for the local executor on a local --out, else the worker's temp dir).",
        ),
        progress_every: float = typer.Option(120.0, help="Seconds between progress lines (0: none)."),
    ) -> None:
        """Run tasks x variants x seeds (resuming what an earlier call left), then the report."""
        from conseq.analysis.report import build_study_report
        from conseq.learn.process import prepare_cpu_process
        from conseq.run.study import load_preset, run_study

        prepare_cpu_process()  # the report's fresh episodes run here, as conseq evaluate's
        try:
            spec = load_preset(preset)
            target = out or str(Path("out") / f"study-{spec.name}")
            location = run_study(
                spec,
                target,
                executor=executor,
                address=address,
                workers=workers or None,
                log=typer.echo,
                progress_every_s=progress_every,
                scratch=scratch,
            )
            report = build_study_report(location)
        except (ConfigError, Owned) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"report: {report}")
