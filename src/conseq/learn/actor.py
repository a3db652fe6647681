"""The actor's head: how the actor network's raw output becomes actions and their log-densities.

Two kinds, one interface, used by training (:class:`conseq.learn.sac.PopulationSAC`) and by deployment
(:class:`conseq.deploy.policy.TrainedPolicy`) alike:

- :class:`GaussianHead`: SAC's tanh-squashed diagonal Gaussian. Output ``[mean | log_std]``.
- :class:`MixtureHead`: a tanh-squashed mixture of M Gaussians (conseq.learn.mixture), for values with
  separate peaks. Output ``[means | log_stds | logits]``.

Every method works on the raw output ``out`` (..., :attr:`output_size`) batched over any leading
dimensions, and takes its randomness as standard normal ``noise`` (..., :attr:`noise_width`), so
that the caller owns the random streams (one per agent). Actions are in [-1, 1]^act_dim.

- :meth:`sample`: a draw and its log-probability, as exploration and the TD target use them.
- :meth:`deterministic`: the deployed action (tanh of the mean; of the heaviest component's mean).
- :meth:`draw` and :meth:`loss`: the reparameterised draws of the actor's loss (eq 2.6) and the
  loss itself; for a mixture, one draw per component and the exact expectation over them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from conseq.learn import mixture

#: Bounds of the pre-tanh log-std, as in SB3 and CleanRL.
LOG_STD_BOUNDS = (-20.0, 2.0)
#: Added inside log(1 - tanh(u)^2) for numerical safety, as in SB3 and CleanRL.
TANH_EPS = 1e-6


def tanh_log_det(action: Tensor) -> Tensor:
    """log |det d tanh(u)/du| (...,) of squashed actions (..., act_dim): what the tanh takes off
    a pre-tanh log-density."""
    return torch.log(1 - action.pow(2) + TANH_EPS).sum(-1)


@dataclass
class Draw:
    """The actor loss's reparameterised draws for a batch (P, B): K per state (K = 1 for a
    Gaussian, one per component for a mixture).

    ``action`` (P, B, K, act_dim); ``log_prob`` (P, B, K) under the whole policy; ``weight``
    (P, B, K) of each draw in the expectation (None: a single draw of weight 1); ``own_log_prob``
    (P, B, K) under its own component alone and ``penalty`` (P,), mixture only."""

    action: Tensor
    log_prob: Tensor
    weight: Tensor | None = None
    own_log_prob: Tensor | None = None
    penalty: Tensor | None = None

    def entropy_sample(self) -> Tensor:
        """The log-probability estimate (P, B, 1) that the entropy coefficient's loss takes."""
        if self.weight is None:
            return self.log_prob
        return (self.weight * self.log_prob).sum(dim=-1, keepdim=True)


class GaussianHead:
    """SAC's actor: a = tanh(mean + std * z), z standard normal."""

    components = 1

    def __init__(self, act_dim: int) -> None:
        self.act_dim = act_dim
        self.output_size = 2 * act_dim
        #: Standard normal numbers per draw: the Gaussian step.
        self.noise_width = act_dim

    def start(self, last_bias: Tensor) -> None:
        """Set up the actor's fresh last-layer bias (P, 1, output_size): nothing to do for one
        Gaussian."""

    def split(self, out: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and clamped log-std (..., act_dim) of the pre-tanh Gaussian."""
        return out[..., : self.act_dim], out[..., self.act_dim :].clamp(*LOG_STD_BOUNDS)

    def sample(self, out: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
        """Actions (..., act_dim) and their log-probabilities (..., 1) for ``noise`` (..., act_dim)."""
        mean, log_std = self.split(out)
        action = torch.tanh(mean + log_std.exp() * noise)
        log_prob = mixture.gaussian_log_prob(log_std, noise) - tanh_log_det(action)
        return action, log_prob[..., None]

    def deterministic(self, out: Tensor) -> Tensor:
        """The deployed action (..., act_dim): tanh of the mean."""
        return torch.tanh(out[..., : self.act_dim])

    def loss_noise_shape(self, batch: int) -> tuple[int, ...]:
        """The shape of the noise per agent that :meth:`draw` takes for ``batch`` states."""
        return (batch, self.act_dim)

    def draw(self, out: Tensor, noise: Tensor) -> Draw:
        """One reparameterised draw per state (K = 1)."""
        action, log_prob = self.sample(out, noise)
        return Draw(action[..., None, :], log_prob)

    def loss(self, draw: Draw, q: Tensor, alpha: Tensor) -> Tensor:
        """Eq 2.6 per agent (P,): the batch mean of alpha log pi(a|s) - Q(s, a), for the draws'
        values ``q`` (P, B, 1) and entropy coefficients ``alpha`` (P, 1, 1)."""
        return (alpha[:, :, 0] * draw.log_prob[..., 0] - q[..., 0]).mean(dim=1)


class MixtureHead:
    """A tanh-squashed mixture of ``components`` Gaussians (conseq.learn.mixture) with the strong
    recipe's stabilisers for velocity (docs/recipe.md):

    - ``floor``: the weight of a second loss in which every component is trained as a policy of
      its own (its own entropy), so that a component the weights have left is still trained;
    - ``weight_penalty`` under ``weight_bound``: a penalty on log-weights below log(bound), whose
      gradient does not vanish with the weight as the softmax's does.
    """

    def __init__(
        self, act_dim: int, components: int, floor: float = 0.0, weight_penalty: float = 0.0, weight_bound=1.0
    ) -> None:
        self.act_dim, self.components = act_dim, components
        self.floor, self.weight_penalty, self.weight_bound = floor, weight_penalty, weight_bound
        self.output_size = components * (2 * act_dim + 1)
        #: Standard normal numbers per draw: the Gaussian step, then one that picks the component.
        self.noise_width = act_dim + 1

    @torch.no_grad()
    def start(self, last_bias: Tensor) -> None:
        """Move the components' means apart in the actor's fresh last-layer bias (P, 1,
        output_size), so that they can settle on different peaks (:func:`mixture.start_means`)."""
        spread = mixture.start_means(self.act_dim, self.components).flatten()
        last_bias[:, 0, : spread.numel()] += spread

    def split(self, out: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Means and log-stds (..., M, act_dim) and log-weights (..., M)."""
        return mixture.split(out, self.act_dim, self.components, LOG_STD_BOUNDS)

    def sample(self, out: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
        """Actions (..., act_dim) and log-probabilities (..., 1) under the whole mixture for
        ``noise`` (..., act_dim + 1); the component's pick is not differentiable."""
        means, log_stds, log_weights = self.split(out)
        u = mixture.sample(means, log_stds, log_weights, noise)
        action = torch.tanh(u)
        log_prob = mixture.log_prob(means, log_stds, log_weights, u) - tanh_log_det(action)
        return action, log_prob[..., None]

    def deterministic(self, out: Tensor) -> Tensor:
        """The deployed action (..., act_dim): tanh of the heaviest component's mean."""
        means, _, log_weights = self.split(out)
        return torch.tanh(mixture.heaviest_mean(means, log_weights))

    def loss_noise_shape(self, batch: int) -> tuple[int, ...]:
        """The noise per agent that :meth:`draw` takes: one Gaussian step per state, shared by
        the components."""
        return (batch, 1, self.act_dim)

    def draw(self, out: Tensor, noise: Tensor) -> Draw:
        """One reparameterised draw per component (K = M), with each one's log-probability under
        the mixture and under its own component, the weights, and the penalties."""
        means, log_stds, log_weights = self.split(out)
        u = means + log_stds.exp() * noise
        action = torch.tanh(u)
        log_det = tanh_log_det(action)
        log_prob = mixture.log_prob(
            means[..., None, :, :], log_stds[..., None, :, :], log_weights[..., None, :], u
        )
        own_log_prob = mixture.gaussian_log_prob(log_stds, noise) - log_det
        penalty = mixture.parameter_penalty(means, log_stds)
        if self.weight_penalty:
            penalty = penalty + mixture.weight_penalty(log_weights, self.weight_penalty, self.weight_bound)
        return Draw(action, log_prob - log_det, log_weights.exp(), own_log_prob, penalty)

    def loss(self, draw: Draw, q: Tensor, alpha: Tensor) -> Tensor:
        """The actor loss per agent (P,) for the draws' values ``q`` (P, B, M): the exact
        expectation over the components of alpha log pi - Q, the penalties, and ``floor`` x
        each component's own loss."""
        loss = (draw.weight * (alpha * draw.log_prob - q)).sum(-1).mean(1) + draw.penalty
        if self.floor:
            loss = loss + self.floor * (alpha * draw.own_log_prob - q).sum(-1).mean(1)
        return loss


ActorHead = GaussianHead | MixtureHead


def make_head(act_dim: int, components: int = 1, **mixture_options) -> ActorHead:
    """The head for ``components`` Gaussians (1: SAC's); ``mixture_options`` go to
    :class:`MixtureHead` (floor, weight_penalty, weight_bound)."""
    if components == 1:
        return GaussianHead(act_dim)
    return MixtureHead(act_dim, components, **mixture_options)
