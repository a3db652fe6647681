"""UR5e kinematics: forward kinematics (NumPy and torch), the joint step, inverse kinematics,
limits, workspace box and the valid-joint sampler."""

import numpy as np
import pytest
import torch

from conseq.env import robot

# Check values of UR5E_FACTS.md: q (base, shoulder, elbow) with the wrists at 0 -> flange in base_link.
CHECK_VALUES = [
    ((0.0, -np.pi / 2, np.pi / 2), (0.392, 0.233, 0.488)),
    ((0.0, -0.2, 0.0), (0.821, 0.233, 0.227)),
    ((1.3, -1.0, 1.5), (-0.084, 0.569, 0.245)),
    ((0.5, -2.0, 1.0), (-0.007, 0.261, 0.825)),
]


@pytest.mark.parametrize(("q", "flange"), CHECK_VALUES)
def test_flange_position_matches_check_values(q, flange):
    np.testing.assert_allclose(robot.flange_position(np.array(q)), flange, atol=1e-3)
    np.testing.assert_allclose(robot.frame_positions(np.array(q))[6], flange, atol=1e-3)


def test_flange_position_batched_check_values():
    q = np.array([c[0] for c in CHECK_VALUES])
    np.testing.assert_allclose(robot.flange_position(q), [c[1] for c in CHECK_VALUES], atol=1e-3)


def test_q_zero_stretches_along_x():
    p = robot.frame_positions(np.zeros(3))
    assert p[6, 0] > 0.8  # the arm reaches forward along +x of base_link
    np.testing.assert_allclose(p[0], 0.0)
    np.testing.assert_allclose(p[1], [0.0, 0.0, 0.1625], atol=1e-12)


def test_closed_form_equals_dh_chain_on_random_joints():
    rng = np.random.default_rng(0)
    q = rng.uniform(-2 * np.pi, 2 * np.pi, size=(5000, 3))
    np.testing.assert_allclose(
        robot.flange_position(q), robot.frame_positions(q)[..., 6, :], rtol=0, atol=1e-12
    )
    q3 = q.reshape(50, 100, 3)  # any leading shape
    np.testing.assert_allclose(
        robot.flange_position(q3), robot.frame_positions(q3)[..., 6, :], rtol=0, atol=1e-12
    )


def test_flange_position_row_is_batch_independent():
    rng = np.random.default_rng(1)
    q = rng.uniform(robot.JOINT_LOW, robot.JOINT_HIGH, size=(1000, 3))
    batch = robot.flange_position(q)
    for i in range(0, 1000, 37):
        assert np.array_equal(robot.flange_position(q[i]), batch[i])
        assert np.array_equal(robot.flange_position(q[i : i + 1])[0], batch[i])
    # Non-contiguous input gives the same bits.
    assert np.array_equal(robot.flange_position(np.asfortranarray(q)), batch)


def test_flange_position_does_not_modify_input():
    q = np.array([[0.1, -1.0, 1.0]])
    before = q.copy()
    robot.flange_position(q)
    assert np.array_equal(q, before)


def test_joint_limits_are_the_thesis_table():
    np.testing.assert_array_equal(robot.JOINT_LOW, [-0.8, -2.5, 0.0])
    np.testing.assert_array_equal(robot.JOINT_HIGH, [1.3, -0.2, 2.5])
    np.testing.assert_array_equal(robot.WORKSPACE_LOW, [0.01, -0.3, 0.242])
    np.testing.assert_array_equal(robot.WORKSPACE_HIGH, [0.8, 0.8, 0.842])


def test_clip_joints():
    q = np.array([[-5.0, 0.0, 3.0], [2.0, -3.0, -1.0], [0.1, -1.0, 1.0]])
    np.testing.assert_array_equal(
        robot.clip_joints(q), [[-0.8, -0.2, 2.5], [1.3, -2.5, 0.0], [0.1, -1.0, 1.0]]
    )


def _states_and_actions(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Joints within the limits (a third of them on a limit) and actions in [-1, 1] (a third of
    them at a corner of the action box), so that many steps clip."""
    rng = np.random.default_rng(seed)
    q = robot.JOINT_LOW + (robot.JOINT_HIGH - robot.JOINT_LOW) * rng.random((n, 3))
    on_limit = rng.random((n, 3)) < 1 / 3
    q = np.where(on_limit, np.where(rng.random((n, 3)) < 0.5, robot.JOINT_LOW, robot.JOINT_HIGH), q)
    a = rng.uniform(-1.0, 1.0, (n, 3))
    a[: n // 3] = np.sign(a[: n // 3])
    return q, a


def test_joint_step_is_the_clipped_joint_update():
    q, a = _states_and_actions(3000, 0)
    old = robot.clip_joints(q + robot.ACTION_SCALE * a)
    clipped = (q + robot.ACTION_SCALE * a < robot.JOINT_LOW) | (q + robot.ACTION_SCALE * a > robot.JOINT_HIGH)
    assert clipped.any(axis=1).mean() > 0.3  # the clip is exercised
    assert np.array_equal(robot.joint_step(q, a), old)  # bitwise
    assert np.array_equal(robot.step_flange(q, a), robot.flange_position(old))
    # float32 actions (as the environments receive them) give the same bits as the formula.
    a32 = a.astype(np.float32)
    assert np.array_equal(robot.joint_step(q, a32), robot.clip_joints(q + robot.ACTION_SCALE * a32))
    # Broadcast: every state against a set of actions.
    corners = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], [1.0, -1.0, 0.5]])
    old = robot.clip_joints(q[:, None, :] + robot.ACTION_SCALE * corners)
    assert np.array_equal(robot.step_flange(q[:, None, :], corners), robot.flange_position(old))


def test_joint_step_leaves_its_inputs_alone():
    q, a = _states_and_actions(10, 1)
    q_before, a_before = q.copy(), a.copy()
    robot.joint_step(q, a)
    assert np.array_equal(q, q_before) and np.array_equal(a, a_before)


def test_torch_kinematics_equal_the_numpy_ones():
    q, a = _states_and_actions(3000, 2)
    q_wide = np.random.default_rng(3).uniform(-2 * np.pi, 2 * np.pi, (3000, 3))
    for joints in (q, q_wide, q.reshape(30, 100, 3)):
        got = robot.flange_position_torch(torch.tensor(joints, dtype=torch.float64))
        assert got.dtype == torch.float64
        np.testing.assert_allclose(got.numpy(), robot.flange_position(joints), rtol=0, atol=1e-12)
    got = robot.joint_step_torch(torch.tensor(q), torch.tensor(a))
    assert got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), robot.joint_step(q, a), rtol=0, atol=1e-15)
    # The step, composed in torch, lands where the NumPy step does.
    landed = robot.flange_position_torch(robot.joint_step_torch(torch.tensor(q), torch.tensor(a)))
    np.testing.assert_allclose(landed.numpy(), robot.step_flange(q, a), rtol=0, atol=1e-12)
    # float32 stays float32.
    assert robot.flange_position_torch(torch.tensor(q, dtype=torch.float32)).dtype == torch.float32


def test_torch_kinematics_are_differentiable():
    q = torch.tensor([[0.1, -1.0, 1.0], [0.5, -2.0, 1.0]], dtype=torch.float64, requires_grad=True)
    a = torch.tensor([[0.3, -0.2, 0.9], [-0.5, 0.1, 0.4]], dtype=torch.float64, requires_grad=True)

    def step(q, a):
        return robot.flange_position_torch(robot.joint_step_torch(q, a))

    assert torch.autograd.gradcheck(step, (q, a))


def test_inverse_kinematics_recovers_the_joints():
    rng = np.random.default_rng(0)
    q = robot.JOINT_LOW + (robot.JOINT_HIGH - robot.JOINT_LOW) * rng.random((500, 3))
    sols, ok = robot.inverse_kinematics(robot.flange_position(q))
    assert ok.any(axis=1).all()
    # One of the valid branches is the sampled joint vector itself.
    gap = np.where(ok, np.abs(sols - q[:, None]).max(axis=-1), np.inf).min(axis=1)
    assert gap.max() < 1e-9


def test_in_workspace():
    low, high = robot.WORKSPACE_LOW, robot.WORKSPACE_HIGH
    centre = (low + high) / 2
    assert robot.in_workspace(centre)
    assert robot.in_workspace(low) and robot.in_workspace(high)  # bounds included
    for axis in range(3):
        for bound, sign in ((low, -1), (high, 1)):
            p = centre.copy()
            p[axis] = bound[axis] + sign * 1e-9
            assert not robot.in_workspace(p)
    batch = np.stack([centre, low - 1, high + 1, high])
    np.testing.assert_array_equal(robot.in_workspace(batch), [True, False, False, True])


def test_sample_joints_valid():
    rngs = [np.random.default_rng(s) for s in range(400)]
    q = np.concatenate([robot.sample_joints(rngs) for _ in range(5)])
    assert q.shape == (2000, 3)
    assert np.all(q >= robot.JOINT_LOW) and np.all(q <= robot.JOINT_HIGH)
    assert np.all(robot.in_workspace(robot.flange_position(q)))
    assert len(np.unique(q[:, 0])) == len(q)  # independent draws


def test_sample_joints_accept_rule():
    goal = np.array([0.4, 0.2, 0.5])

    def near(rows, q, p):
        return np.linalg.norm(p - goal, axis=-1) < 0.15

    q = robot.sample_joints([np.random.default_rng(s) for s in range(100)], near)
    assert np.all(np.linalg.norm(robot.flange_position(q) - goal, axis=-1) < 0.15)


def test_sampling_alone_equals_sampling_in_batch():
    seeds = list(range(10, 74))
    alone = np.stack([robot.sample_joints([np.random.default_rng(s)])[0] for s in seeds])
    together = robot.sample_joints([np.random.default_rng(s) for s in seeds])
    assert np.array_equal(alone, together)
    # ... also for later draws of the same generators, and with an accept rule.
    rngs_a = [np.random.default_rng(s) for s in seeds]
    rngs_b = [np.random.default_rng(s) for s in seeds]

    def accept(rows, q, p):
        return p[..., 2] > 0.6

    for _ in range(3):
        alone = np.stack([robot.sample_joints([r], accept)[0] for r in rngs_a])
        assert np.array_equal(alone, robot.sample_joints(rngs_b, accept))
    assert all(a.random() == b.random() for a, b in zip(rngs_a, rngs_b, strict=True))


def test_sample_joints_reproducible():
    a = robot.sample_joints([np.random.default_rng(3), np.random.default_rng(4)])
    b = robot.sample_joints([np.random.default_rng(3), np.random.default_rng(4)])
    assert np.array_equal(a, b)


def test_sample_valid_positions_are_fk_of_joints():
    rngs = [np.random.default_rng(s) for s in range(200)]
    q, p = robot.sample_valid(rngs)
    assert np.array_equal(p, robot.flange_position(q))  # bitwise
    again = robot.sample_joints([np.random.default_rng(s) for s in range(200)])
    assert np.array_equal(q, again)
