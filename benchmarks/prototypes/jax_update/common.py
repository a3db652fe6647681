"""Shared by check_jax_sac.py and bench_jax_vs_torch.py: the two configs, a synthetic batch and
noise (torch tensors, P-leading), and a torch PopulationSAC whose noise() returns given tensors."""

from __future__ import annotations

import torch

from conseq.sac import PopulationSAC, SACConfig

COMMON = {
    "hidden": (128, 128),
    "auto_alpha": True,
    "target_entropy": -6.0,
    "critic_layer_norm": True,
    "n_step": 3,
}
CONFIGS = {
    # name: (P, obs_dim, act_dim, SACConfig)
    "velocity": (
        3,
        12,
        3,
        SACConfig(
            **COMMON,
            actor_components=4,
            mixture_floor=0.5,
            mixture_weight_penalty=0.1,
            mixture_weight_bound=1e-6,
            policy_average=0.002,
        ),
    ),
    "reach": (5, 12, 3, SACConfig(**COMMON)),
}
BATCH = 256


def make_sac(name: str, dtype=torch.float32) -> PopulationSAC:
    p, o, a, cfg = CONFIGS[name]
    sac = PopulationSAC(o, a, seeds=list(range(p)), config=cfg)
    return sac.to(dtype)


def make_batch(sac: PopulationSAC, batch: int = BATCH, seed: int = 0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    p, o, a, gamma = sac.num_agents, sac.obs_dim, sac.act_dim, sac.config.gamma
    steps = torch.randint(1, sac.config.n_step + 1, (p, batch), generator=g)
    out = {
        "obs": torch.randn(p, batch, o, generator=g),
        "action": torch.rand(p, batch, a, generator=g) * 2 - 1,
        "reward": torch.randn(p, batch, generator=g),
        "next_obs": torch.randn(p, batch, o, generator=g),
        "done": (torch.rand(p, batch, generator=g) < 0.1).float(),
        "discount": gamma ** steps.float(),
    }
    return {k: v.to(dtype) for k, v in out.items()}


def make_noise(sac: PopulationSAC, batch: int = BATCH, seed: int = 1, dtype=torch.float32):
    """(actor_noise, next_noise), the shapes PopulationSAC.update draws, in its order."""
    g = torch.Generator().manual_seed(seed)
    p, head = sac.num_agents, sac.head
    actor = torch.randn(p, *head.loss_noise_shape(batch), generator=g)
    nxt = torch.randn(p, batch, head.noise_width, generator=g)
    return actor.to(dtype), nxt.to(dtype)


def feed_noise(sac: PopulationSAC, noises: list[torch.Tensor]) -> None:
    """Make sac.noise() return ``noises`` in order (the update draws actor noise, then the
    next-state noise), checking each shape."""
    queue = list(noises)

    def noise(shape_per_agent):
        t = queue.pop(0)
        assert tuple(t.shape[1:]) == tuple(shape_per_agent), (t.shape, shape_per_agent)
        return t

    sac.noise = noise


def to_jax(batch: dict[str, torch.Tensor]):
    import jax.numpy as jnp

    return {k: jnp.asarray(v.numpy()) for k, v in batch.items()}
