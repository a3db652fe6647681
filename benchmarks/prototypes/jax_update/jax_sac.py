"""Prototype: conseq's PopulationSAC update (src/conseq/sac.py) in JAX, for timing against torch.

One agent's update is written plainly and ``jax.vmap``-ed over the population's leading agent
axis, so every array below carries a leading P once vmapped. The layout of every weight is
torch's, so that a PopulationSAC's state converts without reshaping more than the critics'
interleaving (torch group 2a+k -> [a, k]):

    actor          [(W (P, in, out), b (P, 1, out)), ...]
    critic/target  [(W (P, 2, in, out), b (P, 2, 1, out)), ...]   (twin axis second)
    log_alpha      (P, 1, 1)

Order of operations as PopulationSAC.update: alpha from before the step; TD targets from the
target critics at the policy's next actions; critic Adam step; actor Adam step against the
updated critics (their weights held); log-alpha Adam step on the actor draw's log-probability;
Polyak averaging of the targets (tau) and of the deployed actor's weights (policy_average).

Noise is an argument (standard normals, the shapes the torch heads take), so a test can feed
both frameworks the same numbers; :func:`make_keyed_update` draws it inside the jit from one
PRNG key per agent instead (what a product learner would do).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import optax

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
TANH_EPS = 1e-6
LN_EPS = 1e-5
PARAMETER_PENALTY = 1e-3
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


@dataclass(frozen=True)
class Config:
    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (128, 128)
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.01
    auto_alpha: bool = True
    target_entropy: float = -6.0
    critic_layer_norm: bool = True
    policy_average: float = 0.0
    components: int = 1
    floor: float = 0.0
    weight_penalty: float = 0.0
    weight_bound: float = 1.0

    @property
    def actor_out(self) -> int:
        a, m = self.act_dim, self.components
        return 2 * a if m == 1 else m * (2 * a + 1)

    @property
    def noise_width(self) -> int:
        return self.act_dim if self.components == 1 else self.act_dim + 1

    def actor_noise_shape(self, batch: int) -> tuple[int, ...]:
        """Per agent, as torch's head.loss_noise_shape."""
        return (batch, self.act_dim) if self.components == 1 else (batch, 1, self.act_dim)


# ----- networks (one agent) ---------------------------------------------------------------------
def layer_norm(x):
    """torch.nn.functional.layer_norm over the last axis, no affine, biased variance."""
    mean = x.mean(-1, keepdims=True)
    var = jnp.square(x - mean).mean(-1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + LN_EPS)


def mlp(layers, x, norm: bool = False):
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = x @ w + b
        if i < last:
            if norm:
                x = layer_norm(x)
            x = jax.nn.relu(x)
    return x


def twin_q(layers, x, norm):
    """Both critics' values (2, N) for inputs x (N, in); layers carry the twin axis first."""
    return jax.vmap(lambda ls: mlp(ls, x, norm)[..., 0])(layers)


def tanh_log_det(action):
    return jnp.log(1 - jnp.square(action) + TANH_EPS).sum(-1)


def gaussian_log_prob(log_stds, z):
    return (-0.5 * jnp.square(z) - log_stds - HALF_LOG_2PI).sum(-1)


# ----- heads --------------------------------------------------------------------------------
def gaussian_split(cfg, out):
    a = cfg.act_dim
    return out[..., :a], jnp.clip(out[..., a:], LOG_STD_MIN, LOG_STD_MAX)


def mixture_split(cfg, out):
    m, a = cfg.components, cfg.act_dim
    lead = out.shape[:-1]
    means = out[..., : m * a].reshape(*lead, m, a)
    log_stds = jnp.clip(out[..., m * a : 2 * m * a].reshape(*lead, m, a), LOG_STD_MIN, LOG_STD_MAX)
    log_weights = jax.nn.log_softmax(out[..., 2 * m * a :], axis=-1)
    return means, log_stds, log_weights


def mixture_log_prob(means, log_stds, log_weights, u):
    z = (u[..., None, :] - means) / jnp.exp(log_stds)
    return jax.nn.logsumexp(log_weights + gaussian_log_prob(log_stds, z), axis=-1)


def head_sample(cfg, out, noise):
    """Actions (B, A) and log-probabilities (B,) (torch's head.sample, last axis squeezed)."""
    if cfg.components == 1:
        mean, log_std = gaussian_split(cfg, out)
        action = jnp.tanh(mean + jnp.exp(log_std) * noise)
        return action, gaussian_log_prob(log_std, noise) - tanh_log_det(action)
    means, log_stds, log_weights = mixture_split(cfg, out)
    uniform = jax.scipy.special.ndtr(noise[..., -1:])
    cumulative = jnp.cumsum(jnp.exp(log_weights), axis=-1)
    index = jnp.minimum((cumulative < uniform).sum(-1), cfg.components - 1)  # (B,)
    pick = jax.vmap(lambda v, i: v[i])
    u = pick(means, index) + jnp.exp(pick(log_stds, index)) * noise[..., :-1]
    action = jnp.tanh(u)
    return action, mixture_log_prob(means, log_stds, log_weights, u) - tanh_log_det(action)


def head_draw(cfg, out, noise):
    """The actor loss's draws: action (B, K, A), log_prob (B, K), weight (B, K) or None,
    own_log_prob (B, K) or None, penalty () or None."""
    if cfg.components == 1:
        action, log_prob = head_sample(cfg, out, noise)
        return action[:, None, :], log_prob[:, None], None, None, None
    means, log_stds, log_weights = mixture_split(cfg, out)
    u = means + jnp.exp(log_stds) * noise  # noise (B, 1, A)
    action = jnp.tanh(u)
    log_det = tanh_log_det(action)
    log_prob = mixture_log_prob(means[:, None], log_stds[:, None], log_weights[:, None], u)
    own_log_prob = gaussian_log_prob(log_stds, noise) - log_det
    penalty = PARAMETER_PENALTY * (jnp.square(means).mean() + jnp.square(log_stds).mean())
    if cfg.weight_penalty:
        below = jnp.maximum(math.log(cfg.weight_bound) - log_weights, 0.0)
        penalty = penalty + cfg.weight_penalty * jnp.square(below).mean()
    return action, log_prob - log_det, jnp.exp(log_weights), own_log_prob, penalty


def head_loss(cfg, draw, q, alpha):
    _, log_prob, weight, own_log_prob, penalty = draw
    if cfg.components == 1:
        return (alpha * log_prob[:, 0] - q[:, 0]).mean()
    loss = (weight * (alpha * log_prob - q)).sum(-1).mean() + penalty
    if cfg.floor:
        loss = loss + cfg.floor * (alpha * own_log_prob - q).sum(-1).mean()
    return loss


def entropy_sample(draw):
    _, log_prob, weight, _, _ = draw
    return log_prob if weight is None else (weight * log_prob).sum(-1, keepdims=True)


# ----- the update (one agent) ---------------------------------------------------------------
def optimiser(cfg):
    return optax.adam(cfg.lr, b1=0.9, b2=0.999, eps=1e-8)


def agent_update(cfg, state, batch, actor_noise, next_noise):
    """One agent's update; ``state`` is a dict of pytrees without the agent axis."""
    opt = optimiser(cfg)
    norm = cfg.critic_layer_norm
    obs = batch["obs"]
    log_alpha = state["log_alpha"]
    alpha = jnp.exp(log_alpha)[0, 0]

    # TD targets
    next_obs = batch["next_obs"]
    next_action, next_log_prob = head_sample(cfg, mlp(state["actor"], next_obs), next_noise)
    next_q = twin_q(state["critic_target"], jnp.concatenate([next_obs, next_action], -1), norm).min(0)
    target = batch["reward"] + batch["discount"] * (1.0 - batch["done"]) * (next_q - alpha * next_log_prob)
    target = jax.lax.stop_gradient(target)

    # critic step
    sa = jnp.concatenate([obs, batch["action"]], -1)

    def critic_loss_fn(critic):
        q = twin_q(critic, sa, norm)
        return 0.5 * jnp.square(q - target[None]).mean(1).sum()

    critic_loss, g = jax.value_and_grad(critic_loss_fn)(state["critic"])
    upd, critic_opt = opt.update(g, state["critic_opt"], state["critic"])
    critic = optax.apply_updates(state["critic"], upd)

    # actor step against the updated critics
    def actor_loss_fn(actor):
        draw = head_draw(cfg, mlp(actor, obs), actor_noise)
        action = draw[0]
        b, k, a = action.shape
        states = jnp.broadcast_to(obs[:, None], (b, k, obs.shape[-1])).reshape(b * k, -1)
        x = jnp.concatenate([states, action.reshape(b * k, a)], -1)
        q = twin_q(jax.lax.stop_gradient(critic), x, norm).min(0).reshape(b, k)
        return head_loss(cfg, draw, q, alpha), entropy_sample(draw)

    (actor_loss, ent), g = jax.value_and_grad(actor_loss_fn, has_aux=True)(state["actor"])
    upd, actor_opt = opt.update(g, state["actor_opt"], state["actor"])
    actor = optax.apply_updates(state["actor"], upd)

    # entropy coefficient step on the draw from before the actor's step
    ent = jax.lax.stop_gradient(ent)
    if cfg.auto_alpha:
        alpha_loss_fn = lambda la: -(la * (ent + cfg.target_entropy)).mean()  # noqa: E731
        alpha_loss, g = jax.value_and_grad(alpha_loss_fn)(log_alpha)
        upd, alpha_opt = opt.update(g, state["alpha_opt"], log_alpha)
        log_alpha = optax.apply_updates(log_alpha, upd)
    else:
        alpha_loss, alpha_opt = jnp.zeros(()), state["alpha_opt"]

    # Polyak averaging, torch.lerp's formula (self + w * (end - self))
    lerp = lambda rate: lambda t, p: t + rate * (p - t)  # noqa: E731
    new = dict(
        state,
        actor=actor,
        critic=critic,
        critic_target=jax.tree.map(lerp(cfg.tau), state["critic_target"], critic),
        log_alpha=log_alpha,
        actor_opt=actor_opt,
        critic_opt=critic_opt,
        alpha_opt=alpha_opt,
    )
    if cfg.policy_average > 0:
        new["actor_average"] = jax.tree.map(lerp(cfg.policy_average), state["actor_average"], actor)
    losses = {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss}
    return new, losses


def population_update(cfg, state, batch, actor_noise, next_noise):
    """All agents: state, batch and noise carry a leading agent axis P."""
    return jax.vmap(partial(agent_update, cfg))(state, batch, actor_noise, next_noise)


def make_update(cfg, donate: bool = True):
    """jit(state, batch, actor_noise, next_noise) -> (state, losses), one update."""
    return jax.jit(partial(population_update, cfg), donate_argnums=(0,) if donate else ())


def make_multi_update(cfg, donate: bool = True):
    """jit of U updates in one call via lax.scan: batch and noises carry a leading U axis."""

    def run(state, batches, actor_noises, next_noises):
        def body(s, xs):
            return population_update(cfg, s, *xs)

        return jax.lax.scan(body, state, (batches, actor_noises, next_noises))

    return jax.jit(run, donate_argnums=(0,) if donate else ())


def make_keyed_update(cfg, batch_size: int, updates: int = 1, donate: bool = True):
    """As :func:`make_multi_update`, but the noise comes from ``state['key']`` (P, key): one
    PRNG stream per agent, split inside the jit (actor noise first, then the next-state noise)."""

    def agent_noise(key):
        key, k1, k2 = jax.random.split(key, 3)
        return (
            key,
            jax.random.normal(k1, cfg.actor_noise_shape(batch_size)),
            jax.random.normal(k2, (batch_size, cfg.noise_width)),
        )

    def run(state, batches):
        def body(s, batch):
            key, actor_noise, next_noise = jax.vmap(agent_noise)(s["key"])
            s, losses = population_update(cfg, dict(s, key=None), batch, actor_noise, next_noise)
            return dict(s, key=key), losses

        return jax.lax.scan(body, state, batches, length=updates)

    return jax.jit(run, donate_argnums=(0,) if donate else ())


# ----- initial state ------------------------------------------------------------------------
def init_state(cfg, num_agents: int, seed: int = 0):
    """A fresh state (torch.nn.Linear-style uniform init; not torch's numbers)."""
    p, key = num_agents, jax.random.PRNGKey(seed)

    def stack(sizes, lead):
        nonlocal key
        layers = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            key, kw, kb = jax.random.split(key, 3)
            bound = 1.0 / math.sqrt(fan_in)
            w = jax.random.uniform(kw, (*lead, fan_in, fan_out), minval=-bound, maxval=bound)
            b = jax.random.uniform(kb, (*lead, 1, fan_out), minval=-bound, maxval=bound)
            layers.append((w, b))
        return layers

    actor = stack((cfg.obs_dim, *cfg.hidden, cfg.actor_out), (p,))
    critic = stack((cfg.obs_dim + cfg.act_dim, *cfg.hidden, 1), (p, 2))
    return from_arrays(cfg, actor, critic, critic, jnp.full((p, 1, 1), math.log(0.2)), actor)


def from_arrays(cfg, actor, critic, critic_target, log_alpha, actor_average=None):
    """A state from stacked weights (fresh Adam states), agent axis first."""
    opt = optimiser(cfg)
    vinit = jax.vmap(opt.init)
    state = {
        "actor": actor,
        "critic": critic,
        "critic_target": critic_target,
        "log_alpha": log_alpha,
        "actor_opt": vinit(actor),
        "critic_opt": vinit(critic),
        "alpha_opt": vinit(log_alpha),
    }
    if cfg.policy_average > 0:
        state["actor_average"] = actor_average if actor_average is not None else actor
    # a copy of every leaf: no two leaves share a buffer (the update donates the state)
    # (an explicit dtype: no weak types, which the update's outputs lack and would recompile for)
    return jax.tree.map(lambda x: jnp.array(x, dtype=x.dtype, copy=True), state)


def from_torch(cfg, sac):
    """A state with a conseq PopulationSAC's weights (fresh Adam states, as a new torch one)."""
    import numpy as np

    p = sac.num_agents
    t = lambda x: jnp.asarray(x.detach().cpu().numpy())  # noqa: E731

    def actor_layers(net):
        return [(t(w), t(b)) for w, b in zip(net.weights, net.biases)]

    def critic_layers(net):  # group 2a + k -> [a, k]
        return [
            (t(w).reshape(p, 2, *w.shape[1:]), t(b).reshape(p, 2, *b.shape[1:]))
            for w, b in zip(net.weights, net.biases)
        ]

    avg = actor_layers(sac.actor_average) if sac.actor_average is not None else None
    del np
    return from_arrays(
        cfg,
        actor_layers(sac.actor),
        critic_layers(sac.critic),
        critic_layers(sac.critic_target),
        t(sac.log_alpha),
        avg,
    )


def config_from_torch(sac) -> Config:
    c = sac.config
    return Config(
        obs_dim=sac.obs_dim,
        act_dim=sac.act_dim,
        hidden=tuple(c.hidden),
        lr=c.lr,
        gamma=c.gamma,
        tau=c.tau,
        auto_alpha=c.auto_alpha,
        target_entropy=c.target_entropy,
        critic_layer_norm=c.critic_layer_norm,
        policy_average=c.policy_average,
        components=c.actor_components,
        floor=c.mixture_floor,
        weight_penalty=c.mixture_weight_penalty,
        weight_bound=c.mixture_weight_bound,
    )
