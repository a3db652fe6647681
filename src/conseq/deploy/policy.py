"""Trained policies: load an agent's actor from a run's ``policy.pt`` and act with it.

The deterministic policy is the actor head's deterministic action (conseq.learn.actor): the tanh of
the Gaussian mean (for a mixture actor, ``sac.actor_components`` > 1: of its heaviest component's
mean). With ``selection="def1"`` it applies
definition 1 at deployment: the mean action is kept where the exact kinematics predict that it
moves the flange at least the consequential threshold (0.05 m); otherwise the first of
``num_draws - 1`` policy samples that does is taken, or, if none does, the candidate that moves
most. A policy whose mean action has fixed points (the arm stops short of its target) then keeps
moving instead of stalling. With ``selection="critic"`` it takes, of the mean action and the same
policy samples, the one the agent's own twin critics (saved with its actor) value most: candidates
near the data the critics learned from, where their values are right (docs/recipe.md, "Velocity's
last 2%").
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import conseq
from conseq.env.robot import ACTION_DIM, FLANGE
from conseq.learn.actor import make_head
from conseq.learn.sac import PopulationSAC, SACConfig, StackedMLP
from conseq.run.config import build

#: Selections a trained policy can apply at deployment.
DEPLOYMENT_SELECTIONS = ("none", "def1", "critic")


def read_policy_file(path: str | Path) -> dict:
    """The contents of a ``policy.pt`` (tensors and plain values; no code is unpickled).

    Raises ValueError, one line naming the file, where it is missing or is not a readable policy
    file (truncated, or some other torch file): a damaged file fails in several ways inside torch.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"no trained policy at {str(path)!r} (a finished run writes policy.pt)")
    try:
        blob = torch.load(path, weights_only=True)
        blob["seeds"] = [int(s) for s in blob["seeds"]]  # a policy file lists its agents' seeds
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise ValueError(
            f"{str(path)!r} is not a readable policy.pt (truncated or foreign: "
            f"{type(exc).__name__}: {first[:80]})"
        ) from None
    return blob


class TrainedPolicy:
    """The deterministic policy of one agent of a finished run.

    Args:
        path: a run directory or its ``policy.pt``.
        seed: the agent (its training seed; default: the first).
        selection: ``"none"`` (the mean action), ``"def1"`` (definition 1 at deployment) or
            ``"critic"`` (the candidate the agent's critics value most).
        num_draws: candidates per step with ``def1`` or ``critic``: the mean action, then policy
            samples.
        noise_seed: seed of the policy samples that ``def1``, ``critic`` or ``stochastic`` draws.
        stochastic: act with a draw of the policy (as in training) instead of its deterministic
            action.

    Call it with one observation (obs_dim,) to get an action (3,), or use :meth:`act` on a
    batch (N, obs_dim). :attr:`task` and :attr:`task_options` say which environment it expects:
    :meth:`make_env` builds it (``gym.make(env_id, **task_options)``). The observations do not
    say what an action means (:attr:`action_space`, joint or task), so :meth:`check_env` checks an
    environment made otherwise.
    """

    def __init__(
        self,
        path: str | Path,
        seed: int | None = None,
        selection: str = "none",
        num_draws: int = 10,
        noise_seed: int = 0,
        stochastic: bool = False,
    ) -> None:
        if selection not in DEPLOYMENT_SELECTIONS:
            raise ValueError(
                f"unknown deployment selection {selection!r}; valid: {', '.join(DEPLOYMENT_SELECTIONS)}"
            )
        if num_draws < 1:
            raise ValueError(f"num_draws must be at least 1, got {num_draws}")
        path = Path(path)
        if path.is_dir():
            path = path / "policy.pt"
        blob = read_policy_file(path)
        seeds = [int(s) for s in blob["seeds"]]
        if seed is not None and seed not in seeds:
            raise ValueError(f"seed {seed} is not in {str(path)!r}; its seeds: {seeds}")
        self.agent = seeds.index(seed) if seed is not None else 0
        #: The run's agents by training seed, and this one's.
        self.seeds: list[int] = [int(s) for s in seeds]
        self.seed = self.seeds[self.agent]
        self.obs_dim = int(blob["obs_dim"])
        #: The task and task options the policy was trained on (None / {} for runs from before
        #: they were saved).
        self.task: str | None = blob.get("task")
        self.task_options: dict = dict(blob.get("task_options", {}))
        #: What its actions mean, the task option ``action_space`` ("joint" for runs before it).
        self.action_space: str = self.task_options.get("action_space", "joint")
        self.act_dim = int(blob.get("act_dim", ACTION_DIM))
        #: The training config's SAC part; retired keys at their off value are dropped (a
        #: retired key with another value raises ConfigError, a ValueError).
        self.sac_config = build(SACConfig, {**blob.get("sac", {}), "hidden": list(blob["hidden"])}, "sac.")
        #: The actor's head (one Gaussian, or a mixture of ``sac.actor_components``).
        self.head = make_head(self.act_dim, self.sac_config.actor_components)
        sizes = (self.obs_dim, *self.sac_config.hidden, self.head.output_size)
        self.actor = StackedMLP(len(seeds), sizes, [torch.Generator() for _ in seeds])
        self.actor.load_state_dict(blob["actor"])
        self.selection = selection
        self.stochastic = stochastic
        self.num_draws = num_draws
        self.noise = torch.Generator().manual_seed(noise_seed)
        self._selector = None
        self._critics: PopulationSAC | None = None
        if selection == "critic":
            if "critic" not in blob:
                raise ValueError(
                    f"{str(path)!r} holds no critics (it was saved before policies kept them); "
                    "selection='critic' needs a run trained since"
                )
            self._critics = PopulationSAC(self.obs_dim, self.act_dim, seeds, self.sac_config)
            self._critics.critic.load_state_dict(blob["critic"])
        if selection == "def1":
            from conseq.approx import make_approximator
            from conseq.learn.selection import NonBrownianSelector

            fk = make_approximator("fk", action_space=self.action_space)
            self._selector = NonBrownianSelector(fk, num_draws)

    def make_env(self, **kwargs) -> gym.Env:
        """The environment the policy was trained for (its task and task options)."""
        if self.task is None:
            raise ValueError("this policy.pt does not record its task; make the environment with gym.make")
        return gym.make(conseq.ENV_IDS[self.task], **self.task_options, **kwargs)

    def check_env(self, env) -> None:
        """ValueError naming the task option ``action_space`` unless the conseq environment
        ``env`` (single or vector, wrapped or not, or a TaskBatch) takes this policy's actions."""
        batch = getattr(getattr(env, "unwrapped", env), "batch", env)
        space = getattr(batch, "action_space", None)
        if not isinstance(space, str):
            raise ValueError(f"{type(env).__name__} is not a conseq environment (no action_space option)")
        if space != self.action_space:
            raise ValueError(
                f"this policy was trained with task option action_space={self.action_space!r}, but the "
                f"environment has action_space={space!r}; make it with gym.make(env_id, "
                f"action_space={self.action_space!r}, ...) or policy.make_env()"
            )

    def _check(self, obs: np.ndarray) -> None:
        if obs.shape[-1] != self.obs_dim:
            options = ", ".join(f"{k}={v!r}" for k, v in self.task_options.items()) or "none"
            raise ValueError(
                f"observation has {obs.shape[-1]} values, but this policy takes {self.obs_dim}: it was "
                f"trained on task {self.task!r} with task options {options}; make the environment with "
                "those options (gym.make(env_id, **policy.task_options), or policy.make_env())"
            )

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 3) for observations (N, obs_dim)."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2:
            raise ValueError(f"act takes a batch (N, {self.obs_dim}) of observations, got shape {obs.shape}")
        self._check(obs)
        n, groups = len(obs), self.actor.weights[0].shape[0]
        x = torch.zeros(groups, n, self.obs_dim)
        x[self.agent] = torch.from_numpy(obs)
        out = self.actor(x)[self.agent]
        draws = self.num_draws - 1 if self.selection != "none" else 0
        noise = torch.randn((n, 1 + draws, self.head.noise_width), generator=self.noise)
        samples = self.head.sample(out[:, None], noise)[0]  # (N, 1 + draws, act_dim)
        first = samples[:, 0] if self.stochastic else self.head.deterministic(out)
        if self.selection == "none":
            return first.numpy()
        return self._select(obs, torch.cat([first[:, None], samples[:, 1:]], dim=1))

    def _select(self, obs: np.ndarray, candidates: torch.Tensor) -> np.ndarray:
        """The deployment selection's pick (N, 3) among candidates (N, K, 3), the mean first."""
        n = len(obs)
        if self._critics is not None:
            return self._critics_pick(obs, candidates).numpy()
        from conseq.learn.selection import SelectionContext

        obs64 = obs.astype(np.float64)
        context = SelectionContext(obs, obs64[:, FLANGE], obs64[:, FLANGE], np.zeros(n, dtype=np.int64))
        return self._selector.select(candidates.numpy().astype(np.float64), context).action.astype(np.float32)

    def critic_values(self, obs: np.ndarray, candidates: torch.Tensor) -> torch.Tensor:
        """The agent's critic value (N, K) of candidate actions (N, K, act_dim) in observations
        (N, obs_dim): the smaller twin."""
        n, k = candidates.shape[:2]
        states = torch.zeros(self._critics.num_agents, n * k, self.obs_dim)
        states[self.agent] = torch.from_numpy(obs).repeat_interleave(k, dim=0)
        actions = torch.zeros(self._critics.num_agents, n * k, self.act_dim)
        actions[self.agent] = candidates.reshape(n * k, self.act_dim)
        return self._critics.q_value(states, actions)[self.agent].view(n, k)

    def _critics_pick(self, obs: np.ndarray, candidates: torch.Tensor) -> torch.Tensor:
        best = self.critic_values(obs, candidates).argmax(dim=1)
        return candidates[torch.arange(len(obs)), best]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.ndim != 1:
            raise ValueError(f"observation must have shape ({self.obs_dim},), got {obs.shape}")
        self._check(obs)
        return self.act(obs[None])[0]
