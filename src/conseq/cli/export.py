"""``conseq export RUN --seed S --out FILE.onnx``: one agent's deterministic policy as ONNX.

The file runs in onnxruntime without conseq or torch: ``observation`` float32 (batch, obs_dim)
in, ``action`` (batch, 3) in [-1, 1] out; its metadata names the environment, task options and
observation layout it expects (:mod:`conseq.deploy.export`; docs/deploy.md shows the whole loop). It
needs the ``export`` extra (``pip install -e ".[export]"``).
"""

from __future__ import annotations

import json
from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command(name="export")
    def export_command(
        run: Path = typer.Argument(..., help="A finished run directory (config.json, policy.pt)."),
        out: Path = typer.Option(..., "--out", help="The ONNX file to write (.onnx)."),
        seed: int = typer.Option(None, help="The agent (its training seed); a run of one agent needs none."),
        force: bool = typer.Option(False, "--force", help="Replace --out if it exists."),
    ) -> None:
        """One agent's deterministic policy as ONNX (observation in, action in [-1, 1] out)."""
        from conseq.cli.common import check_run
        from conseq.deploy.export import export_policy, require_extra

        require_extra()
        check_run(run, seed, "export")
        meta = export_policy(run, out, seed, force)
        options = ", ".join(f"{k}={v!r}" for k, v in json.loads(meta["task_options"]).items()) or "none"
        typer.echo(
            f"{run}: agent seed {meta['seed']}, {meta['env_id']} (task options: {options}), "
            f"{meta['policy']} -> {out}"
        )
