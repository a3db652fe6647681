"""The approximator study into a folder (``conseq approx`` and the study): fit, evaluate, write.

:func:`fit_to_dir` collects training transitions, fits a model and writes ``model.pt``,
``loss.csv``, ``loss.png`` and ``fit.json``; :func:`evaluate_to_dir` writes ``eval.json``,
``errors.parquet`` and ``error_density.png`` for a held-out test set; :func:`fit_and_evaluate`
does both into one folder.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from conseq.approx.base import Approximator
from conseq.approx.collect import collect_transitions
from conseq.approx.evaluation import evaluate
from conseq.approx.figures import save_error_figure, save_loss_figure
from conseq.approx.registry import make_approximator
from conseq.approx.torch_model import TorchApproximator


def fit_to_dir(
    model: str, task: str, out: str | Path, samples: int = 100_000, seed: int = 0, **options: Any
) -> tuple[TorchApproximator, dict[str, Any]]:
    """Collect ``samples`` training transitions (train stream of ``seed``), fit approximator
    ``model`` ('mlp' or 'learned', constructor ``options``) and write ``out/model.pt``,
    ``out/loss.csv`` (batch, loss), ``out/loss.png`` (Figure 4.3) and ``out/fit.json``."""
    import json

    import pandas as pd

    approximator = make_approximator(model, **options)
    if not approximator.trainable:
        raise ValueError(f"approximator {model!r} has nothing to fit")
    out = Path(out)
    start = time.perf_counter()
    data = collect_transitions(task, samples, seed, split="train")
    collect_s = time.perf_counter() - start
    start = time.perf_counter()
    losses = approximator.fit(data, seed=seed)
    fit_s = time.perf_counter() - start
    approximator.meta = {"task": task, "samples": samples, "seed": seed, "fit_seconds": fit_s}
    out.mkdir(parents=True, exist_ok=True)
    approximator.save(out / "model.pt")
    pd.DataFrame({"batch": np.arange(1, len(losses) + 1), "loss": losses}).to_csv(
        out / "loss.csv", index=False
    )
    ylabel = "MSE of next xyz [m²]" if model == "mlp" else "MSE of normalised displacement"
    save_loss_figure(
        losses, out / "loss.png", f"{model} on {task}: training loss ({len(losses)} batches)", ylabel
    )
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
    return approximator, record


def evaluate_to_dir(
    approximator: Approximator,
    out: str | Path,
    task: str | None = None,
    test_samples: int = 10_000,
    seed: int | None = None,
) -> dict[str, Any]:
    """Evaluate on ``test_samples`` held-out transitions (test stream of ``seed``; task and seed
    default to the model's training ones) and write ``out/eval.json``, ``out/errors.parquet`` and
    ``out/error_density.png`` (Figure 4.4). Returns the summary (:class:`Evaluation`'s, plus
    ``mean_error`` = ``mean``, ``model``, ``task``, ``seed``)."""
    import json

    import pandas as pd

    meta = getattr(approximator, "meta", {}) or {}
    task = task or meta.get("task", "reach")
    seed = meta.get("seed", 0) if seed is None else seed
    data = collect_transitions(task, test_samples, seed, split="test")
    result = evaluate(approximator, data)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(
        {
            "error_m": result.errors,
            "predicted_displacement_m": result.predicted_displacement,
            "fk_displacement_m": result.fk_displacement,
        }
    ).to_parquet(out / "errors.parquet", index=False)
    summary = {"model": approximator.name, "task": task, "seed": seed, "split": "test", **result.summary}
    summary["mean_error"] = summary["mean"]
    (out / "eval.json").write_text(json.dumps(summary, indent=2))
    save_error_figure(
        result.errors,
        out / "error_density.png",
        f"{approximator.name}: prediction error on {len(data)} {task} test transitions",
    )
    return summary


def fit_and_evaluate(
    model: str,
    task: str,
    out: str | Path,
    samples: int = 100_000,
    test_samples: int = 10_000,
    seed: int = 0,
    **options: Any,
) -> dict[str, Any]:
    """:func:`fit_to_dir` then :func:`evaluate_to_dir` into one folder; returns the evaluation
    summary with the fit record under ``fit``."""
    approximator, record = fit_to_dir(model, task, out, samples=samples, seed=seed, **options)
    summary = evaluate_to_dir(approximator, out, task=task, test_samples=test_samples, seed=seed)
    return {**summary, "fit": record}
