"""Replay buffers of a population: one ring buffer per agent, stored as stacked tensors."""

from __future__ import annotations

import torch
from torch import Tensor

_FIELDS = ("obs", "action", "reward", "next_obs", "done")


class PopulationReplay:
    """P ring buffers of ``capacity`` transitions each (float32 tensors of shape (P, capacity, ...)).

    All agents add one transition per environment step, so the buffers fill in lockstep. Each agent
    samples its own batch indices with its own generator.
    """

    def __init__(self, num_agents: int, capacity: int, obs_dim: int, act_dim: int,
                 device: str | torch.device = "cpu") -> None:
        self.capacity = capacity
        self.num_agents = num_agents
        self.device = torch.device(device)
        shapes = {"obs": (obs_dim,), "action": (act_dim,), "reward": (), "next_obs": (obs_dim,), "done": ()}
        self.data = {k: torch.zeros(num_agents, capacity, *shape, device=self.device) for k, shape in shapes.items()}
        self.position = 0
        self.size = 0

    def add(self, obs: Tensor, action: Tensor, reward: Tensor, next_obs: Tensor, done: Tensor) -> None:
        """Store one transition per agent: obs (P, o), action (P, a), reward (P,), next_obs, done."""
        for name, value in zip(_FIELDS, (obs, action, reward, next_obs, done)):
            self.data[name][:, self.position] = value.to(self.device)
        self.position = (self.position + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, generators: list[torch.Generator]) -> dict[str, Tensor]:
        """A batch (P, batch_size, ...) per agent, indices uniform over what is stored."""
        index = torch.stack([torch.randint(self.size, (batch_size,), generator=g, device=g.device)
                             for g in generators]).to(self.device)
        rows = torch.arange(self.num_agents, device=self.device)[:, None]
        return {name: value[rows, index] for name, value in self.data.items()}

    def state_dict(self) -> dict:
        return {"data": {k: v[:, : self.size].clone() for k, v in self.data.items()},
                "position": self.position, "size": self.size}

    def load_state_dict(self, state: dict) -> None:
        self.position, self.size = int(state["position"]), int(state["size"])
        for k, v in state["data"].items():
            self.data[k][:, : self.size] = v.to(self.device)
