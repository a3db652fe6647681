"""``conseq evaluate RUN``: a finished run's agents on fresh episodes, per agent and over agents.

Every agent (or ``--seed``'s one) runs the same ``--episodes`` fresh episodes (episode i seeded
``--eval-seed`` + i, default :data:`conseq.deploy.evaluation.FRESH_SEED`: no training evaluation's), in
each ``--mode``: the deterministic policy, the stochastic one, or the deterministic one with a
deployment selection (``def1``, ``critic``). It runs on the run's own backend, or on another
(``--backend mujoco --backend-option mode=settle``: does a policy trained on the kinematic
simulator hold in physics?). The loop is :func:`conseq.deploy.evaluation.evaluate_run`, the one the
report's fresh-episode table runs.

Intervals (95%): per agent, the Wilson score interval of its success over its episodes
(:func:`conseq.analysis.stats.wilson_ci`: a binomial proportion, not a point at 100%); for the
mean over agents, the report's percentile bootstrap over agents (2000 resamples, seed 12345;
:func:`conseq.analysis.stats.bootstrap_ci`), which measures how much the agents differ (not how
many episodes each ran). Beside success: the fraction of episodes that reach the time limit, and
of those the fraction in which the arm stalled (the flange moved less than 5 mm over the last 5
steps).
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from conseq.analysis.rollouts import summarize
from conseq.cli.common import backend_options, check_json_path, check_run
from conseq.deploy.evaluation import FRESH_SEED, MODE_NAMES, POLICY_MODES
from conseq.run.config import MAX_SEED, ConfigError

#: Default of ``--mode``.
DEFAULT_MODES = ("deterministic",)


def _row(label: str, r: dict, count: str) -> str:
    interval = f"[{r['low']:.3f}, {r['high']:.3f}]"
    return (
        f"  {label:>8}  {r['success']:7.3f}  {interval:>14}  {count:>11}  {r['timed_out']:9.3f}  "
        f"{r['stalled_of_timed_out']:9.3f}"
    )


def table(summary: dict) -> list[str]:
    """The lines of one mode's table: one per agent, then the mean over agents (if several)."""
    head = ("agent", "success", "95% interval", "solved", "timed out", "stalled")
    lines = ["  " + "  ".join(f"{h:>{w}}" for h, w in zip(head, (8, 7, 14, 11, 9, 9), strict=True))]
    for seed, a in summary["agents"].items():
        lines.append(_row(f"seed {seed}", a, f"{a['successes']}/{a['episodes']}"))
    m = summary["mean"]
    if m["agents"] > 1:
        lines.append(_row("mean", m, f"{m['agents']} agents"))
    return lines


def register(app: typer.Typer) -> None:
    @app.command(name="evaluate")
    def evaluate_command(
        run: Path = typer.Argument(..., help="A finished run directory (config.json, policy.pt)."),
        episodes: int = typer.Option(1000, help="Fresh episodes per agent (episode i seeded EVAL_SEED + i)."),
        eval_seed: int = typer.Option(
            FRESH_SEED, help="Seed of episode 0 (default: past every training evaluation)."
        ),
        seed: int = typer.Option(None, help="Only this agent (its training seed; default: every agent)."),
        mode: list[str] = typer.Option(
            list(DEFAULT_MODES),
            help="How the policy acts: deterministic (none), stochastic, def1 or critic (the "
            "deterministic policy with that deployment selection), or all; repeat or comma-separate.",
        ),
        backend: str = typer.Option(None, help="Simulator: kinematic or mujoco (default: the run's)."),
        backend_option: list[str] = typer.Option(
            [], help="A backend option, key=value: --backend-option mode=settle (repeatable)."
        ),
        noise_seed: int = typer.Option(0, help="Seed of the policy samples (stochastic, def1, critic)."),
        json_path: Path = typer.Option(None, "--json", help="Also write the numbers to this JSON file."),
    ) -> None:
        """A finished run's agents on fresh episodes: success [95% interval], time-outs, stalls."""
        from conseq.deploy.evaluation import evaluate_run, parse_modes, run_backend
        from conseq.learn.process import prepare_cpu_process
        from conseq.run.rundir import atomic_write, provenance

        if episodes < 1:
            raise ConfigError(f"--episodes must be a positive integer, got {episodes}")
        if not 0 <= eval_seed <= MAX_SEED - episodes + 1:
            raise ConfigError(
                f"--eval-seed must be between 0 and {MAX_SEED - episodes + 1} (its last episode is "
                f"seeded EVAL_SEED + {episodes - 1}), got {eval_seed}"
            )
        if not 0 <= noise_seed <= MAX_SEED:
            raise ConfigError(f"--noise-seed must be between 0 and {MAX_SEED}, got {noise_seed}")
        config = check_run(run, seed)
        try:
            available = tuple(
                m for m in POLICY_MODES if m != "deterministic + critic" or config["has_critics"]
            )
            modes = parse_modes(mode, available)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if "deterministic + critic" in modes and not config["has_critics"]:
            raise ConfigError(
                f"mode critic needs the agents' critics, and the policy.pt in {str(run)!r} holds none "
                "(it was saved before policies kept them)"
            )
        name, base = run_backend(config, backend)
        options = backend_options(name, backend_option, base)
        if json_path is not None:
            check_json_path(json_path)
        prepare_cpu_process()
        agents = None if seed is None else [seed]
        try:
            results = evaluate_run(run, episodes, eval_seed, noise_seed, modes, agents, name, options)
        except ValueError as exc:  # a policy that does not fit its run's environment
            raise ConfigError(str(exc)) from None
        trained = config.get("backend", "kinematic")
        shown = ", ".join(f"{k}={v}" for k, v in options.items())
        on = (
            f"backend {name}"
            + (f" ({shown})" if shown else "")
            + ("" if name == trained else f", trained on {trained}")
        )
        count = len(config["policy_seeds"]) if seed is None else 1
        typer.echo(
            f"{run}: task {config['task']}, {count} agent{'s' * (count != 1)} x {episodes} fresh episodes "
            f"(seeded {eval_seed}..{eval_seed + episodes - 1}), {on}"
        )
        out = {
            **provenance(),
            "run": str(run),
            "task": config["task"],
            "task_options": config.get("task_options", {}),
            "trained_backend": trained,
            "backend": name,
            "backend_options": options,
            "episodes": episodes,
            "eval_seed": eval_seed,
            "noise_seed": noise_seed,
            "intervals": {
                "level": 0.95,
                "agent": "Wilson score interval over the agent's episodes",
                "mean": "percentile bootstrap over agents (2000 resamples, seed 12345)",
            },
            "modes": {},
        }
        for m, per_agent in results.items():
            summary = summarize(per_agent)
            out["modes"][m] = summary
            short = next(k for k, v in MODE_NAMES.items() if v == m)
            typer.echo(f"{m}" + ("" if short == m else f" (--mode {short})"))
            for line in table(summary):
                typer.echo(line)
        typer.echo(
            "success: 95% Wilson interval per agent, bootstrap over agents for the mean; timed out: "
            "reached the time limit; stalled: of those, the flange moved < 5 mm over the last 5 steps"
        )
        if json_path is not None:
            atomic_write(json_path, lambda tmp: tmp.write_text(json.dumps(out, indent=2) + "\n"))
            typer.echo(f"-> {json_path}")
