"""Gymnasium environments for the three UR5e tasks: one arm (:class:`UR5eTaskEnv`) or many
(:class:`UR5eTaskVectorEnv`, Gymnasium's vector API over arrays).

==================  ==========================  ===================================  ====
id                  task                        observation (in this order)          dim
==================  ==========================  ===================================  ====
conseq/UR5eReach-v0     1, reaching (eq 3.6)    theta1-3, flange xyz, goal xyz        9
conseq/UR5eViaPoint-v0  2, via point (3.7-3.8)  theta1-3, xyz, goal g1 xyz, via g2    12
conseq/UR5eVelocity-v0  3, velocity (3.11)      theta1-3, xyz, v, goal xyz            10
==================  ==========================  ===================================  ====

Action: Box(-1, 1, (3,)) float32, joint change 0.125 rad per unit for base, shoulder, elbow; with
the task option ``action_space="task"`` a flange displacement of 0.055 m per unit along x, y, z
(the target clipped to the workspace box, reached by inverse kinematics; docs/action_spaces.md).
Out-of-range entries are clipped, NaN or infinite ones raise ValueError. Episodes end on task
completion (``terminated``) or after 50 steps (``truncated``). ``info`` always holds
``is_success``, ``distance`` and ``error`` to the step's target [m], ``step_distance`` [m],
``ee_pos`` [m] and the task's own keys (``via_reached``; ``velocity``, ``fast``).

Version history: v0, first release (kinematic and MuJoCo backends).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from conseq.env.batch import TaskBatch, check_action
from conseq.env.robot import ACTION_DIM
from conseq.env.tasks import MAX_EPISODE_STEPS, EpisodeClock, distance_error

_ROW0 = np.array([0])


def _spaces(batch: TaskBatch) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    low, high = batch.observation_bounds()
    observation = gym.spaces.Box(low, high, dtype=np.float32)
    action = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
    return observation, action


def _reset_info(batch: TaskBatch, rows: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The step-info keys for episodes that just began (all, or those in ``rows``): nothing
    reached yet, no travel."""
    target, ee_pos = batch.task.target, batch.ee_pos
    task_info = batch.task.reset_info()
    if rows is not None:
        target, ee_pos = target[rows], ee_pos[rows]
        task_info = {k: v[rows] for k, v in task_info.items()}
    d, e = distance_error(ee_pos, target)
    info = {
        "is_success": np.zeros(len(ee_pos), dtype=bool),
        "distance": d,
        "error": e,
        "step_distance": np.zeros(len(ee_pos)),
        "ee_pos": ee_pos.copy(),
    }
    info.update(task_info)
    return info


class UR5eTaskEnv(gym.Env):
    """One UR5e arm on one task (see the module docstring for spaces and rewards).

    Args:
        task: 'reach', 'via_point' or 'velocity'.
        backend: 'kinematic' (exact, default) or 'mujoco' (physics).
        render_mode: None or 'rgb_array' (a matplotlib drawing of arm, path, goal and box).
        backend_options: keyword arguments of the backend (e.g. the MuJoCo ``mode``).
        **task_options: task keyword arguments (``goal_relative``, ``action_space``;
            ``phase_in_obs`` for the via-point task).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str = "reach",
        backend: str = "kinematic",
        render_mode: str | None = None,
        backend_options: dict | None = None,
        **task_options: Any,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: rgb_array or None")
        self._batch = TaskBatch(task, 1, backend, task_options, backend_options)
        self.observation_space, self.action_space = _spaces(self._batch)
        self.render_mode = render_mode
        self._started = False
        self._path: list[np.ndarray] = []

    @property
    def batch(self) -> TaskBatch:
        """The array engine (one row) behind this environment."""
        return self._batch

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._batch.reset(_ROW0, [self.np_random])
        self._started = True
        self._path = [self._batch.ee_pos[0].copy()]
        return self._batch.observation()[0], _row0(_reset_info(self._batch))

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        clipped = check_action(action, (ACTION_DIM,))
        reward, terminated, success, info = self._batch.step(clipped[None])
        info["is_success"] = success
        info = _row0(info)
        if self.render_mode is not None:
            self._path.append(info["ee_pos"].copy())
        return self._batch.observation()[0], reward.item(), terminated.item(), False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        markers, path = self._batch.task.markers(0), np.asarray(self._path)
        backend_render = getattr(self._batch.backend, "render", None)
        if backend_render is not None:  # a simulator with its own renderer (MuJoCo)
            return backend_render(markers, path)
        from conseq.env.render import draw_scene

        return draw_scene(self._batch.q[0], path, markers)


def _row0(info: dict[str, np.ndarray]) -> dict:
    """Row 0 of a one-row batch info: Python scalars, and views of the (fresh) per-step arrays
    for vector entries such as ``ee_pos`` (the batch never keeps those arrays)."""
    return {k: v.item() if v.ndim == 1 else v[0] for k, v in info.items()}


class UR5eTaskVectorEnv(VectorEnv):
    """``num_envs`` arms on one task, stepped together as arrays.

    Seeding ``reset(seed=s)`` seeds environment i with ``s + i``, which reproduces exactly the
    single environments ``UR5eTaskEnv`` reset with those seeds. Finished episodes restart
    automatically as Gymnasium's ``autoreset_mode`` says: ``NEXT_STEP`` (default: the next step
    returns the new episode's first observation, reward 0, and ignores its action) or
    ``SAME_STEP`` (the same step returns the new observation; the last observation and info of
    the ended episode are in ``info['final_obs']`` (N, dim) and ``info['final_info']``, masked by
    ``info['_final_obs']``).

    Args:
        num_envs: number of arms N.
        task, backend, backend_options, **task_options: as for :class:`UR5eTaskEnv`.
        max_episode_steps: truncation length (50).
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` or ``AutoresetMode.SAME_STEP``.
    """

    def __init__(
        self,
        num_envs: int,
        task: str = "reach",
        backend: str = "kinematic",
        max_episode_steps: int = MAX_EPISODE_STEPS,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        backend_options: dict | None = None,
        render_mode: str | None = None,
        **task_options: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError("the vector environment does not render; render a single UR5eTaskEnv")
        autoreset_mode = AutoresetMode(autoreset_mode)
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"unsupported autoreset_mode {autoreset_mode}; use NEXT_STEP or SAME_STEP")
        self.num_envs = num_envs
        self.metadata = {"autoreset_mode": autoreset_mode}
        self.max_episode_steps = max_episode_steps
        self._batch = TaskBatch(task, num_envs, backend, task_options, backend_options)
        self.single_observation_space, self.single_action_space = _spaces(self._batch)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs: list[np.random.Generator] | None = None
        self._clock = EpisodeClock(num_envs, max_episode_steps)
        self._needs_reset = np.zeros(num_envs, dtype=bool)
        self._all_rows = np.arange(num_envs)

    @property
    def batch(self) -> TaskBatch:
        """The array engine behind this environment."""
        return self._batch

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            if self._rngs is None:
                self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        else:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"need {self.num_envs} seeds, got {len(seeds)}")
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._restart(self._all_rows)
        self._needs_reset[:] = False
        return self._batch.observation(), _reset_info(self._batch)

    def _restart(self, rows: np.ndarray) -> None:
        self._batch.reset(rows, [self._rngs[i] for i in rows])
        self._clock.restart(rows)

    def step(self, actions):
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        clipped = check_action(actions, (self.num_envs, ACTION_DIM))
        restarting = self._needs_reset
        if self.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP and restarting.any():
            clipped[restarting] = 0.0
        reward, terminated, success, info = self._batch.step(clipped)
        info["is_success"] = success.copy() if success is terminated else success
        # As gymnasium's TimeLimit (and so the single env through gymnasium.make): the last step
        # is truncated even when it also terminates.
        truncated = self._clock.tick()
        ended = terminated | truncated
        if self.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP:
            if restarting.any():
                rows = np.flatnonzero(restarting)
                self._restart(rows)
                for key, value in _reset_info(self._batch, rows).items():
                    info[key][rows] = value
                reward[rows] = 0.0
                terminated[rows] = truncated[rows] = ended[rows] = False
            self._needs_reset = ended
            return self._batch.observation(), reward, terminated, truncated, info
        if ended.any():
            # As gymnasium's SyncVectorEnv: ended rows report the new episode's reset info, the
            # ended episode's last observation and info go to final_obs and final_info.
            final_info = {k: v.copy() for k, v in info.items()}
            final_obs = self._batch.observation()
            rows = np.flatnonzero(ended)
            self._restart(rows)
            for key, value in _reset_info(self._batch, rows).items():
                info[key][rows] = value
            info["final_info"] = final_info
            info["_final_info"] = ended.copy()
            info["final_obs"] = final_obs
            info["_final_obs"] = ended.copy()
        return self._batch.observation(), reward, terminated, truncated, info
