"""Population SAC: shapes, the losses on hand-checked cases, and agent independence."""

import math

import pytest
import torch

from conseq.learn.actor import Draw, GaussianHead
from conseq.learn.sac import PopulationSAC, SACConfig, td_target, twin_critic_loss

SMALL = SACConfig(hidden=(16, 8), batch_size=4)


def _batch(p, b=4, obs_dim=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(p, b, obs_dim, generator=g),
        "action": torch.rand(p, b, 3, generator=g) * 2 - 1,
        "reward": torch.randn(p, b, generator=g),
        "next_obs": torch.randn(p, b, obs_dim, generator=g),
        "done": (torch.rand(p, b, generator=g) < 0.3).float(),
    }


def test_shapes():
    sac = PopulationSAC(5, 3, [0, 1, 2], SMALL)
    mean, log_std = sac.head.split(sac.actor(torch.randn(3, 7, 5)))
    assert mean.shape == log_std.shape == (3, 7, 3)
    actions = sac.act(torch.randn(3, 5), num_draws=10)
    assert actions.shape == (3, 10, 3) and actions.abs().max() < 1
    assert sac.act(torch.randn(3, 5), num_draws=4, deterministic=True).unique(dim=1).shape[1] == 1
    losses = sac.update(_batch(3))
    assert all(v.shape == (3,) for v in losses.values())


def test_thesis_network_sizes():
    sac = PopulationSAC(9, 3, [0], SACConfig())
    assert [tuple(w.shape[1:]) for w in sac.actor.weights] == [(9, 512), (512, 256), (256, 64), (64, 6)]
    assert [tuple(w.shape[1:]) for w in sac.critic.weights] == [(12, 512), (512, 256), (256, 64), (64, 1)]
    assert sac.critic.weights[0].shape[0] == 2  # twin critics


def test_td_target_by_hand():
    reward = torch.tensor([[1.0, -0.5]])
    done = torch.tensor([[0.0, 1.0]])
    next_q = torch.tensor([[2.0, 7.0]])
    next_log_prob = torch.tensor([[-1.0, 3.0]])
    target = td_target(reward, done, next_q, next_log_prob, torch.tensor([[0.2]]), 0.99)
    # 1 + 0.99 * (2 - 0.2 * -1) = 3.178; done: just the reward
    assert torch.allclose(target, torch.tensor([[3.178, -0.5]]))


def test_critic_and_policy_loss_by_hand():
    q = torch.tensor([[[1.0, 2.0], [0.0, 4.0]]])  # (P=1, twins, B=2)
    target = torch.tensor([[1.0, 1.0]])
    # twin 1 mse = (0 + 1) / 2 = 0.5, twin 2 mse = (1 + 9) / 2 = 5 -> 0.5 * 5.5
    assert torch.allclose(twin_critic_loss(q, target), torch.tensor([2.75]))
    draw = Draw(torch.zeros(1, 2, 1, 3), torch.tensor([[[-1.0], [1.0]]]))  # log pi (P=1, B=2, K=1)
    loss = GaussianHead(3).loss(draw, torch.tensor([[[3.0], [1.0]]]), torch.tensor([[[0.2]]]))
    assert torch.allclose(loss, torch.tensor([(-0.2 - 3.0 + 0.2 - 1.0) / 2]))


def test_log_prob_matches_torch_distributions():
    sac = PopulationSAC(5, 3, [3], SMALL)
    obs = torch.randn(1, 6, 5)
    noise = torch.randn(1, 6, 3)
    action, log_prob = sac.head.sample(sac.actor(obs), noise)
    mean, log_std = sac.head.split(sac.actor(obs))
    u = mean + log_std.exp() * noise
    normal = torch.distributions.Normal(mean, log_std.exp())
    expected = normal.log_prob(u).sum(-1, keepdim=True) - torch.log(1 - torch.tanh(u) ** 2 + 1e-6).sum(
        -1, keepdim=True
    )
    assert torch.allclose(action, torch.tanh(u))
    assert torch.allclose(log_prob, expected, atol=1e-5)


def test_log_std_is_clamped():
    sac = PopulationSAC(5, 3, [0], SMALL)
    with torch.no_grad():
        sac.actor.biases[-1][..., 3:] = 50.0
    _, log_std = sac.head.split(sac.actor(torch.randn(1, 2, 5)))
    assert log_std.max().item() == pytest.approx(2.0)


def test_agents_are_independent_of_population_size():
    """Agent 0's first 200 updates agree within 1e-5 whether it trains alone or with 3 others."""
    seeds_alone, seeds_population = [7], [7, 1, 2, 3]
    alone = PopulationSAC(5, 3, seeds_alone, SMALL)
    crowd = PopulationSAC(5, 3, seeds_population, SMALL)
    for step in range(200):
        batch = _batch(4, seed=step)
        crowd.update(batch)
        alone.update({k: v[:1] for k, v in batch.items()})
    for w_alone, w_crowd in zip(alone.actor.parameters(), crowd.actor.parameters()):
        assert torch.allclose(w_alone[0], w_crowd[0], atol=1e-5)
    for w_alone, w_crowd in zip(alone.critic.parameters(), crowd.critic.parameters()):
        assert torch.allclose(w_alone[:2], w_crowd[:2], atol=1e-5)
    # and the other agents really are different agents
    assert not torch.allclose(crowd.actor.weights[0][0], crowd.actor.weights[0][1])


@pytest.mark.learning
def test_critic_learns_a_constant_reward():
    """With done=1 everywhere the TD target is the reward: the critics must fit it."""
    sac = PopulationSAC(5, 3, [0], SACConfig(hidden=(32, 32), batch_size=64, lr=3e-3))
    batch = _batch(1, b=64)
    batch["reward"] = torch.full((1, 64), 2.5)
    batch["done"] = torch.ones(1, 64)
    for _ in range(300):
        losses = sac.update(batch)
    assert losses["critic_loss"].item() < 0.01


def test_auto_alpha_moves_towards_target_entropy():
    sac = PopulationSAC(
        5, 3, [0], SACConfig(hidden=(16,), batch_size=32, auto_alpha=True, target_entropy=-30.0)
    )
    start = sac.alpha.item()
    for i in range(50):
        sac.update(_batch(1, b=32, seed=i))
    assert sac.alpha.item() < start  # entropy far above target -> alpha shrinks
    assert start == pytest.approx(0.2)
    assert math.isfinite(sac.alpha.item())


def test_compiled_update_gives_the_eager_losses():
    """The update compiled as one graph: the eager update's losses and weights, to float32 rounding, over
    several updates of a Gaussian and a mixture actor with the strong recipe's options."""
    for config in (
        SACConfig(
            hidden=(32, 32), batch_size=16, critic_layer_norm=True, auto_alpha=True, policy_average=0.01
        ),
        SACConfig(hidden=(32, 32), batch_size=16, actor_components=3, mixture_floor=0.5, auto_alpha=True),
    ):
        eager = PopulationSAC(5, 3, [0, 1], config)
        fused = PopulationSAC(5, 3, [0, 1], config, compiled=True)
        for i in range(3):
            batch = _batch(2, b=16, seed=i)
            expected, got = eager.update(batch), fused.update(batch)
            for name in expected:
                assert torch.allclose(got[name], expected[name], rtol=1e-4, atol=1e-5), name
        for (name, a), b in zip(eager.state_dict().items(), fused.state_dict().values()):
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-5), name


def test_one_compiled_graph_serves_every_population_with_its_own_weights():
    """A second population of the same shapes reuses the first one's compiled update (nothing in
    the graph is tied to one optimiser or module object) and still trains its own weights."""
    config = SACConfig(hidden=(16, 16), batch_size=8, critic_layer_norm=True, auto_alpha=True)
    first = PopulationSAC(5, 3, [0], config, compiled=True)
    first.update(_batch(1, b=8, seed=0))
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    for seed in (5, 6):
        eager = PopulationSAC(5, 3, [seed], config)
        compiled = PopulationSAC(5, 3, [seed], config, compiled=True)
        for i in range(2):
            expected, got = eager.update(_batch(1, b=8, seed=i)), compiled.update(_batch(1, b=8, seed=i))
            for name in expected:
                assert torch.allclose(got[name], expected[name], rtol=1e-4, atol=1e-5), name
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs
