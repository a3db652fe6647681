"""An SB3 ``VecEnv`` over the native vector environment: N arms stepped as arrays, for
Stable-Baselines3's learners (``make_vec_env``; re-exported by :mod:`conseq.deploy.sb3`)::

    from conseq.deploy.sb3 import make_vec_env
    venv = make_vec_env("conseq/UR5eReach-v0", n_envs=64, seed=0)
    model = stable_baselines3.SAC("MlpPolicy", venv)

It keeps SB3's semantics, and steps what SB3's ``DummyVecEnv`` over the same Gymnasium
environments would, observation for observation (tested): finished episodes restart at once, the
returned observation is the new episode's first and the ended one's last is
``infos[i]["terminal_observation"]``, whose info is the final step's (``is_success``, ...) with
``TimeLimit.truncated`` (truncated and not terminated); ``seed(s)`` seeds environment i with s + i
at the next ``reset()``, which returns the observations only (``reset_infos`` holds the infos).
With ``goal_dict=True`` observations are goal dictionaries (:mod:`conseq.env.goals`) and
``env_method("compute_reward", ...)`` scores goals, as SB3's ``HerReplayBuffer`` needs.

The N environments share one engine, so ``get_attr`` returns the engine's attribute once per
index, ``env_method`` calls the engine's method (or the goal layout's) once per index,
``set_attr`` sets it for all at once (``indices=None``), and ``env_is_wrapped`` is False (no
Gymnasium wrappers). It does not render (the vector environment does not).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from conseq import ENV_IDS
from conseq.env.envs import UR5eTaskVectorEnv
from conseq.env.goals import GoalLayout, make_goal_layout
from conseq.env.tasks import TASKS
from conseq.run.config import check_options

#: The goal-env methods ``env_method`` finds on the goal layout.
_GOAL_METHODS = ("compute_reward", "compute_terminated", "compute_truncated")


class ConseqVecEnv(VecEnv):
    """SB3 VecEnv of ``num_envs`` arms on one task (see the module docstring).

    Args:
        task: 'reach', 'via_point' or 'velocity'.
        num_envs: number of arms N.
        backend, backend_options, task_options: as for :class:`conseq.env.envs.UR5eTaskVectorEnv`.
        goal_dict: goal-dictionary observations (:mod:`conseq.env.goals`).
    """

    def __init__(
        self,
        task: str,
        num_envs: int,
        backend: str = "kinematic",
        backend_options: dict | None = None,
        task_options: dict | None = None,
        goal_dict: bool = False,
    ) -> None:
        self.vector_env = UR5eTaskVectorEnv(
            num_envs,
            task,
            backend,
            autoreset_mode=AutoresetMode.SAME_STEP,
            backend_options=backend_options,
            **(task_options or {}),
        )
        self._batch = self.vector_env.batch
        #: The goal layout (None without goal dictionaries).
        self.goals: GoalLayout | None = make_goal_layout(self._batch.task) if goal_dict else None
        space = self.vector_env.single_observation_space
        observation_space = self.goals.spaces(space) if self.goals else space
        super().__init__(num_envs, observation_space, self.vector_env.single_action_space)
        self._actions: np.ndarray | None = None
        self._no_phase = np.zeros(num_envs)

    def reset(self) -> VecEnvObs:
        seeds = self._seeds
        if any(s is None for s in seeds) and any(s is not None for s in seeds):
            raise ValueError(f"seed all environments or none, got seeds {seeds}")
        obs, info = self.vector_env.reset(seed=None if seeds[0] is None else list(seeds))
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = _rows(info, self.num_envs)
        return self._observe(obs, self._no_phase, self._desired())

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("call step_async() before step_wait()")
        task = self._batch.task
        phase, desired = (task.phase(), self._desired()) if self.goals else (None, None)
        obs, reward, terminated, truncated, info = self.vector_env.step(self._actions)
        self._actions = None
        done = terminated | truncated
        # The final step's info for every row (the reset rows' info is their new episode's).
        step_info = info.get("final_info", info)
        columns = {k: v for k, v in step_info.items() if not k.startswith("_")}
        columns["TimeLimit.truncated"] = truncated & ~terminated
        infos = _rows(columns, self.num_envs)
        ended = np.flatnonzero(done)
        if len(ended):
            final_obs = info["final_obs"][ended]
            if self.goals:
                final = self.goals.observe(
                    final_obs,
                    step_info["ee_pos"][ended],
                    step_info["step_distance"][ended],
                    phase[ended],
                    desired[ended],
                )
                terminal = [{k: v[j] for k, v in final.items()} for j in range(len(ended))]
                phase = np.where(done, 0.0, phase)
            else:
                terminal = list(final_obs)
            reset_info = {k: v[ended] for k, v in info.items() if k in step_info and not k.startswith("_")}
            for j, (i, row) in enumerate(zip(ended.tolist(), _rows(reset_info, len(ended)))):
                infos[i]["terminal_observation"] = terminal[j]
                self.reset_infos[i] = row
        observation = self._observe(obs, phase, self._desired())
        return observation, reward.astype(np.float32), done, infos

    def _desired(self) -> np.ndarray | None:
        return self.goals.desired(self._batch.task) if self.goals else None

    def _observe(self, obs: np.ndarray, phase: np.ndarray | None, desired: np.ndarray | None) -> VecEnvObs:
        if self.goals is None:
            return obs
        batch = self._batch
        return self.goals.observe(obs, batch.ee_pos, batch.step_distance, phase, desired)

    def close(self) -> None:
        self.vector_env.close()

    def _owner(self, name: str) -> Any:
        """The goal layout's method ``name`` or the engine's attribute (AttributeError if neither)."""
        if self.goals is not None and name in _GOAL_METHODS:
            return getattr(self.goals, name)
        return getattr(self.vector_env, name)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = self._owner(attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
            raise ValueError(
                f"the {self.num_envs} environments share one engine: set_attr({attr_name!r}) sets all "
                f"of them (indices=None), got indices {indices}"
            )
        setattr(self.vector_env, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        method = self._owner(method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def _rows(info: dict[str, np.ndarray], n: int) -> list[dict[str, Any]]:
    """Per-environment info dicts from batch info arrays, as the single environment gives them:
    Python scalars for per-environment values, rows (views) for vectors such as ``ee_pos``."""
    keys = list(info)
    columns: list[Sequence[Any]] = [v.tolist() if v.ndim == 1 else list(v) for v in info.values()]
    if not keys:
        return [{} for _ in range(n)]
    return [dict(zip(keys, values)) for values in zip(*columns)]


def make_vec_env(
    env_id: str,
    n_envs: int,
    seed: int | None = None,
    *,
    goal_dict: bool = False,
    monitor: bool = True,
    backend: str = "kinematic",
    backend_options: dict | None = None,
    **task_options: Any,
) -> VecEnv:
    """An SB3 VecEnv of ``n_envs`` arms on the task ``env_id`` (``conseq/UR5e...-v0``).

    Args:
        seed: seeds environment i with ``seed + i`` at the first reset (None: random).
        goal_dict: goal-dictionary observations for HER (:mod:`conseq.env.goals`).
        monitor: wrap in SB3's ``VecMonitor`` (episode returns and lengths in ``infos``, as SB3's
            own ``make_vec_env`` does with ``Monitor``).
        backend, backend_options: as for :class:`conseq.env.envs.UR5eTaskVectorEnv`.
        **task_options: the task's options (``phase_in_obs``, ``goal_relative``).

    Raises ValueError for an unknown id, ``n_envs`` < 1, an unknown task option or a bad seed.
    """
    tasks = {v: k for k, v in ENV_IDS.items()}
    if env_id not in tasks:
        raise ValueError(f"unknown env id {env_id!r}; valid ids: {', '.join(tasks)}")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    task = tasks[env_id]
    check_options(TASKS[task], task_options, "task_options", f"task {task!r}")
    venv: VecEnv = ConseqVecEnv(task, int(n_envs), backend, backend_options, task_options, goal_dict)
    if seed is not None:
        venv.seed(int(seed))
    return VecMonitor(venv) if monitor else venv
