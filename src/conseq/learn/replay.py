"""Replay buffers of a population: one ring buffer per agent, stored as stacked tensors."""

from __future__ import annotations

import torch
from torch import Tensor

_FIELDS = ("obs", "action", "reward", "next_obs", "done", "ended", "phase")


class PopulationReplay:
    """P ring buffers of ``capacity`` transitions each (float32 tensors of shape (P, capacity, ...)).

    A transition holds ``obs``, ``action``, ``reward``, ``next_obs``, ``done`` (1 where the TD
    target must not bootstrap), ``ended`` (1 where the episode ended after it: terminated or
    truncated) and ``phase`` (the task phase before the step), so that a sampler can follow an
    episode forward (n-step returns, hindsight goals). All agents add one transition per
    environment step, so the buffers fill in lockstep. Each agent samples its own batch indices
    with its own generator.
    """

    def __init__(
        self, num_agents: int, capacity: int, obs_dim: int, act_dim: int, device: str | torch.device = "cpu"
    ) -> None:
        self.capacity = capacity
        self.num_agents = num_agents
        self.device = torch.device(device)
        shapes = {
            "obs": (obs_dim,),
            "action": (act_dim,),
            "reward": (),
            "next_obs": (obs_dim,),
            "done": (),
            "ended": (),
            "phase": (),
        }
        # One (P, capacity, width) tensor holds every field side by side, so that a batch is one
        # gather rather than one per field; ``data`` names each field's columns (views into it).
        # A vector field is a slice of columns, a scalar one a single column.
        self._columns: dict[str, slice | int] = {}
        width = 0
        for k, shape in shapes.items():
            self._columns[k] = slice(width, width + shape[0]) if shape else width
            width += shape[0] if shape else 1
        self._storage = torch.zeros(num_agents, capacity, width, device=self.device)
        self.data = {k: self._field(self._storage, k) for k in shapes}
        #: Slot of the last transition of each slot's episode (-1 while the episode runs).
        self.episode_end = torch.full((num_agents, capacity), -1, dtype=torch.long, device=self.device)
        #: Slot where each agent's current episode began.
        self.episode_start = torch.zeros(num_agents, dtype=torch.long)
        self.position = 0
        self.size = 0

    def add(
        self,
        obs: Tensor,
        action: Tensor,
        reward: Tensor,
        next_obs: Tensor,
        done: Tensor,
        ended: Tensor | None = None,
        phase: Tensor | None = None,
    ) -> None:
        """Store one transition per agent: obs (P, o), action (P, a), reward (P,), next_obs, done,
        and optionally ended (P,) and phase (P,) (0 when not given)."""
        for name, value in zip(_FIELDS, (obs, action, reward, next_obs, done, ended, phase)):
            if value is None:
                self.data[name][:, self.position] = 0.0
            else:
                self.data[name][:, self.position] = value.to(self.device)
        self.episode_end[:, self.position] = -1
        if ended is not None and bool(ended.any()):
            for agent in torch.nonzero(ended).flatten().tolist():
                start = int(self.episode_start[agent])
                slots = (
                    torch.arange(start, start + (self.position - start) % self.capacity + 1) % self.capacity
                )
                self.episode_end[agent, slots.to(self.device)] = self.position
                self.episode_start[agent] = (self.position + 1) % self.capacity
        self.position = (self.position + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_index(self, batch_size: int, generators: list[torch.Generator]) -> Tensor:
        """Slot indices (P, batch_size), each agent's uniform over what is stored."""
        return torch.stack(
            [torch.randint(self.size, (batch_size,), generator=g, device=g.device) for g in generators]
        ).to(self.device)

    def newer(self, index: Tensor) -> Tensor:
        """How many transitions were stored after slot ``index`` (same shape)."""
        return (self.position - 1 - index) % self.capacity

    def steps_left(self, index: Tensor) -> Tensor:
        """Transitions (P, B) from slot ``index`` to the end of its episode, itself included (to
        the newest stored transition for an episode still running)."""
        rows = torch.arange(self.num_agents, device=self.device)[:, None]
        end = self.episode_end[rows, index]
        return torch.where(end >= 0, (end - index) % self.capacity, self.newer(index)) + 1

    def _field(self, packed: Tensor, name: str) -> Tensor:
        """Field ``name`` (..., *shape) of packed rows (..., width): a view."""
        return packed[..., self._columns[name]]

    def gather(self, index: Tensor, names: tuple[str, ...] = _FIELDS) -> dict[str, Tensor]:
        """The transitions at slots ``index`` (..., P, B): a dict of (..., P, B, ...) tensors,
        views into one gathered copy (writing to one leaves the replay as it was)."""
        flat = (
            torch.arange(self.num_agents, device=self.device)[:, None] * self.capacity + index % self.capacity
        )
        packed = self._storage.view(-1, self._storage.shape[-1]).index_select(0, flat.flatten())
        packed = packed.view(*index.shape, -1)
        return {name: self._field(packed, name) for name in names}

    def sample(self, batch_size: int, generators: list[torch.Generator]) -> dict[str, Tensor]:
        """A batch (P, batch_size, ...) per agent of one-step transitions, uniform over what is stored."""
        return self.gather(self.sample_index(batch_size, generators), _FIELDS[:5])

    def state_dict(self) -> dict:
        return {
            "data": {k: v[:, : self.size].clone() for k, v in self.data.items()},
            "episode_end": self.episode_end[:, : self.size].clone(),
            "episode_start": self.episode_start.clone(),
            "position": self.position,
            "size": self.size,
        }

    def load_state_dict(self, state: dict) -> None:
        self.position, self.size = int(state["position"]), int(state["size"])
        for k, v in state["data"].items():
            self.data[k][:, : self.size] = v.to(self.device)
        if "episode_end" in state:
            self.episode_end[:, : self.size] = state["episode_end"].to(self.device)
            self.episode_start = state["episode_start"].clone()
