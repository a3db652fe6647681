"""The ``conseq`` command. Each sub-command lives in its own module of this package."""

from __future__ import annotations

import typer

from conseq.cli import approx as _approx
from conseq.cli import demo as _demo
from conseq.cli import study as _study
from conseq.cli import train as _train
from conseq.cli import report as _report
from conseq.cli import oracle as _oracle

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Consequential action selection on a UR5e arm.")
_demo.register(app)
_approx.register(app)
_train.register(app)
_report.register(app)
_study.register(app)
_oracle.register(app)


def main() -> None:
    """Entry point of the ``conseq`` script."""
    app()
