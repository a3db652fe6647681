"""Population Soft Actor-Critic: P independent agents trained in lockstep with stacked weights.

Every agent has its own actor, twin critics, target critics, Adam state and random stream; the P
copies of each layer are stored as one (P, in, out) tensor and evaluated with batched matrix
products, so one update serves all agents. Summing the agents' losses keeps them independent: the
gradient of the sum with respect to agent k's weights is the gradient of agent k's own loss, and
Adam works elementwise. Losses follow the thesis (eqs 2.4-2.6) and Stable-Baselines3's order of
operations (critic step, then actor step against the updated critics, then Polyak averaging).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from conseq import mixture
from conseq.step_features import NUM_STEP_FEATURES, step_features

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
#: Added inside log(1 - tanh(u)^2) for numerical safety, as in SB3 and CleanRL.
TANH_EPS = 1e-6


@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (thesis Appendix B; SPEC section 4 for the unstated ones)."""

    hidden: tuple[int, ...] = (512, 256, 64)
    lr: float = 3e-4
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.01
    alpha: float = 0.2
    auto_alpha: bool = False
    target_entropy: float = -3.0
    replay_size: int = 1_000_000
    warmup_steps: int = 1000
    bootstrap_at_goal: bool = True
    #: Gradient steps per environment step (the update-to-data ratio).
    updates_per_step: int = 1
    #: Layer normalisation (without learned scale) before each hidden ReLU of the critics.
    critic_layer_norm: bool = False
    #: Rewards summed per TD target (1: the one-step target of eq 2.4).
    n_step: int = 1
    #: Fraction of each batch given a hindsight goal (0: none; see conseq.sampler).
    her_ratio: float = 0.0
    #: Exploration noise exponent: 0 white (independent per step), 1 pink (see conseq.noise).
    noise_beta: float = 0.0
    #: Quantiles per critic. 0: SAC's scalar twin critics, the TD target from the smaller of the
    #: two. > 0: distributional twin critics with truncated targets (TQC, :func:`truncated_target`).
    quantiles: int = 0
    #: TQC only: the target atoms dropped from the top, per critic (the overestimation control).
    drop_quantiles: int = 2
    #: The critics also see the flange step the action causes under exact kinematics
    #: (conseq.step_features): the action's consequence as an input of the value.
    step_features: bool = False
    #: Actor search: candidate actions (:meth:`PopulationSAC.search_candidates`) scored by the
    #: critic, this many per searched state (0: off).
    #: Where one beats the policy's mean action by more than ``search_margin``, the actor's loss
    #: also pulls the mean towards it (:func:`search_targets`): a way out of a local optimum the
    #: actor's gradient cannot leave, such as a slow arrival next to a fast one.
    search_actions: int = 0
    #: States of each batch that are searched (the first of the batch, which is random).
    search_states: int = 64
    #: How much higher [return units] a candidate's value must be than the mean action's.
    search_margin: float = 0.5
    #: Where the candidates come from: 0 uniform over the action box; > 0 the mean action plus
    #: Gaussian steps of this standard deviation, clipped to the box (a local search).
    search_spread: float = 0.0
    #: Rate [per gradient step] of an exponential moving average of the actor's weights (0: off).
    #: With it, the deterministic policy (training evaluations, ``policy.pt``) is the average,
    #: while exploration uses the live actor: the average evens out the step-to-step swings of
    #: a policy whose last updates happened to make it worse somewhere.
    policy_average: float = 0.0
    #: Gaussians in the actor's tanh-squashed mixture (1: SAC's single Gaussian; conseq.mixture).
    #: The deterministic policy is then the tanh of the heaviest component's mean.
    actor_components: int = 1
    #: Mixture only: the weight of a second actor loss in which every component is trained as a
    #: policy of its own (its own entropy, not the mixture's), so that a component the weights
    #: have left in some states is still trained there. 0: the exact expectation alone.
    mixture_floor: float = 0.0
    #: Mixture only: the share of the training draws that pick their component evenly rather than
    #: by weight, so that the critics see data near every component (0: by weight alone).
    mixture_explore: float = 0.0
    #: Mixture only: the coefficient of a penalty in the actor loss on the mean square of how
    #: far each component's log-weight is below log(``mixture_weight_bound``) (0: none). The
    #: exact expectation's gradient on a weight is proportional to the weight, so a component
    #: whose weight has fallen to ~e^-70 never gets it back (its gradients are far below
    #: Adam's epsilon), however much better the critics rate it; this penalty's gradient grows
    #: with the distance below the bound instead.
    mixture_weight_penalty: float = 0.0
    #: Mixture only: the weight below which ``mixture_weight_penalty`` acts, in (0, 1]
    #: (1: on every log-weight, which spreads the weights).
    mixture_weight_bound: float = 1.0
    #: Mixture only: fit the weights by cross-entropy to the softmax over components of
    #: (Q(s, a_k) - α log π_k(a_k)) / α, each component's own soft value at its draw a_k (the
    #: entropy-regularised optimum for components apart), instead of through the exact
    #: expectation. Its gradient on a logit is (weight - target), which does not vanish with
    #: the weight: a component the critics come to prefer gets its weight back.
    mixture_weight_target: bool = False
    #: The learning rates (actor, critics, α) fall linearly from ``lr`` to ``lr * lr_end`` over
    #: the run's episodes (1: constant, the thesis's). A smaller step late in training keeps the
    #: policy from swinging between updates in the episodes that final success is measured on.
    lr_end: float = 1.0


def td_target(
    reward: Tensor, done: Tensor, next_q: Tensor, next_log_prob: Tensor, alpha: Tensor, gamma: float | Tensor
) -> Tensor:
    """Eqs 2.4-2.5: r + gamma (1 - done) (min Q_target(s', a') - alpha log pi(a'|s')).

    All arguments broadcast: (P, B) for SAC, or (P, B, 1) with ``next_q`` (P, B, T) for TQC's
    target atoms; ``gamma`` is a number, or per-transition discounts (n-step returns)."""
    return reward + gamma * (1.0 - done) * (next_q - alpha * next_log_prob)


def truncated_target(next_quantiles: Tensor, drop_per_critic: int) -> Tensor:
    """TQC's pooled target atoms (P, B, C * (M - drop)): the M quantiles of all C target critics
    (P, C, B, M), sorted, without the ``drop_per_critic * C`` largest (Kuznetsov et al. 2020)."""
    p, c, b, m = next_quantiles.shape
    pooled = next_quantiles.permute(0, 2, 1, 3).reshape(p, b, c * m).sort(dim=-1).values
    return pooled[..., : c * (m - drop_per_critic)]


def quantile_huber_loss(quantiles: Tensor, target: Tensor) -> Tensor:
    """TQC's critic loss per agent (P,): the quantile Huber loss (threshold 1) of every critic's
    quantiles (P, C, B, M), at the midpoints tau_m = (m + 1/2) / M, against every target atom
    (P, B, T), averaged over critics, batch, quantiles and atoms (sb3-contrib's scale)."""
    quantiles, target = quantiles.float(), target.float()
    m = quantiles.shape[-1]
    tau = (torch.arange(m, device=quantiles.device, dtype=torch.float32) + 0.5) / m
    u = target[:, None, :, None, :] - quantiles[..., None]  # (P, C, B, M, T)
    size = u.abs()
    inner = size.clamp(max=1.0)
    huber = inner * (size - 0.5 * inner)  # 0.5 u^2 for |u| <= 1, |u| - 0.5 beyond: fewer passes than where()
    weight = (tau[:, None] - (u < 0).float()).abs()
    return (weight * huber).mean(dim=(1, 2, 3, 4))


def search_targets(values: Tensor, candidates: Tensor, margin: float) -> tuple[Tensor, Tensor]:
    """The best candidate action per state (P, S, a) and where it beats candidate 0 (the policy's
    mean action) by more than ``margin`` (P, S), from critic values (P, S, K) of candidate actions
    (P, S, K, a)."""
    best = values.argmax(dim=-1)
    target = candidates.gather(2, best[..., None, None].expand(-1, -1, 1, candidates.shape[-1]))[:, :, 0]
    return target, values.max(dim=-1).values > values[..., 0] + margin


def twin_critic_loss(q: Tensor, target: Tensor) -> Tensor:
    """Eq 2.4 for both critics, per agent (P,): 0.5 * sum over the twins of the mean squared TD
    error (the scale Stable-Baselines3 uses). ``q`` is (P, 2, B), ``target`` (P, B)."""
    return 0.5 * (q - target[:, None, :]).pow(2).mean(dim=2).sum(dim=1)


def tanh_log_det(action: Tensor) -> Tensor:
    """log |det d tanh(u)/du| (...,) of squashed actions (..., act_dim): what the tanh takes off
    a pre-tanh log-density."""
    return torch.log(1 - action.pow(2) + TANH_EPS).sum(-1)


def policy_loss(alpha: Tensor, log_prob: Tensor, q_pi: Tensor) -> Tensor:
    """Eq 2.6 per agent (P,): mean over the batch of alpha log pi(a|s) - min Q(s, a)."""
    return (alpha * log_prob - q_pi).mean(dim=1)


class StackedMLP(torch.nn.Module):
    """G independent ReLU MLPs stored as stacked weights; input (G, B, in) -> (G, B, out)."""

    def __init__(
        self, groups: int, sizes: tuple[int, ...], generators: list[torch.Generator], layer_norm: bool = False
    ) -> None:
        super().__init__()
        self.layer_norm = layer_norm
        self.weights = torch.nn.ParameterList()
        self.biases = torch.nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)  # torch.nn.Linear's default initialisation
            w = torch.empty(groups, fan_in, fan_out)
            b = torch.empty(groups, 1, fan_out)
            for g in range(groups):
                gen = generators[g]
                w[g].copy_(torch.rand(fan_out, fan_in, generator=gen).T.mul(2 * bound).sub(bound))
                b[g].copy_(torch.rand(1, fan_out, generator=gen).mul(2 * bound).sub(bound))
            self.weights.append(torch.nn.Parameter(w))
            self.biases.append(torch.nn.Parameter(b))

    def forward(self, x: Tensor, detach_params: bool = False) -> Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if detach_params:
                w, b = w.detach(), b.detach()
            x = torch.baddbmm(b, x, w)
            if i < last:
                if self.layer_norm:
                    x = torch.nn.functional.layer_norm(x, x.shape[-1:])
                x = x.relu_()  # in place: neither baddbmm nor layer_norm needs its output for backward
        return x


class PopulationSAC(torch.nn.Module):
    """P SAC agents for observations of size ``obs_dim`` and actions in [-1, 1]^``act_dim``.

    ``seeds`` (one per agent) seed the agents' initial weights and their torch random streams;
    an agent's numbers do not depend on which other agents share the population.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        seeds: list[int],
        config: SACConfig = SACConfig(),
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__()
        self.config = config
        self.num_agents = len(seeds)
        self.obs_dim, self.act_dim = obs_dim, act_dim
        device = torch.device(device)
        # Weights are initialised on the CPU (the same numbers on any device); the random stream
        # of the training steps continues there on the CPU, and restarts from the seed on a GPU.
        init_generators = [torch.Generator().manual_seed(int(s)) for s in seeds]
        self.generators = (
            init_generators
            if device.type == "cpu"
            else [torch.Generator(device=device).manual_seed(int(s)) for s in seeds]
        )
        p, h = self.num_agents, config.hidden
        # Actor trunk ends in one layer producing mean and log-std (the two heads on hidden 3).
        self.components = config.actor_components
        actor_sizes = (obs_dim, *h, mixture.output_size(act_dim, self.components))
        self.actor = StackedMLP(p, actor_sizes, init_generators)
        if self.components > 1:
            with torch.no_grad():  # the components' means start apart (conseq.mixture)
                spread = mixture.start_means(act_dim, self.components).flatten()
                self.actor.biases[-1][:, 0, : spread.numel()] += spread
        # Critic k of agent a is group 2a + k: twin critics interleaved per agent.
        twin_gens = [g for g in init_generators for _ in range(2)]
        norm, outputs = config.critic_layer_norm, config.quantiles or 1
        inputs = obs_dim + act_dim + (NUM_STEP_FEATURES if config.step_features else 0)
        self.critic = StackedMLP(2 * p, (inputs, *h, outputs), twin_gens, layer_norm=norm)
        self.critic_target = StackedMLP(2 * p, (inputs, *h, outputs), twin_gens, layer_norm=norm)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.actor_average: StackedMLP | None = None
        if config.policy_average > 0:
            self.actor_average = StackedMLP(p, actor_sizes, init_generators)
            self.actor_average.load_state_dict(self.actor.state_dict())
            self.actor_average.requires_grad_(False)
        self.log_alpha = torch.nn.Parameter(torch.full((p, 1, 1), math.log(config.alpha)))
        self.to(device)
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=config.lr)
        self.alpha_optim = torch.optim.Adam([self.log_alpha], lr=config.lr)

    def set_progress(self, fraction: float) -> None:
        """Set the learning rates for a run ``fraction`` (0-1) done: ``lr`` falling linearly to
        ``lr * lr_end`` (:attr:`SACConfig.lr_end`); nothing to do when it is constant."""
        if self.config.lr_end == 1:
            return
        lr = self.config.lr * (1.0 - min(max(fraction, 0.0), 1.0) * (1.0 - self.config.lr_end))
        for optim in (self.actor_optim, self.critic_optim, self.alpha_optim):
            for group in optim.param_groups:
                group["lr"] = lr

    # ----- policy -------------------------------------------------------------------------
    def policy(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and log-std (P, B, act_dim) of the pre-tanh Gaussian for obs (P, B, obs_dim)."""
        out = self.actor(obs)
        mean, log_std = out[..., : self.act_dim], out[..., self.act_dim :]
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    @property
    def deployed_actor(self) -> StackedMLP:
        """The actor whose mean is the deterministic policy: the weight average where
        ``policy_average`` is on, else the actor itself."""
        return self.actor if self.actor_average is None else self.actor_average

    def deterministic_action(self, obs: Tensor) -> Tensor:
        """The deterministic policy (P, B, act_dim): tanh of the :attr:`deployed_actor`'s mean
        (of its heaviest component, for a mixture)."""
        out = self.deployed_actor(obs)
        if self.components == 1:
            return torch.tanh(out[..., : self.act_dim])
        means, _, log_weights = self._split(out)
        return torch.tanh(mixture.heaviest_mean(means, log_weights))

    def _split(self, out: Tensor):
        return mixture.split(out, self.act_dim, self.components, (LOG_STD_MIN, LOG_STD_MAX))

    def _mixture_actions(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """One reparameterised action per component (P, B, M, a), each one's log-probability
        under the whole mixture and under its own component alone (P, B, M), the components'
        log-weights (P, B, M) and the penalties of conseq.mixture (P,): the actor loss then
        takes the exact expectation over which component acts. With ``mixture_weight_target``
        the weights in the mixture's log-probability are detached (the weights have a loss of
        their own)."""
        means, log_stds, log_weights = self._split(self.actor(obs))
        in_expectation = log_weights.detach() if self.config.mixture_weight_target else log_weights
        noise = self.noise((obs.shape[1], 1, self.act_dim))
        u = means + log_stds.exp() * noise
        action = torch.tanh(u)
        log_prob = mixture.log_prob(
            means[..., None, :, :], log_stds[..., None, :, :], in_expectation[..., None, :], u
        )
        log_det = tanh_log_det(action)
        own_log_prob = mixture.gaussian_log_prob(log_stds, noise) - log_det
        penalty = mixture.parameter_penalty(means, log_stds)
        if self.config.mixture_weight_penalty:
            penalty = penalty + mixture.weight_penalty(
                log_weights, self.config.mixture_weight_penalty, self.config.mixture_weight_bound
            )
        return action, log_prob - log_det, own_log_prob, log_weights, penalty

    @property
    def noise_width(self) -> int:
        """Standard normal numbers per policy draw: the Gaussian step (act_dim), and for a
        mixture one more that picks the component (:func:`conseq.mixture.sample`)."""
        return self.act_dim + (self.components > 1)

    def noise(self, shape_per_agent: tuple[int, ...]) -> Tensor:
        """Standard normal noise (P, *shape) drawn from each agent's own generator."""
        return torch.stack(
            [torch.randn(shape_per_agent, generator=g, device=g.device) for g in self.generators]
        )

    def sample_actions(self, obs: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
        """Reparameterised tanh-Gaussian actions and their log-probabilities (P, B, 1); for a
        mixture ``noise`` has one more column (the component's pick) and the pick is not
        differentiable (the TD target's next actions)."""
        if self.components > 1:
            means, log_stds, log_weights = self._split(self.actor(obs))
            u = mixture.sample(means, log_stds, log_weights, noise)
            action = torch.tanh(u)
            log_prob = mixture.log_prob(means, log_stds, log_weights, u)[..., None]
            return action, log_prob - tanh_log_det(action)[..., None]
        mean, log_std = self.policy(obs)
        std = log_std.exp()
        u = mean + std * noise
        action = torch.tanh(u)
        log_prob = mixture.gaussian_log_prob(log_std, noise) - tanh_log_det(action)
        return action, log_prob[..., None]

    @torch.no_grad()
    def act(
        self, obs: Tensor, num_draws: int = 1, deterministic: bool = False, first_noise: Tensor | None = None
    ) -> Tensor:
        """Actions (P, K, act_dim) for one observation per agent (P, obs_dim): K policy draws
        (or the tanh of the mean, repeated, when ``deterministic``). ``first_noise`` (P, width of
        :meth:`noise_width`), if given, replaces the standard normal noise of the first draw
        (colored exploration: for a mixture, its pick of the component too)."""
        if deterministic:
            return self.deterministic_action(obs[:, None, :]).expand(-1, num_draws, -1)
        noise = self.noise((num_draws, self.noise_width))
        if first_noise is not None:
            noise[:, 0] = first_noise.to(noise.device)
        if self.components > 1:
            means, log_stds, log_weights = self._split(self.actor(obs[:, None, :]))
            log_weights = mixture.with_even_share(log_weights, self.config.mixture_explore)
            return torch.tanh(mixture.sample(means, log_stds, log_weights, noise))
        mean, log_std = self.policy(obs[:, None, :])
        u = mean + log_std.exp() * noise
        return torch.tanh(u)

    # ----- critics ------------------------------------------------------------------------
    def _twin_q(self, net: StackedMLP, obs: Tensor, action: Tensor, detach_params: bool = False) -> Tensor:
        """Both critics' outputs (P, 2, B, M) for obs (P, B, o) and actions (P, B, a): M = 1 value
        (SAC) or M quantiles (TQC)."""
        parts = [obs, action, step_features(obs, action)] if self.config.step_features else [obs, action]
        x = torch.cat(parts, dim=-1).repeat_interleave(2, dim=0)
        q = net(x, detach_params=detach_params)
        return q.view(self.num_agents, 2, *q.shape[1:])

    def q_value(self, obs: Tensor, action: Tensor, detach_params: bool = False) -> Tensor:
        """The value the actor maximises (P, B): the smaller twin (SAC) or the mean of all the
        critics' quantiles (TQC)."""
        q = self._twin_q(self.critic, obs, action, detach_params)
        return q.mean(dim=(1, 3)) if self.config.quantiles else q[..., 0].min(dim=1).values

    @torch.no_grad()
    def candidate_values(self, obs: Tensor, candidates: Tensor) -> Tensor:
        """:meth:`q_value` (P, K) of K candidate actions (P, K, act_dim) in one observation per
        agent (P, obs_dim): what the ``critic`` selector ranks the policy's draws by."""
        return self.q_value(obs[:, None, :].expand(-1, candidates.shape[1], -1), candidates)

    def search_candidates(self, mean_action: Tensor) -> Tensor:
        """The actor search's candidates (P, S, 1 + K, a) for mean actions (P, S, a): the mean
        action first, then K = ``search_actions`` draws, uniform over the action box or, with
        ``search_spread`` > 0, Gaussian around the mean and clipped to the box."""
        cfg = self.config
        shape = (mean_action.shape[1], cfg.search_actions, self.act_dim)
        if cfg.search_spread > 0:
            drawn = (mean_action[:, :, None] + cfg.search_spread * self.noise(shape)).clamp(-1.0, 1.0)
        else:
            uniform = torch.stack([torch.rand(shape, generator=g, device=g.device) for g in self.generators])
            drawn = 2 * uniform - 1
        return torch.cat([mean_action[:, :, None], drawn], dim=2)

    def _search_loss(self, obs: Tensor) -> Tensor:
        """The actor search's loss per agent (P,): the squared distance of the mean action to the
        best of the :meth:`search_candidates` where that one is clearly better (zero
        elsewhere), averaged over the states ``obs`` (P, S, o)."""
        cfg = self.config
        p, n = obs.shape[:2]
        mean_action = torch.tanh(self.policy(obs)[0])
        with torch.no_grad():
            candidates = self.search_candidates(mean_action.detach())  # (P, S, K+1, a)
            k = candidates.shape[2]
            states = obs[:, :, None].expand(-1, -1, k, -1).reshape(p, n * k, -1)
            values = self.q_value(states, candidates.reshape(p, n * k, -1)).view(p, n, k)
            target, better = search_targets(values, candidates, cfg.search_margin)
        return ((mean_action - target).pow(2).sum(dim=-1) * better).mean(dim=1)

    @property
    def alpha(self) -> Tensor:
        """Entropy coefficient per agent (P, 1, 1)."""
        return self.log_alpha.exp().detach()

    def update(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """One gradient step for every agent on its own batch; returns per-agent losses (P,).

        ``batch`` holds obs (P, B, o), action (P, B, a), reward (P, B), next_obs (P, B, o),
        done (P, B): 1 where the TD target must not bootstrap, and optionally discount (P, B):
        the factor on the bootstrapped value (n-step returns; default gamma).
        """
        cfg = self.config
        obs, action = batch["obs"], batch["action"]
        b = obs.shape[1]
        if self.components == 1:
            pi_action, log_prob = self.sample_actions(obs, self.noise((b, self.act_dim)))
            entropy_sample = log_prob
        else:
            # per component: its draw, log-probabilities and log-weight
            pi_action, log_prob, own_log_prob, log_weights, penalty = self._mixture_actions(obs)
            weights = log_weights.exp()
            entropy_sample = (weights * log_prob).sum(dim=-1, keepdim=True)  # its expectation

        alpha = self.alpha  # this step uses the coefficient from before its own update, as SB3 does
        alpha_loss = torch.zeros(self.num_agents)
        if cfg.auto_alpha:
            per_agent = -(self.log_alpha * (entropy_sample.detach() + cfg.target_entropy)).mean(dim=(1, 2))
            self.alpha_optim.zero_grad(set_to_none=True)
            per_agent.sum().backward()
            self.alpha_optim.step()
            alpha_loss = per_agent.detach()

        with torch.no_grad():
            next_action, next_log_prob = self.sample_actions(
                batch["next_obs"], self.noise((b, self.noise_width))
            )
            next_z = self._twin_q(self.critic_target, batch["next_obs"], next_action)  # (P, 2, B, M)
            if cfg.quantiles:
                next_q = truncated_target(next_z, cfg.drop_quantiles)  # (P, B, T)
            else:
                next_q = next_z[..., 0].min(dim=1).values[..., None]  # (P, B, 1)
            discount = batch.get("discount", cfg.gamma)
            if isinstance(discount, Tensor):
                discount = discount[..., None]
            target = td_target(
                batch["reward"][..., None], batch["done"][..., None], next_q, next_log_prob, alpha, discount
            )  # (P, B, T) target atoms; T = 1 for SAC

        z = self._twin_q(self.critic, obs, action)
        if cfg.quantiles:
            critic_loss = quantile_huber_loss(z, target)
        else:
            critic_loss = twin_critic_loss(z[..., 0], target[..., 0])
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        self.critic_optim.step()

        if self.components == 1:
            q_pi = self.q_value(obs, pi_action, detach_params=True)
            actor_loss = policy_loss(alpha[:, :, 0], log_prob[..., 0], q_pi)
        else:
            m = self.components
            states = obs[:, :, None].expand(-1, -1, m, -1).reshape(self.num_agents, b * m, -1)
            q_pi = self.q_value(states, pi_action.reshape(self.num_agents, b * m, -1), detach_params=True)
            q_pi = q_pi.view(self.num_agents, b, m)
            in_expectation = weights.detach() if cfg.mixture_weight_target else weights
            actor_loss = (in_expectation * (alpha * log_prob - q_pi)).sum(-1).mean(1) + penalty
            if cfg.mixture_weight_target:  # the weights fitted to the components' soft values
                weight_target = torch.softmax((q_pi - alpha * own_log_prob).detach() / alpha, dim=-1)
                actor_loss = actor_loss - (weight_target * log_weights).sum(-1).mean(1)
            if cfg.mixture_floor:  # each component also trained as a policy of its own
                own_loss = (alpha * own_log_prob - q_pi).sum(-1).mean(1)
                actor_loss = actor_loss + cfg.mixture_floor * own_loss
        if cfg.search_actions:
            actor_loss = actor_loss + self._search_loss(obs[:, : cfg.search_states])
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.sum().backward()
        self.actor_optim.step()

        with torch.no_grad():
            for target_p, p in zip(self.critic_target.parameters(), self.critic.parameters()):
                target_p.lerp_(p, cfg.tau)
            if self.actor_average is not None:
                for average_p, p in zip(self.actor_average.parameters(), self.actor.parameters()):
                    average_p.lerp_(p, cfg.policy_average)
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "alpha_loss": alpha_loss,
        }
