"""The population update against a plain reference: one agent at a time, written out with torch's
own layers and distributions, from the same weights, batch and noise. The losses and the updated
weights must agree to float tolerance, for the Gaussian actor and the strong recipe's mixture."""

import copy
import math

import pytest
import torch
from torch import distributions as D
from torch.nn import functional as F

from conseq.learn.sac import PopulationSAC, SACConfig

P, B, OBS = 3, 32, 7
GAUSSIAN = SACConfig(hidden=(16, 16), auto_alpha=True, target_entropy=-6.0, critic_layer_norm=True, tau=0.05)
MIXTURE = SACConfig(
    hidden=(16, 16),
    auto_alpha=True,
    target_entropy=-6.0,
    critic_layer_norm=True,
    actor_components=4,
    mixture_floor=0.5,
    mixture_weight_penalty=0.1,
    mixture_weight_bound=0.2,
    policy_average=0.01,
)


def _mlp(x, weights, biases, layer_norm=False):
    for i, (w, b) in enumerate(zip(weights, biases)):
        x = x @ w + b
        if i < len(weights) - 1:
            x = F.relu(F.layer_norm(x, x.shape[-1:]) if layer_norm else x)
    return x


def _squash_log_det(action):
    return torch.log(1 - action.pow(2) + 1e-6).sum(-1)


class Agent:
    """One agent's parameters as plain tensors (leaves), taken from the population's weights."""

    def __init__(self, sac, a):
        def take(net, rows):
            return [w.detach()[rows].clone().requires_grad_() for w in net.weights], [
                b.detach()[rows].clone().requires_grad_() for b in net.biases
            ]

        self.actor = take(sac.actor, a)
        self.critics = [take(sac.critic, 2 * a + k) for k in range(2)]
        targets = sac.critic_target
        self.targets = [[[w.detach()[2 * a + k].clone() for w in targets.weights]] for k in range(2)]
        for k in range(2):
            self.targets[k].append([b.detach()[2 * a + k].clone() for b in sac.critic_target.biases])
        self.log_alpha = sac.log_alpha[a].detach().clone().reshape(()).requires_grad_()


def _q(params, obs, action):
    return _mlp(torch.cat([obs, action], -1), *params, layer_norm=True)[..., 0]


def _policy(config, out, noise, differentiable_pick):
    """Actions and log-probabilities of the policy's draws (reference formulas)."""
    a = 3
    if config.actor_components == 1:
        mean, log_std = out[..., :a], out[..., a:].clamp(-20, 2)
        normal = D.Independent(D.Normal(mean, log_std.exp()), 1)
        u = mean + log_std.exp() * noise
        action = torch.tanh(u)
        return action, normal.log_prob(u) - _squash_log_det(action)
    m = config.actor_components
    means = out[..., : m * a].unflatten(-1, (m, a))
    log_stds = out[..., m * a : 2 * m * a].unflatten(-1, (m, a)).clamp(-20, 2)
    logits = out[..., 2 * m * a :]
    weights = torch.softmax(logits, -1)
    pick = (weights.cumsum(-1) < torch.special.ndtr(noise[..., -1:])).sum(-1).clamp(max=m - 1)
    rows = torch.arange(len(pick))
    u = means[rows, pick] + log_stds[rows, pick].exp() * noise[..., :-1]
    mix = D.MixtureSameFamily(D.Categorical(logits=logits), D.Independent(D.Normal(means, log_stds.exp()), 1))
    action = torch.tanh(u)
    return action, mix.log_prob(u) - _squash_log_det(action)


def _reference_update(config, agent, batch, actor_noise, next_noise):
    """One agent's SAC update, SB3's order, plain; returns the three losses and the optimisers."""
    alpha = agent.log_alpha.exp().detach()
    obs, act = batch["obs"], batch["action"]
    with torch.no_grad():
        out = _mlp(batch["next_obs"], *agent.actor)
        next_action, next_log_prob = _policy(config, out, next_noise, False)
        next_q = torch.min(*[_q(t, batch["next_obs"], next_action) for t in agent.targets])
        target = batch["reward"] + config.gamma * (1 - batch["done"]) * (next_q - alpha * next_log_prob)
    critic_loss = 0.5 * sum(F.mse_loss(_q(c, obs, act), target) for c in agent.critics)
    critic_params = [p for c in agent.critics for group in c for p in group]
    critic_opt = torch.optim.Adam(critic_params, lr=config.lr)
    critic_opt.zero_grad()
    critic_loss.backward()
    critic_opt.step()

    out = _mlp(obs, *agent.actor)
    frozen = [[[p.detach() for p in group] for group in c] for c in agent.critics]
    if config.actor_components == 1:
        action, log_prob = _policy(config, out, actor_noise, True)
        q = torch.min(*[_q(c, obs, action) for c in frozen])
        actor_loss = (alpha * log_prob - q).mean()
        entropy_sample = log_prob
    else:
        m, a = config.actor_components, 3
        means = out[..., : m * a].unflatten(-1, (m, a))
        log_stds = out[..., m * a : 2 * m * a].unflatten(-1, (m, a)).clamp(-20, 2)
        logits = out[..., 2 * m * a :]
        log_weights = torch.log_softmax(logits, -1)
        u = means + log_stds.exp() * actor_noise[:, None, :]  # one step per state, every component
        action = torch.tanh(u)
        mix = D.MixtureSameFamily(
            D.Categorical(logits=logits), D.Independent(D.Normal(means, log_stds.exp()), 1)
        )
        log_prob = mix.log_prob(u.transpose(0, 1)).transpose(0, 1) - _squash_log_det(action)
        own = D.Independent(D.Normal(means, log_stds.exp()), 1).log_prob(u) - _squash_log_det(action)
        states = obs[:, None, :].expand(-1, m, -1)
        q = torch.min(*[_q(c, states, action) for c in frozen])
        w = log_weights.exp()
        actor_loss = (w * (alpha * log_prob - q)).sum(-1).mean()
        actor_loss = actor_loss + 1e-3 * (means.pow(2).mean() + log_stds.pow(2).mean())
        below = (math.log(config.mixture_weight_bound) - log_weights).clamp(min=0)
        actor_loss = actor_loss + config.mixture_weight_penalty * below.pow(2).mean()
        actor_loss = actor_loss + config.mixture_floor * (alpha * own - q).sum(-1).mean()
        entropy_sample = (w * log_prob).sum(-1)
    actor_params = [p for group in agent.actor for p in group]
    actor_opt = torch.optim.Adam(actor_params, lr=config.lr)
    actor_opt.zero_grad()
    actor_loss.backward()
    actor_opt.step()

    alpha_loss = -(agent.log_alpha * (entropy_sample.detach() + config.target_entropy)).mean()
    alpha_opt = torch.optim.Adam([agent.log_alpha], lr=config.lr)
    alpha_opt.zero_grad()
    alpha_loss.backward()
    alpha_opt.step()
    return critic_loss.detach(), actor_loss.detach(), alpha_loss.detach()


@pytest.mark.parametrize("config", [GAUSSIAN, MIXTURE], ids=["gaussian", "mixture"])
def test_the_update_equals_a_plain_per_agent_reference(config):
    sac = PopulationSAC(OBS, 3, list(range(P)), config)
    agents = [Agent(sac, a) for a in range(P)]
    gen = torch.Generator().manual_seed(0)
    batch = {
        "obs": torch.randn(P, B, OBS, generator=gen),
        "action": torch.rand(P, B, 3, generator=gen) * 2 - 1,
        "reward": torch.randn(P, B, generator=gen),
        "next_obs": torch.randn(P, B, OBS, generator=gen),
        "done": (torch.rand(P, B, generator=gen) < 0.2).float(),
    }
    drawn = []
    noise = sac.noise
    sac.noise = lambda shape: drawn.append(noise(shape)) or drawn[-1]  # record the update's noise
    before_average = copy.deepcopy(sac.actor_average) if sac.actor_average is not None else None
    losses = sac.update(batch)
    actor_noise, next_noise = drawn
    for a, agent in enumerate(agents):
        mine = {k: v[a] for k, v in batch.items()}
        expected = _reference_update(config, agent, mine, actor_noise[a].reshape(B, 3), next_noise[a])
        got = (losses["critic_loss"][a], losses["actor_loss"][a], losses["alpha_loss"][a])
        for name, e, g in zip(("critic", "actor", "alpha"), expected, got):
            torch.testing.assert_close(g, e, rtol=1e-5, atol=1e-5, msg=f"agent {a} {name} loss")
        for w_ref, w in zip(agent.actor[0] + agent.actor[1], [*sac.actor.weights, *sac.actor.biases]):
            torch.testing.assert_close(w[a], w_ref.detach(), rtol=1e-5, atol=1e-6)
        for k in range(2):
            critic = agent.critics[k][0] + agent.critics[k][1]
            for w_ref, w in zip(critic, [*sac.critic.weights, *sac.critic.biases]):
                torch.testing.assert_close(w[2 * a + k], w_ref.detach(), rtol=1e-5, atol=1e-6)
            target = agent.targets[k][0] + agent.targets[k][1]
            for w_old, w_ref, w in zip(
                target, critic, [*sac.critic_target.weights, *sac.critic_target.biases]
            ):
                torch.testing.assert_close(w[2 * a + k], w_old + config.tau * (w_ref.detach() - w_old))
        torch.testing.assert_close(sac.log_alpha[a].reshape(()), agent.log_alpha.detach())
    if before_average is not None:
        for w_old, w_new, w in zip(
            before_average.parameters(), sac.actor.parameters(), sac.actor_average.parameters()
        ):
            torch.testing.assert_close(w, w_old + config.policy_average * (w_new - w_old))
