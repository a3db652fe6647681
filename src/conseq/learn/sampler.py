"""Training batches from a population replay: uniform one-step draws, n-step returns and
hindsight goals.

:class:`BatchSampler` draws slot indices uniformly (each agent with its own generator) and then,
as configured:

* **hindsight relabeling** (``her_ratio`` > 0, the "future" strategy of Andrychowicz et al.
  2017): for that fraction of the batch the final goal is replaced by the flange position
  reached at a uniformly drawn later step of the same episode (the step itself included), and
  the reward and termination are recomputed by the task's own reward function
  (:meth:`conseq.env.tasks.Task.relabel`, which knows the via phase and the velocity condition);
* **n-step returns** (``n_step`` > 1): the reward is the discounted sum of up to n rewards of
  the same episode, stopping at the episode's end (or at the relabeled goal), the bootstrap
  state the last one reached, and ``discount`` gamma to the power of the steps summed.

With ``n_step=1`` and ``her_ratio=0`` a batch is exactly :meth:`PopulationReplay.sample`'s (the
same random draws), so the thesis-faithful runs are unchanged.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from conseq.env import robot
from conseq.env.tasks import Task
from conseq.learn.replay import PopulationReplay


class BatchSampler:
    """Batches of ``batch_size`` transitions per agent from ``replay`` for the task ``task``.

    Args:
        gamma: discount per step.
        n_step: rewards summed per transition (1: plain one-step targets).
        her_ratio: fraction of each batch given a hindsight goal (0: none).
        bootstrap_at_goal: as :class:`conseq.learn.sac.SACConfig`: whether reaching a relabeled goal
            still bootstraps (the stored transitions already carry the flag for their own goal).
    """

    def __init__(
        self,
        replay: PopulationReplay,
        task: Task,
        gamma: float,
        n_step: int = 1,
        her_ratio: float = 0.0,
        bootstrap_at_goal: bool = True,
    ) -> None:
        self.replay, self.task = replay, task
        self.gamma, self.n_step, self.her_ratio = gamma, n_step, her_ratio
        self.bootstrap_at_goal = bootstrap_at_goal

    @property
    def plain(self) -> bool:
        """Whether batches are the replay's own one-step draws."""
        return self.n_step == 1 and self.her_ratio == 0

    def sample(self, batch_size: int, generators: list[torch.Generator]) -> dict[str, Tensor]:
        """obs, action, reward, next_obs, done (P, B, ...) and, unless plain, discount (P, B)."""
        if self.plain:
            return self.replay.sample(batch_size, generators)
        index = self.replay.sample_index(batch_size, generators)
        newer = self.replay.newer(index)
        goal = relabel = None
        if self.her_ratio > 0:
            relabel, goal = self._hindsight_goals(index, generators)
        # The n steps of every transition in one gather and one relabeling: (n, P, B, ...), each
        # step's fields laid out as a gather of that step alone would lay them out.
        offsets = torch.arange(self.n_step, device=index.device)[:, None, None]
        steps = self._step(
            index + offsets, relabel, None if goal is None else goal.expand(self.n_step, -1, -1, -1)
        )
        first = {name: value[0] for name, value in steps.items()}
        reward, done, next_obs = first["reward"].clone(), first["done"].clone(), first["next_obs"].clone()
        discount = torch.full_like(reward, self.gamma)
        alive = (first["ended"] == 0) & (newer >= 1)
        for k in range(1, self.n_step):
            step = {name: steps[name][k] for name in ("reward", "done", "next_obs", "ended")}
            reward = torch.where(alive, reward + self.gamma**k * step["reward"], reward)
            done = torch.where(alive, step["done"], done)
            next_obs = torch.where(alive[..., None], step["next_obs"], next_obs)
            discount = torch.where(alive, torch.full_like(discount, self.gamma ** (k + 1)), discount)
            alive = alive & (step["ended"] == 0) & (newer >= k + 1)
        return {
            "obs": first["obs"],
            "action": first["action"],
            "reward": reward,
            "next_obs": next_obs,
            "done": done,
            "discount": discount,
        }

    def _hindsight_goals(self, index: Tensor, generators: list[torch.Generator]) -> tuple[Tensor, Tensor]:
        """Which entries get a hindsight goal (P, B) and the goal for each (P, B, 3): the flange
        position after a uniformly drawn step from this one to the end of its episode (so far)."""
        b = index.shape[1]
        draws = torch.stack([torch.rand((2, b), generator=g, device=g.device) for g in generators]).to(
            index.device
        )
        relabel = draws[:, 0] < self.her_ratio
        length = self.replay.steps_left(index)
        future = index + (draws[:, 1] * length).long().clamp_max(length - 1)
        goal = self.replay.gather(future, ("next_obs",))["next_obs"][..., robot.FLANGE]
        return relabel, goal

    def _step(self, index: Tensor, relabel: Tensor | None, goal: Tensor | None) -> dict[str, Tensor]:
        """The transitions at ``index`` ((n,) P, B), with hindsight goals ((n,) P, B, 3) where
        ``relabel`` (P, B) says."""
        step = self.replay.gather(index)
        if relabel is None or not relabel.any():
            return step
        # Every row relabeled, then kept where ``relabel`` says: one pass, no masked copies.
        obs, next_obs, reward, terminated = self.task.relabel(
            step["obs"].cpu().numpy(),
            step["next_obs"].cpu().numpy(),
            step["phase"].cpu().numpy(),
            goal.cpu().numpy().astype(np.float64),
        )
        device = index.device
        terminated = torch.from_numpy(terminated).to(device)
        mask = relabel[..., None]
        step["obs"] = torch.where(mask, torch.from_numpy(obs).to(device), step["obs"])
        step["next_obs"] = torch.where(mask, torch.from_numpy(next_obs).to(device), step["next_obs"])
        step["reward"] = torch.where(
            relabel, torch.from_numpy(reward.astype(np.float32)).to(device), step["reward"]
        )
        step["done"] = torch.where(relabel, (terminated & (not self.bootstrap_at_goal)).float(), step["done"])
        step["ended"] = torch.where(relabel, torch.maximum(step["ended"], terminated.float()), step["ended"])
        return step
