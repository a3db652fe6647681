"""``conseq train``: train a population of SAC agents (one per seed) on one task."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch
import typer
from tqdm import tqdm

from conseq.learn.process import prepare_cpu_process
from conseq.run.config import ConfigError, load_config, parse_seeds
from conseq.run.ownership import Owned
from conseq.run.rundir import RunDirError, RunFinished
from conseq.run.train import Trainer, TrainingDiverged, resume, rolling_success, train

#: Seconds between plain progress lines where the output is not a terminal.
PLAIN_PROGRESS_EVERY = 10.0


class _Progress:
    """Progress over all agents' episodes with rolling success and steps per second: a tqdm bar
    on a terminal; elsewhere (a log file, CI, a Ray worker), where a redrawn bar would make one
    line of many kilobytes, a plain line every :data:`PLAIN_PROGRESS_EVERY` seconds and at the end."""

    def __init__(self, stream=None, every: float = PLAIN_PROGRESS_EVERY) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.bar: tqdm | None = None
        self.plain = not (hasattr(self.stream, "isatty") and self.stream.isatty())
        self.every, self.last_line, self.line, self.printed = every, -float("inf"), "", ""

    def __call__(self, trainer: Trainer, seconds: float) -> None:
        total = trainer.num_agents * trainer.config.episodes
        done = int(sum(min(e, trainer.config.episodes) for e in trainer.episode))
        success = f"{rolling_success(trainer):.2f}"
        rate = f"{trainer.step_count * trainer.num_agents / max(seconds, 1e-9):.0f}"
        if self.plain:
            self.line = f"progress: {done}/{total} episodes, success {success}, {rate} steps/s"
            if time.monotonic() - self.last_line >= self.every:
                self._emit()
            return
        if self.bar is None:
            self.bar = tqdm(total=total, unit="ep", dynamic_ncols=True, file=self.stream)
        if done != self.bar.n:
            self.bar.update(done - self.bar.n)
            self.bar.set_postfix(success=success, steps_s=rate)

    def _emit(self) -> None:
        print(self.line, file=self.stream, flush=True)
        self.last_line, self.printed = time.monotonic(), self.line

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.plain and self.line != self.printed:
            self._emit()


def register(app: typer.Typer) -> None:
    @app.command(name="train")
    def train_command(
        task: str = typer.Option(None, help="reach, via_point or velocity."),
        episodes: int = typer.Option(None, help="Episodes per agent (the thesis's epochs)."),
        seeds: str = typer.Option(None, help="Seeds, one agent each: a range 0-4 or a list 0,2,5."),
        out: Path = typer.Option(None, help="Run directory."),
        backend: str = typer.Option(None, help="Simulator: kinematic or mujoco."),
        device: str = typer.Option(None, help="cpu or cuda."),
        selection: str = typer.Option(
            None, help="Action selection: none, def1, def2 or critic (the draw its critics rate best)."
        ),
        approx: str = typer.Option(None, help="State approximator for def1/def2: fk, mlp or learned."),
        approx_path: Path = typer.Option(None, help="Saved approximator model (for mlp / learned)."),
        config: Path = typer.Option(None, help="TOML or JSON config file."),
        set_: list[str] = typer.Option(
            [], "--set", help="Override a config key: --set sac.lr=1e-3 (repeatable)."
        ),
        resume_dir: Path = typer.Option(
            None,
            "--resume",
            help="Continue the run in this directory (its "
            "config.json is the config; a finished run is reported, exit 0).",
        ),
        force: bool = typer.Option(False, help="Overwrite a run directory that holds a run."),
        threads: int = typer.Option(0, help="Torch threads (0: torch's default)."),
        tensorboard: bool = typer.Option(
            None, "--tensorboard/--no-tensorboard", help="TensorBoard event files in <out>/tb/ [default: on]."
        ),
    ) -> None:
        """Train SAC agents, one per seed, in lockstep; logs, checkpoints and resumes."""
        if threads:
            torch.set_num_threads(threads)
        prepare_cpu_process()
        progress = _Progress()
        try:
            if resume_dir is not None:
                given = [
                    name
                    for name, value in {
                        "--task": task,
                        "--episodes": episodes,
                        "--seeds": seeds,
                        "--out": out,
                        "--backend": backend,
                        "--device": device,
                        "--selection": selection,
                        "--approx": approx,
                        "--approx-path": approx_path,
                        "--config": config,
                        "--set": set_ or None,
                        "--force": force or None,
                    }.items()
                    if value is not None
                ]
                if given:
                    raise ConfigError(
                        f"--resume continues a run with its own config.json; drop {', '.join(given)}"
                    )
                trainer = resume(resume_dir, progress)
                out_dir = resume_dir
            else:
                overrides = {
                    k: v
                    for k, v in {
                        "task": task,
                        "episodes": episodes,
                        "backend": backend,
                        "device": device,
                        "selection.name": selection,
                        "selection.approx": approx,
                        "selection.approx_path": str(approx_path) if approx_path else None,
                        "tensorboard": tensorboard,
                    }.items()
                    if v is not None
                }
                if seeds is not None:
                    overrides["seeds"] = parse_seeds(seeds)
                cfg = load_config(config, overrides, set_)
                if out is None:
                    raise ConfigError("--out is required (the run directory)")
                trainer = train(cfg, out, force=force, progress=progress)
                out_dir = out
        except RunFinished as exc:
            progress.close()
            typer.echo(str(exc))
            return
        except (ConfigError, RunDirError, Owned) as exc:
            progress.close()
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        except TrainingDiverged as exc:
            progress.close()
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
        progress.close()
        typer.echo(
            f"finished: {trainer.num_agents} agents x {trainer.config.episodes} episodes, "
            f"{trainer.step_count} steps, rolling success {rolling_success(trainer):.2f} -> {out_dir}"
        )
