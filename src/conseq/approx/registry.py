"""The approximator registry: names to classes, building a model by name, loading a saved one.

:data:`APPROXIMATORS` maps 'fk', 'mlp' and 'learned' to their classes; :func:`make_approximator`
builds one (or loads a fitted one from a file); :func:`load_approximator` reads any file written by
:meth:`conseq.approx.torch_model.TorchApproximator.save`.
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from conseq.approx.base import Approximator, FKApproximator
from conseq.approx.learned import LearnedApproximator
from conseq.approx.mlp import MLPApproximator
from conseq.approx.torch_model import FILE_KIND, TorchApproximator
from conseq.env import robot

#: Registry: name -> class.
APPROXIMATORS: dict[str, type[Approximator]] = {
    "fk": FKApproximator,
    "mlp": MLPApproximator,
    "learned": LearnedApproximator,
}


def check_action_space(name: str, action_space: str) -> None:
    """ValueError unless approximator ``name`` predicts steps in ``action_space``: ``fk`` solves
    either space's step; the fitted models (``mlp``, ``learned``) learn joint-space transitions of
    the random policy (:func:`conseq.approx.collect_transitions`), so they take only "joint"."""
    robot.check_action_space(action_space)
    if action_space != "joint" and APPROXIMATORS[name].trainable:
        raise ValueError(
            f"approximator {name!r} is fitted on joint-space transitions and cannot predict "
            f"action_space={action_space!r} steps; use approximator 'fk' there"
        )


def make_approximator(
    name: str, path: str | Path | None = None, action_space: str = "joint", **options: Any
) -> Approximator:
    """Build approximator ``name`` ('fk', 'mlp', 'learned') with constructor ``options``, or load a
    fitted one from ``path`` (the file must hold a model of that name). ``action_space`` is the
    environment's (:func:`check_action_space`: only ``fk`` predicts task-space steps)."""
    if name not in APPROXIMATORS:
        raise ValueError(f"unknown approximator {name!r}; valid: {', '.join(APPROXIMATORS)}")
    check_action_space(name, action_space)
    if name == "fk":
        options = {**options, "action_space": action_space}
    if path is not None:
        if not APPROXIMATORS[name].trainable:
            raise ValueError(f"approximator {name!r} has nothing to load (got path {path})")
        model = load_approximator(path)
        if model.name != name:
            raise ValueError(f"{path}: holds a {model.name!r} model, not {name!r}")
        return model
    return APPROXIMATORS[name](**options)


#: Model files given to this process by location (:func:`provided_files`), read before the location.
_PROVIDED: dict[str, bytes] = {}


@contextmanager
def provided_files(files: Mapping[str, bytes]) -> Iterator[None]:
    """Within the block, :func:`load_approximator` reads the model at a location of ``files``
    (location -> the file's bytes) from them rather than from the location: how a study's worker
    that shares no storage with its driver gets the approximators fitted there (through Ray's
    object store), while the run's config keeps naming their location."""
    before = dict(_PROVIDED)
    _PROVIDED.update(files)
    try:
        yield
    finally:
        _PROVIDED.clear()
        _PROVIDED.update(before)


def load_approximator(path: str | Path) -> TorchApproximator:
    """Load a model written by :meth:`TorchApproximator.save` (``torch.load(weights_only=True)``)
    from a local path or a storage URI (:mod:`conseq.run.storage`: how a study's workers on other
    machines read the approximators fitted on its driver), or from the bytes
    :func:`provided_files` gives for that location.

    Raises ValueError naming the file if it is missing, not a conseq approximator file, or its
    weights do not fit the model it says it holds.
    """
    from conseq.run.storage import is_uri, open_storage

    source: str | Path | io.BytesIO
    if str(path) in _PROVIDED:
        source = io.BytesIO(_PROVIDED[str(path)])
    elif is_uri(path):
        store = open_storage(str(path).rsplit("/", 1)[0])
        name = str(path).rsplit("/", 1)[1]
        if not store.is_file(name):
            raise ValueError(f"{path}: no such model file")
        source = io.BytesIO(store.read_bytes(name))
    else:
        path = source = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: no such model file")
    try:
        blob = torch.load(source, weights_only=True, map_location="cpu")
    except Exception as exc:  # unpickling errors come in several types
        raise ValueError(f"{path}: not a loadable torch file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(blob, dict) or blob.get("kind") != FILE_KIND:
        raise ValueError(f"{path}: not a conseq approximator file (no kind={FILE_KIND!r} entry)")
    name = blob.get("name")
    cls = APPROXIMATORS.get(name)
    if cls is None or not cls.trainable:
        raise ValueError(
            f"{path}: unknown model {name!r}; loadable: "
            f"{', '.join(k for k, c in APPROXIMATORS.items() if c.trainable)}"
        )
    try:
        model = cls(**blob.get("config", {}))
    except TypeError as exc:
        raise ValueError(f"{path}: bad config for a {name!r} model: {exc}") from exc
    model._load_state(blob, path)
    return model
