"""The mixture actor (sac.actor_components > 1): its density, sampling, deterministic action,
updates, and a deployed policy that uses it."""

import math

import numpy as np
import pytest
import torch

from conseq.learn import mixture
from conseq.learn import sac as sac_module
from conseq.learn.sac import PopulationSAC, SACConfig

BOUNDS = (-20.0, 2.0)


def _two_components():
    means = torch.tensor([[-1.0, 0.0], [2.0, 1.0]])  # (M=2, a=2)
    log_stds = torch.tensor([[-1.0, -0.5], [-1.0, 0.3]])
    log_weights = torch.log(torch.tensor([0.3, 0.7]))
    return means, log_stds, log_weights


def _random_batch(gen, agents, size):
    """A replay batch for ``agents`` agents of a 5-value observation and 3-value action."""
    return {
        "obs": torch.randn(agents, size, 5, generator=gen),
        "action": torch.rand(agents, size, 3, generator=gen) * 2 - 1,
        "reward": torch.randn(agents, size, generator=gen),
        "next_obs": torch.randn(agents, size, 5, generator=gen),
        "done": torch.zeros(agents, size),
    }


def test_log_prob_is_the_mixture_density():
    means, log_stds, log_weights = _two_components()
    u = torch.tensor([[0.3, -0.2], [2.1, 0.9], [-1.5, 0.4]])
    got = mixture.log_prob(means, log_stds, log_weights, u)
    for row, value in zip(u, got):
        density = 0.0
        for w, m, ls in zip(log_weights.exp(), means, log_stds):
            s = ls.exp()
            density += w * torch.prod(torch.exp(-0.5 * ((row - m) / s) ** 2) / (s * math.sqrt(2 * math.pi)))
        assert value.item() == pytest.approx(math.log(density), rel=1e-5)
    # one component of weight 1: the Gaussian's own log-density
    single = mixture.log_prob(means[:1], log_stds[:1], torch.zeros(1), u)
    gauss = torch.distributions.Normal(means[0], log_stds[0].exp()).log_prob(u).sum(-1)
    torch.testing.assert_close(single, gauss)


def test_samples_pick_components_by_weight_and_heaviest_mean_is_the_deterministic_action():
    means, log_stds, log_weights = _two_components()
    noise = torch.randn(200_000, 3, generator=torch.Generator().manual_seed(0))
    u = mixture.sample(means, log_stds, log_weights, noise)
    second = (u[:, 0] > 0.5).float().mean().item()  # the components are far apart along x
    assert second == pytest.approx(0.7, abs=0.01)
    near_second = u[u[:, 0] > 0.5]
    assert near_second.mean(0).tolist() == pytest.approx([2.0, 1.0], abs=0.02)
    assert near_second.std(0).tolist() == pytest.approx([math.exp(-1.0), math.exp(0.3)], rel=0.03)
    assert mixture.heaviest_mean(means, log_weights).tolist() == [2.0, 1.0]
    batched = mixture.heaviest_mean(means.expand(4, 2, 2), log_weights.flip(0).expand(4, 2))
    assert batched.tolist() == [[-1.0, 0.0]] * 4


def test_split_reads_means_log_stds_and_normalised_weights():
    out = torch.arange(14.0)[None]  # M=2, a=3: 6 means, 6 log-stds, 2 logits
    means, log_stds, log_weights = mixture.split(out, 3, 2, BOUNDS)
    assert means.tolist() == [[[0, 1, 2], [3, 4, 5]]]
    assert log_stds.tolist() == [[[2, 2, 2], [2, 2, 2]]]  # clamped to the upper bound
    assert log_weights.exp().sum().item() == pytest.approx(1.0)
    assert mixture.output_size(3, 1) == 6 and mixture.output_size(3, 2) == 14


def test_mixture_sac_updates_every_part_and_acts_with_its_heaviest_mean():
    config = SACConfig(hidden=(16,), actor_components=3, auto_alpha=True)
    sac = PopulationSAC(5, 3, [0, 1], config)
    assert sac.actor.weights[-1].shape[-1] == 3 * 7
    gen = torch.Generator().manual_seed(0)
    batch = _random_batch(gen, 2, 32)
    before = sac.actor.weights[-1].clone()
    losses = sac.update(batch)
    assert all(torch.isfinite(v).all() for v in losses.values())
    changed = (sac.actor.weights[-1] != before).any(dim=1)[0]  # per output column of agent 0
    assert changed.all()  # means, log-stds and logits all moved
    obs = torch.randn(2, 4, 5, generator=gen)
    means, _, log_weights = mixture.split(sac.actor(obs), 3, 3, BOUNDS)
    torch.testing.assert_close(
        sac.deterministic_action(obs), torch.tanh(mixture.heaviest_mean(means, log_weights))
    )
    draws = sac.act(obs[:, 0], num_draws=5)
    assert draws.shape == (2, 5, 3) and draws.abs().max() < 1


@pytest.mark.learning
@pytest.mark.parametrize("seed", [0, 2])
def test_mixture_actor_holds_the_far_peak_that_a_single_gaussian_misses(seed):
    """The one-step task of the actor-search test: 10 in the corner a1, a2 > 0.6, else
    -a1 - a2, whose slope leads to the corner (-1, -1) worth 2. A single Gaussian's mean ends at
    (-1, -1) from these seeds; with 4 components the heaviest one's mean is in the corner."""
    gen = torch.Generator().manual_seed(1)
    batches = []
    for _ in range(800):
        act = torch.rand(1, 256, 3, generator=gen) * 2 - 1
        corner = (act[..., 0] > 0.6) & (act[..., 1] > 0.6)
        batches.append({"action": act, "reward": torch.where(corner, 10.0, -act[..., 0] - act[..., 1])})
    obs, done = torch.zeros(1, 256, 5), torch.ones(1, 256)
    ends = {}
    for components in (1, 4):
        config = SACConfig(hidden=(32, 32), lr=3e-3, alpha=0.01, actor_components=components)
        sac = PopulationSAC(5, 3, [seed], config)
        for batch in batches:
            sac.update({**batch, "obs": obs, "next_obs": obs, "done": done})
        ends[components] = sac.deterministic_action(obs[:, :1])[0, 0, :2]
    assert (ends[1] < -0.9).all()
    assert (ends[4] > 0.6).all(), ends[4]


def test_trained_mixture_policy_deploys(tmp_path):
    from conseq.deploy.policy import TrainedPolicy
    from conseq.run.config import load_config
    from conseq.run.train import Trainer

    cfg = load_config(
        assignments=[
            "episodes=3",
            "seeds=[0, 1]",
            "sac.hidden=[16]",
            "sac.warmup_steps=20",
            "sac.actor_components=2",
            "eval_episodes=0",
        ]
    )
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.start()
    trainer.run_until_done()
    obs = trainer.env.observation()
    trainer.sac.actor.load_state_dict(trainer.final_actor)  # what policy.pt holds
    for agent, seed in enumerate((0, 1)):
        policy = TrainedPolicy(tmp_path / "run", seed=seed)
        expected = trainer.sac.deterministic_action(torch.from_numpy(obs)[:, None])[agent, 0].detach().numpy()
        np.testing.assert_allclose(policy.act(obs[agent : agent + 1])[0], expected, atol=1e-6)
        for selection in ("def1", "critic"):
            action = TrainedPolicy(tmp_path / "run", seed=seed, selection=selection).act(obs)
            assert action.shape == (2, 3) and np.abs(action).max() <= 1


def test_parameter_penalty_is_the_mean_square_of_means_and_log_stds():
    means = torch.full((2, 3, 4, 3), 2.0)
    log_stds = torch.full((2, 3, 4, 3), -1.0)
    penalty = mixture.parameter_penalty(means, log_stds)
    torch.testing.assert_close(penalty, torch.full((2,), mixture.PARAMETER_PENALTY * (4.0 + 1.0)))


def _actor_gradient_of_update(sac, batch, monkeypatch, parameter):
    """The actor loss's gradient on ``parameter`` (one of the actor's) in one update: the update
    takes gradients with torch.autograd.grad, so they are read where its Adam step receives them."""
    seen = {}
    step = sac_module.adam_step

    def recording(state, grads):
        seen.update({id(p): g for p, g in zip(state.params, grads)})
        step(state, grads)

    monkeypatch.setattr(sac_module, "adam_step", recording)
    sac.update(batch)
    return seen[id(parameter)]


def test_mixture_floor_trains_a_component_the_weights_have_left(monkeypatch):
    """With its weight near 0, a component's means get (almost) only the parameter penalty's
    gradient from the exact expectation; with ``sac.mixture_floor`` they get the critic's too."""
    gen = torch.Generator().manual_seed(0)
    batch = _random_batch(gen, 1, 64)
    gradient = {}
    for floor in (0.0, 0.25):
        sac = PopulationSAC(5, 3, [0], SACConfig(hidden=(16,), actor_components=2, mixture_floor=floor))
        with torch.no_grad():
            sac.actor.biases[-1][..., 2 * 2 * 3 + 1] = -30.0  # component 1's logit: weight ~ 1e-13
        last = _actor_gradient_of_update(sac, batch, monkeypatch, sac.actor.weights[-1])
        gradient[floor] = last[0, :, 3:6].abs().sum()  # component 1's means
    assert gradient[0.25] > 100 * gradient[0.0] > 0


def test_weight_penalty_acts_only_below_its_bound():
    log_weights = torch.log(torch.tensor([[[0.5, 0.5 - 1e-3, 1e-3 - 1e-9, 1e-9]]]))  # (P=1, B=1, M=4)
    bound = 1e-6
    expected = (math.log(bound) - math.log(1e-9)) ** 2 / 4  # only the last weight is below
    torch.testing.assert_close(
        mixture.weight_penalty(log_weights, 2.0, bound), torch.tensor([2.0 * expected])
    )
    everywhere = mixture.weight_penalty(log_weights, 1.0, 1.0)  # bound 1: every log-weight's square
    torch.testing.assert_close(everywhere, log_weights.pow(2).mean(dim=(1, 2)))


def test_mixture_weight_penalty_pulls_back_a_weight_that_has_fallen_to_nothing(monkeypatch):
    """A logit 30 below the other's (weight ~ 1e-13) gets almost no gradient from the exact
    expectation, whose gradient on a weight is proportional to it; with
    ``sac.mixture_weight_penalty`` it gets a push back up (its gradient lowers the loss by
    raising the logit)."""
    gen = torch.Generator().manual_seed(0)
    batch = _random_batch(gen, 1, 64)
    gradient = {}
    for coefficient in (0.0, 1e-3):
        config = SACConfig(hidden=(16,), actor_components=2, mixture_weight_penalty=coefficient)
        sac = PopulationSAC(5, 3, [0], config)
        with torch.no_grad():
            sac.actor.biases[-1][..., 2 * 2 * 3 + 1] = -30.0
        last = _actor_gradient_of_update(sac, batch, monkeypatch, sac.actor.biases[-1])
        gradient[coefficient] = last[0, 0, 2 * 2 * 3 + 1]
    assert abs(gradient[0.0]) < 1e-9
    assert gradient[1e-3] < -1e-3  # descent raises the left component's logit


def test_gaussian_log_prob_is_each_components_density_of_its_own_draw():
    means, log_stds, _ = _two_components()
    noise = torch.tensor([[0.3, -1.2], [2.0, 0.1]])
    expected = torch.distributions.Normal(means, log_stds.exp()).log_prob(means + log_stds.exp() * noise)
    torch.testing.assert_close(mixture.gaussian_log_prob(log_stds, noise), expected.sum(-1))
