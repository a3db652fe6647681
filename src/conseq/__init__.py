"""conseq: consequential action selection for reinforcement learning on a UR5e arm.

Importing the package registers the Gymnasium environments ``conseq/UR5eReach-v0``,
``conseq/UR5eViaPoint-v0`` and ``conseq/UR5eVelocity-v0`` (see :mod:`conseq.env.envs`).
"""

from importlib.metadata import PackageNotFoundError, version

import gymnasium as gym

try:
    __version__ = version("conseq")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0"

from conseq.env.tasks import MAX_EPISODE_STEPS, TASKS


def register_env(task: str) -> str:
    """Register the Gymnasium id (``env_id``) of the task class named ``task`` (an added task:
    :func:`conseq.env.tasks.register_task`) and return it; the shipped tasks' ids are registered on
    import. ValueError where the class has no ``env_id``."""
    env_id = TASKS[task].env_id
    if env_id is None:
        raise ValueError(f"task {task!r} has no env_id to register")
    if env_id not in gym.registry:
        gym.register(
            id=env_id,
            entry_point="conseq.env.envs:UR5eTaskEnv",
            vector_entry_point="conseq.env.envs:UR5eTaskVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"task": task},
        )
    return env_id


#: Gymnasium id of each shipped task name.
ENV_IDS = {task: register_env(task) for task in TASKS}
