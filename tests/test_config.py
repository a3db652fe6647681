"""Config values are checked against their declared types (property-based, with Hypothesis)."""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conseq.env.tasks import TASKS
from conseq.run.config import ConfigError, TrainConfig, config_from_dict, load_config


def _leaves(cls, prefix=""):
    """Every (dotted key, annotation) of ``cls``, nested dataclasses expanded."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _leaves(hints[f.name], prefix + f.name + ".")
        else:
            yield prefix + f.name, hints[f.name]


KEYS = dict(_leaves(TrainConfig))
#: conftest flushes denormals to zero (torch.set_flush_denormal), so no subnormal floats.
FLOATS = st.floats(allow_subnormal=False)
FLOATS_NO_NAN = st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=False)
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | FLOATS | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=2),
    max_leaves=6,
)
#: Values that are of the wrong type for each kind of annotation.
WRONG = {
    int: st.booleans() | FLOATS | st.text() | st.lists(st.integers(), max_size=2) | st.none(),
    float: st.booleans()
    | st.text()
    | st.lists(FLOATS, max_size=2)
    | st.none()
    | st.sampled_from([float("nan"), float("inf"), -float("inf")]),
    str: st.booleans() | st.integers() | FLOATS | st.lists(st.text(), max_size=2),
    bool: st.integers() | FLOATS | st.text() | st.none(),
    dict: st.booleans() | st.integers() | st.text() | st.lists(st.integers(), max_size=2) | st.none(),
    tuple[int, ...]: st.booleans()
    | st.integers()
    | FLOATS
    | st.lists(
        st.booleans() | FLOATS_NO_NAN.filter(lambda x: x != int(x)) | st.text(), min_size=1, max_size=3
    ),
    str | None: st.booleans() | st.integers() | FLOATS | st.lists(st.text(), max_size=2),
}


def test_every_key_has_a_wrong_value_strategy():
    assert set(KEYS.values()) <= set(WRONG)


@settings(max_examples=300, deadline=None)
@given(key=st.sampled_from(sorted(KEYS)), data=st.data())
def test_a_value_of_the_wrong_type_is_an_error_naming_key_and_value(key, data):
    value = data.draw(WRONG[KEYS[key]])
    with pytest.raises(ConfigError) as error:
        load_config(overrides={key: value})
    assert repr(key) in str(error.value) and "\n" not in str(error.value)


@settings(max_examples=300, deadline=None)
@given(key=st.sampled_from(sorted(KEYS)), value=JSON)
def test_any_value_from_a_set_is_accepted_or_one_config_error(key, value):
    """--set key=<any JSON>: a config that round-trips through config.json, or a ConfigError."""
    try:
        config = load_config(assignments=[f"{key}={json.dumps(value)}"])
    except ConfigError as error:
        assert "\n" not in str(error)
        return
    assert config_from_dict(json.loads(json.dumps(config.to_dict()))) == config


@pytest.mark.parametrize(
    "assignment, field, expected",
    [
        ("sac.lr=1", ("sac", "lr"), 1.0),  # an integer for a float field
        ("sac.hidden=[64, 32]", ("sac", "hidden"), (64, 32)),  # a list for a tuple field
        ('seeds="0-2"', ("seeds",), (0, 1, 2)),
        ("seeds=0,3", ("seeds",), (0, 3)),
        ('task_options={"phase_in_obs": true}', ("task_options",), {"phase_in_obs": True}),
        ("selection.approx_path=null", ("selection", "approx_path"), None),
    ],
)
def test_values_in_their_declared_forms(assignment, field, expected):
    extra = ["task=via_point"] if "task_options" in assignment else []
    value = load_config(assignments=[*extra, assignment])
    for name in field:
        value = getattr(value, name)
    assert value == expected and type(value) is type(expected)


def test_the_strong_config_resolves_per_task():
    """Velocity gets the bounded mixture with the weight average, via point the phase flag; the
    recipe's shared ingredients hold on every task (docs/recipe.md, "What it changes")."""
    configs = {task: load_config("strong", {"task": task}) for task in ("reach", "via_point", "velocity")}
    for config in configs.values():
        assert config.sac.her_ratio == 0.8
        assert config.task_options["goal_relative"] is True
    assert {task: config.sac.hidden for task, config in configs.items()} == {
        "reach": (128, 128),
        "via_point": (128, 128),
        "velocity": (64, 64),
    }
    velocity = configs["velocity"].sac
    assert (velocity.actor_components, velocity.mixture_floor, velocity.policy_average) == (2, 0.5, 0.002)
    # The lean recipe: one update per step, except via point's two.
    assert {task: config.sac.updates_per_step for task, config in configs.items()} == {
        "reach": 1,
        "via_point": 2,
        "velocity": 1,
    }
    assert (velocity.mixture_weight_penalty, velocity.mixture_weight_bound) == (0.1, 1e-6)
    for task in ("reach", "via_point"):
        assert configs[task].sac.actor_components == 1 and configs[task].sac.policy_average == 0
    assert configs["via_point"].task_options.get("phase_in_obs") is True
    assert {task: config.sac.batch_size for task, config in configs.items()} == {
        "reach": 256,
        "via_point": 128,
        "velocity": 256,
    }
    assert "phase_in_obs" not in configs["reach"].task_options
    assert {task: config.sac.warmup_steps for task, config in configs.items()} == {
        "reach": 100,
        "via_point": 1000,
        "velocity": 1000,
    }


def test_the_shipped_strong_recipe_is_the_one_confirmed_on_held_out_seeds(monkeypatch):
    """configs/strong.toml resolves, task by task, to the config whose study on held-out seeds
    25-29 and held-out episodes docs/recipe.md reports (docs/results/strong_lean_via2/), with via
    point's batch of 128 that seeds 30-39 confirmed (docs/results/strong_batch128/), reach's
    warm-up of 100 steps that seeds 45-49 confirmed (docs/results/warmup_screen/) and velocity's
    64-64 networks that seeds 65-69 confirmed (docs/results/strong_v64_65_69/)."""
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # its extends names a repository path
    confirmed = Path("docs/results/strong_lean_via2/config.toml")
    changes = {
        "reach": {"sac.warmup_steps": 100},
        "via_point": {"sac.batch_size": 128},
        "velocity": {"sac.hidden": [64, 64]},
    }
    for task, changed in changes.items():
        shipped = load_config("strong", {"task": task})
        assert shipped == load_config(confirmed, {"task": task, **changed}), task


def test_old_runs_with_retired_keys_at_their_off_value_still_load(tmp_path):
    """A config.json and a policy.pt written before the research switches left hold them at
    their off values: both are read, without them. Another value names the key and the tag."""
    import numpy as np
    import torch

    from conseq.deploy.policy import TrainedPolicy
    from conseq.run.config import RETIRED_AT, RETIRED_KEYS, config_from_dict
    from conseq.run.train import train

    config = load_config(
        assignments=["episodes=1", "sac.hidden=[8]", "sac.warmup_steps=5", "eval_episodes=0"]
    )
    run = tmp_path / "run"
    train(config, run)
    old = config.to_dict()
    for dotted, off in RETIRED_KEYS.items():
        table, key = dotted.split(".")
        old[table][key] = off
    assert config_from_dict(old) == config
    blob = torch.load(run / "policy.pt", weights_only=True)
    blob["sac"].update({k.split(".")[1]: v for k, v in RETIRED_KEYS.items() if k.startswith("sac.")})
    torch.save(blob, run / "policy.pt")
    TrainedPolicy(run).act(np.zeros((1, TrainedPolicy(run).obs_dim), dtype=np.float32))
    old["sac"]["quantiles"] = 25
    with pytest.raises(ConfigError, match=f"'sac.quantiles' = 25 was retired.*git commit {RETIRED_AT}"):
        config_from_dict(old)
    old["sac"].update(quantiles=0, critic_batch_norm=True)  # retired later, at its own commit
    with pytest.raises(ConfigError, match=r"'sac\.critic_batch_norm' = True was retired.*git commit 8bcb7d4"):
        config_from_dict(old)
    blob["sac"]["mixture_weight_target"] = True
    torch.save(blob, run / "policy.pt")
    with pytest.raises(ValueError, match=r"'sac\.mixture_weight_target' = True was retired"):
        TrainedPolicy(run)


def test_strong_physics_is_the_recipe_its_results_were_measured_with(monkeypatch):
    """strong_physics holds the strong recipe of before the lean one (docs/results/strong/
    config.toml, commit 4bbdcef's strong.toml) on every task, with velocity's physics changes."""
    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    before = {t: load_config(Path("docs/results/strong/config.toml"), {"task": t}) for t in TASKS}
    physics = {t: load_config("strong_physics", {"task": t}) for t in TASKS}
    assert physics["reach"] == before["reach"] and physics["via_point"] == before["via_point"]
    assert before["reach"].sac.updates_per_step == 2 and before["velocity"].sac.actor_components == 4
    velocity = physics["velocity"]
    assert velocity.backend == "kinematic" and velocity.backend_options == {"lag": 0.035, "lag_max": 0.085}
    assert velocity.episodes == 4500 and velocity.sac == before["velocity"].sac
    assert velocity.task_options == {**before["velocity"].task_options, "command_in_obs": True}


def test_a_config_extends_another_for_the_same_task(tmp_path):
    child = tmp_path / "child.toml"
    child.write_text('extends = "strong"\n[sac]\nlr = 1e-3\n')
    got = load_config(child, assignments=["task=via_point"])
    assert got.sac.lr == 1e-3 and got.task_options == {"goal_relative": True, "phase_in_obs": True}
    loop = tmp_path / "loop.toml"
    loop.write_text(f'extends = "{loop}"\n')
    with pytest.raises(ConfigError, match="extends chains more than"):
        load_config(loop)
    bad = tmp_path / "bad.toml"
    bad.write_text("extends = 3\n")
    with pytest.raises(ConfigError, match="extends must name a config, got 3"):
        load_config(bad)


def test_compile_without_a_cpp_compiler_is_one_line(monkeypatch):
    monkeypatch.setenv("CXX", "no-such-compiler-here")
    with pytest.raises(ConfigError, match=r"compile = true needs a C\+\+ compiler.*'no-such-compiler-here'"):
        load_config(assignments=["compile=true"])
    assert load_config(assignments=["compile=false"]).compile is False  # eager needs none
