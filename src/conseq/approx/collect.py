"""Random-policy transitions of the vector environment: the state approximators' data.

:func:`collect_transitions` records :class:`~conseq.approx.data.Transitions` from
:class:`conseq.env.envs.UR5eTaskVectorEnv` under a uniform random policy, with independent 'train'
and 'test' streams of one seed. This module (with :mod:`~conseq.approx.pipeline`) sits on top of
the environments; the models, the data arrays and the evaluation depend on the robot and arrays only.
"""

from __future__ import annotations

import math

import numpy as np

from conseq.approx.data import Transitions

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

    Runs :class:`conseq.env.envs.UR5eTaskVectorEnv` with ``num_envs`` arms in ``SAME_STEP`` autoreset
    mode; the next position is the step's ``info['ee_pos']``, taken from ``info['final_info']``
    for rows whose episode ended on that step (their top-level info and observation already
    belong to the next episode), so no observation is paired with the next episode's first state.
    ``split`` picks an independent random stream of ``seed`` ('train' or 'test'); environment
    seeds and actions both come from it.
    """
    from conseq.env.envs import UR5eTaskVectorEnv  # on first use: importing conseq.approx needs no env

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
        action = rng.uniform(-1.0, 1.0, size=(num_envs, *env.single_action_space.shape)).astype(np.float32)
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
