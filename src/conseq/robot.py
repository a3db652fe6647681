"""UR5e kinematics: DH parameters, joint limits, workspace box and batched forward kinematics.

All lengths are metres, all angles radians. Positions are expressed in the ROS ``base_link``
frame (x forward), which is the DH base frame turned by pi about z:
``p_base_link = (-x_DH, -y_DH, z_DH)``. The end-effector point is the flange (``tool0``).

Only the first three joints (shoulder_pan, shoulder_lift, elbow) move. The three wrist joints
are held at :data:`WRIST_POSE` = (0, 0, 0) rad, the pose of the check values in
``UR5E_FACTS.md``; with it the flange position has the closed form of :func:`flange_position`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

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

#: Joint change [rad] per unit of action.
ACTION_SCALE = 0.125

# Closed-form constants of the flange position with the wrists at WRIST_POSE = 0.
_UPPER_ARM = -DH_A[1]  # 0.425 m
_FOREARM = -DH_A[2]  # 0.3922 m
_WRIST_DROP = DH_D[4]  # 0.0997 m, wrist_2 offset along the forearm's normal
_LATERAL = DH_D[3] + DH_D[5]  # 0.2329 m, sideways offset of the flange
_BASE_HEIGHT = DH_D[0]  # 0.1625 m


# Per-column factors of the closed form: (L*cos q1, U*cos q2, F*cos q23) and the same with sin.
_LEVERS = np.array([_LATERAL, _UPPER_ARM, _FOREARM])
# 0-d arrays: ufuncs take them as fast as arrays, faster than Python or NumPy scalars.
_WRIST_DROP_0D = np.array(_WRIST_DROP)
_BASE_HEIGHT_0D = np.array(_BASE_HEIGHT)


def flange_position(q: np.ndarray) -> np.ndarray:
    """Flange position [m] in base_link for joint angles ``q`` [rad] of shape (..., 3).

    Closed form of the DH chain with the wrists at (0, 0, 0); agrees with :func:`frame_positions`
    to rounding. Elementwise only, so one row gives the same bits in any batch. With
    q23 = q2 + q3 and r = 0.425 cos q2 + 0.3922 cos q23 - 0.0997 sin q23 (the reach in the arm's
    plane): x = r cos q1 - 0.2329 sin q1, y = r sin q1 + 0.2329 cos q1,
    z = 0.1625 - 0.425 sin q2 - 0.3922 sin q23 - 0.0997 cos q23.
    """
    # Few, whole-array operations: this runs in every environment step.
    angle = np.array(q, dtype=np.float64)  # (q1, q2, q23)
    np.add(angle[..., 1], angle[..., 2], out=angle[..., 2])
    s, c = np.sin(angle), np.cos(angle)
    ls, lc = s * _LEVERS, c * _LEVERS  # (L s1, U s2, F s23), (L c1, U c2, F c23)
    s1, c1 = s[..., 0], c[..., 0]
    radial = lc[..., 1] + lc[..., 2] - _WRIST_DROP_0D * s[..., 2]
    out = np.empty(angle.shape)
    np.subtract(c1 * radial, ls[..., 0], out=out[..., 0])
    np.add(s1 * radial, lc[..., 0], out=out[..., 1])
    np.subtract(_BASE_HEIGHT_0D - ls[..., 1] - ls[..., 2], _WRIST_DROP_0D * c[..., 2], out=out[..., 2])
    return out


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


def clip_joints(q: np.ndarray) -> np.ndarray:
    """Joint angles clipped to the hard limits."""
    return np.minimum(np.maximum(q, JOINT_LOW), JOINT_HIGH)


def in_workspace(p: np.ndarray) -> np.ndarray:
    """Whether flange positions ``p`` (..., 3) lie inside the workspace box (bounds included)."""
    return np.all((p >= WORKSPACE_LOW) & (p <= WORKSPACE_HIGH), axis=-1)


#: Accept rule for :func:`sample_joints`: (rows, q (m, B, 3), p (m, B, 3)) -> bool (m, B).
AcceptRule = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

#: Candidates drawn per generator call in :func:`sample_joints`.
SAMPLE_BLOCK = 32
_JOINT_RANGE = JOINT_HIGH - JOINT_LOW


def sample_joints(
    rngs: Sequence[np.random.Generator],
    accept: AcceptRule | None = None,
    block: int = SAMPLE_BLOCK,
) -> np.ndarray:
    """Draw one valid joint vector per generator; returns (len(rngs), 3) [rad].

    Each generator draws blocks of ``block`` uniform candidates within the joint limits; the first
    candidate whose flange lies in the workspace box (and passes ``accept``, if given) is taken, and
    a new block is drawn only when none qualifies. Row i depends on ``rngs[i]`` alone, so sampling
    for many environments at once gives the same values as sampling for each one by itself.
    ``accept`` receives the row indices into ``rngs`` so it can look up per-row data (a goal).
    """
    out = np.empty((len(rngs), 3))
    pending = np.arange(len(rngs))
    while pending.size:
        # rng.random + scaling gives the same bits as rng.uniform(JOINT_LOW, JOINT_HIGH), which
        # validates its array bounds on every call (the cost of vector-env resets).
        u = np.empty((pending.size, block, 3))
        for row, i in enumerate(pending):
            rngs[i].random(out=u[row])
        q = JOINT_LOW + _JOINT_RANGE * u
        p = flange_position(q)
        ok = in_workspace(p)
        if accept is not None:
            ok &= accept(pending, q, p)
        found = ok.any(axis=1)
        first = ok.argmax(axis=1)
        out[pending[found]] = q[found, first[found]]
        pending = pending[~found]
    return out
