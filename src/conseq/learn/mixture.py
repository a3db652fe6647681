"""The mixture actor (``sac.actor_components`` > 1): a tanh-squashed mixture of M Gaussians.

A single Gaussian's mean is one action per state. Where the value has two separate peaks (on
velocity: enter the goal region now at speed, or set up the entry first) that mean may settle
between them. A mixture can hold one component on each peak, and its deterministic action is the
mean of the heaviest component, which is one of the peaks rather than a blend of them.

The components' means start apart (:func:`start_means`). The actor's last layer gives, per
state, M means, M log-stds (each ``act_dim`` long) and M logits: ``[means | log_stds | logits]``.
Everything here works on that raw output, batched over any leading dimensions, in the pre-tanh
space (the caller applies tanh and its correction).
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import Tensor

#: Pre-tanh starting point of each component's mean [action units before tanh]: component k
#: starts at corner k of this order of the action box's corners (each pair opposite), scaled by
#: this much (tanh(1) = 0.76). Started at one point, all components follow the same gradient
#: and end on the same peak; started apart, they can settle on different ones.
START_SPREAD = 1.0
_CORNER_ORDER = (0, 7, 3, 4, 1, 6, 2, 5)
#: Weight of the penalty on the components' pre-tanh means and log-stds in the actor loss (the
#: original SAC implementation's 1e-3): without it the unused components' means drift without
#: bound, and the mixture collapses (docs/recipe.md).
PARAMETER_PENALTY = 1e-3


def parameter_penalty(means: Tensor, log_stds: Tensor) -> Tensor:
    """:data:`PARAMETER_PENALTY` x the mean square of every component's pre-tanh mean and
    log-std, per agent (P,) for parameters (P, B, M, act_dim)."""
    return PARAMETER_PENALTY * (means.pow(2).mean(dim=(1, 2, 3)) + log_stds.pow(2).mean(dim=(1, 2, 3)))


def weight_penalty(log_weights: Tensor, coefficient: float, bound: float) -> Tensor:
    """``coefficient`` x the mean square of how far each log-weight is below ``log(bound)``,
    per agent (P,) for log-weights (P, B, M): 0 for every weight at or above ``bound``.

    The exact expectation's gradient on a weight is proportional to the weight, so without it a
    weight that has fallen to ~e^-70 stays there (docs/recipe.md, fourth round)."""
    below = (math.log(bound) - log_weights).clamp(min=0)
    return coefficient * below.pow(2).mean(dim=(1, 2))


def start_means(act_dim: int, components: int) -> Tensor:
    """The components' starting means (M, act_dim): spread over the action box's corners
    (and over those of a smaller box once the corners run out)."""
    corners = torch.tensor(list(itertools.product((-1.0, 1.0), repeat=act_dim)))
    order = [i for i in _CORNER_ORDER if i < len(corners)] if act_dim == 3 else list(range(len(corners)))
    rows = [corners[order[k % len(order)]] * START_SPREAD / (1 + k // len(order)) for k in range(components)]
    return torch.stack(rows)


def output_size(act_dim: int, components: int) -> int:
    """Width of the actor's last layer: 2 x act_dim for one Gaussian (mean, log-std), else
    ``components`` x (2 x act_dim + 1) (means, log-stds, logits)."""
    return 2 * act_dim if components == 1 else components * (2 * act_dim + 1)


def split(out: Tensor, act_dim: int, components: int, log_std_bounds: tuple[float, float]):
    """Means and log-stds (..., M, act_dim) and log-weights (..., M) of the mixture in ``out``."""
    m, a = components, act_dim
    means = out[..., : m * a].unflatten(-1, (m, a))
    log_stds = out[..., m * a : 2 * m * a].unflatten(-1, (m, a)).clamp(*log_std_bounds)
    log_weights = torch.log_softmax(out[..., 2 * m * a :], dim=-1)
    return means, log_stds, log_weights


def heaviest_mean(means: Tensor, log_weights: Tensor) -> Tensor:
    """The mean (..., act_dim) of the component with the largest weight: the deterministic
    policy's pre-tanh action."""
    return _component(means, log_weights.argmax(dim=-1, keepdim=True))


def sample(means: Tensor, log_stds: Tensor, log_weights: Tensor, noise: Tensor) -> Tensor:
    """Pre-tanh samples (..., act_dim) from standard normal ``noise`` (..., act_dim + 1): the
    last entry picks the component (through its normal CDF, by the weights' cumulative sum), the
    others are the Gaussian step of that component. The mixture's parameters broadcast against
    ``noise``'s leading dimensions."""
    batch = torch.broadcast_shapes(means.shape[:-2], noise.shape[:-1])
    means = means.expand(*batch, *means.shape[-2:])
    log_stds = log_stds.expand(*batch, *log_stds.shape[-2:])
    log_weights = log_weights.expand(*batch, log_weights.shape[-1])
    uniform = torch.special.ndtr(noise[..., -1:])  # (..., 1), uniform on (0, 1)
    cumulative = log_weights.exp().cumsum(dim=-1)
    index = (cumulative < uniform).sum(dim=-1, keepdim=True).clamp(max=means.shape[-2] - 1)
    return _component(means, index) + _component(log_stds, index).exp() * noise[..., :-1]


def _component(values: Tensor, index: Tensor) -> Tensor:
    """Row ``index`` (..., 1) of per-component ``values`` (..., M, act_dim): (..., act_dim)."""
    index = index[..., None].expand(*values.shape[:-2], 1, values.shape[-1])
    return values.gather(-2, index).squeeze(-2)


def gaussian_log_prob(log_stds: Tensor, z: Tensor) -> Tensor:
    """The log-density (...) of a diagonal Gaussian at ``mean + std * z`` (``z`` and ``log_stds``
    (..., act_dim), broadcasting): for one Gaussian's own reparameterised draw, ``z`` is its
    standard normal noise; per component of a mixture, the last axis but one is the component."""
    return (-0.5 * z.pow(2) - log_stds - 0.5 * math.log(2 * math.pi)).sum(dim=-1)


def log_prob(means: Tensor, log_stds: Tensor, log_weights: Tensor, u: Tensor) -> Tensor:
    """The mixture's log-density (...,) of pre-tanh actions ``u`` (..., act_dim); the mixture's
    parameters broadcast against ``u``'s leading dimensions with the component axis added."""
    z = (u[..., None, :] - means) / log_stds.exp()
    return torch.logsumexp(log_weights + gaussian_log_prob(log_stds, z), dim=-1)
