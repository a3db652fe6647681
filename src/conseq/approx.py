"""State approximators f(s, a): where an action takes the flange (thesis section 3.4.2, Appendix C).

Every approximator has one contract, :meth:`Approximator.predict`: given environment observations
``obs`` (..., obs_dim) and actions ``action`` (..., 3) it returns the predicted next flange position
(..., 3) [m] in ``base_link``, batched over any leading dimensions (for example P agents x K
candidate draws). Only the first six observation entries are read (theta 1-3 [rad] at 0:3, flange
xyz [m] at 3:6; every task's observation starts that way), so one model serves all three tasks.

Models (see :data:`APPROXIMATORS` and :func:`make_approximator`):

``fk``
    Exact: ``flange_position(clip_joints(theta + 0.125 clip(a, -1, 1)))``, the environment's own
    joint update on the kinematic backend. Nothing to fit.
``mlp``
    The thesis's network (Appendix C, Tables C.1 and C.2), reproduced with its flaws: input the 9
    raw numbers (theta, xyz, a), hidden layers 50-25-5 with ReLU, dropout 0.1 after hidden layers 2
    and 3, 3 outputs through a ReLU (so a negative coordinate can never be predicted), Adam
    (lr 1e-3), batch 256, 400 batches (one pass over ~100,000 transitions), MSE on the raw next
    position.
``learned``
    This project's model: features (theta scaled to the joint range, sin/cos of theta, xyz, a),
    targets the normalised displacement (next - current xyz), SiLU MLP without an output
    activation, a small ensemble whose members are averaged, AdamW with a cosine learning-rate
    schedule over several epochs. See ``docs/approximators.md`` for the design and measurements.

Data come from :func:`collect_transitions` (random policy on the vector environment), fitting
returns the per-batch training loss (Figure 4.3) and :func:`evaluate` the per-sample Euclidean error
(Figure 4.4) and the agreement of the model's definition-1 decisions with ``fk``'s;
:func:`fit_to_dir`, :func:`evaluate_to_dir` and :func:`fit_and_evaluate` write models, loss
curves, per-sample errors and the two figures into a folder (``conseq approx`` and the study).

Randomness only through explicit ``numpy.random.Generator`` / ``torch.Generator`` objects built
from the seeds passed in.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from conseq import robot

#: Number of leading observation entries the approximators read: theta 1-3 and flange xyz.
STATE_DIM = 6
#: Definition 1 threshold [m] (eq 3.13): an action is non-Brownian if it moves the flange further.
DEF1_THRESHOLD = 0.05
#: Tag stored in every saved model file.
FILE_KIND = "conseq.approx"
FILE_VERSION = 1


# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------


@dataclass
class Transitions:
    """Environment transitions: ``obs`` (N, obs_dim) float32 as the env returns them, ``action``
    (N, 3) float32 as sent, ``next_ee_pos`` (N, 3) float64, the flange position after the step."""

    obs: np.ndarray
    action: np.ndarray
    next_ee_pos: np.ndarray
    task: str = "reach"

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def ee_pos(self) -> np.ndarray:
        """Flange position before the step, (N, 3) [m] (from the observation)."""
        return self.obs[:, 3:6].astype(np.float64)

    @property
    def displacement(self) -> np.ndarray:
        """Actual flange travel of each step, (N,) [m]."""
        return np.linalg.norm(self.next_ee_pos - self.ee_pos, axis=-1)

    def subset(self, index: np.ndarray | slice) -> Transitions:
        return Transitions(self.obs[index], self.action[index], self.next_ee_pos[index], self.task)


#: Sub-streams of a seed, so a test set collected with the same seed never repeats training data.
SPLITS = {"train": 0, "test": 1}


def collect_transitions(
    task: str,
    n: int,
    seed: int,
    split: str = "train",
    num_envs: int = 100,
    backend: str = "kinematic",
) -> Transitions:
    """``n`` transitions (obs, action, next flange position) of a uniform random policy.

    Runs :class:`conseq.envs.UR5eTaskVectorEnv` with ``num_envs`` arms in ``SAME_STEP`` autoreset
    mode; the next position is the step's ``info['ee_pos']``, taken from ``info['final_info']``
    for rows whose episode ended on that step (their top-level info and observation already
    belong to the next episode), so no observation is paired with the next episode's first state.
    ``split`` picks an independent random stream of ``seed`` ('train' or 'test'); environment
    seeds and actions both come from it.
    """
    from conseq.envs import UR5eTaskVectorEnv

    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, SPLITS[split]]))
    num_envs = max(1, min(num_envs, n))
    env = UR5eTaskVectorEnv(num_envs, task=task, backend=backend, autoreset_mode="SameStep")
    env_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=num_envs)]
    obs, _ = env.reset(seed=env_seeds)
    steps = math.ceil(n / num_envs)
    all_obs, all_act, all_next = [], [], []
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, size=(num_envs, 3)).astype(np.float32)
        next_obs, _, _, _, info = env.step(action)
        all_obs.append(obs)
        all_act.append(action)
        after = np.array(info["ee_pos"], dtype=np.float64)
        if "_final_info" in info:  # rows whose episode ended: their step's own info is final_info
            ended = np.asarray(info["_final_info"], dtype=bool)
            after[ended] = np.asarray(info["final_info"]["ee_pos"], dtype=np.float64)[ended]
        all_next.append(after)
        obs = next_obs
    env.close()
    return Transitions(
        np.concatenate(all_obs)[:n], np.concatenate(all_act)[:n], np.concatenate(all_next)[:n], task
    )


# --------------------------------------------------------------------------------------------
# Interface and the exact model
# --------------------------------------------------------------------------------------------


def _check_inputs(obs: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    obs = np.asarray(obs)
    action = np.asarray(action)
    if obs.ndim < 1 or obs.shape[-1] < STATE_DIM:
        raise ValueError(f"obs must have shape (..., >= {STATE_DIM}), got {obs.shape}")
    if action.shape[-1:] != (3,):
        raise ValueError(f"action must have shape (..., 3), got {action.shape}")
    if obs.shape[:-1] != action.shape[:-1]:
        raise ValueError(f"obs {obs.shape} and action {action.shape} differ in their leading dimensions")
    return obs, action


class Approximator(ABC):
    """f(s, a) -> next flange position. Subclasses implement :meth:`predict`."""

    #: Registry name.
    name: str = ""
    #: Whether :meth:`fit` does anything.
    trainable: bool = False

    @abstractmethod
    def predict(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Next flange position (..., 3) [m] float64 for obs (..., obs_dim) and actions (..., 3)."""

    def predict_displacement(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Predicted flange travel d(p, f(s, a)) (...,) [m], the quantity of eq 3.13."""
        obs, action = _check_inputs(obs, action)
        current = obs[..., 3:6].astype(np.float64)
        return np.linalg.norm(self.predict(obs, action) - current, axis=-1)

    def fit(self, data: Transitions, seed: int = 0, **options: Any) -> np.ndarray:
        """Train on ``data``; returns the per-batch training loss. No-op for exact models."""
        return np.zeros(0)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def fk_next_position(theta: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The environment's joint update followed by forward kinematics, (..., 3) [m]."""
    theta = np.asarray(theta, dtype=np.float64)
    action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return robot.flange_position(robot.clip_joints(theta + robot.ACTION_SCALE * action))


class FKApproximator(Approximator):
    """Exact forward kinematics of the clipped joint update (100% accurate on the kinematic backend).

    The joint angles come from the float32 observation, so predictions match the environment to
    float32 rounding of theta (about 1e-7 m), not to the bit.
    """

    name = "fk"

    def predict(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        obs, action = _check_inputs(obs, action)
        return fk_next_position(obs[..., 0:3], action)


# --------------------------------------------------------------------------------------------
# Learned models
# --------------------------------------------------------------------------------------------


class ThesisMLP(nn.Module):
    """Table C.1: 9 -> 50 -> 25 -> 5 -> 3, ReLU everywhere (output included), dropout 0.1 after
    hidden layers 2 and 3. The table's 'ReLu' on the input layer is read by default as the
    Keras-style listing of the input (no weights, nothing applied to the raw inputs);
    ``input_relu=True`` applies a ReLU to the raw 9 inputs instead (the literal reading, which
    zeroes the always-negative shoulder angle)."""

    def __init__(self, dropout: float = 0.1, input_relu: bool = False) -> None:
        super().__init__()
        self.net = nn.Sequential(
            *([nn.ReLU()] if input_relu else []),
            nn.Linear(9, 50),
            nn.ReLU(),
            nn.Linear(50, 25),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(25, 5),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(5, 3),
            nn.ReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class EnsembleMLP(nn.Module):
    """``members`` independent SiLU MLPs with the layer ``sizes`` (input, hidden..., output).

    ``forward`` maps (B, in) to (members, B, out); :meth:`member` gives one network.
    """

    def __init__(self, members: int, sizes: list[int], generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.members = members
        self.sizes = list(sizes)
        nets = []
        for _ in range(members):
            layers: list[nn.Module] = []
            for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
                layers.append(nn.Linear(fan_in, fan_out))
                if i < len(sizes) - 2:
                    layers.append(nn.SiLU())
            net = nn.Sequential(*layers)
            if generator is not None:
                torch_init(net, generator)
            nets.append(net)
        self.nets = nn.ModuleList(nets)

    def member(self, i: int) -> nn.Module:
        return self.nets[i]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([net(x) for net in self.nets])


class TorchApproximator(Approximator):
    """Shared machinery of the fitted models: a torch module, normalisation buffers, save/load."""

    trainable = True

    def __init__(self) -> None:
        self.module: nn.Module = self._build()
        self.module.eval()
        self.fitted = False

    # Subclasses -------------------------------------------------------------------------------
    @abstractmethod
    def _build(self) -> nn.Module: ...

    @abstractmethod
    def config(self) -> dict[str, Any]:
        """Constructor arguments, stored in saved files."""

    @abstractmethod
    def predict_torch(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Next flange position for float tensors (..., obs_dim) and (..., 3); module in eval mode."""

    def extra_state(self) -> dict[str, torch.Tensor]:
        """Tensors besides the module's parameters that a saved file must hold."""
        return {}

    def load_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        pass

    # Common -----------------------------------------------------------------------------------
    def predict(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        obs, action = _check_inputs(obs, action)
        lead = obs.shape[:-1]
        o = torch.as_tensor(np.ascontiguousarray(obs[..., :STATE_DIM]).reshape(-1, STATE_DIM), dtype=torch.float32)
        a = torch.as_tensor(np.ascontiguousarray(action).reshape(-1, 3), dtype=torch.float32)
        self.module.eval()
        with torch.no_grad():
            out = self.predict_torch(o, a)
        return out.double().numpy().reshape(*lead, 3)

    def save(self, path: str | Path) -> Path:
        """Write the model: a dict of metadata, the module's state dict and extra tensors."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(
            {
                "kind": FILE_KIND,
                "version": FILE_VERSION,
                "name": self.name,
                "config": self.config(),
                "fitted": self.fitted,
                "meta": dict(getattr(self, "meta", {})),
                "state_dict": {k: v.detach().clone() for k, v in self.module.state_dict().items()},
                "extra": {k: v.detach().clone() for k, v in self.extra_state().items()},
            },
            path,
        )
        return path

    def _load_state(self, blob: dict, path: Path) -> None:
        own = self.module.state_dict()
        theirs = blob.get("state_dict")
        if not isinstance(theirs, dict):
            raise ValueError(f"{path}: no state dict in the model file")
        if set(own) != set(theirs) or any(own[k].shape != theirs[k].shape for k in own):
            want = {k: tuple(v.shape) for k, v in own.items()}
            got = {k: tuple(v.shape) for k, v in theirs.items() if isinstance(v, torch.Tensor)}
            raise ValueError(
                f"{path}: the weights do not fit a {self.name!r} model with config {self.config()}: "
                f"expected {want}, file has {got}"
            )
        self.module.load_state_dict(theirs)
        self.module.eval()
        extra = blob.get("extra", {})
        own_extra = self.extra_state()
        for k, v in own_extra.items():
            if k not in extra or not isinstance(extra[k], torch.Tensor) or extra[k].shape != v.shape:
                raise ValueError(f"{path}: missing or wrongly shaped tensor {k!r} for a {self.name!r} model")
        self.load_extra_state(extra)
        self.fitted = bool(blob.get("fitted", True))
        self.meta = dict(blob.get("meta", {}))


def _batches(n: int, batch_size: int, count: int, generator: torch.Generator):
    """``count`` index batches: successive shuffled passes over range(n)."""
    done = 0
    while done < count:
        perm = torch.randperm(n, generator=generator)
        for start in range(0, n - batch_size + 1, batch_size):
            yield perm[start : start + batch_size]
            done += 1
            if done >= count:
                return
        if n < batch_size:  # smaller than one batch: use everything
            yield perm
            done += 1


class MLPApproximator(TorchApproximator):
    """The thesis's Appendix C network, faithful including its flaws (see the module docstring).

    Inputs: the raw 9 numbers (theta, xyz, a) without normalisation; target: the raw next xyz.
    """

    name = "mlp"

    def __init__(
        self,
        lr: float = 1e-3,
        batch_size: int = 256,
        batches: int = 400,
        dropout: float = 0.1,
        input_relu: bool = False,
    ) -> None:
        self.lr, self.batch_size, self.batches, self.dropout = lr, batch_size, batches, dropout
        self.input_relu = input_relu
        self.meta: dict[str, Any] = {}
        super().__init__()

    def _build(self) -> nn.Module:
        return ThesisMLP(self.dropout, self.input_relu)

    def config(self) -> dict[str, Any]:
        return {
            "lr": self.lr,
            "batch_size": self.batch_size,
            "batches": self.batches,
            "dropout": self.dropout,
            "input_relu": self.input_relu,
        }

    def predict_torch(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.module(torch.cat([obs[..., :STATE_DIM], action], dim=-1))

    def fit(self, data: Transitions, seed: int = 0, **options: Any) -> np.ndarray:
        """Adam on MSE, ``batches`` mini-batches of ``batch_size`` (400 x 256: about one pass over
        100,000 transitions). Returns the MSE of every batch."""
        gen = torch.Generator().manual_seed(seed)
        torch_init(self.module, gen)
        x = torch.as_tensor(np.concatenate([data.obs[:, :STATE_DIM], data.action], axis=1), dtype=torch.float32)
        y = torch.as_tensor(data.next_ee_pos, dtype=torch.float32)
        opt = torch.optim.Adam(self.module.parameters(), lr=self.lr)
        self.module.train()
        losses = []
        with _dropout_generator(gen):
            for idx in _batches(len(x), self.batch_size, self.batches, gen):
                loss = nn.functional.mse_loss(self.module(x[idx]), y[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
        self.module.eval()
        self.fitted = True
        return np.asarray(losses)


def torch_init(module: nn.Module, generator: torch.Generator) -> None:
    """Re-initialise every Linear like torch's default (Kaiming-uniform a=sqrt(5)) from ``generator``."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            bound = 1.0 / math.sqrt(m.in_features)
            with torch.no_grad():
                m.weight.copy_((torch.rand(m.weight.shape, generator=generator) * 2 - 1) * bound)
                m.bias.copy_((torch.rand(m.bias.shape, generator=generator) * 2 - 1) * bound)


class _dropout_generator:
    """Fork torch's global RNG for the duration of a fit, seeded from ``generator``.

    ``nn.Dropout`` draws from the global generator and takes no Generator argument; forking keeps
    the fit reproducible from its seed without disturbing anyone else's global RNG state.
    """

    def __init__(self, generator: torch.Generator) -> None:
        self.seed = int(torch.randint(0, 2**62, (1,), generator=generator))

    def __enter__(self):
        self._fork = torch.random.fork_rng(devices=[])
        self._fork.__enter__()
        torch.manual_seed(self.seed)

    def __exit__(self, *exc):
        return self._fork.__exit__(*exc)


def _features(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Learned-model input: theta scaled to [-1, 1] over the joint range, sin/cos theta, xyz, a."""
    theta = obs[..., 0:3]
    low = torch.as_tensor(robot.JOINT_LOW, dtype=obs.dtype)
    high = torch.as_tensor(robot.JOINT_HIGH, dtype=obs.dtype)
    scaled = 2.0 * (theta - low) / (high - low) - 1.0
    a = torch.clamp(action, -1.0, 1.0)
    return torch.cat([scaled, torch.sin(theta), torch.cos(theta), obs[..., 3:6], a], dim=-1)


FEATURE_DIM = 15


class LearnedApproximator(TorchApproximator):
    """This project's approximator: an ensemble of SiLU MLPs predicting the normalised displacement.

    Args:
        members: ensemble size (predictions are averaged).
        hidden: width of each hidden layer; ``layers`` hidden layers.
        epochs: passes over the training data; ``batch_size`` transitions per step.
        lr, weight_decay: AdamW; the learning rate follows a cosine from ``lr`` to ~0 after a short
            linear warm-up.
    """

    name = "learned"

    def __init__(
        self,
        members: int = 3,
        hidden: int = 128,
        layers: int = 3,
        epochs: int = 40,
        batch_size: int = 512,
        lr: float = 3e-3,
        weight_decay: float = 1e-5,
    ) -> None:
        self.members, self.hidden, self.layers = members, hidden, layers
        self.epochs, self.batch_size, self.lr, self.weight_decay = epochs, batch_size, lr, weight_decay
        self.meta: dict[str, Any] = {}
        self.x_mean = torch.zeros(FEATURE_DIM)
        self.x_std = torch.ones(FEATURE_DIM)
        self.y_mean = torch.zeros(3)
        self.y_std = torch.ones(3)
        super().__init__()

    def _build(self) -> nn.Module:
        return EnsembleMLP(self.members, [FEATURE_DIM] + [self.hidden] * self.layers + [3])

    def config(self) -> dict[str, Any]:
        return {
            "members": self.members,
            "hidden": self.hidden,
            "layers": self.layers,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "lr": self.lr,
            "weight_decay": self.weight_decay,
        }

    def extra_state(self) -> dict[str, torch.Tensor]:
        return {"x_mean": self.x_mean, "x_std": self.x_std, "y_mean": self.y_mean, "y_std": self.y_std}

    def load_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        self.x_mean, self.x_std = state["x_mean"].float(), state["x_std"].float()
        self.y_mean, self.y_std = state["y_mean"].float(), state["y_std"].float()

    def predict_torch(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[:-1]
        x = (_features(obs.reshape(-1, obs.shape[-1]), action.reshape(-1, 3)) - self.x_mean) / self.x_std
        delta = self.module(x).mean(dim=0) * self.y_std + self.y_mean
        return (obs.reshape(-1, obs.shape[-1])[:, 3:6] + delta).reshape(*lead, 3)

    def fit(self, data: Transitions, seed: int = 0, **options: Any) -> np.ndarray:
        """Train the members one after another on MSE of the normalised displacement, each from its
        own initialisation and shuffle.

        Returns the per-batch loss (mean over members), in normalised units.
        """
        gen = torch.Generator().manual_seed(seed)
        self.module = EnsembleMLP(self.members, self.module.sizes, generator=gen)
        obs = torch.as_tensor(data.obs[:, :STATE_DIM], dtype=torch.float32)
        act = torch.as_tensor(data.action, dtype=torch.float32)
        x = _features(obs, act)
        y = torch.as_tensor(data.next_ee_pos - data.ee_pos, dtype=torch.float32)
        self.x_mean, self.x_std = x.mean(0), x.std(0).clamp_min(1e-6)
        self.y_mean, self.y_std = y.mean(0), y.std(0).clamp_min(1e-6)
        x = (x - self.x_mean) / self.x_std
        y = (y - self.y_mean) / self.y_std
        n = len(x)
        bs = min(self.batch_size, n)
        per_epoch = max(1, n // bs)
        total = per_epoch * self.epochs
        warmup = max(1, total // 50)

        def schedule(s: int) -> float:
            return min(1.0, (s + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(s, total) / total))

        self.module.train()
        losses = np.zeros(total)
        for member in range(self.members):
            net = self.module.member(member)
            opt = torch.optim.AdamW(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
            sched = torch.optim.lr_scheduler.LambdaLR(opt, schedule)
            step = 0
            for _ in range(self.epochs):
                perm = torch.randperm(n, generator=gen)
                for b in range(per_epoch):
                    idx = perm[b * bs : (b + 1) * bs]
                    loss = nn.functional.mse_loss(net(x[idx]), y[idx])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    sched.step()
                    losses[step] += loss.item() / self.members
                    step += 1
        self.module.eval()
        self.fitted = True
        return losses


# --------------------------------------------------------------------------------------------
# Registry, save/load
# --------------------------------------------------------------------------------------------

#: Registry: name -> class.
APPROXIMATORS: dict[str, type[Approximator]] = {
    "fk": FKApproximator,
    "mlp": MLPApproximator,
    "learned": LearnedApproximator,
}


def make_approximator(name: str, path: str | Path | None = None, **options: Any) -> Approximator:
    """Build approximator ``name`` ('fk', 'mlp', 'learned') with constructor ``options``, or load a
    fitted one from ``path`` (the file must hold a model of that name)."""
    if name not in APPROXIMATORS:
        raise ValueError(f"unknown approximator {name!r}; valid: {', '.join(APPROXIMATORS)}")
    if path is not None:
        if not APPROXIMATORS[name].trainable:
            raise ValueError(f"approximator {name!r} has nothing to load (got path {path})")
        model = load_approximator(path)
        if model.name != name:
            raise ValueError(f"{path}: holds a {model.name!r} model, not {name!r}")
        return model
    return APPROXIMATORS[name](**options)


def load_approximator(path: str | Path) -> TorchApproximator:
    """Load a model written by :meth:`TorchApproximator.save` (``torch.load(weights_only=True)``).

    Raises ValueError naming the file if it is missing, not a conseq approximator file, or its
    weights do not fit the model it says it holds.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such model file")
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # unpickling errors come in several types
        raise ValueError(f"{path}: not a loadable torch file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(blob, dict) or blob.get("kind") != FILE_KIND:
        raise ValueError(f"{path}: not a conseq approximator file (no kind={FILE_KIND!r} entry)")
    name = blob.get("name")
    cls = APPROXIMATORS.get(name)
    if cls is None or not cls.trainable:
        raise ValueError(f"{path}: unknown model {name!r}; loadable: "
                         f"{', '.join(k for k, c in APPROXIMATORS.items() if c.trainable)}")
    try:
        model = cls(**blob.get("config", {}))
    except TypeError as exc:
        raise ValueError(f"{path}: bad config for a {name!r} model: {exc}") from exc
    model._load_state(blob, path)
    return model


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


@dataclass
class Evaluation:
    """Per-sample Euclidean errors [m] and definition-1 decisions on a test set."""

    errors: np.ndarray
    predicted_displacement: np.ndarray
    fk_displacement: np.ndarray
    threshold: float = DEF1_THRESHOLD
    predict_seconds: float = 0.0
    summary: dict[str, float] = field(init=False)

    def __post_init__(self) -> None:
        mine = self.predicted_displacement > self.threshold
        exact = self.fk_displacement > self.threshold
        self.summary = {
            "n": int(len(self.errors)),
            "mean": float(np.mean(self.errors)),
            "median": float(np.median(self.errors)),
            "p95": float(np.percentile(self.errors, 95)),
            "max": float(np.max(self.errors)),
            "def1_agreement": float(np.mean(mine == exact)),
            "def1_rate_model": float(np.mean(mine)),
            "def1_rate_fk": float(np.mean(exact)),
            "predict_seconds": float(self.predict_seconds),
        }


def evaluate(model: Approximator, data: Transitions, threshold: float = DEF1_THRESHOLD) -> Evaluation:
    """Euclidean error of ``model``'s predictions against the actual next positions, and how often
    its definition-1 decision (predicted displacement > ``threshold``) equals ``fk``'s."""
    start = time.perf_counter()
    pred = model.predict(data.obs, data.action)
    seconds = time.perf_counter() - start
    errors = np.linalg.norm(pred - data.next_ee_pos, axis=-1)
    current = data.ee_pos
    exact = FKApproximator().predict(data.obs, data.action)
    return Evaluation(
        errors,
        np.linalg.norm(pred - current, axis=-1),
        np.linalg.norm(exact - current, axis=-1),
        threshold,
        seconds,
    )


# --------------------------------------------------------------------------------------------
# The study pipeline: fit / evaluate into a folder (used by ``conseq approx`` and the study)
# --------------------------------------------------------------------------------------------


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
        result.errors, out / "error_density.png",
        f"{approximator.name}: prediction error on {len(data)} {task} test transitions",
    )
    return summary


def fit_and_evaluate(
    model: str, task: str, out: str | Path, samples: int = 100_000, test_samples: int = 10_000,
    seed: int = 0, **options: Any,
) -> dict[str, Any]:
    """:func:`fit_to_dir` then :func:`evaluate_to_dir` into one folder; returns the evaluation
    summary with the fit record under ``fit``."""
    approximator, record = fit_to_dir(model, task, out, samples=samples, seed=seed, **options)
    summary = evaluate_to_dir(approximator, out, task=task, test_samples=test_samples, seed=seed)
    return {**summary, "fit": record}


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
