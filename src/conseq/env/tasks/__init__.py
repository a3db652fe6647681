"""The tasks: one module each (reach, via_point, velocity) on the base of :mod:`conseq.env.tasks.base`.

:data:`TASKS` maps each task's name to its class; :func:`register_task` adds one (a task written
in its own module, as the three here are: reward, termination, observation, goal layout and
planner guide together), which the environments, configs, trainer, planner and HER then take by
name. The public names of the task modules are re-exported here.
"""

from __future__ import annotations

from conseq.env.tasks.base import (
    GOAL_TOLERANCE,
    MAX_EPISODE_STEPS,
    EpisodeClock,
    Task,
    distance,
    distance_error,
    error,
)
from conseq.env.tasks.reach import ReachTask, reach_reward
from conseq.env.tasks.velocity import FAST_STEP_DISTANCE, MAX_STEP_DISTANCE, VelocityTask, velocity_reward
from conseq.env.tasks.via_point import VIA_DISTANCE_RANGE, VIA_TOLERANCE, ViaPointTask, via_point_reward

#: Task name -> task class, in the thesis's order.
TASKS: dict[str, type[Task]] = {}


def register_task(cls: type[Task]) -> type[Task]:
    """Add a task class under its ``name`` (usable as a class decorator); ValueError where another
    class has the name. Its ``env_id``, if any, is registered with Gymnasium on import of
    :mod:`conseq` (the shipped tasks) or by :func:`conseq.register_env` (added ones)."""
    other = TASKS.get(cls.name)
    if other is not None and other is not cls:
        raise ValueError(f"task name {cls.name!r} is taken by {other.__module__}.{other.__qualname__}")
    TASKS[cls.name] = cls
    return cls


for _task in (ReachTask, ViaPointTask, VelocityTask):
    register_task(_task)


def make_task(name: str, num_envs: int, **options) -> Task:
    """Build a task by name (:data:`TASKS`)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[name](num_envs, **options)


__all__ = [
    "FAST_STEP_DISTANCE",
    "GOAL_TOLERANCE",
    "MAX_EPISODE_STEPS",
    "MAX_STEP_DISTANCE",
    "TASKS",
    "VIA_DISTANCE_RANGE",
    "VIA_TOLERANCE",
    "EpisodeClock",
    "ReachTask",
    "Task",
    "VelocityTask",
    "ViaPointTask",
    "distance",
    "distance_error",
    "error",
    "make_task",
    "reach_reward",
    "register_task",
    "velocity_reward",
    "via_point_reward",
]
