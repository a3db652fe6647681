"""The ``conseq`` command. Each sub-command lives in its own module of this package.

Every bad input ends in one line on stderr, ``error: <message>``, and exit status 2: the
commands raise :class:`conseq.run.config.ConfigError` (or ``typer.BadParameter``), and click's own
usage errors (an option that takes an integer given ``abc``, an unknown option) are reformatted
to the same one line by :class:`OneLineErrors` instead of click's usage box.
"""

from __future__ import annotations

import sys

import typer
from typer.core import TyperGroup

from conseq.run.config import ConfigError
from conseq.run.ownership import Owned
from conseq.run.rundir import RunDirError


class OneLineErrors(TyperGroup):
    """The top-level group: usage errors, ConfigError, Owned and OSError become ``error: ...``, exit 2."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except typer.Abort:
            typer.echo("Aborted!", err=True)
            sys.exit(1)
        except typer.TyperException as exc:  # click's usage errors (typer vendors click)
            ctx = getattr(exc, "ctx", None)
            if type(exc).__name__ == "NoArgsIsHelpError":  # the help was shown already
                sys.exit(2)
            message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
            given = _given(sys.argv[1:] if args is None else list(args), getattr(exc, "param", None))
            if given is not None and repr(given) not in message:
                message = f"{message.rstrip('.')}; got {given!r}"
            hint = (
                f" (see '{ctx.command_path} --help')"
                if ctx is not None and hasattr(ctx, "command_path")
                else ""
            )
            _fail(f"{message}{hint}", getattr(exc, "exit_code", 2))
        except (ConfigError, RunDirError, Owned) as exc:
            _fail(str(exc), 2)
        except OSError as exc:  # a path the user gave that cannot be read or written
            _fail(f"{exc.strerror or exc}" + (f": {str(exc.filename)!r}" if exc.filename else ""), 2)
        sys.exit(rv if isinstance(rv, int) else 0)


def _given(args: list[str], param) -> str | None:
    """The value given on the command line for option ``param`` (its last occurrence), if any."""
    value = None
    for name in getattr(param, "opts", None) or []:
        if not name.startswith("-"):
            continue
        for i, arg in enumerate(args):
            if arg == name and i + 1 < len(args):
                value = args[i + 1]
            elif arg.startswith(name + "="):
                value = arg[len(name) + 1 :]
    return value


def _fail(message: str, code: int) -> None:
    first = message.strip().splitlines()[0] if message.strip() else "bad input"
    typer.echo(f"error: {first}", err=True)
    sys.exit(code)


from conseq.cli import approx as _approx  # noqa: E402
from conseq.cli import bridge as _bridge  # noqa: E402
from conseq.cli import demo as _demo  # noqa: E402
from conseq.cli import evaluate as _evaluate  # noqa: E402
from conseq.cli import export as _export  # noqa: E402
from conseq.cli import oracle as _oracle  # noqa: E402
from conseq.cli import report as _report  # noqa: E402
from conseq.cli import study as _study  # noqa: E402
from conseq.cli import train as _train  # noqa: E402

app = typer.Typer(
    cls=OneLineErrors,
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Consequential action selection on a UR5e arm.",
)
_demo.register(app)
_approx.register(app)
_train.register(app)
_report.register(app)
_study.register(app)
_oracle.register(app)
_evaluate.register(app)
_export.register(app)
_bridge.register(app)


def main() -> None:
    """Entry point of the ``conseq`` script."""
    app()
