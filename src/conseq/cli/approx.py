"""``conseq approx fit`` and ``conseq approx eval``: the state-approximator study (thesis 4.2).

``fit`` collects random-policy transitions, trains ``mlp`` (the thesis's network) or ``learned``
(this project's), and writes the model, its per-batch loss (CSV) and a loss figure like Figure 4.3.
``eval`` collects a held-out test set (the test stream of the training seed unless told otherwise),
prints mean / median / 95th-percentile Euclidean error and the agreement of the model's
definition-1 decisions with ``fk``'s, and writes per-sample errors (parquet), a JSON summary and a
density figure of the error with its mean like Figure 4.4.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import typer

import conseq

approx_app = typer.Typer(
    add_completion=False, no_args_is_help=True, help="State approximators: fit and evaluate (thesis 4.2)."
)

#: Models ``fit`` can train.
FITTABLE = ("mlp", "learned")


def register(app: typer.Typer) -> None:
    app.add_typer(approx_app, name="approx")


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(max(1, n))


def _check_task(task: str) -> None:
    if task not in conseq.ENV_IDS:
        raise typer.BadParameter(f"unknown task {task!r}; valid: {', '.join(conseq.ENV_IDS)}", param_hint="--task")


def save_loss_figure(losses: np.ndarray, path: Path, title: str, ylabel: str) -> Path:
    """Per-batch training loss, log scale, with a rolling mean (Figure 4.3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    batches = np.arange(1, len(losses) + 1)
    ax.plot(batches, losses, color="tab:blue", lw=0.8, alpha=0.45, label="per batch")
    window = max(1, len(losses) // 50)
    if window > 1:
        smooth = np.convolve(losses, np.ones(window) / window, mode="valid")
        ax.plot(batches[window - 1 :], smooth, color="tab:blue", lw=2, label=f"rolling mean ({window})")
    ax.set_yscale("log")
    ax.set_xlabel("training batch")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def density(values: np.ndarray, grid: np.ndarray, max_points: int = 20_000) -> np.ndarray:
    """Gaussian kernel density of ``values`` on ``grid`` (Scott's bandwidth)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) > max_points:
        values = values[np.linspace(0, len(values) - 1, max_points).astype(int)]
    bandwidth = max(1.06 * values.std() * len(values) ** -0.2, 1e-12)
    z = (grid[:, None] - values[None, :]) / bandwidth
    return np.exp(-0.5 * z * z).sum(axis=1) / (len(values) * bandwidth * np.sqrt(2 * np.pi))


def save_error_figure(errors_m: np.ndarray, path: Path, title: str) -> Path:
    """Density of the Euclidean prediction error [mm] with a red dotted mean line (Figure 4.4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mm = np.asarray(errors_m) * 1000.0
    top = float(np.percentile(mm, 99.5)) * 1.1 or 1.0
    grid = np.linspace(0.0, top, 400)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    ax.fill_between(grid, density(mm, grid), color="tab:blue", alpha=0.3)
    ax.plot(grid, density(mm, grid), color="tab:blue", lw=1.5)
    mean, median, p95 = mm.mean(), np.median(mm), np.percentile(mm, 95)
    ax.axvline(mean, color="red", ls=":", lw=2, label=f"mean {mean:.3g} mm")
    ax.axvline(median, color="gray", ls="--", lw=1, label=f"median {median:.3g} mm")
    ax.axvline(p95, color="gray", ls="-.", lw=1, label=f"95th pct {p95:.3g} mm")
    ax.set_xlim(0, top)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("Euclidean error of the predicted next flange position [mm]")
    ax.set_ylabel("density [1/mm]")
    ax.set_title(title)
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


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

    if model not in FITTABLE:
        extra = " (fk is exact: nothing to fit)" if model == "fk" else ""
        raise typer.BadParameter(f"unknown model {model!r}{extra}; valid: {', '.join(FITTABLE)}", param_hint="--model")
    _check_task(task)
    if samples <= 0:
        raise typer.BadParameter("must be positive", param_hint="--samples")
    _threads(threads)
    options = {}
    if model == "learned":
        options = {k: v for k, v in {"epochs": epochs, "members": members}.items() if v is not None}
    elif epochs is not None or members is not None:
        raise typer.BadParameter("--epochs/--members apply to --model learned only", param_hint="--model")
    approximator = approx.make_approximator(model, **options)
    start = time.perf_counter()
    data = approx.collect_transitions(task, samples, seed, split="train")
    collect_s = time.perf_counter() - start
    start = time.perf_counter()
    losses = approximator.fit(data, seed=seed)
    fit_s = time.perf_counter() - start
    approximator.meta = {"task": task, "samples": samples, "seed": seed, "fit_seconds": fit_s}
    out.mkdir(parents=True, exist_ok=True)
    model_path = approximator.save(out / "model.pt")
    import pandas as pd

    pd.DataFrame({"batch": np.arange(1, len(losses) + 1), "loss": losses}).to_csv(out / "loss.csv", index=False)
    ylabel = "MSE of next xyz [m²]" if model == "mlp" else "MSE of normalised displacement"
    save_loss_figure(losses, out / "loss.png", f"{model} on {task}: training loss ({len(losses)} batches)", ylabel)
    record = {
        "model": model,
        "config": approximator.config(),
        "task": task,
        "samples": samples,
        "seed": seed,
        "batches": len(losses),
        "final_loss": float(losses[-1]),
        "collect_seconds": collect_s,
        "fit_seconds": fit_s,
    }
    (out / "fit.json").write_text(json.dumps(record, indent=2))
    typer.echo(
        f"{model}: {len(losses)} batches on {samples} {task} transitions in {fit_s:.1f} s, "
        f"final loss {losses[-1]:.3g} -> {model_path}"
    )


@approx_app.command("eval")
def evaluate(
    model_path: Path = typer.Option(None, help="A model.pt written by `conseq approx fit`."),
    model: str = typer.Option(None, help="Instead of --model-path: evaluate the exact `fk`."),
    test_samples: int = typer.Option(10_000, help="Held-out test transitions."),
    task: str = typer.Option(None, help="Task of the test data (default: the model's training task)."),
    seed: int = typer.Option(None, help="Seed of the test stream (default: the training seed's test stream)."),
    out: Path = typer.Option(Path("out/approx"), help="Folder for eval.json, errors.parquet, error_density.png."),
    threads: int = typer.Option(1, help="torch CPU threads."),
) -> None:
    """Mean / median / p95 error and def1 agreement with fk on a held-out test set; density figure."""
    from conseq import approx

    if (model_path is None) == (model is None):
        raise typer.BadParameter("give exactly one of --model-path or --model fk", param_hint="--model-path")
    if model is not None:
        if model != "fk":
            raise typer.BadParameter(
                f"unknown model {model!r}; --model takes only fk (fitted models: --model-path)", param_hint="--model"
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
    seed = meta.get("seed", 0) if seed is None else seed
    if test_samples <= 0:
        raise typer.BadParameter("must be positive", param_hint="--test-samples")
    _threads(threads)
    data = approx.collect_transitions(task, test_samples, seed, split="test")
    result = approx.evaluate(approximator, data)
    s = result.summary
    out.mkdir(parents=True, exist_ok=True)
    import pandas as pd

    pd.DataFrame(
        {
            "error_m": result.errors,
            "predicted_displacement_m": result.predicted_displacement,
            "fk_displacement_m": result.fk_displacement,
        }
    ).to_parquet(out / "errors.parquet", index=False)
    (out / "eval.json").write_text(
        json.dumps({"model": name, "task": task, "seed": seed, "split": "test", **s}, indent=2)
    )
    figure = save_error_figure(
        result.errors, out / "error_density.png", f"{name}: prediction error on {len(data)} {task} test transitions"
    )
    typer.echo(f"{name} on {len(data)} held-out {task} transitions (seed {seed}, test stream):")
    typer.echo(f"  mean   {s['mean']:.5f} m   (thesis MLP: 0.0564 m)")
    typer.echo(f"  median {s['median']:.5f} m")
    typer.echo(f"  p95    {s['p95']:.5f} m")
    typer.echo(
        f"  def1 agreement with fk {100 * s['def1_agreement']:.2f}% "
        f"(non-Brownian: model {100 * s['def1_rate_model']:.1f}%, fk {100 * s['def1_rate_fk']:.1f}%)"
    )
    typer.echo(f"  -> {figure}")
