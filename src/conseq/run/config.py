"""Training configuration: one dataclass, loaded from TOML or JSON files and ``key=value`` overrides.

Every run writes its full configuration to ``config.json`` first, so a run can be repeated from
it alone. Errors a user can make (unknown key, wrong type, bad value) raise :class:`ConfigError`
naming the key, the value and what was expected. Types are checked against the dataclasses'
own annotations (:func:`check_type`), so a new field is checked without further code.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import math
import os
import shutil
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from conseq.approx.registry import APPROXIMATORS
from conseq.approx.registry import check_action_space as check_approx_action_space
from conseq.env.robot import BROWNIAN_STEP, check_action_space
from conseq.env.sim import BACKENDS, backend_class, make_backend
from conseq.env.tasks import TASKS
from conseq.errors import ConfigError
from conseq.learn import checks as ranges
from conseq.learn import precision as precisions
from conseq.learn.sac import SACConfig
from conseq.learn.selection import MODEL_SELECTORS, SELECTORS
from conseq.run.shipped import find_shipped

#: Seeds must fit every generator that takes them (numpy, torch): 0 .. 2**32 - 1.
MAX_SEED = 2**32 - 1


def parse_seeds(text: str) -> tuple[int, ...]:
    """'0-4' -> (0, 1, 2, 3, 4); '1,3,7' -> (1, 3, 7); '2' -> (2,). Ranges and lists combine."""
    seeds: list[int] = []
    for part in text.split(","):
        low, dash, high = part.strip().partition("-")
        try:
            first = int(low)
            last = int(high) if dash else first
        except ValueError:
            first, last = 0, -1
        if first < 0 or last < first:
            raise ConfigError(f"malformed seeds {text!r}; use a range like 0-4 or a list like 0,2,5")
        seeds.extend(range(first, last + 1))
    return tuple(seeds)


@dataclass(frozen=True)
class SelectionConfig:
    """Consequential action selection (SPEC section 5), each field with its range."""

    name: str = "none"
    approx: str = "fk"
    approx_path: str | None = None
    num_draws: int = field(default=10, metadata=ranges.at_least(1))
    #: def1's consequential flange travel [m].
    threshold: float = field(default=BROWNIAN_STEP, metadata=ranges.non_negative())
    #: def1 only: episodes over which the threshold falls linearly to 0 (0: constant, the thesis's).
    threshold_decay_episodes: float = field(default=0.0, metadata=ranges.non_negative())
    omega_start: float = field(default=0.15, metadata=ranges.within(0, 1))
    omega_decay_episodes: float = field(default=1000.0, metadata=ranges.positive())


@dataclass(frozen=True)
class TrainConfig:
    """One population run: ``len(seeds)`` agents on one task with one setting."""

    task: str = "reach"
    episodes: int = field(default=1500, metadata=ranges.positive())
    #: A list of integers, or a string such as "0-4" or "0,2,5" (:func:`parse_seeds`).
    seeds: tuple[int, ...] = field(default=(0,), metadata={"parse": parse_seeds})
    backend: str = "kinematic"
    device: str = "cpu"
    #: Of the updates' matrix products: float32, bfloat16, or auto (bfloat16 where the device
    #: has it natively, float32 elsewhere: conseq.learn.precision). A run records the one it chose.
    precision: str = "float32"
    #: Compile the whole update, Adam steps included, as one torch.compile graph
    #: (conseq.learn.sac.PopulationSAC; docs/design.md "Compiled updates"): the same update to
    #: float32 rounding, faster; needs a C++ compiler, and the first run of a network shape
    #: compiles for about half a minute (cached on disk).
    compile: bool = False
    task_options: dict = field(default_factory=dict)
    backend_options: dict = field(default_factory=dict)
    sac: SACConfig = field(default_factory=SACConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    eval_every: int = field(default=100, metadata=ranges.positive())
    eval_episodes: int = field(default=10, metadata=ranges.non_negative())
    #: Training evaluations reset episode e with seed eval_seed + e (fresh episodes start at 10**6 more).
    eval_seed: int = field(
        default=1_000_000,
        metadata=ranges.check(
            lambda v: 0 <= v <= MAX_SEED - 10**6, f"must be between 0 and {MAX_SEED - 10**6}"
        ),
    )
    #: Environment steps between checkpoints.
    checkpoint_every: int = field(default=5000, metadata=ranges.positive())
    log_steps: bool = True
    tensorboard: bool = True  # TensorBoard event files in <run dir>/tb/ (conseq.run.tensorboard)

    def validate(self) -> TrainConfig:
        """Raise ConfigError naming the first bad value; return self. (Types were checked when
        the config was built; these are the values' ranges and names.)"""
        sel = self.selection
        checks = [
            (self.task in TASKS, f"unknown task {self.task!r}; valid tasks: {', '.join(TASKS)}"),
            (self.backend in BACKENDS, f"unknown backend {self.backend!r}; valid: {', '.join(BACKENDS)}"),
            (len(self.seeds) > 0, "seeds must name at least one seed"),
            (
                all(0 <= s <= MAX_SEED for s in self.seeds),
                f"seeds must be between 0 and {MAX_SEED}, got {list(self.seeds)}",
            ),
            (len(set(self.seeds)) == len(self.seeds), f"seeds must be distinct, got {list(self.seeds)}"),
            (self.device in ("cpu", "cuda"), f"unknown device {self.device!r}; valid: cpu, cuda"),
            (
                self.precision in precisions.PRECISIONS,
                f"unknown precision {self.precision!r}; valid: {', '.join(precisions.PRECISIONS)}",
            ),
            (sel.name in SELECTORS, f"unknown selection {sel.name!r}; valid: {', '.join(SELECTORS)}"),
            (
                sel.approx in APPROXIMATORS,
                f"unknown approximator {sel.approx!r}; valid: {', '.join(APPROXIMATORS)}",
            ),
            (
                sel.name not in MODEL_SELECTORS or sel.approx == "fk" or sel.approx_path,
                f"approximator {sel.approx!r} must be fitted first: give selection.approx_path "
                "(conseq approx fit writes one)",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)
        for message in ranges.problems(self):
            raise ConfigError(message)
        check_options(TASKS[self.task], self.task_options, "task_options", f"task {self.task!r}")
        check_backend_options(self.backend, self.backend_options)
        try:
            space = check_action_space(self.task_options.get("action_space", "joint"))
            if sel.name in MODEL_SELECTORS:
                check_approx_action_space(sel.approx, space)
        except ValueError as exc:
            raise ConfigError(f"task_options.action_space: {exc}") from None
        if self.compile and self.device == "cpu" and not cpp_compiler():
            raise ConfigError(
                f"compile = true needs a C++ compiler for torch.compile's CPU kernels "
                f"({os.environ.get('CXX', 'g++')!r} not found); install one or set compile = false"
            )
        if self.device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise ConfigError(
                    "device 'cuda' was asked for, but torch sees no CUDA device here; use --device cpu"
                )
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def cpp_compiler() -> str | None:
    """The C++ compiler torch.compile builds CPU kernels with (``$CXX``, else g++), or None."""
    return shutil.which(os.environ.get("CXX", "g++"))


# ----- retired keys ------------------------------------------------------------------------
#: The git commit of the last version that still has the research switches retired since (a
#: commit, not a tag: tags do not travel with the main branch, so a clone may lack one).
RETIRED_AT = "ac20e7a"
#: Keys that lost their screening and left the product, with the value that switches each off:
#: old runs' config.json and policy.pt hold them at that value, and are read without them.
RETIRED_KEYS = {
    "sac.quantiles": 0,
    "sac.drop_quantiles": 2,
    "sac.step_features": False,
    "sac.search_actions": 0,
    "sac.search_states": 64,
    "sac.search_margin": 0.5,
    "sac.search_spread": 0.0,
    "sac.lr_end": 1.0,
    "sac.mixture_explore": 0.0,
    "sac.mixture_weight_target": False,
    "task_options.corner_steps": False,
    "sac.critic_batch_norm": False,
}
#: Retired keys whose last commit is not :data:`RETIRED_AT` (docs/results/research.md names each).
RETIRED_LATER = {"sac.critic_batch_norm": "8bcb7d4"}


def retired_at(key: str) -> str:
    """The last commit that still has the retired config key ``key`` (dotted)."""
    return RETIRED_LATER.get(key, RETIRED_AT)


def without_retired(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``values`` (the keys under ``prefix``, e.g. 'sac.') without the retired keys that hold
    their off value; a retired key with another value raises ConfigError naming it and the commit
    where it still exists."""
    out = {}
    for key, value in values.items():
        name = prefix + str(key)
        if name in RETIRED_KEYS:
            off = RETIRED_KEYS[name]
            if value != off or isinstance(value, bool) != isinstance(off, bool):
                raise ConfigError(
                    f"config key {name!r} = {_show(value)} was retired (only its off value {off!r} is "
                    f"read); it still exists at git commit {retired_at(name)}"
                )
            continue
        if isinstance(value, dict) and any(r.startswith(name + ".") for r in RETIRED_KEYS):
            value = without_retired(value, name + ".")
        out[key] = value
    return out


# ----- type checking against the annotations ------------------------------------------------
def _show(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe(hint: Any) -> str:
    """What a value of type ``hint`` looks like, in words: 'an integer', 'a list of numbers'."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else describe(a) for a in args)
    if origin in (tuple, list):
        if (len(args) == 2 and args[1] is Ellipsis) or (origin is list and args):
            return f"a list of {_plural(args[0])}"
        return f"a list of {len(args)} values" if args else "a list"
    if origin is dict or hint is dict:
        return "a table"
    if dataclasses.is_dataclass(hint):
        return "a table"
    return {
        bool: "true or false",
        int: "an integer",
        float: "a finite number",
        str: "a string",
        Any: "any value",
    }.get(hint, getattr(hint, "__name__", str(hint)))


def _plural(hint: Any) -> str:
    word = describe(hint)
    return {
        "an integer": "integers",
        "a finite number": "finite numbers",
        "a string": "strings",
        "true or false": "booleans",
    }.get(word, word)


def check_type(value: Any, hint: Any, key: str) -> Any:
    """``value`` checked against the type annotation ``hint`` (the value of config key ``key``).

    Returns it in the declared form (lists become tuples for tuple fields, ints floats for float
    fields, tables the nested dataclass); raises ConfigError naming key, value and expectation.
    bool is not accepted as an integer or a number, nor a number as a string.
    """
    origin, args = typing.get_origin(hint), typing.get_args(hint)

    def bad() -> ConfigError:
        return ConfigError(f"config key {key!r}: expected {describe(hint)}, got {_show(value)}")

    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return check_type(value, arg, key)
            except ConfigError:
                pass
        raise bad()
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(
                f"config key {key!r}: expected a table of {hint.__name__} keys, got {_show(value)}"
            )
        return build(hint, value, key + ".")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise bad()
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if args and len(value) != len(args):
                raise bad()
            items = (
                [check_type(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
                if args
                else value
            )
        else:
            element = args[0] if args else Any
            try:
                items = [check_type(v, element, f"{key}[{i}]") for i, v in enumerate(value)]
            except ConfigError:
                raise bad() from None
        return tuple(items) if origin is tuple else list(items)
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise bad()
        if len(args) == 2:
            return {
                check_type(k, args[0], key): check_type(v, args[1], f"{key}.{k}") for k, v in value.items()
            }
        return dict(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise bad()
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad()
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise bad()
        return value
    if isinstance(hint, type):
        if not isinstance(value, hint):
            raise bad()
        return value
    raise TypeError(f"config key {key!r}: cannot check annotation {hint!r}")  # a programming error


def build(cls, values: Any, prefix: str = ""):
    """Dataclass ``cls`` from a dict, every value checked against its field's annotation; keys
    left out keep their defaults; unknown keys are errors. ``prefix`` ('sac.') names nested keys."""
    if not isinstance(values, dict):
        where = f"config key {prefix.rstrip('.')!r}" if prefix else "a config"
        raise ConfigError(f"{where}: expected a table of {cls.__name__} keys, got {_show(values)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    kwargs = {}
    values = without_retired(values, prefix)
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(f"unknown config key {prefix + str(key)!r}; valid keys: {', '.join(fields)}")
        parse = fields[key].metadata.get("parse")
        if parse is not None and isinstance(value, str):
            value = parse(value)
        kwargs[key] = check_type(value, hints[key], prefix + key)
    return cls(**kwargs)


def check_options(factory, options: dict, key: str, what: str) -> None:
    """Free-form ``options`` (a table) checked against the keyword parameters of ``factory``."""
    try:
        signature = inspect.signature(factory)
        hints = typing.get_type_hints(factory.__init__ if isinstance(factory, type) else factory)
    except (TypeError, ValueError, NameError):
        return
    params = {
        n: p
        for n, p in signature.parameters.items()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.default is not p.empty
    }
    if any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values()):
        return
    for name, value in options.items():
        if name not in params:
            valid = ", ".join(params) or "none"
            raise ConfigError(f"unknown config key {key + '.' + str(name)!r} for {what}; valid keys: {valid}")
        if name in hints:
            check_type(value, hints[name], f"{key}.{name}")


def check_backend_options(backend: str, options: dict, key: str = "backend_options") -> None:
    """``options`` of ``backend`` checked against its constructor's keyword parameters (names and
    annotated types, as :func:`check_options`) and by building one arm, which checks the values'
    ranges: ConfigError naming the first bad one."""
    try:
        cls = backend_class(backend)
    except ImportError as exc:
        raise ConfigError(f"backend {backend!r} cannot be loaded here ({exc})") from None
    check_options(cls, options, key, f"backend {backend!r}")
    try:
        make_backend(backend, 1, **options)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{key} of backend {backend!r}: {exc}") from None


def coerce_value(text: str) -> Any:
    """A command-line override value: JSON if it parses (numbers, booleans, lists), else a string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def load_config(
    path: Path | None = None, overrides: dict[str, Any] | None = None, assignments: list[str] | None = None
) -> TrainConfig:
    """A validated TrainConfig from an optional TOML/JSON file or shipped config name (see
    :func:`read_config_file`), then ``overrides`` (already typed, dotted keys like 'sac.lr'),
    then ``assignments`` ('sac.lr=1e-3' strings)."""
    flat = dict(overrides or {})
    for item in assignments or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        flat[key.strip()] = coerce_value(raw.strip())
    task = flat.get("task")
    values = read_config_file(path, task if isinstance(task, str) else None) if path is not None else {}
    for dotted, value in flat.items():
        *tables, leaf = dotted.split(".")
        node = values
        for table in tables:
            node = node.setdefault(table, {})
            if not isinstance(node, dict):
                raise ConfigError(f"config key {dotted!r}: {table!r} is not a table")
        node[leaf] = value
    return build(TrainConfig, values).validate()


#: Most configs in a chain of ``extends`` (a longer chain is taken for a cycle).
MAX_EXTENDS = 8


def read_config_file(name_or_path: str | Path, task: str | None = None, _depth: int = 0) -> dict[str, Any]:
    """The values of a config file (TOML or JSON) or of a shipped config by name (``strong``).

    A file may hold a ``[per_task.<task>]`` table for each task, merged over the other values
    for runs of that task (the task given by ``task``, else by the file, else the default);
    ``task=None`` keeps the table for :func:`load_config` to resolve once the task is known.
    A file may name another config in ``extends`` (a shipped name or a path): its values, for
    the same task, are the base that this file's values (and then its per-task table) go over.
    """
    path = find_shipped(name_or_path, "config")
    try:
        text = path.read_text()
        values = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {str(path)!r} is a directory") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {str(path)!r} is not a text file") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"config file {str(path)!r} does not parse: {exc}") from None
    if not isinstance(values, dict):
        raise ConfigError(f"config file {str(path)!r} must hold a table of keys, got {_show(values)}")
    per_task = values.pop("per_task", {})
    if not isinstance(per_task, dict) or not all(isinstance(v, dict) for v in per_task.values()):
        raise ConfigError(f"config file {str(path)!r}: per_task must hold one table per task")
    for name in per_task:
        if name not in TASKS:
            raise ConfigError(
                f"config file {str(path)!r}: unknown task {name!r} in per_task; "
                f"valid tasks: {', '.join(TASKS)}"
            )
    base = values.pop("extends", None)
    if base is not None:
        if not isinstance(base, str) or not base:
            raise ConfigError(f"config file {str(path)!r}: extends must name a config, got {_show(base)}")
        if _depth >= MAX_EXTENDS:
            raise ConfigError(f"config file {str(path)!r}: extends chains more than {MAX_EXTENDS} configs")
        values = merge_values(read_config_file(base, task or values.get("task"), _depth + 1), values)
    if task is None:
        task = values.get("task", TrainConfig.task)
    return merge_values(values, per_task.get(task, {}))


def merge_values(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``extra`` merged in, table by table (neither is changed)."""
    out = copy.deepcopy(base)
    for key, value in extra.items():
        out[key] = (
            merge_values(out[key], value)
            if isinstance(value, dict) and isinstance(out.get(key), dict)
            else copy.deepcopy(value)
        )
    return out


def config_from_dict(values: dict[str, Any]) -> TrainConfig:
    """Rebuild a TrainConfig from ``config.json`` contents."""
    return build(TrainConfig, values).validate()
