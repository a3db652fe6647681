"""``conseq report DIR``: the study's figures and tables (report.md, index.html, summary.csv)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command(name="report")
    def report_command(
        study_dir: str = typer.Argument(
            ..., help="Study directory or storage URI (holds study.json and runs/)."
        ),
        out: str = typer.Option(None, help="Report folder or storage URI (default: DIR/report)."),
        reps: int = typer.Option(2000, help="Bootstrap resamples of every interval."),
        seed: int = typer.Option(12345, help="Seed of the bootstrap's random generator."),
        fresh_episodes: int = typer.Option(
            200, help="Fresh episodes per agent (and for the planner) of the fresh-episode table; 0: none."
        ),
        physics_episodes: int = typer.Option(
            0, help="Fresh episodes per agent of the physics table (MuJoCo settle and dynamic); 0: none."
        ),
        peers: Path = typer.Option(
            None, help="The head-to-head's results (benchmarks/peers.py --out DIR), beside the study's SAC."
        ),
    ) -> None:
        """Build the study report: Tables 4.1/4.2, IQM and P(improvement), Figures 4.1-4.7, D.1/D.2."""
        from conseq.analysis.peers import PeersError, peer_results
        from conseq.analysis.report import StudyError, build_study_report
        from conseq.learn.process import prepare_cpu_process

        prepare_cpu_process()  # its fresh and physics episodes run as conseq evaluate's

        if reps < 1:
            typer.echo("error: --reps must be at least 1", err=True)
            raise typer.Exit(2)
        for flag, value in (("--fresh-episodes", fresh_episodes), ("--physics-episodes", physics_episodes)):
            if value < 0:
                typer.echo(f"error: {flag} must not be negative, got {value}", err=True)
                raise typer.Exit(2)
        if peers is not None:
            try:
                peer_results(peers)  # before anything is built
            except PeersError as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(2) from None
        try:
            path = build_study_report(
                study_dir,
                out,
                reps=reps,
                seed=seed,
                fresh_episodes=fresh_episodes,
                physics_episodes=physics_episodes,
                peers_dir=peers,
            )
        except StudyError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(str(path))
