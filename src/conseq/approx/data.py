"""Training and test data for the state approximators: random-policy transitions of the vector env.

:class:`Transitions` holds observations, actions and the flange position after each step;
:func:`collect_transitions` records them from :class:`conseq.envs.UR5eTaskVectorEnv` under a
uniform random policy, with independent 'train' and 'test' streams of one seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Transitions:
    """Environment transitions: ``obs`` (N, obs_dim) float32 as the env returns them, ``action``
    (N, 3) float32 as sent, ``next_ee_pos`` (N, 3) float64, the flange position after the step."""

    obs: np.ndarray
    action: np.ndarray
    next_ee_pos: np.ndarray
    task: str = "reach"

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def ee_pos(self) -> np.ndarray:
        """Flange position before the step, (N, 3) [m] (from the observation)."""
        return self.obs[:, 3:6].astype(np.float64)

    @property
    def displacement(self) -> np.ndarray:
        """Actual flange travel of each step, (N,) [m]."""
        return np.linalg.norm(self.next_ee_pos - self.ee_pos, axis=-1)

    def subset(self, index: np.ndarray | slice) -> Transitions:
        return Transitions(self.obs[index], self.action[index], self.next_ee_pos[index], self.task)


#: Sub-streams of a seed, so a test set collected with the same seed never repeats training data.
SPLITS = {"train": 0, "test": 1}


def collect_transitions(
    task: str,
    n: int,
    seed: int,
    split: str = "train",
    num_envs: int = 100,
    backend: str = "kinematic",
) -> Transitions:
    """``n`` transitions (obs, action, next flange position) of a uniform random policy.

    Runs :class:`conseq.envs.UR5eTaskVectorEnv` with ``num_envs`` arms in ``SAME_STEP`` autoreset
    mode; the next position is the step's ``info['ee_pos']``, taken from ``info['final_info']``
    for rows whose episode ended on that step (their top-level info and observation already
    belong to the next episode), so no observation is paired with the next episode's first state.
    ``split`` picks an independent random stream of ``seed`` ('train' or 'test'); environment
    seeds and actions both come from it.
    """
    from conseq.envs import UR5eTaskVectorEnv

    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, SPLITS[split]]))
    num_envs = max(1, min(num_envs, n))
    env = UR5eTaskVectorEnv(num_envs, task=task, backend=backend, autoreset_mode="SameStep")
    env_seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=num_envs)]
    obs, _ = env.reset(seed=env_seeds)
    steps = math.ceil(n / num_envs)
    all_obs, all_act, all_next = [], [], []
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, size=(num_envs, 3)).astype(np.float32)
        next_obs, _, _, _, info = env.step(action)
        all_obs.append(obs)
        all_act.append(action)
        after = np.array(info["ee_pos"], dtype=np.float64)
        if "_final_info" in info:  # rows whose episode ended: their step's own info is final_info
            ended = np.asarray(info["_final_info"], dtype=bool)
            after[ended] = np.asarray(info["final_info"]["ee_pos"], dtype=np.float64)[ended]
        all_next.append(after)
        obs = next_obs
    env.close()
    return Transitions(
        np.concatenate(all_obs)[:n], np.concatenate(all_act)[:n], np.concatenate(all_next)[:n], task
    )
