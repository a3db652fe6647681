"""The action's consequence as critic input (``sac.step_features``): the predicted flange step.

The thesis uses a model of the arm to *select* actions whose effect is large (conseq.selection).
Here the same exact kinematics *inform the value*: the critics see, next to the observation and
the action, the flange step [m] that the action produces (the environment's joint update,
``clip(theta + 0.125 a)``, then forward kinematics), as three displacements and their length.
A task whose reward has a threshold on that step (velocity: more than 0.07 m) then has its cliff
at a fixed value of one input, instead of at a curved surface the critic must learn from joint
angles. It is differentiable, so the actor's gradient sees it too.

Torch, batched over leading dimensions; reads theta 1-3 and the flange xyz from the first six
observation entries, the layout of every task (``conseq.batch.TaskBatch.observation``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from conseq import robot

#: Inputs added to each critic: the step's x, y, z and its length.
NUM_STEP_FEATURES = 4
#: Factor on the features [1/m]: steps of up to about 0.15 m become numbers of order 1.
FEATURE_SCALE = 10.0


def flange_position(q: Tensor) -> Tensor:
    """:func:`conseq.robot.flange_position` in torch: flange xyz [m] (..., 3) for joint angles
    ``q`` [rad] (..., 3), same closed form (tests check the two agree)."""
    q1, q2, q23 = q[..., 0], q[..., 1], q[..., 1] + q[..., 2]
    s1, c1, s23, c23 = q1.sin(), q1.cos(), q23.sin(), q23.cos()
    radial = robot._UPPER_ARM * q2.cos() + robot._FOREARM * c23 - robot._WRIST_DROP * s23
    x = c1 * radial - robot._LATERAL * s1
    y = s1 * radial + robot._LATERAL * c1
    z = robot._BASE_HEIGHT - robot._UPPER_ARM * q2.sin() - robot._FOREARM * s23 - robot._WRIST_DROP * c23
    return torch.stack([x, y, z], dim=-1)


def predicted_step(obs: Tensor, action: Tensor) -> Tensor:
    """The flange displacement [m] (..., 3) that ``action`` (..., 3) in [-1, 1] causes from the
    state in ``obs`` (..., >= 6): the kinematic backend's joint update and clip, then FK."""
    theta, flange = obs[..., :3], obs[..., 3:6]
    low = torch.as_tensor(robot.JOINT_LOW, dtype=obs.dtype, device=obs.device)
    high = torch.as_tensor(robot.JOINT_HIGH, dtype=obs.dtype, device=obs.device)
    target = torch.clamp(theta + robot.ACTION_SCALE * action, low, high)
    return flange_position(target) - flange


def step_features(obs: Tensor, action: Tensor) -> Tensor:
    """Critic inputs (..., :data:`NUM_STEP_FEATURES`): the predicted step and its length, scaled
    by :data:`FEATURE_SCALE`."""
    step = predicted_step(obs, action)
    length = step.pow(2).sum(dim=-1, keepdim=True).add(1e-12).sqrt()
    return FEATURE_SCALE * torch.cat([step, length], dim=-1)
