"""The study's variants: one :class:`Variant` record each, in one registry.

A variant is everything the study and its report know about one setting of the learner: the
:class:`~conseq.run.config.TrainConfig` overrides that make it, the tasks it runs on, the state
approximator the study must fit for it, and how the report names and draws it. Adding a variant is
one :func:`register` call in this module (or in a user's code before the study is expanded); a
preset then lists it by name under ``variants``, and its runs are ``runs/<task>__<name>/``.

This module depends on nothing else in conseq, so the study (configs) and the analysis (labels,
colours) can both import it.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

#: Report groups: ``baseline`` is the SAC every other variant is compared with; ``selection``
#: variants compare consequential action selection with it (Table 4.2, Figures 4.6/4.7, D.1/D.2);
#: ``target`` variants change SAC's TD target at the goal or its alpha (target-semantics table).
#: ``recipe`` variants take one ingredient out of (or add one to) the strong recipe (the
#: ``ablation`` preset; section "Solving the tasks").
#: A variant in no group still runs, gets its label and colour, and appears in the runs table.
GROUPS = ("baseline", "selection", "target", "recipe")


class UnknownVariant(ValueError):
    """A variant name that is not in the registry (the message lists the valid ones)."""


@dataclass(frozen=True)
class Variant:
    """One variant of the study.

    ``overrides`` are nested TrainConfig values merged over the preset's ``[train]`` table (e.g.
    ``{"sac": {"auto_alpha": True}, "task_options": {...}}``). ``fit`` names the state approximator
    (``"mlp"`` or ``"learned"``) the study fits before its runs; the run's ``selection.approx`` is
    set to it and ``selection.approx_path`` to the fitted file. ``tasks`` limits the tasks it runs
    on (None: every task of the preset)."""

    name: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    label: str = ""
    color: str | None = None
    linestyle: str = "-"
    marker: str | None = None
    fit: str | None = None
    tasks: tuple[str, ...] | None = None
    group: str | None = None

    def __post_init__(self) -> None:
        if not self.name or "__" in self.name or "/" in self.name:
            raise ValueError(
                f"variant name {self.name!r} must be non-empty, without '__' or '/' (run names are "
                "task__variant)"
            )
        if self.group is not None and self.group not in GROUPS:
            raise ValueError(
                f"variant {self.name!r}: unknown group {self.group!r}; valid: {', '.join(GROUPS)}"
            )
        object.__setattr__(self, "overrides", MappingProxyType(copy.deepcopy(dict(self.overrides))))
        if not self.label:
            object.__setattr__(self, "label", self.name)

    def runs_on(self, task: str) -> bool:
        return self.tasks is None or task in self.tasks

    def config_overrides(self, approx_path: str | None = None) -> dict[str, Any]:
        """The overrides as a fresh nested dict, with the fitted approximator's name and
        ``approx_path`` filled in when the variant has one."""
        out = copy.deepcopy(dict(self.overrides))
        if self.fit is not None:
            selection = dict(out.get("selection", {}))
            selection["approx"] = self.fit
            if approx_path is not None:
                selection["approx_path"] = approx_path
            out["selection"] = selection
        return out


_REGISTRY: dict[str, Variant] = {}


def register(variant: Variant, replace: bool = False) -> Variant:
    """Add ``variant`` to the registry (``replace=True`` to redefine an existing name)."""
    if variant.name in _REGISTRY and not replace:
        raise ValueError(f"variant {variant.name!r} is already registered")
    _REGISTRY[variant.name] = variant
    return variant


def unregister(name: str) -> None:
    """Remove a variant (for tests that register one of their own)."""
    _REGISTRY.pop(name, None)


def get(name: str) -> Variant:
    """The variant called ``name``; :class:`UnknownVariant` lists the valid names."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownVariant(f"unknown variant {name!r}; valid variants: {', '.join(_REGISTRY)}") from None


def names() -> tuple[str, ...]:
    """Every registered variant's name, in registration order."""
    return tuple(_REGISTRY)


def all_variants() -> tuple[Variant, ...]:
    return tuple(_REGISTRY.values())


def in_group(group: str) -> tuple[str, ...]:
    """Names of the variants of report group ``group`` (see :data:`GROUPS`), in registration order."""
    return tuple(v.name for v in _REGISTRY.values() if v.group == group)


def display(name: str) -> Variant:
    """The variant's record for drawing and naming; a name no longer registered (an old study's
    run) gets a plain record labelled with its name, so that a report never fails on it."""
    return _REGISTRY.get(name) or Variant(
        name if name and "__" not in name and "/" not in name else "unknown", label=name
    )


# ----- the variants of the thesis's study (SPEC sections 4-5) -------------------------------
# Colours: the thesis draws SAC red and consequential selection blue.
register(Variant("sac", {}, "SAC", "#d62728", "-", "o", group="baseline"))
register(
    Variant(
        "def1_fk",
        {"selection": {"name": "def1", "approx": "fk"}},
        "def. 1 (fk)",
        "#1f77b4",
        "-",
        "s",
        group="selection",
    )
)
register(
    Variant(
        "def2_fk",
        {"selection": {"name": "def2", "approx": "fk"}},
        "def. 2 (fk)",
        "#9467bd",
        "-",
        "^",
        group="selection",
    )
)
register(
    Variant(
        "def1_learned",
        {"selection": {"name": "def1"}},
        "def. 1 (learned)",
        "#17becf",
        "--",
        "D",
        fit="learned",
        group="selection",
    )
)
# The target-semantics ablation runs on reach only (as in the thesis).
register(
    Variant(
        "sac_terminal",
        {"sac": {"bootstrap_at_goal": False}},
        "SAC, goal terminal",
        "#ff7f0e",
        "--",
        "v",
        tasks=("reach",),
        group="target",
    )
)
register(
    Variant(
        "sac_auto_alpha",
        {"sac": {"bootstrap_at_goal": False, "auto_alpha": True}},
        "SAC, automatic α",
        "#2ca02c",
        "-.",
        "P",
        tasks=("reach",),
        group="target",
    )
)
# This project's selection variant (not the thesis's): definition 1 whose threshold falls to 0 by
# episode 100, so that it filters the Brownian moves of early training and then switches off.
register(
    Variant(
        "def1_decay",
        {"selection": {"name": "def1", "approx": "fk", "threshold_decay_episodes": 100}},
        "def. 1, decaying (fk)",
        "#8c564b",
        ":",
        "X",
        group="selection",
    )
)

# ----- the strong recipe's ablation (presets/ablation.toml runs them on top of configs/strong.toml)
# Each takes one ingredient out of the recipe (or adds one the recipe does without).
_RECIPE = [
    ("no_her", {"sac": {"her_ratio": 0.0}}, "- hindsight goals", "#e377c2", None),
    ("no_n_step", {"sac": {"n_step": 1}}, "- n-step (1-step targets)", "#7f7f7f", None),
    ("no_layer_norm", {"sac": {"critic_layer_norm": False}}, "- critic layer norm", "#bcbd22", None),
    ("no_goal_relative", {"task_options": {"goal_relative": False}}, "- goal-relative obs", "#aec7e8", None),
    (
        "no_phase_flag",
        {"task_options": {"phase_in_obs": False}},
        "- via phase flag",
        "#ffbb78",
        ("via_point",),
    ),
    ("fixed_alpha", {"sac": {"auto_alpha": False}}, "- automatic α (α = 0.2)", "#98df8a", None),
    ("bootstrap_goal", {"sac": {"bootstrap_at_goal": True}}, "- terminal goal (bootstrap)", "#ff9896", None),
    ("plus_pink_noise", {"sac": {"noise_beta": 1.0}}, "+ pink noise", "#c5b0d5", None),
    # The recipe takes one update per step on reach and velocity, two on via point.
    ("one_update", {"sac": {"updates_per_step": 1}}, "- 2 updates per step (1)", "#c49c94", ("via_point",)),
    (
        "two_updates",
        {"sac": {"updates_per_step": 2}},
        "- 1 update per step (2)",
        "#637939",
        ("reach", "velocity"),
    ),
    ("entropy_3", {"sac": {"target_entropy": -3.0}}, "- target entropy -6 (-3)", "#dbdb8d", None),
    # Velocity's actor (configs/strong.toml [per_task.velocity.sac]; docs/recipe.md, fourth round).
    (
        "no_mixture",
        {
            "sac": {
                "actor_components": 1,
                "mixture_floor": 0.0,
                "mixture_weight_penalty": 0.0,
                "mixture_weight_bound": 1.0,
            }
        },
        "- mixture actor (one Gaussian)",
        "#5254a3",
        ("velocity",),
    ),
    ("no_policy_average", {"sac": {"policy_average": 0.0}}, "- weight average", "#6b6ecf", ("velocity",)),
]
for _name, _overrides, _label, _color, _tasks in _RECIPE:
    register(Variant(_name, _overrides, _label, _color, "--", None, tasks=_tasks, group="recipe"))

# ----- task-space actions (presets/action_space.toml, on top of configs/strong.toml) -------------
# The action a flange displacement instead of a joint change (task option action_space; docs/
# action_spaces.md), with and without definition 1, whose fk predicts the task-space step.
_TASK_SPACE = {"task_options": {"action_space": "task"}}
register(Variant("sac_task", _TASK_SPACE, "SAC, task space", "#ff7f0e", "--", "o"))
register(
    Variant(
        "def1_fk_task",
        {**_TASK_SPACE, "selection": {"name": "def1", "approx": "fk"}},
        "def. 1 (fk), task space",
        "#aec7e8",
        "--",
        "s",
    )
)
#: The thesis's SAC (the TrainConfig defaults, the ``paper`` preset's) written over the strong
#: recipe: every key configs/strong.toml sets for reach back at its default.
THESIS_SAC = {
    "sac": {
        "hidden": [512, 256, 64],
        "auto_alpha": False,
        "target_entropy": -3.0,
        "updates_per_step": 1,
        "bootstrap_at_goal": True,
        "her_ratio": 0.0,
        "n_step": 1,
        "critic_layer_norm": False,
        "warmup_steps": 1000,
    },
    "task_options": {"goal_relative": False},
}
register(Variant("thesis_sac", THESIS_SAC, "thesis's SAC", "#7f7f7f", "-", "v", tasks=("reach",)))
register(
    Variant(
        "thesis_sac_task",
        {
            "sac": THESIS_SAC["sac"],
            "task_options": {**THESIS_SAC["task_options"], **_TASK_SPACE["task_options"]},
        },
        "thesis's SAC, task space",
        "#c7c7c7",
        "--",
        "v",
        tasks=("reach",),
    )
)
