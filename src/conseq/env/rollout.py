"""Rolling out a policy on seeded episodes: success, time-outs and stalls.

:func:`rollout` runs ``episodes`` episodes of one task at once (a :class:`TaskBatch`), episode
``i`` reset with ``seeding.np_random(seed + i)`` (the same episode as ``env.reset(seed=seed+i)``
of the Gymnasium environment, and as :mod:`conseq.env.planner` plans), acting with any function from
observations (N, obs_dim) to actions (N, 3), such as :meth:`conseq.deploy.policy.TrainedPolicy.act`: the
training evaluations, the report's fresh episodes and ``conseq evaluate`` all run it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from gymnasium.utils import seeding

from conseq.env.batch import TaskBatch
from conseq.env.tasks import EpisodeClock

#: Steps over which a stalled arm's flange travel is summed.
STALL_WINDOW = 5
#: Flange travel [m] over the last :data:`STALL_WINDOW` steps below which a timed-out arm stalled.
STALL_DISTANCE = 0.005


@dataclass(frozen=True)
class Rollout:
    """Per-episode outcomes (episodes,): success, timed out (no termination in 50 steps), stalled
    (timed out with the flange nearly still at the end), steps taken, return, and the final
    Euclidean distance [m] of the flange to the task's target."""

    success: np.ndarray
    timed_out: np.ndarray
    stalled: np.ndarray
    steps: np.ndarray
    returns: np.ndarray
    final_distance: np.ndarray

    @property
    def success_rate(self) -> float:
        return float(self.success.mean())


def rollout(
    act: Callable[[np.ndarray], np.ndarray],
    task: str,
    episodes: int,
    seed: int,
    task_options: dict | None = None,
    backend: str = "kinematic",
    backend_options: dict | None = None,
    stall_distance: float = STALL_DISTANCE,
    seeds: Sequence[int] | None = None,
) -> Rollout:
    """Run ``episodes`` episodes of ``task`` with ``act``, side by side; episode ``i`` is seeded
    ``seed + i``, or ``seeds[i]`` when ``seeds`` is given (then ``seed`` is unused)."""
    seeds = [seed + i for i in range(episodes)] if seeds is None else list(seeds)
    if len(seeds) != episodes:
        raise ValueError(f"need {episodes} seeds, got {len(seeds)}")
    env = TaskBatch(task, episodes, backend, task_options, backend_options)
    env.reset(np.arange(episodes), [seeding.np_random(s)[0] for s in seeds])
    clock = EpisodeClock(episodes)  # all episodes start together: one clock reading for all
    ended, success = np.zeros(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    steps = np.zeros(episodes, dtype=np.int64)
    returns, final_distance = np.zeros(episodes), np.zeros(episodes)
    recent = np.zeros((STALL_WINDOW, episodes))  # flange travel [m] of the last steps
    truncated = np.zeros(episodes, dtype=bool)
    while not (ended.all() or truncated.all()):
        action = np.asarray(act(env.observation()), dtype=np.float64)
        reward, terminated, succ, info = env.step(np.clip(action, -1.0, 1.0))
        live = ~ended
        recent[clock.elapsed[0] % STALL_WINDOW, live] = info["step_distance"][live]
        steps[live] += 1
        returns[live] += reward[live]
        final_distance[live] = info["distance"][live]
        success |= live & succ
        ended |= terminated
        truncated = clock.tick()
    timed_out = ~ended
    stalled = timed_out & (recent.sum(0) < stall_distance)
    return Rollout(success, timed_out, stalled, steps, returns, final_distance)
