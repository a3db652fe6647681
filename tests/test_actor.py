"""The actor heads (conseq.learn.actor) against torch's own distributions: their samples,
log-probabilities and deterministic actions, and one head serving training and deployment."""

import numpy as np
import pytest
import torch
from torch import distributions as D

from conseq.learn.actor import LOG_STD_BOUNDS, TANH_EPS, GaussianHead, MixtureHead, make_head
from conseq.learn.sac import PopulationSAC, SACConfig

#: atol for log-densities: ours add TANH_EPS inside log(1 - tanh^2), torch's TanhTransform does not.
LOG_PROB_ATOL = 1e-3


def _gaussian_out(gen, n=64):
    mean = torch.randn(n, 3, generator=gen) * 0.5
    log_std = torch.rand(n, 3, generator=gen) - 1.5
    return torch.cat([mean, log_std], dim=-1), mean, log_std


def _mixture_out(gen, n=64, m=4):
    means = torch.randn(n, m, 3, generator=gen) * 0.5
    log_stds = torch.rand(n, m, 3, generator=gen) - 1.5
    logits = torch.randn(n, m, generator=gen)
    return torch.cat([means.flatten(1), log_stds.flatten(1), logits], dim=-1), means, log_stds, logits


def _squashed(base):
    return D.TransformedDistribution(base, [D.TanhTransform()])


def test_gaussian_head_is_the_tanh_of_a_diagonal_normal():
    gen = torch.Generator().manual_seed(0)
    out, mean, log_std = _gaussian_out(gen)
    head = GaussianHead(3)
    noise = torch.randn(64, 3, generator=gen)
    action, log_prob = head.sample(out, noise)
    u = mean + log_std.exp() * noise
    torch.testing.assert_close(action, torch.tanh(u))
    expected = _squashed(D.Independent(D.Normal(mean, log_std.exp()), 1)).log_prob(
        action.clamp(-0.999, 0.999)
    )
    torch.testing.assert_close(log_prob[..., 0], expected, atol=LOG_PROB_ATOL, rtol=0)
    torch.testing.assert_close(head.deterministic(out), torch.tanh(mean))
    # the draws follow the distribution: sample moments of many draws of one state
    many = head.sample(out[:1].expand(20000, -1), torch.randn(20000, 3, generator=gen))[0]
    reference = _squashed(D.Normal(mean[0], log_std[0].exp())).sample((20000,))
    torch.testing.assert_close(many.mean(0), reference.mean(0), atol=0.02, rtol=0)
    torch.testing.assert_close(many.std(0), reference.std(0), atol=0.02, rtol=0)


def test_gaussian_head_clamps_the_log_std():
    out = torch.cat([torch.zeros(1, 3), torch.full((1, 3), 50.0)], dim=-1)
    assert GaussianHead(3).split(out)[1].max().item() == pytest.approx(LOG_STD_BOUNDS[1])


def test_mixture_head_is_the_tanh_of_a_gaussian_mixture():
    gen = torch.Generator().manual_seed(1)
    out, means, log_stds, logits = _mixture_out(gen)
    head = MixtureHead(3, 4)
    base = D.MixtureSameFamily(
        D.Categorical(logits=logits), D.Independent(D.Normal(means, log_stds.exp()), 1)
    )
    noise = torch.randn(64, 4, generator=gen)
    action, log_prob = head.sample(out, noise)
    u = torch.atanh(action.clamp(-1 + 1e-7, 1 - 1e-7))
    expected = base.log_prob(u) - torch.log(1 - action.pow(2) + TANH_EPS).sum(-1)
    torch.testing.assert_close(log_prob[..., 0], expected, atol=1e-4, rtol=1e-4)
    heaviest = logits.argmax(dim=-1)
    torch.testing.assert_close(head.deterministic(out), torch.tanh(means[torch.arange(64), heaviest]))
    # the component picks follow the weights, and each draw is its component's Gaussian step
    state = out[:1].expand(40000, -1)
    draws = head.sample(state, torch.randn(40000, 4, generator=gen))[0]
    mix0 = D.MixtureSameFamily(
        D.Categorical(logits=logits[0]), D.Independent(D.Normal(means[0], log_stds[0].exp()), 1)
    )
    expected_draws = torch.tanh(mix0.sample((40000,)))
    torch.testing.assert_close(draws.mean(0), expected_draws.mean(0), atol=0.02, rtol=0)
    torch.testing.assert_close(draws.std(0), expected_draws.std(0), atol=0.02, rtol=0)


def test_mixture_draw_takes_one_reparameterised_draw_per_component():
    gen = torch.Generator().manual_seed(2)
    out, means, log_stds, logits = _mixture_out(gen, n=8)
    head = MixtureHead(3, 4)
    noise = torch.randn(8, 1, 3, generator=gen)
    draw = head.draw(out[None], noise[None])  # one agent (P = 1)
    means, log_stds, logits = means[None], log_stds[None], logits[None]
    torch.testing.assert_close(draw.action, torch.tanh(means + log_stds.exp() * noise))
    torch.testing.assert_close(draw.weight, torch.softmax(logits, dim=-1))
    own = D.Independent(D.Normal(means, log_stds.exp()), 1).log_prob(means + log_stds.exp() * noise)
    torch.testing.assert_close(
        draw.own_log_prob, own - torch.log(1 - draw.action.pow(2) + TANH_EPS).sum(-1), atol=1e-5, rtol=1e-5
    )


@pytest.mark.parametrize("components", [1, 3])
def test_training_and_deployment_use_the_same_head(tmp_path, components):
    """The learner and TrainedPolicy build the same head kind, and policy.pt's deterministic
    action is the learner's."""
    from conseq.deploy.policy import TrainedPolicy
    from conseq.run.config import load_config
    from conseq.run.train import Trainer

    cfg = load_config(
        assignments=[
            "episodes=2",
            "sac.hidden=[16]",
            "sac.warmup_steps=10",
            f"sac.actor_components={components}",
            "eval_episodes=0",
        ]
    )
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.start()
    trainer.run_until_done()
    policy = TrainedPolicy(tmp_path / "run")
    assert type(policy.head) is type(trainer.sac.head) is type(make_head(3, components))
    obs = trainer.env.observation()
    trainer.sac.actor.load_state_dict(trainer.final_actor)
    expected = trainer.sac.deterministic_action(torch.from_numpy(obs)[:, None])[0].detach().numpy()
    np.testing.assert_allclose(policy.act(obs), expected, atol=1e-6)
    assert isinstance(
        PopulationSAC(5, 3, [0], SACConfig(actor_components=components)).head, type(policy.head)
    )
