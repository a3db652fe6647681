"""The three tasks: every branch of the reward equations on hand-built arrays, goal sampling."""

import numpy as np
import pytest

from conseq.env import robot, tasks
from conseq.env.tasks import (
    FAST_STEP_DISTANCE,
    GOAL_TOLERANCE,
    VIA_TOLERANCE,
    distance,
    error,
    reach_reward,
    velocity_reward,
    via_point_reward,
)


def test_distance_and_error():
    a = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 2.0]])
    b = np.array([[3.0, -4.0, 0.0], [1.0, 2.0, 2.0]])
    np.testing.assert_allclose(distance(a, b), [5.0, 0.0])
    np.testing.assert_allclose(error(a, b), [4.0, 0.0])
    d, e = tasks.distance_error(a, b)
    assert np.array_equal(d, distance(a, b)) and np.array_equal(e, error(a, b))
    assert distance(np.zeros(3), np.array([0.0, 0.3, 0.4])) == pytest.approx(0.5)


# ---------------------------------------------------------------- task 1 (eq 3.6)
def test_reach_reward_branches():
    e = np.array([0.0, 0.05, 0.0999, GOAL_TOLERANCE, 0.1001, 0.5])
    d = np.array([0.01, 0.08, 0.17, 0.12, 0.3, 0.9])
    np.testing.assert_array_equal(reach_reward(e, d), [1.0, 1.0, 1.0, -0.12, -0.3, -0.9])


def test_reach_reward_threshold_is_strict():
    assert reach_reward(np.array([0.1]), np.array([0.1]))[0] == -0.1  # e == 0.1 is not reached


def _reach_task(goal):
    task = tasks.ReachTask(len(goal))
    task.goal[:] = goal
    return task


def test_reach_task_evaluate():
    goal = np.zeros((3, 3))
    ee = goal + np.array([[0.05, 0.05, 0.05], [0.1, 0.0, 0.0], [0.3, 0.0, 0.4]])  # e = 0.1 is not reached
    reward, terminated, success, info = _reach_task(goal).evaluate(ee, np.zeros(3))
    np.testing.assert_allclose(reward, [1.0, -0.1, -0.5])
    np.testing.assert_array_equal(terminated, [True, False, False])
    np.testing.assert_array_equal(success, [True, False, False])
    np.testing.assert_allclose(info["distance"], [np.sqrt(3) * 0.05, 0.1, 0.5])
    np.testing.assert_allclose(info["error"], [0.05, 0.1, 0.4])


# ---------------------------------------------------------------- task 2 (eqs 3.7, 3.8)
# Hand-built targets at round coordinates, so that threshold offsets are exact in floating point.
GOAL = np.array([0.0, 0.0, 0.0])
VIA = np.array([0.0, 0.3, 0.0])  # 0.3 m from the goal along y


def _via(ee, via_reached):
    ee = np.atleast_2d(np.asarray(ee, dtype=float))
    n = len(ee)
    return via_point_reward(ee, np.tile(GOAL, (n, 1)), np.tile(VIA, (n, 1)), np.asarray(via_reached))


def test_via_phase_far_from_via_point():
    ee = VIA + [0.0, 0.0, 0.3]
    reward, after, success, d = _via([ee], [False])
    assert reward[0] == pytest.approx(-0.3) and d[0] == pytest.approx(0.3)
    assert not after[0] and not success[0]


def test_via_phase_at_goal_is_not_success():
    # Sitting on the final goal before passing the via point: scored on the via point, no success.
    reward, after, success, d = _via([GOAL], [False])
    assert reward[0] == pytest.approx(-0.3) and d[0] == pytest.approx(0.3)
    assert not success[0] and not after[0]


def test_step_that_reaches_via_point_gets_one_and_switches_phase():
    ee = VIA + [0.15, 0.0, 0.0]  # e = 0.15 < 0.2 to the via point
    reward, after, success, d = _via([ee], [False])
    assert reward[0] == 1.0 and after[0] and not success[0]
    assert d[0] == pytest.approx(0.15)  # scored on the via point


def test_via_threshold_is_strict():
    ee = VIA + [0.0, 0.0, VIA_TOLERANCE]  # e == 0.2: not reached
    reward, after, _, _ = _via([ee], [False])
    assert reward[0] == pytest.approx(-0.2) and not after[0]


def test_reaching_via_point_and_goal_in_one_step_is_not_success():
    # A via point within 0.2 (max-norm) of the goal: reaching both at once only counts the via point.
    goal, via = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.15, 0.0]])
    ee = np.array([[0.0, 0.05, 0.0]])
    reward, after, success, _ = via_point_reward(ee, goal, via, np.array([False]))
    assert reward[0] == 1.0 and after[0] and not success[0]


def test_goal_phase():
    at_goal = GOAL + [0.05, -0.05, 0.09]
    away = GOAL + [0.0, 0.0, 0.25]
    on_via = VIA  # back on the via point during the goal phase: no more +1
    reward, after, success, d = _via([at_goal, away, on_via], [True, True, True])
    np.testing.assert_allclose(reward, [10.0, -0.25, -0.3])
    np.testing.assert_array_equal(after, [True, True, True])  # the phase never goes back
    np.testing.assert_array_equal(success, [True, False, False])
    np.testing.assert_allclose(d, [np.linalg.norm([0.05, 0.05, 0.09]), 0.25, 0.3])


def test_goal_threshold_is_strict():
    reward, _, success, _ = _via([GOAL + [GOAL_TOLERANCE, 0, 0]], [True])
    assert reward[0] == pytest.approx(-0.1) and not success[0]


def test_via_point_task_phase_sequence():
    task = tasks.ViaPointTask(1, phase_in_obs=True)
    task.goal[:], task.via[:] = GOAL, VIA
    sd = np.zeros(1)
    assert np.array_equal(task.target, [VIA])
    steps = [
        (VIA + [0, 0, 0.3], -0.3, False, False),  # heading for the via point
        (VIA + [0, 0, 0.1], 1.0, True, False),  # reaches it: +1, phase switches after this step
        (VIA + [0, 0, 0.1], -np.linalg.norm(VIA + [0, 0, 0.1] - GOAL), True, False),  # no second +1
        (GOAL, 10.0, True, True),
    ]
    for ee, want_reward, want_phase, want_success in steps:
        reward, terminated, success, info = task.evaluate(np.array([ee]), sd)
        assert reward[0] == pytest.approx(want_reward)
        assert info["via_reached"][0] == want_phase and task.via_reached[0] == want_phase
        assert success[0] == want_success and terminated[0] == want_success
        np.testing.assert_allclose(task.observation_parts(sd)[2], [[float(want_phase)]])
    # info errors are to the target the step was scored on.
    task.via_reached[:] = False
    _, _, _, info = task.evaluate(np.array([VIA + [0, 0, 0.3]]), sd)
    assert info["error"][0] == pytest.approx(0.3) and info["distance"][0] == pytest.approx(0.3)


def test_via_point_task_goal_and_via_are_assignable():
    task = tasks.ViaPointTask(2)
    task.goal = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    task.via = np.array([[0.7, 0.8, 0.9], [0.1, 0.1, 0.1]])
    np.testing.assert_array_equal(task.goal, [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    np.testing.assert_array_equal(task.markers(1)["via point"], [0.1, 0.1, 0.1])


# ---------------------------------------------------------------- task 3 (eqs 3.11, 3.12)
def test_velocity_reward_branches():
    e = np.array([0.05, 0.05, 0.05, 0.1, 0.3, 0.3])
    d = np.array([0.06, 0.06, 0.06, 0.15, 0.4, 0.4])
    v = np.array([0.2, 0.0701, FAST_STEP_DISTANCE, 0.2, 0.2, 0.0])
    np.testing.assert_allclose(velocity_reward(e, d, v), [10.0, 10.0, 1.0, -0.15, -0.4, -0.4])


def test_velocity_task_evaluate():
    task = _velocity_task()
    ee = np.array([[0.5, 0.2, 0.55], [0.5, 0.2, 0.55], [0.5, 0.2, 0.9]])
    v = np.array([0.1, 0.07, 0.3])  # fast, slow (v == 0.07 is slow), fast but not at the goal
    reward, terminated, success, info = task.evaluate(ee, v)
    np.testing.assert_allclose(reward, [10.0, 1.0, -0.4])
    np.testing.assert_array_equal(terminated, [True, True, False])  # slow arrival ends it too
    np.testing.assert_array_equal(success, [True, False, False])  # success only when fast
    np.testing.assert_array_equal(info["fast"], [True, False, True])
    np.testing.assert_array_equal(info["velocity"], v)
    info["velocity"][:] = -1.0  # info is a copy, not the caller's step distances
    np.testing.assert_array_equal(v, [0.1, 0.07, 0.3])


def _velocity_task():
    task = tasks.VelocityTask(3)
    task.goal[:] = [0.5, 0.2, 0.5]
    return task


# ---------------------------------------------------------------- sampling
@pytest.mark.parametrize("name", ["reach", "via_point", "velocity"])
def test_sampled_goals_inside_box(name):
    n = 500
    task = tasks.make_task(name, n)
    for seed in range(4):
        task.reset(np.arange(n), [np.random.default_rng(seed * n + i) for i in range(n)])
        assert np.all(robot.in_workspace(task.goal))
        if name == "via_point":
            assert np.all(robot.in_workspace(task.via))
            d = distance(task.via, task.goal)
            assert np.all((d >= 0.2) & (d <= 0.4))
            assert not task.via_reached.any()


def test_reset_of_some_rows_keeps_others():
    task = tasks.ViaPointTask(4)
    task.reset(np.arange(4), [np.random.default_rng(i) for i in range(4)])
    goal, via = task.goal.copy(), task.via.copy()
    task.via_reached[:] = True
    task.reset(np.array([1, 3]), [np.random.default_rng(10), np.random.default_rng(11)])
    np.testing.assert_array_equal(task.goal[[0, 2]], goal[[0, 2]])
    np.testing.assert_array_equal(task.via[[0, 2]], via[[0, 2]])
    assert not np.array_equal(task.goal[[1, 3]], goal[[1, 3]])
    np.testing.assert_array_equal(task.via_reached, [True, False, True, False])
    d = distance(task.via, task.goal)
    assert np.all((d >= 0.2) & (d <= 0.4))


@pytest.mark.parametrize("name", ["reach", "via_point", "velocity"])
def test_start_never_at_goal(name):
    from conseq.env.batch import TaskBatch

    n = 400
    batch = TaskBatch(name, n)
    for seed in range(5):
        batch.reset(np.arange(n), [np.random.default_rng(seed * n + i) for i in range(n)])
        assert np.all(error(batch.ee_pos, batch.task.goal) >= GOAL_TOLERANCE)
        assert np.all(robot.in_workspace(batch.ee_pos))
        assert np.all((batch.q >= robot.JOINT_LOW) & (batch.q <= robot.JOINT_HIGH))
        np.testing.assert_array_equal(batch.step_distance, 0.0)


def test_accept_start_threshold():
    task = _reach_task(np.array([[0.0, 0.0, 0.0]]))
    p = np.array([[[0.1, 0.0, 0.0], [0.09, -0.05, 0.0], [0.0, 0.0, 0.0]]])  # e == 0.1 is accepted
    np.testing.assert_array_equal(task.accept_start(np.array([0]), None, p), [[True, False, False]])


def test_unknown_task():
    with pytest.raises(ValueError, match="reach, via_point, velocity"):
        tasks.make_task("x", 1)


def test_observation_dims():
    assert tasks.make_task("reach", 1).observation_dim == 9
    assert tasks.make_task("via_point", 1).observation_dim == 12
    assert tasks.make_task("via_point", 1, phase_in_obs=True).observation_dim == 13
    assert tasks.make_task("velocity", 1).observation_dim == 10


@pytest.mark.parametrize("name", list(tasks.TASKS))
def test_named_observation_columns_hold_their_parts(name):
    from conseq.env.batch import TaskBatch

    batch = TaskBatch(name, 3, task_options={"goal_relative": True})
    batch.reset(np.arange(3), [np.random.default_rng(s) for s in range(3)])
    batch.step(np.full((3, 3), 0.5))
    obs, task = batch.observation(), batch.task
    f32 = np.float32
    assert np.array_equal(obs[:, robot.JOINTS], batch.q.astype(f32))
    assert np.array_equal(obs[:, robot.FLANGE], batch.ee_pos.astype(f32))
    assert np.array_equal(obs[:, task.goal_columns], task.goal.astype(f32))
    assert np.array_equal(obs[:, task.relative_goal_columns], (task.goal - batch.ee_pos).astype(f32))
    if name == "via_point":
        assert np.array_equal(obs[:, task.via_columns], task.via.astype(f32))
    if name == "velocity":
        assert np.array_equal(obs[:, task.velocity_column], batch.step_distance.astype(f32))


@pytest.mark.parametrize("name", list(tasks.TASKS))
@pytest.mark.parametrize("relative", [False, True])
def test_observation_names_label_the_named_columns(name, relative):
    options = {"goal_relative": relative, **({"phase_in_obs": True} if name == "via_point" else {})}
    task = tasks.make_task(name, 1, **options)
    names = task.observation_names()
    assert len(names) == len(set(names)) == task.observation_dim
    assert names[robot.JOINTS] == ["shoulder_pan [rad]", "shoulder_lift [rad]", "elbow [rad]"]
    assert names[robot.FLANGE] == ["flange x [m]", "flange y [m]", "flange z [m]"]
    assert names[task.goal_columns] == ["goal x [m]", "goal y [m]", "goal z [m]"]
    if relative:
        assert names[task.relative_goal_columns] == [f"goal - flange {c} [m]" for c in "xyz"]
        assert names[-3:][0] == ("via point - flange x [m]" if name == "via_point" else "goal - flange x [m]")
    if name == "via_point":
        assert names[task.via_columns] == ["via point x [m]", "via point y [m]", "via point z [m]"]
        assert names[12] == "via reached (0 or 1)"
    if name == "velocity":
        assert names[task.velocity_column] == "step distance [m]"
