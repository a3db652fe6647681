"""Training configuration: one dataclass, loaded from TOML or JSON files and ``key=value`` overrides.

Every run writes its full configuration to ``config.json`` first, so a run can be repeated from
it alone. Errors a user can make (unknown key, bad value) raise :class:`ConfigError` naming it.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from conseq.sac import SACConfig

#: Names of the state approximators (conseq.approx.APPROXIMATORS; listed here to keep torch
#: models out of config parsing).
APPROX_NAMES = ("fk", "mlp", "learned")
from conseq.selection import SELECTORS
from conseq.sim import BACKENDS
from conseq.tasks import TASKS


class ConfigError(ValueError):
    """A configuration value or file a user supplied is wrong."""


@dataclass(frozen=True)
class SelectionConfig:
    """Consequential action selection (SPEC section 5)."""

    name: str = "none"
    approx: str = "fk"
    approx_path: str | None = None
    num_draws: int = 10
    threshold: float = 0.05
    omega_start: float = 0.15
    omega_decay_episodes: float = 1000.0


@dataclass(frozen=True)
class TrainConfig:
    """One population run: ``len(seeds)`` agents on one task with one setting."""

    task: str = "reach"
    episodes: int = 1500
    seeds: tuple[int, ...] = (0,)
    backend: str = "kinematic"
    device: str = "cpu"
    precision: str = "float32"
    task_options: dict = field(default_factory=dict)
    backend_options: dict = field(default_factory=dict)
    sac: SACConfig = field(default_factory=SACConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    eval_every: int = 100
    eval_episodes: int = 10
    eval_seed: int = 1_000_000
    checkpoint_every: int = 5000
    log_steps: bool = True
    tensorboard: bool = True  # TensorBoard event files in <run dir>/tb/ (conseq.tensorboard)

    def validate(self) -> TrainConfig:
        """Raise ConfigError naming the first bad value; return self."""
        checks = [
            (self.task in TASKS, f"unknown task {self.task!r}; valid tasks: {', '.join(TASKS)}"),
            (self.backend in BACKENDS, f"unknown backend {self.backend!r}; valid: {', '.join(BACKENDS)}"),
            (self.episodes > 0, f"episodes must be positive, got {self.episodes}"),
            (len(self.seeds) > 0, "seeds must name at least one seed"),
            (len(set(self.seeds)) == len(self.seeds), f"seeds must be distinct, got {list(self.seeds)}"),
            (self.device in ("cpu", "cuda"), f"unknown device {self.device!r}; valid: cpu, cuda"),
            (self.precision in ("float32", "bfloat16"), f"unknown precision {self.precision!r}; valid: float32, bfloat16"),
            (self.selection.name in SELECTORS, f"unknown selection {self.selection.name!r}; valid: {', '.join(SELECTORS)}"),
            (self.selection.approx in APPROX_NAMES,
             f"unknown approximator {self.selection.approx!r}; valid: {', '.join(APPROX_NAMES)}"),
            (self.selection.name == "none" or self.selection.approx == "fk" or self.selection.approx_path,
             f"approximator {self.selection.approx!r} must be fitted first: give selection.approx_path "
             "(conseq approx fit writes one)"),
            (self.selection.num_draws >= 1, f"selection.num_draws must be at least 1, got {self.selection.num_draws}"),
            (self.eval_every > 0, f"eval_every must be positive, got {self.eval_every}"),
            (self.eval_episodes >= 0, f"eval_episodes must not be negative, got {self.eval_episodes}"),
            (self.checkpoint_every > 0, f"checkpoint_every must be positive, got {self.checkpoint_every}"),
            (self.sac.batch_size > 0, f"sac.batch_size must be positive, got {self.sac.batch_size}"),
            (0 < self.sac.gamma <= 1, f"sac.gamma must be in (0, 1], got {self.sac.gamma}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)
        if self.device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise ConfigError("device 'cuda' was asked for, but torch sees no CUDA device here; use --device cpu")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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


def _build(cls, values: dict, prefix: str = ""):
    """Make dataclass ``cls`` from a dict, converting nested tables; unknown keys are errors."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in names:
            raise ConfigError(f"unknown config key {prefix + key!r}; valid keys: {', '.join(names)}")
        default = names[key].default_factory() if names[key].default_factory is not dataclasses.MISSING else names[key].default
        if dataclasses.is_dataclass(default):
            if not isinstance(value, dict):
                raise ConfigError(f"config key {prefix + key!r} must be a table")
            current = dataclasses.asdict(default)
            current.update(value)
            value = _build(type(default), current, prefix + key + ".")
        elif isinstance(default, tuple) and isinstance(value, (list, tuple)):
            value = tuple(value)
        elif key == "seeds" and isinstance(value, str):
            value = parse_seeds(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"bad config{(' in ' + prefix.rstrip('.')) if prefix else ''}: {exc}") from None


def _coerce(text: str) -> Any:
    """A command-line override value: JSON if it parses (numbers, booleans, lists), else a string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def load_config(path: Path | None = None, overrides: dict[str, Any] | None = None,
                assignments: list[str] | None = None) -> TrainConfig:
    """A validated TrainConfig from an optional TOML/JSON file, then ``overrides`` (already typed,
    dotted keys like 'sac.lr'), then ``assignments`` ('sac.lr=1e-3' strings)."""
    values: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        try:
            text = path.read_text()
            values = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        except FileNotFoundError:
            raise ConfigError(f"config file {str(path)!r} does not exist") from None
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"config file {str(path)!r} does not parse: {exc}") from None
    flat = dict(overrides or {})
    for item in assignments or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        flat[key.strip()] = _coerce(raw.strip())
    for dotted, value in flat.items():
        *tables, leaf = dotted.split(".")
        node = values
        for table in tables:
            node = node.setdefault(table, {})
            if not isinstance(node, dict):
                raise ConfigError(f"config key {dotted!r}: {table!r} is not a table")
        node[leaf] = value
    return _build(TrainConfig, values).validate()


def config_from_dict(values: dict[str, Any]) -> TrainConfig:
    """Rebuild a TrainConfig from ``config.json`` contents."""
    return _build(TrainConfig, values).validate()
