"""conseq: consequential action selection for reinforcement learning on a UR5e arm.

Importing the package registers the Gymnasium environments ``conseq/UR5eReach-v0``,
``conseq/UR5eViaPoint-v0`` and ``conseq/UR5eVelocity-v0`` (see :mod:`conseq.envs`).
"""

from importlib.metadata import PackageNotFoundError, version

import gymnasium as gym

try:
    __version__ = version("conseq")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0"

#: Gymnasium id of each task name.
ENV_IDS = {
    "reach": "conseq/UR5eReach-v0",
    "via_point": "conseq/UR5eViaPoint-v0",
    "velocity": "conseq/UR5eVelocity-v0",
}

from conseq.tasks import MAX_EPISODE_STEPS  # noqa: E402

for _task, _env_id in ENV_IDS.items():
    if _env_id not in gym.registry:
        gym.register(
            id=_env_id,
            entry_point="conseq.envs:UR5eTaskEnv",
            vector_entry_point="conseq.envs:UR5eTaskVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"task": _task},
        )
