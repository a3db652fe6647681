"""Population Soft Actor-Critic: P independent agents trained in lockstep with stacked weights.

Every agent has its own actor, twin critics, target critics, Adam state and random stream; the P
copies of each layer are stored as one (P, in, out) tensor and evaluated with batched matrix
products, so one update serves all agents. Summing the agents' losses keeps them independent: the
gradient of the sum with respect to agent k's weights is the gradient of agent k's own loss, and
Adam works elementwise. Losses follow the thesis (eqs 2.4-2.6) and Stable-Baselines3's order of
operations (entropy coefficient, critic step, actor step against the updated critics, Polyak
averaging), written as one small method each, as CleanRL and sbx write them. The actor's kind (one
Gaussian or a mixture) is its head (conseq.learn.actor).

The update is one function of tensors (:meth:`PopulationSAC._update`), gradients by
``torch.autograd.grad`` and steps by torch's own Adam: run as it is (eager), it is the update
torch.optim.Adam would take, to the bit; with ``compiled`` it is handed whole to torch.compile, one
graph per update (docs/design.md, "Compiled updates").
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import torch
from torch import Tensor
from torch.optim.adam import adam

from conseq.learn import checks
from conseq.learn.actor import make_head


@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (thesis Appendix B; SPEC section 4 for the unstated ones), each with
    its range (conseq.learn.checks)."""

    hidden: tuple[int, ...] = field(
        default=(512, 256, 64),
        metadata=checks.check(
            lambda h: len(h) > 0 and min(h) > 0, "must list at least one positive layer width"
        ),
    )
    lr: float = field(default=3e-4, metadata=checks.positive())
    batch_size: int = field(default=256, metadata=checks.positive())
    gamma: float = field(default=0.99, metadata=checks.within(0, 1, low_open=True))
    #: Polyak rate of the target critics [per gradient step].
    tau: float = field(default=0.01, metadata=checks.within(0, 1, low_open=True))
    alpha: float = field(default=0.2, metadata=checks.non_negative())
    auto_alpha: bool = False
    target_entropy: float = -3.0
    replay_size: int = field(default=1_000_000, metadata=checks.positive())
    #: Environment steps of uniform random actions before the first update.
    warmup_steps: int = field(default=1000, metadata=checks.non_negative())
    bootstrap_at_goal: bool = True
    #: Gradient steps per environment step (the update-to-data ratio).
    updates_per_step: int = field(default=1, metadata=checks.at_least(1))
    #: Layer normalisation (without learned scale) before each hidden ReLU of the critics.
    critic_layer_norm: bool = False
    #: Rewards summed per TD target (1: the one-step target of eq 2.4).
    n_step: int = field(default=1, metadata=checks.at_least(1))
    #: Fraction of each batch given a hindsight goal (0: none; see conseq.learn.sampler).
    her_ratio: float = field(default=0.0, metadata=checks.within(0, 1))
    #: Exploration noise exponent: 0 white (independent per step), 1 pink (see conseq.learn.noise).
    noise_beta: float = field(default=0.0, metadata=checks.non_negative())
    #: Rate [per gradient step] of an exponential moving average of the actor's weights (0: off).
    #: With it, the deterministic policy (training evaluations, ``policy.pt``) is the average,
    #: while exploration uses the live actor.
    policy_average: float = field(default=0.0, metadata=checks.within(0, 1))
    #: Gaussians in the actor's tanh-squashed mixture (1: SAC's single Gaussian; conseq.learn.actor).
    actor_components: int = field(default=1, metadata=checks.at_least(1))
    #: Mixture only: the weight of a second actor loss in which every component is trained as a
    #: policy of its own (:class:`conseq.learn.actor.MixtureHead`).
    mixture_floor: float = field(default=0.0, metadata=checks.non_negative())
    #: Mixture only: the coefficient of the penalty on log-weights below log(``mixture_weight_bound``).
    mixture_weight_penalty: float = field(default=0.0, metadata=checks.non_negative())
    #: Mixture only: the weight below which ``mixture_weight_penalty`` acts, in (0, 1].
    mixture_weight_bound: float = field(default=1.0, metadata=checks.within(0, 1, low_open=True))


def td_target(
    reward: Tensor, done: Tensor, next_q: Tensor, next_log_prob: Tensor, alpha: Tensor, gamma: float | Tensor
) -> Tensor:
    """Eqs 2.4-2.5: r + gamma (1 - done) (min Q_target(s', a') - alpha log pi(a'|s')).

    All arguments broadcast, (P, B) or (P, B, 1); ``gamma`` is a number, or per-transition
    discounts (n-step returns)."""
    return reward + gamma * (1.0 - done) * (next_q - alpha * next_log_prob)


def twin_critic_loss(q: Tensor, target: Tensor) -> Tensor:
    """Eq 2.4 for both critics, per agent (P,): 0.5 * sum over the twins of the mean squared TD
    error (the scale Stable-Baselines3 uses). ``q`` is (P, 2, B), ``target`` (P, B)."""
    return 0.5 * (q - target[:, None, :]).pow(2).mean(dim=2).sum(dim=1)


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
            if w.shape[-1] == 1:
                # A single output (the critics' value) as a product and a sum over features: the
                # batched matrix product of width 1 and its backward (an outer product and a
                # matrix-vector product) run several times slower per FLOP on the CPU.
                x = torch.sum(x * w.mT, dim=-1, keepdim=True) + b
            else:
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
        compiled: bool = False,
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
        self.head = make_head(
            act_dim,
            config.actor_components,
            floor=config.mixture_floor,
            weight_penalty=config.mixture_weight_penalty,
            weight_bound=config.mixture_weight_bound,
        )
        actor_sizes = (obs_dim, *h, self.head.output_size)
        self.actor = StackedMLP(p, actor_sizes, init_generators)
        self.head.start(self.actor.biases[-1])
        # Critic k of agent a is group 2a + k: twin critics interleaved per agent.
        twin_gens = [g for g in init_generators for _ in range(2)]
        critic_sizes, norm = (obs_dim + act_dim, *h, 1), config.critic_layer_norm
        self.critic = StackedMLP(2 * p, critic_sizes, twin_gens, layer_norm=norm)
        self.critic_target = StackedMLP(2 * p, critic_sizes, twin_gens, layer_norm=norm)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.actor_average: StackedMLP | None = None
        if config.policy_average > 0:
            self.actor_average = StackedMLP(p, actor_sizes, init_generators)
            self.actor_average.load_state_dict(self.actor.state_dict())
            self.actor_average.requires_grad_(False)
        self.log_alpha = torch.nn.Parameter(torch.full((p, 1, 1), math.log(config.alpha)))
        self.to(device)
        # The optimisers hold Adam's settings and state (what checkpoints save); their steps are
        # taken by :func:`adam_step` inside the update, so that a compiled update holds them too.
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=config.lr)
        self.alpha_optim = torch.optim.Adam([self.log_alpha], lr=config.lr)
        # ``compiled`` hands the whole update (TD targets, both losses and their gradients, the
        # three Adam steps, the averages) to torch.compile as one graph: Inductor fuses its
        # elementwise work, backward passes included, into C++ kernels cached on disk across
        # runs, and torch's per-operation cost is paid once per update.
        # The graph reads no optimiser or module object by identity (conseq.learn.sac.AdamState),
        # so every population of the same shapes shares it: a study's worker compiles it once.
        self._compiled_update = (
            torch.compile(self._update, fullgraph=True, dynamic=False) if compiled else None
        )

    # ----- policy -------------------------------------------------------------------------
    @property
    def deployed_actor(self) -> StackedMLP:
        """The actor whose mean is the deterministic policy: the weight average where
        ``policy_average`` is on, else the actor itself."""
        return self.actor if self.actor_average is None else self.actor_average

    def deterministic_action(self, obs: Tensor) -> Tensor:
        """The deterministic policy (P, B, act_dim) of the :attr:`deployed_actor` for obs
        (P, B, obs_dim)."""
        return self.head.deterministic(self.deployed_actor(obs))

    def noise(self, shape_per_agent: tuple[int, ...]) -> Tensor:
        """Standard normal noise (P, *shape) drawn from each agent's own generator."""
        return torch.stack(
            [torch.randn(shape_per_agent, generator=g, device=g.device) for g in self.generators]
        )

    @torch.no_grad()
    def act(
        self, obs: Tensor, num_draws: int = 1, deterministic: bool = False, first_noise: Tensor | None = None
    ) -> Tensor:
        """Actions (P, K, act_dim) for one observation per agent (P, obs_dim): K policy draws
        (or the deterministic action, repeated, when ``deterministic``). ``first_noise`` (P,
        ``head.noise_width``), if given, replaces the standard normal noise of the first draw
        (colored exploration: for a mixture, its pick of the component too)."""
        if deterministic:
            return self.deterministic_action(obs[:, None, :]).expand(-1, num_draws, -1)
        noise = self.noise((num_draws, self.head.noise_width))
        if first_noise is not None:
            noise[:, 0] = first_noise.to(noise.device)
        return self.head.sample(self.actor(obs[:, None, :]), noise)[0]

    # ----- critics ------------------------------------------------------------------------
    def _twin_q(self, net: StackedMLP, obs: Tensor, action: Tensor, detach_params: bool = False) -> Tensor:
        """Both critics' values (P, 2, B) for obs (P, B, o) and actions (P, B, a)."""
        x = torch.cat([obs, action], dim=-1).repeat_interleave(2, dim=0)
        return net(x, detach_params=detach_params).view(self.num_agents, 2, -1)

    def q_value(self, obs: Tensor, action: Tensor, detach_params: bool = False) -> Tensor:
        """The value the actor maximises (P, B): the smaller twin."""
        return self._twin_q(self.critic, obs, action, detach_params).min(dim=1).values

    @torch.no_grad()
    def candidate_values(self, obs: Tensor, candidates: Tensor) -> Tensor:
        """:meth:`q_value` (P, K) of K candidate actions (P, K, act_dim) in one observation per
        agent (P, obs_dim): what the ``critic`` selector ranks the policy's draws by."""
        return self.q_value(obs[:, None, :].expand(-1, candidates.shape[1], -1), candidates)

    @property
    def alpha(self) -> Tensor:
        """Entropy coefficient per agent (P, 1, 1)."""
        return self.log_alpha.exp().detach()

    # ----- the update ---------------------------------------------------------------------
    def update(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """One gradient step for every agent on its own batch; returns per-agent losses (P,).

        ``batch`` holds obs (P, B, o), action (P, B, a), reward (P, B), next_obs (P, B, o),
        done (P, B): 1 where the TD target must not bootstrap, and optionally discount (P, B):
        the factor on the bootstrapped value (n-step returns; default gamma).
        """
        obs = batch["obs"]
        # Both noises first, in this order: each agent's stream is the same however the steps run.
        actor_noise = self.noise(self.head.loss_noise_shape(obs.shape[1]))
        next_noise = self.noise((obs.shape[1], self.head.noise_width))
        states = [adam_state(o) for o in (self.critic_optim, self.actor_optim, self.alpha_optim)]
        args = (batch["action"], batch["reward"], batch["next_obs"], batch["done"])
        discount = batch.get("discount", self.config.gamma)
        if self._compiled_update is None:
            return self._update(obs, *args, discount, actor_noise, next_noise, states)
        # Dynamo traces torch.autograd.grad only where told to, and a worker that trains many
        # shapes (a study's variants) compiles more graphs of this one function than its default 8.
        with torch._dynamo.config.patch(trace_autograd_ops=True, recompile_limit=64):
            return self._compiled_update(obs, *args, discount, actor_noise, next_noise, states)

    def _update(
        self,
        obs: Tensor,
        action: Tensor,
        reward: Tensor,
        next_obs: Tensor,
        done: Tensor,
        discount: Tensor | float,
        actor_noise: Tensor,
        next_noise: Tensor,
        states: list[AdamState],
    ) -> dict[str, Tensor]:
        """:meth:`update` on tensors alone (what ``compiled`` compiles); ``states``: the critic's,
        the actor's and the entropy coefficient's Adam state (:func:`adam_state`)."""
        alpha = self.alpha  # this step uses the coefficient from before its own update, as SB3 does
        target = self.td_targets(next_obs, reward, done, discount, next_noise, alpha)
        critic_loss = self.critic_step(obs, action, target, states[0])
        actor_loss, entropy_sample = self.actor_step(obs, actor_noise, alpha, states[1])
        # The entropy coefficient's gradient depends only on the draw's log-probability, which the
        # critic step does not change: stepping it last is SB3's update in another order.
        alpha_loss = self.entropy_step(entropy_sample, states[2])
        self.target_step()
        return {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss}

    def entropy_step(self, entropy_sample: Tensor, state: AdamState) -> Tensor:
        """Adam step on log alpha towards the target entropy (with ``auto_alpha``), from the
        actor's draws' log-probability estimate (P, B, 1) before its step; its loss (P,)."""
        if not self.config.auto_alpha:
            return torch.zeros(self.num_agents)
        per_agent = -(self.log_alpha * (entropy_sample + self.config.target_entropy)).mean(dim=(1, 2))
        descend(state, per_agent.sum())
        return per_agent.detach()

    def td_targets(
        self,
        next_obs: Tensor,
        reward: Tensor,
        done: Tensor,
        discount: Tensor | float,
        noise: Tensor,
        alpha: Tensor,
    ) -> Tensor:
        """Eq 2.4's targets (P, B) from the target critics at the policy's next actions, drawn
        with standard normal ``noise`` (P, B, ``head.noise_width``); ``discount``: gamma, or the
        per-transition factors (P, B) of n-step returns."""
        with torch.no_grad():
            next_action, next_log_prob = self.head.sample(self.actor(next_obs), noise)
            next_q = self._twin_q(self.critic_target, next_obs, next_action).min(dim=1).values
            return td_target(reward, done, next_q, next_log_prob[..., 0], alpha[:, :, 0], discount)

    def critic_step(self, obs: Tensor, action: Tensor, target: Tensor, state: AdamState) -> Tensor:
        """Adam step on both critics towards ``target`` (P, B); their loss (P,)."""
        loss = twin_critic_loss(self._twin_q(self.critic, obs, action), target)
        descend(state, loss.sum())
        return loss.detach()

    def actor_step(
        self, obs: Tensor, noise: Tensor, alpha: Tensor, state: AdamState
    ) -> tuple[Tensor, Tensor]:
        """Adam step on the actor against the updated critics (their weights held), with its
        draws from ``noise`` (P, ``head.loss_noise_shape``); its loss (P,) and the draws'
        log-probability estimate for the entropy step (P, B, 1; ``Draw.entropy_sample``)."""
        draw = self.head.draw(self.actor(obs), noise)
        p, b, k, a = draw.action.shape
        states = obs[:, :, None].expand(-1, -1, k, -1).reshape(p, b * k, -1) if k > 1 else obs
        q = self.q_value(states, draw.action.reshape(p, b * k, a), detach_params=True).view(p, b, k)
        loss = self.head.loss(draw, q, alpha)
        descend(state, loss.sum())
        return loss.detach(), draw.entropy_sample().detach()

    @torch.no_grad()
    def target_step(self) -> None:
        """Polyak averaging of the target critics (rate ``tau``) and of the deployed actor's
        weight average (rate ``policy_average``)."""
        for target_p, p in zip(self.critic_target.parameters(), self.critic.parameters()):
            target_p.lerp_(p, self.config.tau)
        if self.actor_average is not None:
            for average_p, p in zip(self.actor_average.parameters(), self.actor.parameters()):
                average_p.lerp_(p, self.config.policy_average)


@dataclass
class AdamState:
    """One optimiser's parameters, Adam settings and state, per parameter: the step counts
    (float32 scalars), the first and the second moment estimates (torch.optim.Adam's ``step``,
    ``exp_avg``, ``exp_avg_sq``). Taken out of the optimiser before a compiled update, so that
    the graph does not depend on which optimiser object holds them."""

    params: list[Tensor]
    steps: list[Tensor]
    exp_avgs: list[Tensor]
    exp_avg_sqs: list[Tensor]
    settings: dict[str, float]


def adam_state(optim: torch.optim.Adam) -> AdamState:
    """``optim``'s parameters and state, created as torch.optim.Adam creates it where a parameter
    has none yet (before the first step, or after loading a checkpoint saved before it)."""
    group = optim.param_groups[0]
    params = group["params"]
    for p in params:
        state = optim.state[p]
        if not state:
            state["step"] = torch.tensor(0.0)
            state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    states = [optim.state[p] for p in params]
    beta1, beta2 = group["betas"]
    settings = {"lr": group["lr"], "beta1": beta1, "beta2": beta2, "eps": group["eps"]}
    settings["weight_decay"] = group["weight_decay"]
    return AdamState(params, *([s[k] for s in states] for k in ("step", "exp_avg", "exp_avg_sq")), settings)


def descend(state: AdamState, loss: Tensor) -> None:
    """One Adam step of ``state``'s parameters down the gradient of ``loss``: torch's own Adam
    (``torch.optim.adam.adam``, in the single-tensor form torch.optim.Adam takes on the CPU), so
    that eager updates are torch.optim.Adam's to the bit."""
    adam_step(state, list(torch.autograd.grad(loss, state.params)))


@torch.no_grad()
def adam_step(state: AdamState, grads: list[Tensor]) -> None:
    """torch's Adam step on ``state``'s parameters for their gradients ``grads``."""
    adam(
        state.params,
        grads,
        state.exp_avgs,
        state.exp_avg_sqs,
        [],
        state.steps,
        foreach=False,
        amsgrad=False,
        maximize=False,
        **state.settings,
    )
