"""The limit: a planner that knows the exact kinematics and solves the tasks without learning.

It runs the real environment (a :class:`~conseq.env.batch.TaskBatch` on the kinematic backend, all
episodes side by side) and picks every action by a receding-horizon search:

1. **Targets in joint space.** At reset it solves the inverse kinematics of the task's points in
   closed form (:func:`conseq.env.robot.inverse_kinematics`, all branches inside the joint limits).
   For velocity it also lists *pre-points*: joint vectors q_pre = q_goal - 0.125 a, for a final
   action a of the grid, that lie outside the goal region (e >= 0.1 + margin) and from which that
   final step arrives at the goal centre faster than 0.07 m/step (plus margin).
2. **Search.** Each step it tries a grid of actions (``grid`` values per joint, 7^3 = 343 by
   default, plus the straight joint-space move to the nearest target), simulates each with the
   exact forward kinematics (``lookahead`` steps deep; the second level over {-1, 0, 1}^3), scores
   the result with the task's own reward function (:mod:`conseq.env.tasks`: success, termination, the
   via phase) and, where an episode goes on, with a cost-to-go: the joint-space Chebyshev distance
   in steps to the target (reach: the goal's IK; via point: via point then goal; velocity: the
   nearest pre-point). A success ends the search; a step that would end the episode without
   success (velocity: a slow arrival) is never taken, so the velocity planner waits just outside
   the goal region until its fast entry.

Seeding: episode i of ``solve(task, n, seed)`` is reset with ``gymnasium.utils.seeding.np_random(
seed + i)``, exactly as ``gym.make(env_id).reset(seed=seed + i)`` and as the trainer's
deterministic evaluation (``eval_seed + i``), so the planner's episode i is that environment
episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from gymnasium.utils import seeding

from conseq.env import robot
from conseq.env.batch import TaskBatch
from conseq.env.envs import MAX_EPISODE_STEPS
from conseq.env.tasks import GOAL_TOLERANCE, TASKS, distance, error
from conseq.env.tasks.planning import PlanSettings, action_grid, grid_faces

#: Value of an action that succeeds now (earlier successes score higher).
_WIN = 1e6
#: Value of an action that ends the episode without success.
_LOSE = -1e9


@dataclass
class PlanResult:
    """Outcome of :func:`solve`: one entry per episode (index i: seeded ``seed + i``)."""

    task: str
    seed: int
    success: np.ndarray  # (E,) bool
    steps: np.ndarray  # (E,) int, steps taken until the episode ended
    actions: np.ndarray  # (E, 50, 3) executed actions; NaN after the episode ended
    seconds: float
    notes: dict[int, str] = field(default_factory=dict)  # why failed episodes failed
    backend: str = "kinematic"
    backend_options: dict = field(default_factory=dict)
    step_fraction: float = 1.0  # the planner's model: the share of a commanded joint change done

    @property
    def episodes(self) -> int:
        return len(self.success)

    @property
    def success_rate(self) -> float:
        return float(self.success.mean())

    @property
    def failures(self) -> list[int]:
        return [int(i) for i in np.flatnonzero(~self.success)]

    def to_dict(self) -> dict:
        return {
            "task": self.task,
            "seed": self.seed,
            "episodes": self.episodes,
            "success_rate": self.success_rate,
            "failures": self.failures,
            "failure_notes": {str(k): v for k, v in self.notes.items()},
            "mean_steps": float(self.steps.mean()),
            "seconds": self.seconds,
            "backend": self.backend,
            "backend_options": self.backend_options,
            "step_fraction": self.step_fraction,
            "seeding": "episode i: gymnasium.utils.seeding.np_random(seed + i), as env.reset(seed=seed + i)",
        }


class _Planner:
    """Search state for all episodes of one :func:`solve` call."""

    def __init__(
        self, batch: TaskBatch, grid: int, lookahead: int, pre_points: int, fraction: float = 1.0
    ) -> None:
        self.batch = batch
        #: The planner's model of the arm: one step carries out ``fraction`` of the commanded
        #: joint change (1: the kinematic simulator).
        self.fraction = fraction
        self.step = fraction * robot.ACTION_SCALE
        #: Whether the next step starts from this step's command (a streamed servo, the kinematic
        #: simulator) or from the measured joints (the soft servo).
        self.streamed = bool(getattr(getattr(batch.backend, "servo", None), "streamed", True))
        self.task = batch.task
        self.grid = action_grid(grid)
        self.second = action_grid(3)
        self.lookahead = lookahead
        settings = PlanSettings(
            step=self.step,
            # A streamed arm that keeps its action carries out all of its last step (its lag
            # stays constant), the soft one ``fraction`` of it.
            arrival_step=robot.ACTION_SCALE if self.streamed else self.step,
            grid=self.grid,
            pre_points=pre_points,
        )
        #: The task's targets and cost-to-go (:class:`conseq.env.tasks.planning.PlanGuide`).
        self.guide = self.task.plan_guide(self.task, batch.q.copy(), settings)

    def _moved(self, origin: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model of one step of ``action`` from the step origin ``origin`` (the backend's
        ``step_origin``): the next step's origin and the measured joints. The command is
        c = joint_step(origin, action); the arm reaches origin + ``fraction`` (c - origin), a
        tracking lag of (1 - fraction) of the step behind it, whether it started at rest or
        moving; a streamed servo's next step starts from c, the soft servo's from the arm."""
        command = robot.joint_step(origin, action)
        if self.fraction == 1.0:
            return command, command
        measured = origin + self.fraction * (command - origin)
        return (command if self.streamed else measured), measured

    # -- scoring ---------------------------------------------------------------------------
    def _evaluate(
        self, rows: np.ndarray, p_prev: np.ndarray, q: np.ndarray, phase: np.ndarray, cost: bool = True
    ):
        """Simulate one step from flange positions p_prev to joints q (R, C, 3) for episodes
        ``rows`` in via phase ``phase`` (R, C); returns (success, lost, phase_after, cost_to_go or
        None), each (R, C). Lost: the step ends the episode without success."""
        success, terminated, after = self.task.outcome(rows, p_prev, robot.flange_position(q), phase)
        lost = terminated & ~success
        return success, lost, after, self.guide.cost_to_go(rows, q, after) if cost else None

    def actions(self, rows: np.ndarray, step: int) -> np.ndarray:
        """The chosen actions (R, 3) for the live episodes ``rows``."""
        q0 = self.batch.backend.step_origin[rows]
        r = len(rows)
        # The straight joint-space move towards the nearest target, as an extra candidate.
        targets = self.guide.targets(rows)
        nearest = np.abs(q0[:, None] - targets).max(axis=-1).argmin(axis=1)
        straight = np.clip((targets[np.arange(r), nearest] - q0) / self.step, -1.0, 1.0)
        cand = np.concatenate([np.broadcast_to(self.grid, (r,) + self.grid.shape), straight[:, None]], axis=1)
        c1, q1 = self._moved(q0[:, None], cand)
        via0 = np.broadcast_to(self.task.phase()[rows][:, None] > 0.5, q1.shape[:2])
        p0 = self.batch.ee_pos[rows][:, None]
        success, lost, via1, cost = self._evaluate(rows, p0, q1, via0)
        value = -cost
        if self.lookahead >= 2:
            # One more step over {-1, 0, 1}^3 from every candidate: can it succeed then? Only
            # for episodes near their goal (no step moves the flange more than 0.3 m).
            near = distance(self.batch.ee_pos[rows], self.task.goal[rows]) < 0.4
            if near.any():
                sub = np.flatnonzero(near)
                qs = q1[sub]
                m, c = qs.shape[:2]
                q2 = self._moved(c1[sub][:, :, None], self.second)[1]  # (m, C, S, 3)
                s = q2.shape[2]
                via1b = np.repeat(via1[sub], s, axis=1)
                p1 = np.repeat(robot.flange_position(qs), s, axis=1)
                succ2 = self._evaluate(rows[sub], p1, q2.reshape(m, c * s, 3), via1b, cost=False)[0]
                win2 = succ2.reshape(m, c, s).any(axis=2)
                value[sub] = np.where(win2, _WIN / 2 - cost[sub], value[sub])
        value = np.where(success, _WIN, np.where(lost, _LOSE, value))
        return cand[np.arange(r), value.argmax(axis=1)]


def solve(
    task: str,
    episodes: int,
    seed: int = 0,
    grid: int = 7,
    lookahead: int | None = None,
    pre_points: int = 16,
    chunk: int = 250,
    backend: str = "kinematic",
    backend_options: dict | None = None,
) -> PlanResult:
    """Run the planner on ``episodes`` episodes of ``task`` (episode i seeded ``seed + i``).

    ``grid``: actions per joint in the search (grid^3 candidates per step); ``lookahead``: search
    depth (default: the task's guide's); ``pre_points``: velocity pre-points kept per episode;
    ``chunk``: episodes simulated side by side (memory). On another ``backend`` (MuJoCo, with its
    ``backend_options``) the episodes run there, and the planner's model of a step carries out the
    fraction of a commanded joint change that the backend does (:func:`step_fraction`).
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    if lookahead is None:
        lookahead = TASKS[task].plan_guide.lookahead
    start = time.perf_counter()
    fraction = step_fraction(backend, backend_options)
    success = np.zeros(episodes, dtype=bool)
    steps = np.zeros(episodes, dtype=np.int64)
    actions = np.full((episodes, MAX_EPISODE_STEPS, 3), np.nan)
    notes: dict[int, str] = {}
    for lo in range(0, episodes, chunk):
        hi = min(lo + chunk, episodes)
        n = hi - lo
        batch = TaskBatch(task, n, backend, backend_options=backend_options)
        batch.reset(np.arange(n), [seeding.np_random(seed + i)[0] for i in range(lo, hi)])
        planner = _Planner(batch, grid, lookahead, pre_points, fraction)
        live = np.ones(n, dtype=bool)
        for t in range(MAX_EPISODE_STEPS):
            rows = np.flatnonzero(live)
            if not rows.size:
                break
            act = np.zeros((n, 3))
            act[rows] = planner.actions(rows, t)
            _, terminated, succ, _ = batch.step(act)
            actions[lo + rows, t] = act[rows]
            steps[lo + rows] += 1
            success[lo:hi] |= live & succ
            live &= ~terminated
        for i in np.flatnonzero(~success[lo:hi]):
            notes[lo + int(i)] = planner.guide.failure_note(i, timed_out=bool(live[i]))
    seconds = time.perf_counter() - start
    options = dict(backend_options or {})
    return PlanResult(task, seed, success, steps, actions, seconds, notes, backend, options, fraction)


def step_fraction(backend: str = "kinematic", backend_options: dict | None = None) -> float:
    """The fraction of a commanded joint change that one step of ``backend`` carries out,
    measured once from rest (the mean over the three joints of a full step from the middle of
    their range): 1 on the exact kinematic simulator and in MuJoCo's settle mode, about 0.76 where
    a streamed servo lags (MuJoCo's UR5e servo, the kinematic backend's ``lag``), 0.64 on the soft
    servo."""
    from conseq.env.sim import make_backend

    arm = make_backend(backend, 1, **(backend_options or {}))
    q = (robot.JOINT_LOW + robot.JOINT_HIGH)[None] / 2
    arm.reset(np.array([0]), q)
    target = robot.joint_step(q, np.ones((1, 3)))
    arm.move_to(target)
    return float(np.mean((arm.q - q) / (target - q)))


#: Final actions of :func:`fastest_entries`: the faces of a 9^3 grid (some joint at full speed).
FINAL_ACTIONS = grid_faces(action_grid(9))


def fastest_entries(episodes: int, seed: int, fraction: float, points: int = 3000) -> np.ndarray:
    """(episodes,) the longest one-step entry into each velocity episode's goal region [m] (episode
    i seeded ``seed + i``) when a step moves ``fraction`` of 0.125 rad per unit action (0 where
    none starts outside the region): over ``points`` landing points drawn in the goal box (all
    their IK branches) and the :data:`FINAL_ACTIONS`, from joint vectors inside the limits. Where
    it is at most 0.07 m no policy can succeed under that step model: the share of episodes above
    bounds success from above (benchmarks/physics_bound.py), as :func:`solve` bounds it from below."""
    batch = TaskBatch("velocity", episodes)
    batch.reset(np.arange(episodes), [seeding.np_random(seed + i)[0] for i in range(episodes)])
    rng = np.random.default_rng(0)
    move = fraction * robot.ACTION_SCALE * FINAL_ACTIONS
    best = np.zeros(episodes)
    for i, goal in enumerate(batch.task.goal):
        q, ok = robot.inverse_kinematics(goal + rng.uniform(-GOAL_TOLERANCE, GOAL_TOLERANCE, (points, 3)))
        land = q[ok][:, None, :]
        pre = land - move
        inside = np.all((pre >= robot.JOINT_LOW) & (pre <= robot.JOINT_HIGH), axis=-1)
        p_land, p_pre = robot.flange_position(land), robot.flange_position(pre)
        length = np.linalg.norm(p_land - p_pre, axis=-1)
        length = np.where(inside & (error(p_pre, goal) >= GOAL_TOLERANCE), length, 0.0)
        best[i] = length.max(initial=0.0)
    return best


def plan_episode(task: str, seed: int, **options) -> PlanResult:
    """The planner on the one episode ``env.reset(seed=seed)`` gives."""
    return solve(task, 1, seed, **options)
