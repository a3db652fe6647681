"""``conseq approx fit`` and ``conseq approx eval``: the state-approximator study (thesis 4.2).

``fit`` collects random-policy transitions, trains ``mlp`` (the thesis's network) or ``learned``
(this project's), and writes the model, its per-batch loss (CSV) and a loss figure like Figure 4.3.
``eval`` collects a held-out test set (the test stream of the training seed unless told otherwise),
prints mean / median / 95th-percentile Euclidean error and the agreement of the model's
definition-1 decisions with ``fk``'s, and writes per-sample errors (parquet), a JSON summary and a
density figure of the error with its mean like Figure 4.4.
"""

from __future__ import annotations

from pathlib import Path

import typer

import conseq

approx_app = typer.Typer(
    add_completion=False, no_args_is_help=True, help="State approximators: fit and evaluate (thesis 4.2)."
)


def _fittable() -> tuple[str, ...]:
    """Models ``fit`` can train (the registry's trainable ones)."""
    from conseq.approx import APPROXIMATORS

    return tuple(name for name, cls in APPROXIMATORS.items() if cls.trainable)


def register(app: typer.Typer) -> None:
    app.add_typer(approx_app, name="approx")


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(max(1, n))


def _check_seed(seed: int | None) -> None:
    from conseq.run.config import MAX_SEED

    if seed is not None and not 0 <= seed <= MAX_SEED:
        raise typer.BadParameter(f"must be between 0 and {MAX_SEED}, got {seed}", param_hint="--seed")


def _check_task(task: str) -> None:
    if task not in conseq.ENV_IDS:
        raise typer.BadParameter(
            f"unknown task {task!r}; valid: {', '.join(conseq.ENV_IDS)}", param_hint="--task"
        )


@approx_app.command()
def fit(
    task: str = typer.Option("reach", help="Task whose random-policy transitions train the model."),
    model: str = typer.Option("learned", help="mlp (the thesis's network) or learned (this project's)."),
    samples: int = typer.Option(100_000, help="Training transitions."),
    seed: int = typer.Option(0, help="Seed of the data (train stream) and the fit."),
    out: Path = typer.Option(Path("out/approx"), help="Folder for model.pt, loss.csv, loss.png, fit.json."),
    epochs: int = typer.Option(None, help="learned only: passes over the data (default: the model's)."),
    members: int = typer.Option(None, help="learned only: ensemble size (default: the model's)."),
    threads: int = typer.Option(1, help="torch CPU threads (1 is fastest for these small networks)."),
) -> None:
    """Collect transitions, train an approximator, save it with its loss curve and figure."""
    from conseq import approx

    if model not in _fittable():
        extra = " (fk is exact: nothing to fit)" if model == "fk" else ""
        raise typer.BadParameter(
            f"unknown model {model!r}{extra}; valid: {', '.join(_fittable())}", param_hint="--model"
        )
    _check_task(task)
    if samples <= 0:
        raise typer.BadParameter("must be positive", param_hint="--samples")
    _check_seed(seed)
    for name, value in (("--epochs", epochs), ("--members", members)):
        if value is not None and value < 1:
            raise typer.BadParameter(f"must be at least 1, got {value}", param_hint=name)
    _threads(threads)
    options = {}
    if model == "learned":
        options = {k: v for k, v in {"epochs": epochs, "members": members}.items() if v is not None}
    elif epochs is not None or members is not None:
        raise typer.BadParameter("--epochs/--members apply to --model learned only", param_hint="--model")
    _approximator, record = approx.fit_to_dir(model, task, out, samples=samples, seed=seed, **options)
    typer.echo(
        f"{model}: {record['batches']} batches on {samples} {task} transitions in "
        f"{record['fit_seconds']:.1f} s, "
        f"final loss {record['final_loss']:.3g} -> {out / 'model.pt'}"
    )


@approx_app.command("eval")
def evaluate(
    model_path: Path = typer.Option(None, help="A model.pt written by `conseq approx fit`."),
    model: str = typer.Option(None, help="Instead of --model-path: evaluate the exact `fk`."),
    test_samples: int = typer.Option(10_000, help="Held-out test transitions."),
    task: str = typer.Option(None, help="Task of the test data (default: the model's training task)."),
    seed: int = typer.Option(
        None, help="Seed of the test stream (default: the training seed's test stream)."
    ),
    out: Path = typer.Option(
        Path("out/approx"), help="Folder for eval.json, errors.parquet, error_density.png."
    ),
    threads: int = typer.Option(1, help="torch CPU threads."),
) -> None:
    """Mean / median / p95 error and def1 agreement with fk on a held-out test set; density figure."""
    from conseq import approx

    if (model_path is None) == (model is None):
        raise typer.BadParameter("give exactly one of --model-path or --model fk", param_hint="--model-path")
    if model is not None:
        if model != "fk":
            raise typer.BadParameter(
                f"unknown model {model!r}; --model takes only fk (fitted models: --model-path)",
                param_hint="--model",
            )
        approximator, name, meta = approx.make_approximator("fk"), "fk", {}
    else:
        try:
            approximator = approx.load_approximator(model_path)
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--model-path") from exc
        name, meta = approximator.name, approximator.meta
    task = task or meta.get("task", "reach")
    _check_task(task)
    _check_seed(seed)
    seed = meta.get("seed", 0) if seed is None else seed
    if test_samples <= 0:
        raise typer.BadParameter("must be positive", param_hint="--test-samples")
    _threads(threads)
    s = approx.evaluate_to_dir(approximator, out, task=task, test_samples=test_samples, seed=seed)
    figure = out / "error_density.png"
    typer.echo(f"{name} on {s['n']} held-out {task} transitions (seed {seed}, test stream):")
    typer.echo(f"  mean   {s['mean']:.5f} m   (thesis MLP: 0.0564 m)")
    typer.echo(f"  median {s['median']:.5f} m")
    typer.echo(f"  p95    {s['p95']:.5f} m")
    typer.echo(
        f"  def1 agreement with fk {100 * s['def1_agreement']:.2f}% "
        f"(non-Brownian: model {100 * s['def1_rate_model']:.1f}%, fk {100 * s['def1_rate_fk']:.1f}%)"
    )
    typer.echo(f"  -> {figure}")
