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
    """The update compiled as one graph: the eager update's losses and weights (and running
    statistics), to float32 rounding, over several updates of a Gaussian and a mixture actor with
    the strong recipe's options, and of CrossQ's critics."""
    for config in (
        SACConfig(
            hidden=(32, 32), batch_size=16, critic_layer_norm=True, auto_alpha=True, policy_average=0.01
        ),
        SACConfig(hidden=(32, 32), batch_size=16, actor_components=3, mixture_floor=0.5, auto_alpha=True),
        SACConfig(hidden=(32, 32), batch_size=16, critic_batch_norm=True, auto_alpha=True),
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


def _reference_mlp(net, group: int, x, training: bool):
    """Group ``group`` of a batch-normalised StackedMLP written with torch.nn.functional's
    batch_norm and linear layers (running statistics copied, so ``net``'s stay untouched)."""
    import torch.nn.functional as F

    def norm(j, h):
        mean = getattr(net, f"running_mean{j}")[group, 0].clone()
        var = getattr(net, f"running_var{j}")[group, 0].clone()
        shift = net.norm_shifts[j - 1][group, 0] if j else None  # the input's has none
        return F.batch_norm(h, mean, var, net.norm_scales[j][group, 0], shift, training=training, eps=1e-3)

    h = norm(0, x)
    for i, w in enumerate(net.weights[:-1]):  # no biases before a normalisation
        h = norm(i + 1, F.linear(h, w[group].T)).relu()
    return F.linear(h, net.weights[-1][group].T, net.biases[0][group, 0])


def test_batch_norm_layers_match_torch_and_move_their_running_statistics():
    """A batch-normalised StackedMLP is torch's batch_norm per group: by the batch's statistics in a
    training pass (which moves the running mean at rate 0.01), by the running ones otherwise, where
    a state's value does not depend on the batch it is in."""
    from conseq.learn.sac import StackedMLP

    net = StackedMLP(2, (5, 8, 1), [torch.Generator().manual_seed(s) for s in (0, 1)], batch_norm=True)
    with torch.no_grad():
        for p in [*net.norm_scales, *net.norm_shifts]:
            p.uniform_(0.5, 1.5)
        net.running_mean1.normal_()
    x = torch.randn(2, 32, 5, generator=torch.Generator().manual_seed(3)) * 3 + 1
    expected = [_reference_mlp(net, g, x[g], training=True) for g in range(2)]
    before = net.running_mean0.clone()
    got = net(x, batch_stats=True)
    for g in range(2):
        assert torch.allclose(got[g], expected[g], atol=1e-5)
    assert torch.allclose(net.running_mean0, before.lerp(x.mean(dim=1, keepdim=True), 0.01))
    assert torch.allclose(net.running_var0[:, 0], 0.99 + 0.01 * x.var(dim=1, unbiased=False))
    evaluated = net(x)
    for g in range(2):
        assert torch.allclose(evaluated[g], _reference_mlp(net, g, x[g], training=False), atol=1e-5)
    assert torch.allclose(net(x[:, :1]), evaluated[:, :1], atol=1e-6)  # alone as in the batch
    assert not torch.allclose(evaluated, got)


def test_crossq_critics_take_their_targets_from_one_pass_over_both_halves():
    """With ``critic_batch_norm`` there are no target critics; the first update's critic loss is
    the TD error of the critics on the batch, against targets from the same critics on the next
    states with the policy's next actions, both halves normalised together (a reference written
    with torch's batch_norm), and the deterministic policy's noise stream is the other update's."""
    config = SACConfig(hidden=(16, 8), batch_size=6, critic_batch_norm=True, gamma=0.9)
    sac = PopulationSAC(5, 3, [0, 1], config)
    twin = PopulationSAC(5, 3, [0, 1], config)  # the same weights and random streams
    assert sac.critic_target is None
    batch = _batch(2, b=6)
    twin.noise(twin.head.loss_noise_shape(6))  # the update draws the actor's noise first
    next_action, next_log_prob = twin.head.sample(twin.actor(batch["next_obs"]), twin.noise((6, 3)))
    losses = sac.update(batch)
    for agent in range(2):
        x = torch.cat(
            [
                torch.cat([batch["obs"][agent], batch["action"][agent]], dim=-1),
                torch.cat([batch["next_obs"][agent], next_action[agent]], dim=-1),
            ]
        )
        q = torch.stack([_reference_mlp(twin.critic, 2 * agent + k, x, training=True)[:, 0] for k in (0, 1)])
        next_v = q[:, 6:].min(dim=0).values - 0.2 * next_log_prob[agent, :, 0]
        target = batch["reward"][agent] + 0.9 * (1 - batch["done"][agent]) * next_v
        expected = 0.5 * (q[:, :6] - target).pow(2).mean(dim=1).sum()
        assert losses["critic_loss"][agent].item() == pytest.approx(expected.item(), rel=1e-5)
    assert not torch.equal(sac.critic.running_mean0, twin.critic.running_mean0)  # moved by the pass
