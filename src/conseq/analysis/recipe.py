"""The report's "Solving the tasks" table: what each ingredient of the strong recipe is worth.

In the ``ablation`` preset the baseline ``sac`` is the full strong recipe (configs/strong.toml)
and every ``recipe`` variant takes one ingredient out of it or adds one; this table sets each
against the full recipe on the same task: final success, convergence and the deterministic
policy's evaluation success, and the differences to the full recipe with their intervals.
"""

from __future__ import annotations

from conseq.analysis.figures import run_success, task_panels
from conseq.analysis.measures import convergence, final_eval_success, final_success
from conseq.analysis.reportparts import ReportParts, Table, variant_label
from conseq.analysis.tables import Recorder, episodes, final_results, percent, points, task_label
from conseq.run import variants as V


def _row(parts: ReportParts, task: str, variant: str) -> list[str] | None:
    run, full = parts.study.get(task, variant), parts.study.get(task, "sac")
    if run is None:
        return None
    rec = Recorder(parts, "recipe", task, variant)
    success, episode, converged = final_results(rec, run)
    evaluation = rec.ci("eval_success", final_eval_success(run))
    cells = [percent(success), episodes(episode), converged, percent(evaluation)]
    if variant == "sac":
        return [task_label(task), "full recipe", *cells, "–", "–", "–"]
    if full is None or not (run.finished and full.finished):
        return [task_label(task), variant_label(variant), *cells, "–", "–", "–"]
    d_success = rec.diff("success_rate_minus_full", final_success(run), final_success(full))
    d_episode = rec.diff("convergence_minus_full", convergence(run), convergence(full))
    d_eval = rec.diff("eval_success_minus_full", final_eval_success(run), final_eval_success(full))
    return [
        task_label(task),
        variant_label(variant),
        *cells,
        points(d_success),
        episodes(d_episode),
        points(d_eval),
    ]


def table_recipe(parts: ReportParts) -> None:
    """Each recipe variant against the full strong recipe, per task (skipped without them)."""
    recipe = V.in_group("recipe")
    if not any(parts.study.has(v) for v in recipe):
        return  # a study without the ablation's variants has no such section
    rows = []
    for task in parts.study.tasks:
        rows += [r for v in ("sac", *recipe) if (r := _row(parts, task, v)) is not None]
    parts.tables.append(
        Table(
            "table-recipe",
            "Solving the tasks",
            "The strong recipe (the study's config, each run's config.json; docs/recipe.md: hindsight "
            "goals, n-step returns, critic layer norm, automatic α, the terminal target at the goal, "
            "goal-relative observations, the via phase flag; on velocity a mixture actor) and each "
            "variant that takes one ingredient out of it (or adds one): final "
            "success rate, episodes before convergence, seeds converged, the deterministic policy's "
            "success at the last evaluation, and the differences to the full recipe on the same task "
            "(pp: percentage points; between finished runs). Mean over seeds [95% bootstrap interval].",
            [
                "task",
                "recipe",
                "success rate",
                "convergence (episodes)",
                "seeds converged",
                "evaluation success",
                "Δ success vs full",
                "Δ convergence vs full",
                "Δ evaluation success vs full",
            ],
            rows,
        )
    )


def fig_recipe(parts: ReportParts) -> None:
    """The rolling success rate of the full recipe and of each recipe variant, one panel per task."""
    recipe = V.in_group("recipe")
    if not any(parts.study.has(v) for v in recipe):
        return
    panels = task_panels(parts, ("sac", *recipe), lambda run: run_success(parts, run))
    parts.figure(
        "fig-recipe",
        "fig_recipe_success.png",
        "Solving the tasks: success with each ingredient taken out or added",
        "Rolling success rate (window 100 episodes; mean over seeds, 95% bootstrap band) of the full "
        "strong recipe (SAC, solid) and of each variant that takes one ingredient out of it or adds "
        "one (dashed).",
        panels,
        "episode",
        "success rate (rolling 100 episodes)",
    )
