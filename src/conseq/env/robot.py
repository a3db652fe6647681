"""UR5e kinematics: DH parameters, joint limits, workspace box, the joint step, forward kinematics
(NumPy and torch), inverse kinematics, and the observation's leading columns.

All lengths are metres, all angles radians. Positions are expressed in the ROS ``base_link``
frame (x forward), which is the DH base frame turned by pi about z:
``p_base_link = (-x_DH, -y_DH, z_DH)``. The end-effector point is the flange (``tool0``).

Only the first three joints (shoulder_pan, shoulder_lift, elbow) move. The three wrist joints
are held at :data:`WRIST_POSE` = (0, 0, 0) rad, the pose of the check values in
``UR5E_FACTS.md``; with it the flange position has the closed form of :func:`flange_position`
(:func:`flange_position_torch` in torch) and its inverse, :func:`inverse_kinematics`.

One environment step moves the joints by :func:`joint_step` (:func:`joint_step_torch`) in the
joint action space, or by :func:`task_step` in the task action space (a flange displacement solved
by :func:`nearest_inverse_kinematics`); :func:`step_targets` picks one by the action space's name
and :func:`step_flange` is where that step takes the flange.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from torch import Tensor

#: Standard DH parameters (a [m], d [m], alpha [rad]) of the six joints, base to flange.
DH_A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
DH_D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow")
#: Fixed angles [rad] of wrist_1, wrist_2, wrist_3.
WRIST_POSE = np.array([0.0, 0.0, 0.0])

#: Hard joint limits [rad] of the three active joints (thesis Table A.2).
JOINT_LOW = np.array([-0.8, -2.5, 0.0])
JOINT_HIGH = np.array([1.3, -0.2, 2.5])

#: Workspace box [m] in base_link that sampled flange positions must lie in (thesis Table A.1).
WORKSPACE_LOW = np.array([0.01, -0.3, 0.242])
WORKSPACE_HIGH = np.array([0.8, 0.8, 0.842])
#: Bound [m] on every flange coordinate: the arm's reach from the base plus margin.
EE_BOUND = np.full(3, 1.5)

#: Joint change [rad] per unit of action.
ACTION_SCALE = 0.125
#: Action size: one joint change per actuated joint (:data:`JOINT_NAMES`).
ACTION_DIM = len(JOINT_NAMES)
#: Flange displacement [m] per unit of a task-space action, per axis: the scale at which uniform
#: random actions make as many Brownian steps (< BROWNIAN_STEP) as in joint space (docs/action_spaces.md).
TASK_ACTION_SCALE = 0.055
#: The action spaces (task option ``action_space``): "joint", a change of ACTION_SCALE rad per unit
#: of each joint (the thesis's), or "task", a flange displacement of TASK_ACTION_SCALE m per unit
#: reached through inverse kinematics (:func:`task_step`).
ACTION_SPACES = ("joint", "task")
#: Flange travel [m] per step below which a step is Brownian (SPEC 6); def. 1 calls an action
#: consequential when its predicted travel exceeds it (SPEC 5, eq 3.13).
BROWNIAN_STEP = 0.05

#: Observation columns every task starts with (:meth:`conseq.env.batch.TaskBatch.observation`): the
#: joint angles theta 1-3 [rad], then the flange xyz [m]; the task's own columns follow.
JOINTS = slice(0, 3)
FLANGE = slice(3, 6)

# Closed-form constants of the flange position with the wrists at WRIST_POSE = 0.
_UPPER_ARM = -DH_A[1]  # 0.425 m
_FOREARM = -DH_A[2]  # 0.3922 m
_WRIST_DROP = DH_D[4]  # 0.0997 m, wrist_2 offset along the forearm's normal
_LATERAL = DH_D[3] + DH_D[5]  # 0.2329 m, sideways offset of the flange
_BASE_HEIGHT = DH_D[0]  # 0.1625 m


# 0-d arrays: ufuncs take them as fast as arrays, faster than Python or NumPy scalars.
_UPPER_ARM_0D, _FOREARM_0D = np.array(_UPPER_ARM), np.array(_FOREARM)
_WRIST_DROP_0D, _LATERAL_0D = np.array(_WRIST_DROP), np.array(_LATERAL)
_BASE_HEIGHT_0D = np.array(_BASE_HEIGHT)
_ACTION_SCALE_0D = np.array(ACTION_SCALE)


# Column by column rather than with reductions over the last axis: NumPy reduces a length-3 axis
# row by row, which is slow for large batches.
def norm3(diff: np.ndarray) -> np.ndarray:
    """Euclidean norm over a last axis of length 3."""
    x, y, z = diff[..., 0], diff[..., 1], diff[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance d [m] over the last axis (eq 3.4)."""
    return norm3(a - b)


def flange_position(q: np.ndarray) -> np.ndarray:
    """Flange position [m] in base_link for joint angles ``q`` [rad] of shape (..., 3).

    Closed form of the DH chain with the wrists at (0, 0, 0); agrees with :func:`frame_positions`
    to rounding. Elementwise only, so one row gives the same bits in any batch. With
    q23 = q2 + q3 and r = 0.425 cos q2 + 0.3922 cos q23 - 0.0997 sin q23 (the reach in the arm's
    plane): x = r cos q1 - 0.2329 sin q1, y = r sin q1 + 0.2329 cos q1,
    z = 0.1625 - 0.425 sin q2 - 0.3922 sin q23 - 0.0997 cos q23.
    """
    # This runs in every environment step: few whole-array operations, on a joint-major copy
    # (3, ...) whose rows are contiguous, which is fast for one arm and for large batches alike.
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 1:
        return flange_position(q[None])[0]
    angle = np.array(q.T, order="C")  # rows q1, q2, then q23
    np.add(angle[1], angle[2], out=angle[2])
    s1, s2, s23 = np.sin(angle)
    c1, c2, c23 = np.cos(angle)
    radial = _UPPER_ARM_0D * c2 + _FOREARM_0D * c23 - _WRIST_DROP_0D * s23
    out = np.empty(angle.shape[::-1])
    x, y, z = out.T
    np.subtract(c1 * radial, _LATERAL_0D * s1, out=x)
    np.add(s1 * radial, _LATERAL_0D * c1, out=y)
    np.subtract(_BASE_HEIGHT_0D - _UPPER_ARM_0D * s2 - _FOREARM_0D * s23, _WRIST_DROP_0D * c23, out=z)
    return out


def flange_position_torch(q: Tensor) -> Tensor:
    """:func:`flange_position` in torch: flange xyz [m] (..., 3) for joint angles ``q`` [rad]
    (..., 3), the same closed form in the same order of operations; differentiable."""
    import torch

    q1, q2 = q[..., 0], q[..., 1]
    q23 = q2 + q[..., 2]
    s1, s2, s23 = q1.sin(), q2.sin(), q23.sin()
    c1, c2, c23 = q1.cos(), q2.cos(), q23.cos()
    radial = _UPPER_ARM * c2 + _FOREARM * c23 - _WRIST_DROP * s23
    x = c1 * radial - _LATERAL * s1
    y = s1 * radial + _LATERAL * c1
    z = _BASE_HEIGHT - _UPPER_ARM * s2 - _FOREARM * s23 - _WRIST_DROP * c23
    return torch.stack([x, y, z], dim=-1)


def frame_positions(q: np.ndarray, wrist: np.ndarray = WRIST_POSE) -> np.ndarray:
    """Origins [m] in base_link of the base and the six DH frames, shape (..., 7, 3).

    The full chain ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; used for drawing the arm and
    as the reference the closed form is tested against. Row 6 is the flange.
    """
    q = np.asarray(q, dtype=np.float64)
    theta = np.concatenate([q, np.broadcast_to(wrist, q.shape[:-1] + (3,))], axis=-1)
    transform = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
    origins = [transform[..., :3, 3].copy()]
    for i in range(6):
        c, s = np.cos(theta[..., i]), np.sin(theta[..., i])
        ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
        link = np.zeros(q.shape[:-1] + (4, 4))
        link[..., 0, :] = np.stack([c, -s * ca, s * sa, DH_A[i] * c], axis=-1)
        link[..., 1, :] = np.stack([s, c * ca, -c * sa, DH_A[i] * s], axis=-1)
        link[..., 2, 1], link[..., 2, 2], link[..., 2, 3] = sa, ca, DH_D[i]
        link[..., 3, 3] = 1.0
        transform = transform @ link
        origins.append(transform[..., :3, 3].copy())
    points = np.stack(origins, axis=-2)
    points[..., 0] *= -1.0  # DH base -> base_link: rotate by pi about z
    points[..., 1] *= -1.0
    return points


# Wrist_2's offset folded into the forearm: the elbow-to-flange length [m] in the arm's plane and
# its angle [rad] off the forearm.
_ELBOW_REACH = float(np.hypot(_FOREARM, _WRIST_DROP))
_ELBOW_ANGLE = float(np.arctan2(_WRIST_DROP, _FOREARM))


def inverse_kinematics(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All joint solutions [rad] of flange positions ``p`` (N, 3) [m] inside the joint limits.

    Returns ``(q, ok)``: q (N, 4, 3) the four branches (two shoulder-pan, two elbow) of
    :func:`flange_position`'s closed form, with angles wrapped into the limits where possible; ok
    (N, 4) whether a branch lies inside the limits and reproduces p (to 1e-9 m).
    """
    p = np.asarray(p, dtype=np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    rr = np.sqrt(np.maximum(x * x + y * y - _LATERAL * _LATERAL, 0.0))
    h = _BASE_HEIGHT - z
    sols = []
    for sign_r, sign_e in itertools.product((1.0, -1.0), (1.0, -1.0)):
        r = sign_r * rr
        q1 = np.arctan2(y, x) - np.arctan2(_LATERAL, r)
        cos_b = np.clip(
            (r * r + h * h - _UPPER_ARM * _UPPER_ARM - _ELBOW_REACH * _ELBOW_REACH)
            / (2 * _UPPER_ARM * _ELBOW_REACH),
            -1.0,
            1.0,
        )
        beta = sign_e * np.arccos(cos_b)  # q3 + elbow angle
        q3 = beta - _ELBOW_ANGLE
        elbow = np.arctan2(_ELBOW_REACH * np.sin(beta), _UPPER_ARM + _ELBOW_REACH * np.cos(beta))
        q2 = np.arctan2(h, r) - elbow
        sols.append(np.stack([q1, q2, q3], axis=-1))
    q = np.stack(sols, axis=1)
    # Wrap each angle by 2 pi into [low, low + 2 pi); the limits span less than 2 pi.
    q = JOINT_LOW + np.mod(q - JOINT_LOW, 2 * np.pi)
    inside = np.all((q >= JOINT_LOW) & (q <= JOINT_HIGH), axis=-1)
    exact = np.linalg.norm(flange_position(q) - p[:, None, :], axis=-1) < 1e-9
    return q, inside & exact


def clip_joints(q: np.ndarray) -> np.ndarray:
    """Joint angles [rad] clipped to the hard limits."""
    return np.minimum(np.maximum(q, JOINT_LOW), JOINT_HIGH)


def joint_step(q: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The environment's joint update: targets [rad] ``clip_joints(q + ACTION_SCALE * action)``.

    ``q`` [rad] and ``action`` (in [-1, 1]; not clipped here) broadcast against each other, last
    axis 3. Returns a new array (float64 for float inputs) with the bits of that formula.
    """
    target = q + _ACTION_SCALE_0D * action
    np.maximum(target, JOINT_LOW, out=target)  # clip_joints, in place
    return np.minimum(target, JOINT_HIGH, out=target)


def check_action_space(name: object) -> str:
    """``name`` if it is one of :data:`ACTION_SPACES`, else ValueError listing them."""
    if not isinstance(name, str) or name not in ACTION_SPACES:
        raise ValueError(f"unknown action space {name!r}; valid action spaces: {', '.join(ACTION_SPACES)}")
    return name


def flange_jacobian(q: np.ndarray) -> np.ndarray:
    """d flange_position / d q [m/rad] at joint angles ``q`` (..., 3): shape (..., 3, 3), row i
    the flange coordinate, column j the joint (the derivative of :func:`flange_position`'s closed
    form)."""
    q = np.asarray(q, dtype=np.float64)
    q1, q2 = q[..., 0], q[..., 1]
    q23 = q2 + q[..., 2]
    s1, s2, s23 = np.sin(q1), np.sin(q2), np.sin(q23)
    c1, c2, c23 = np.cos(q1), np.cos(q2), np.cos(q23)
    radial = _UPPER_ARM * c2 + _FOREARM * c23 - _WRIST_DROP * s23
    d_radial_3 = -_FOREARM * s23 - _WRIST_DROP * c23
    d_radial_2 = -_UPPER_ARM * s2 + d_radial_3
    d_z_3 = -_FOREARM * c23 + _WRIST_DROP * s23
    jac = np.empty(q.shape + (3,))
    jac[..., 0, 0] = -s1 * radial - _LATERAL * c1
    jac[..., 1, 0] = c1 * radial - _LATERAL * s1
    jac[..., 2, 0] = 0.0
    jac[..., 0, 1], jac[..., 1, 1] = c1 * d_radial_2, s1 * d_radial_2
    jac[..., 0, 2], jac[..., 1, 2] = c1 * d_radial_3, s1 * d_radial_3
    jac[..., 2, 1] = -_UPPER_ARM * c2 + d_z_3
    jac[..., 2, 2] = d_z_3
    return jac


def flange_hessian(q: np.ndarray) -> np.ndarray:
    """Second derivatives d2 flange_position / dq_i dq_j [m/rad^2] at ``q`` (..., 3): shape
    (..., 3, 3, 3), index [..., k, i, j] for flange coordinate k."""
    q = np.asarray(q, dtype=np.float64)
    q1, q2 = q[..., 0], q[..., 1]
    q23 = q2 + q[..., 2]
    s1, s2, s23 = np.sin(q1), np.sin(q2), np.sin(q23)
    c1, c2, c23 = np.cos(q1), np.cos(q2), np.cos(q23)
    radial = _UPPER_ARM * c2 + _FOREARM * c23 - _WRIST_DROP * s23
    r3 = -_FOREARM * s23 - _WRIST_DROP * c23  # d radial / d q3
    r2 = -_UPPER_ARM * s2 + r3
    r33 = -_FOREARM * c23 + _WRIST_DROP * s23  # = d2 radial / dq3^2 = dq2 dq3 = d z / d q3
    r22 = -_UPPER_ARM * c2 + r33
    x = c1 * radial - _LATERAL * s1
    y = s1 * radial + _LATERAL * c1
    hess = np.zeros(q.shape + (3, 3))
    plane = np.stack([np.stack([r22, r33], -1), np.stack([r33, r33], -1)], -2)  # (..., 2, 2)
    hess[..., 0, 0, 0], hess[..., 1, 0, 0] = -x, -y
    for k, (along, across) in enumerate(((c1, -s1), (s1, c1))):
        hess[..., k, 1:, 1:] = along[..., None, None] * plane
        hess[..., k, 0, 1] = hess[..., k, 1, 0] = across * r2
        hess[..., k, 0, 2] = hess[..., k, 2, 0] = across * r3
    hess[..., 2, 1, 1], hess[..., 2, 1, 2], hess[..., 2, 2, 1], hess[..., 2, 2, 2] = -r2, -r3, -r3, -r3
    return hess


def ik_branch(q: np.ndarray) -> np.ndarray:
    """Index (...,) of the :func:`inverse_kinematics` branch joint angles ``q`` (..., 3) lie on:
    the sign of the arm's reach in its plane (shoulder), then of q3 plus the elbow's offset angle.
    """
    q = np.asarray(q, dtype=np.float64)
    q23 = q[..., 1] + q[..., 2]
    radial = _UPPER_ARM * np.cos(q[..., 1]) + _FOREARM * np.cos(q23) - _WRIST_DROP * np.sin(q23)
    return 2 * (radial < 0) + (q[..., 2] + _ELBOW_ANGLE < 0)


#: Damped steps of :func:`nearest_reachable` at most; its damping [m] at the start, its floor, the
#: damping at which a row stops (no step brings the flange closer), and the gain [m] below which a
#: step counts as converged.
_NEAREST_ITERATIONS = 100
_NEAREST_DAMPING = 0.01
_NEAREST_DAMPING_FLOOR = 1e-3
_NEAREST_STUCK = 10.0
_NEAREST_GAIN = 1e-13


def nearest_reachable(p: np.ndarray, q_start: np.ndarray) -> np.ndarray:
    """Joint angles [rad] inside the limits whose flange is nearest flange positions ``p`` (N, 3)
    [m], searched from ``q_start`` (N, 3): projected, damped least squares (Levenberg-Marquardt
    on the joints not held at a limit, each step kept only where it brings the flange closer), so
    the result is the nearest reachable pose around ``q_start`` and never farther than it. The
    steps are damped Newton steps (the exact Hessian of the squared distance, so that convergence
    stays fast where the target is far off); a row stops when no damped step brings its flange
    closer any more."""
    q = clip_joints(np.array(q_start, dtype=np.float64))
    p = np.asarray(p, dtype=np.float64)
    error = p - flange_position(q)
    cost = norm3(error)
    damping = np.full(len(q), _NEAREST_DAMPING)
    live = np.arange(len(q))
    for _ in range(_NEAREST_ITERATIONS):
        ql, el = q[live], error[live]
        jac = flange_jacobian(ql)
        gradient = np.einsum("nij,ni->nj", jac, el)  # descent direction of |error|^2 / 2
        held = ((ql <= JOINT_LOW) & (gradient < 0)) | ((ql >= JOINT_HIGH) & (gradient > 0))
        free = ~held[:, :, None] & ~held[:, None, :]
        curvature = np.einsum("nki,nkj->nij", jac, jac) - np.einsum("nk,nkij->nij", el, flange_hessian(ql))
        curvature = np.where(free, curvature, 0.0)
        # Shifted to be positive definite (a descent step; plain Newton steps can head for a saddle).
        shift = np.maximum(-np.linalg.eigvalsh(curvature)[:, 0], 0.0) + damping[live] ** 2
        normal = curvature + shift[:, None, None] * np.eye(3)
        rhs = np.where(held, 0.0, gradient)
        trial = clip_joints(ql + np.linalg.solve(normal, rhs[..., None])[..., 0])
        trial_error = p[live] - flange_position(trial)
        trial_cost = norm3(trial_error)
        gain = cost[live] - trial_cost
        better = gain > 0
        rows = live[better]
        q[rows], error[rows], cost[rows] = trial[better], trial_error[better], trial_cost[better]
        damping[live] = np.where(
            better, np.maximum(damping[live] * 0.3, _NEAREST_DAMPING_FLOOR), damping[live] * 4
        )
        live = live[(damping[live] < _NEAREST_STUCK) & ~(better & (gain < _NEAREST_GAIN))]
        if not live.size:
            break
    return q


def nearest_inverse_kinematics(p: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Joint angles [rad] (N, 3) that put the flange at ``p`` (N, 3) [m], on the branch of
    :func:`inverse_kinematics` that ``q_ref`` (N, 3) lies on, so that the arm moves continuously
    from ``q_ref``; where that branch has no solution inside the limits (``p`` out of reach), the
    nearest reachable pose around ``q_ref`` (:func:`nearest_reachable`). The planner's closed form
    is the solver; inside the limits the result reproduces p to 1e-9 m."""
    p = np.asarray(p, dtype=np.float64)
    q_ref = np.asarray(q_ref, dtype=np.float64)
    solutions, ok = inverse_kinematics(p)
    rows = np.arange(len(p))
    branch = ik_branch(q_ref)
    q = solutions[rows, branch]
    missing = ~ok[rows, branch]
    if missing.any():
        q[missing] = nearest_reachable(p[missing], q_ref[missing])
    return q


def task_step(q: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The task-space joint update: targets [rad] (N, 3) that move the flange from
    ``flange_position(q)`` by ``TASK_ACTION_SCALE * action`` [m], the target clipped to the
    workspace box, solved by :func:`nearest_inverse_kinematics` from ``q`` (N, 3) [rad].
    ``action`` (N, 3) in [-1, 1], not clipped here; leading dimensions broadcast as for
    :func:`joint_step`."""
    q = np.asarray(q, dtype=np.float64)
    action = np.asarray(action, dtype=np.float64)
    q, action = np.broadcast_arrays(q, action)
    shape = q.shape
    q, action = q.reshape(-1, 3), action.reshape(-1, 3)
    target = np.clip(flange_position(q) + TASK_ACTION_SCALE * action, WORKSPACE_LOW, WORKSPACE_HIGH)
    return clip_joints(nearest_inverse_kinematics(target, q)).reshape(shape)


#: Action space name -> its joint update ``(q, action) -> joint targets``.
JOINT_UPDATES = {"joint": joint_step, "task": task_step}


def step_targets(q: np.ndarray, action: np.ndarray, action_space: str = "joint") -> np.ndarray:
    """The joint targets [rad] of one environment step from joints ``q`` with ``action`` in
    ``action_space`` (:data:`ACTION_SPACES`): :func:`joint_step` or :func:`task_step`."""
    return JOINT_UPDATES[check_action_space(action_space)](q, action)


def step_flange(q: np.ndarray, action: np.ndarray, action_space: str = "joint") -> np.ndarray:
    """Where one environment step takes the flange: :func:`flange_position` [m] of
    :func:`step_targets` ``(q, action, action_space)``, shape of the broadcast (..., 3)."""
    return flange_position(step_targets(q, action, action_space))


def joint_step_torch(q: Tensor, action: Tensor) -> Tensor:
    """:func:`joint_step` in torch: targets [rad] ``q + ACTION_SCALE * action`` clamped to the joint
    limits (bounds in ``q``'s dtype, on its device); differentiable inside the limits."""
    import torch

    low = torch.as_tensor(JOINT_LOW, dtype=q.dtype, device=q.device)
    high = torch.as_tensor(JOINT_HIGH, dtype=q.dtype, device=q.device)
    return torch.clamp(q + ACTION_SCALE * action, low, high)


def in_workspace(p: np.ndarray) -> np.ndarray:
    """Whether flange positions ``p`` (..., 3) lie inside the workspace box (bounds included)."""
    return np.logical_and.reduce((p >= WORKSPACE_LOW) & (p <= WORKSPACE_HIGH), axis=-1)


#: Accept rule for :func:`sample_joints`: (rows, q (m, B, 3), p (m, B, 3)) -> bool (m, B).
AcceptRule = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

#: Candidates drawn per generator call in :func:`sample_joints`.
SAMPLE_BLOCK = 32
_JOINT_RANGE = JOINT_HIGH - JOINT_LOW
_CHECK_CHUNK = 8


def sample_joints(
    rngs: Sequence[np.random.Generator],
    accept: AcceptRule | None = None,
    block: int = SAMPLE_BLOCK,
) -> np.ndarray:
    """Draw one valid joint vector per generator; returns (len(rngs), 3) [rad].

    The joint part of :func:`sample_valid`; see there.
    """
    return sample_valid(rngs, accept, block)[0]


def sample_valid(
    rngs: Sequence[np.random.Generator],
    accept: AcceptRule | None = None,
    block: int = SAMPLE_BLOCK,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw one valid joint vector per generator: joints (len(rngs), 3) [rad] and their flange
    positions (len(rngs), 3) [m] (the same bits as ``flange_position`` of the joints).

    ``accept(rows, q, p)`` gets candidates q and their flange positions p of shape (m, k, 3) for
    the generators ``rows`` and returns which of them are acceptable, (m, k) bool.

    Each generator draws blocks of ``block`` uniform candidates within the joint limits; the first
    candidate whose flange lies in the workspace box (and passes ``accept``, if given) is taken, and
    a new block is drawn only when none qualifies. Row i depends on ``rngs[i]`` alone, so sampling
    for many environments at once gives the same values as sampling for each one by itself.
    ``accept`` receives the row indices into ``rngs`` so it can look up per-row data (a goal).
    """
    out = np.empty((len(rngs), 3))
    out_p = np.empty((len(rngs), 3))
    pending = np.arange(len(rngs))
    while pending.size:
        # rng.random + scaling gives the same bits as rng.uniform(JOINT_LOW, JOINT_HIGH), which
        # validates its array bounds on every call (the cost of vector-env resets).
        u = np.empty((pending.size, block, 3))
        for row, i in enumerate(pending):
            rngs[i].random(out=u[row])
        # Check the candidates a few at a time, in order: the first valid one is usually among the
        # first few, and the result is the same as checking the whole block at once.
        open_rows = np.arange(pending.size)
        for start in range(0, block, _CHECK_CHUNK):
            cols = slice(start, start + _CHECK_CHUNK)
            draws = u[:, cols] if open_rows.size == pending.size else u[open_rows, cols]
            q = JOINT_LOW + _JOINT_RANGE * draws
            p = flange_position(q)
            ok = in_workspace(p)
            if accept is not None:
                ok &= accept(pending[open_rows], q, p)
            found = ok.any(axis=1)
            first = ok.argmax(axis=1)
            done = pending[open_rows[found]]
            out[done] = q[found, first[found]]
            out_p[done] = p[found, first[found]]
            open_rows = open_rows[~found]
            if not open_rows.size:
                break
        pending = pending[open_rows]
    return out, out_p
