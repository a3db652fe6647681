"""One agent's deterministic policy as an ONNX file, to run without conseq or torch (a robot's
controller, onnxruntime in any language).

The graph is the agent's actor and its head's deterministic action exactly as
:class:`conseq.deploy.policy.TrainedPolicy` runs them (tanh of the Gaussian mean; for a mixture actor,
tanh of the heaviest component's mean): input ``observation`` float32 (batch, obs_dim), output
``action`` float32 (batch, act_dim) in [-1, 1], the batch dynamic. The file's ``metadata_props``
(strings) say what it expects: the Gymnasium id and task options of its
environment (``gym.make(env_id, **json.loads(task_options))``), the agent's seed, the action
space, the observation's columns by name and unit, the conseq version and the run it came from.

The exporter is torch's own (``torch.onnx.export(..., dynamo=True)``, which needs ``onnxscript``):
the graph is traced from the code that acts in training and in TrainedPolicy, not rewritten. The
legacy TorchScript exporter (``dynamo=False``, deprecated since torch 2.9) bakes the batch size
into the mixture's component pick, so its files fail on any other batch.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
import os
import warnings
from pathlib import Path

import torch

import conseq
from conseq.deploy.policy import TrainedPolicy
from conseq.env.robot import ACTION_SCALE, JOINT_NAMES, TASK_ACTION_SCALE
from conseq.env.tasks import make_task
from conseq.learn.actor import GaussianHead
from conseq.learn.sac import StackedMLP
from conseq.run.config import ConfigError
from conseq.run.rundir import RunDir, atomic_write, nearest_existing

#: The graph's input and output names.
INPUT, OUTPUT = "observation", "action"
#: The ONNX opset of the file (torch 2.13's default).
OPSET = 20
#: The modules export needs beyond conseq's own dependencies: the ``export`` extra.
EXTRA_MODULES = ("onnx", "onnxscript")


def require_extra() -> None:
    """ConfigError naming what to install where the ``export`` extra's modules do not import."""
    missing = []
    for name in EXTRA_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise ConfigError(
            f"exporting to ONNX needs the export extra ({', '.join(missing)} missing here): "
            'pip install -e ".[export]" in the conseq checkout'
        )


class DeterministicActor(torch.nn.Module):
    """One agent's actor and head: observations (B, obs_dim) -> deterministic actions (B, act_dim),
    the numbers of :meth:`TrainedPolicy.act` with ``selection="none"``."""

    def __init__(self, policy: TrainedPolicy) -> None:
        super().__init__()
        self.head = policy.head
        weights = policy.actor.state_dict()
        sizes = (policy.obs_dim, *(w.shape[-1] for w in policy.actor.weights))
        self.actor = StackedMLP(1, sizes, [torch.Generator()], layer_norm=policy.actor.layer_norm)
        self.actor.load_state_dict({k: v[policy.agent : policy.agent + 1] for k, v in weights.items()})

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head.deterministic(self.actor(obs[None])[0])


def action_meaning(action_space: str) -> str:
    """What one step's action in [-1, 1]^3 commands, in the policy's action space."""
    if action_space == "task":
        return f"flange displacement along base_link x, y, z: {TASK_ACTION_SCALE} m per unit, per step"
    return f"joint change of {', '.join(JOINT_NAMES)}: {ACTION_SCALE} rad per unit, per step"


def metadata(policy: TrainedPolicy, source: Path) -> dict[str, str]:
    """The metadata_props of ``policy``'s file (strings; JSON where structured); ``source`` is
    its run directory or policy.pt (``source_run``: the run directory)."""
    source = Path(source).resolve()
    rundir = RunDir(source if source.is_dir() else source.parent)
    commit = rundir.read_config().get("git_commit") if rundir.config.is_file() else None
    head = policy.head
    kind = (
        "tanh of the Gaussian mean"
        if isinstance(head, GaussianHead)
        else f"tanh of the mean of the heaviest of {head.components} mixture components"
    )
    action_space = {
        "shape": [policy.act_dim],
        "dtype": "float32",
        "low": -1.0,
        "high": 1.0,
        "meaning": action_meaning(policy.task_options.get("action_space", "joint")),
    }
    layout = make_task(policy.task, 1, **policy.task_options).observation_names()
    return {
        "env_id": conseq.ENV_IDS[policy.task],
        "task": policy.task,
        "task_options": json.dumps(policy.task_options, sort_keys=True),
        "seed": str(policy.seed),
        "policy": f"deterministic: {kind}",
        "action_space": json.dumps(action_space),
        "observation_layout": json.dumps(layout),
        "conseq_version": conseq.__version__,
        "source_run": str(rundir.root),
        "source_commit": commit or "",
    }


def _check_out(out: Path, force: bool) -> None:
    if out.suffix != ".onnx":
        raise ConfigError(f"the output {str(out)!r} must end in .onnx")
    if out.is_dir():
        raise ConfigError(f"the output {str(out)!r} is a folder; give a file name")
    if out.exists() and not force:
        raise ConfigError(f"{str(out)!r} exists already; replace it with --force (force=True)")
    parent = nearest_existing(out)
    if not parent.is_dir():
        raise ConfigError(f"cannot write {str(out)!r}: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write {str(out)!r}: the folder {str(parent)!r} is not writable")


@contextlib.contextmanager
def _quiet():
    """Without the exporter's warnings and log lines (torchvision's missing operators, deprecations)."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def export_policy(run: str | Path, out: str | Path, seed: int | None = None, force: bool = False) -> dict:
    """Write agent ``seed``'s deterministic policy from ``run`` (a finished run directory or its
    policy.pt) to ``out`` (.onnx), atomically; returns the file's metadata (:func:`metadata`).

    ``seed`` may be left out for a run of one agent. Bad input (an unknown seed, an existing
    ``out`` without ``force``, a path that cannot be written) raises ValueError (ConfigError)
    naming it, before anything is written.
    """
    require_extra()
    out = Path(out)
    _check_out(out, force)
    policy = TrainedPolicy(run, seed)
    if seed is None and len(policy.seeds) > 1:
        raise ConfigError(
            f"{str(run)!r} holds {len(policy.seeds)} agents (seeds {', '.join(map(str, policy.seeds))}); "
            "pick one with --seed (seed=)"
        )
    if policy.task is None:
        raise ConfigError(f"{str(run)!r} does not record its task (a run from before policies kept it)")
    module = DeterministicActor(policy).eval()
    example = torch.zeros(2, policy.obs_dim)
    with _quiet(), torch.no_grad():
        program = torch.onnx.export(
            module,
            (example,),
            dynamo=True,
            verbose=False,
            opset_version=OPSET,
            input_names=[INPUT],
            output_names=[OUTPUT],
            dynamic_shapes=({0: torch.export.Dim("batch")},),
        )
    meta = metadata(policy, Path(run))
    program.model.metadata_props.update(meta)
    program.model.doc_string = (
        f"conseq {meta['task']} policy, agent seed {meta['seed']}: {INPUT} (batch, {policy.obs_dim}) float32 "
        f"-> {OUTPUT} (batch, {policy.act_dim}) in [-1, 1]"
    )
    try:
        atomic_write(out, lambda tmp: program.save(tmp, external_data=False))
    except OSError as exc:
        raise ConfigError(f"cannot write {str(out)!r}: {exc.strerror or exc}") from None
    return meta
