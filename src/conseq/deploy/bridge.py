"""The road to a real arm: a trained policy drives a UR5e through ur_rtde.

The bridge sends what the MuJoCo backend's dynamic mode simulates (:mod:`conseq.env.sim.mujoco`,
``servo="ur5e"``): each policy step's joint command is the previous *command* plus 0.125 a
(clipped to the joint limits), streamed to the arm as one ``servoJ`` setpoint every 0.002 s,
interpolated linearly from the previous command over the 0.2 s control period. The wrists are
held at :data:`conseq.env.robot.WRIST_POSE`. The observation is built from ``getActualQ()`` exactly as
the environments build it (the flange by the package's forward kinematics), so the policy sees on
the arm what it saw in the simulator.

The arm is any pair of objects with the calls of ur_rtde's ``RTDEControlInterface`` (``moveJ``,
``servoJ``, ``initPeriod``, ``waitPeriod``, ``servoStop``) and ``RTDEReceiveInterface``
(``getActualQ``, ``isProtectiveStopped``): the real ones (:func:`connect`, the ``ur`` extra,
``pip install -e ".[ur]"``), or :class:`MujocoStandIn`, the package's MuJoCo arm behind the same
calls, on which the bridge is tested (no robot or URSim is reachable where conseq is built).
:class:`PrintingControl` wraps a control interface and prints every command (the dry run).

:class:`RtdeBackend` is the bridge: a :mod:`conseq.env.sim` backend whose ``move_to`` streams the
step, so the task code (:class:`conseq.env.batch.TaskBatch`), its observations, rewards and
terminations are the ones training and ``conseq evaluate`` use. :func:`drive` runs episodes.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np
from gymnasium.utils import seeding

from conseq.env import robot
from conseq.env.batch import TaskBatch
from conseq.env.tasks import EpisodeClock

#: Setpoint period [s]: the UR controller's 500 Hz (URScript manual, servoj ``t``).
SERVO_PERIOD = 0.002
#: Policy step [s]: the simulator's control period (:data:`conseq.env.sim.mujoco.CONTROL_PERIOD`).
CONTROL_PERIOD = 0.2
#: servoJ ``lookahead_time`` [s] (URScript range 0.03-0.2): the simulated servo's 0.05 s lag.
LOOKAHEAD_TIME = 0.05
#: servoJ ``gain`` (URScript range 100-2000).
GAIN = 500
#: Speed [rad/s] and acceleration [rad/s^2] of the slow ``moveJ`` to an episode's start pose.
MOVE_SPEED, MOVE_ACCELERATION = 0.3, 0.3
#: How close [rad] every joint must be to an episode's start pose after that ``moveJ``.
START_TOLERANCE = 0.01


class BridgeError(ValueError):
    """The policy, the options or the arm do not fit the bridge (one line)."""


def check_policy(policy, trained_on: dict) -> None:
    """BridgeError unless ``policy`` (a :class:`conseq.deploy.policy.TrainedPolicy`) takes what the bridge
    sends: joint-space actions (a joint change per step) from a recorded task, trained on a backend
    whose step starts from the previous command (the kinematic simulator, or MuJoCo's streamed
    servo; not ``servo="soft"``, whose step starts from the measured joints). ``trained_on``: the
    run's config (its ``backend`` and ``backend_options``)."""
    if policy.task is None:
        raise BridgeError("the policy does not record its task (a run from before tasks were saved)")
    if policy.action_space != "joint":
        raise BridgeError(
            f"the bridge sends joint commands (previous command + 0.125 a), but the policy was trained "
            f"with action_space={policy.action_space!r}"
        )
    servo = trained_on.get("backend_options", {}).get("servo", "ur5e")
    if trained_on.get("backend", "kinematic") == "mujoco" and servo != "ur5e":
        raise BridgeError(
            f"the policy was trained on the MuJoCo servo {servo!r}, whose step starts from the measured "
            "joints; the bridge streams each step from the previous command (servo 'ur5e')"
        )


def check_servo_settings(lookahead_time: float, gain: float) -> None:
    """BridgeError unless ``lookahead_time`` [s] and ``gain`` lie in servoJ's ranges (URScript)."""
    if not 0.03 <= lookahead_time <= 0.2:
        raise BridgeError(f"lookahead_time must be in [0.03, 0.2] s (servoJ's range), got {lookahead_time}")
    if not 100 <= gain <= 2000:
        raise BridgeError(f"gain must be in [100, 2000] (servoJ's range), got {gain}")


class RtdeBackend:
    """One arm behind ur_rtde-style ``control`` and ``receive`` interfaces, as a conseq backend.

    ``reset`` moves the arm to the start joints with a slow ``moveJ``; ``move_to(target)``
    streams the ramp from the last command to ``target`` (1, 3) [rad] as ``servoJ`` setpoints,
    one per ``servo_period``, then reads the measured joints. ``q``, ``ee_pos``, ``command`` and
    ``step_origin`` as for :class:`conseq.env.sim.mujoco.MujocoBackend`. A protective stop ends the
    run with BridgeError.
    """

    name = "rtde"
    state_attributes: tuple[str, ...] = ("q", "ee_pos", "command")

    def __init__(
        self,
        control: Any,
        receive: Any,
        control_period: float = CONTROL_PERIOD,
        servo_period: float = SERVO_PERIOD,
        lookahead_time: float = LOOKAHEAD_TIME,
        gain: float = GAIN,
    ) -> None:
        check_servo_settings(lookahead_time, gain)
        self.control, self.receive = control, receive
        self.setpoints = round(control_period / servo_period)
        self.servo_period, self.lookahead_time, self.gain = servo_period, lookahead_time, gain
        self.q = np.zeros((1, 3))
        self.ee_pos = robot.flange_position(self.q)
        self.command = self.q.copy()

    @property
    def step_origin(self) -> np.ndarray:
        return self.command

    def _read(self) -> None:
        if self.receive.isProtectiveStopped():
            raise BridgeError(
                "the arm is in a protective stop; clear it on the teach pendant before going on"
            )
        actual = np.asarray(self.receive.getActualQ(), dtype=np.float64)
        self.q = actual[None, :3].copy()
        #: The measured wrists [rad]; the flange is the forward kinematics of all six joints.
        self.wrists = actual[3:6].copy()
        self.ee_pos = robot.frame_positions(self.q, self.wrists)[:, 6]

    def reset(self, rows: np.ndarray, q: np.ndarray) -> None:
        start = np.asarray(q, dtype=np.float64).reshape(1, 3)
        self.control.moveJ(_six(start[0]), MOVE_SPEED, MOVE_ACCELERATION)
        self._read()
        if (
            np.abs(self.q - start).max() > START_TOLERANCE
            or np.abs(self.wrists - robot.WRIST_POSE).max() > START_TOLERANCE
        ):
            raise BridgeError(
                f"the arm did not reach the start pose {_six(start[0])} (measured {_six(self.q[0])[:3]} "
                f"and wrists {self.wrists.tolist()}): check that moveJ may move it"
            )
        self.command = start.copy()

    def move_to(self, target: np.ndarray) -> None:
        target = np.asarray(target, dtype=np.float64).reshape(1, 3)
        start = self.command[0]
        for k in range(1, self.setpoints + 1):
            t0 = self.control.initPeriod()
            setpoint = start + (k / self.setpoints) * (target[0] - start)
            self.control.servoJ(_six(setpoint), 0.0, 0.0, self.servo_period, self.lookahead_time, self.gain)
            self.control.waitPeriod(t0)
        self.command = target.copy()
        self._read()

    def get_state(self) -> dict[str, np.ndarray]:
        return {k: np.array(getattr(self, k)) for k in self.state_attributes}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        raise BridgeError("a real arm's state cannot be restored")


def _six(q3: np.ndarray) -> list[float]:
    """The six joint values a UR takes: the three active joints, then the wrists' fixed pose."""
    return [float(v) for v in (*q3, *robot.WRIST_POSE)]


class MujocoStandIn:
    """The package's MuJoCo UR5e behind ur_rtde's calls: ``control`` and ``receive`` in one.

    ``servoJ(q, speed, acceleration, time, lookahead_time, gain)`` sets the three active joints'
    servo setpoints to ``q`` and advances the physics by ``time`` (``lookahead_time`` and ``gain``
    are the real controller's and not modelled: the servo is the backend's, ``backend_options``);
    ``moveJ`` places the arm at rest at ``q`` (as an episode's reset does in simulation);
    ``getActualQ`` returns the six measured joints.
    """

    def __init__(self, **backend_options: Any) -> None:
        from conseq.env.sim.mujoco import MujocoBackend

        self.arm = MujocoBackend(1, **backend_options)
        if not self.arm.servo.streamed:
            raise BridgeError("the stand-in needs a streamed servo (servo 'ur5e')")
        self.calls = 0

    def moveJ(self, q, speed, acceleration) -> bool:
        self.arm.reset(np.array([0]), np.asarray(q, dtype=np.float64)[None, :3])
        return True

    def servoJ(self, q, speed, acceleration, time, lookahead_time, gain) -> bool:
        self.arm.servo_to(np.asarray(q, dtype=np.float64)[:3], time)
        self.calls += 1
        return True

    def initPeriod(self) -> None:
        return None

    def waitPeriod(self, t0) -> None:
        return None

    def servoStop(self, acceleration: float = 10.0) -> bool:
        return True

    def getActualQ(self) -> list[float]:
        return [float(v) for v in self.arm.data[0].qpos[:6]]

    def isProtectiveStopped(self) -> bool:
        return False


class PrintingControl:
    """A control interface that prints each command, one line each, to ``out`` (default: the
    standard output of the moment) and passes it on to ``inner``."""

    def __init__(self, inner: Any, out: TextIO | None = None) -> None:
        self.inner, self._out = inner, out

    @property
    def out(self) -> TextIO:
        return sys.stdout if self._out is None else self._out

    def _print(self, name: str, q, *rest) -> None:
        joints = ", ".join(f"{v:+.5f}" for v in q)
        print(f"{name}([{joints}], {', '.join(f'{v:g}' for v in rest)})", file=self.out)

    def moveJ(self, q, speed, acceleration):
        self._print("moveJ", q, speed, acceleration)
        return self.inner.moveJ(q, speed, acceleration)

    def servoJ(self, q, speed, acceleration, time, lookahead_time, gain):
        self._print("servoJ", q, speed, acceleration, time, lookahead_time, gain)
        return self.inner.servoJ(q, speed, acceleration, time, lookahead_time, gain)

    def initPeriod(self):
        return self.inner.initPeriod()

    def waitPeriod(self, t0):
        return self.inner.waitPeriod(t0)

    def servoStop(self, acceleration: float = 10.0):
        print(f"servoStop({acceleration:g})", file=self.out)
        return self.inner.servoStop(acceleration)


def connect(robot_ip: str) -> tuple[Any, Any]:
    """ur_rtde's control and receive interfaces of the arm at ``robot_ip`` (the ``ur`` extra)."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise BridgeError(f"driving a real arm needs ur_rtde: pip install -e '.[ur]' ({exc})") from None
    return rtde_control.RTDEControlInterface(robot_ip), rtde_receive.RTDEReceiveInterface(robot_ip)


@dataclass(frozen=True)
class Episode:
    """One driven episode: success, steps, and the measured flange after each step (steps+1, 3) [m]."""

    seed: int
    success: bool
    steps: int
    flange: np.ndarray


def drive(
    policy, trained_on: dict, control: Any, receive: Any, seeds: list[int], **options: Any
) -> list[Episode]:
    """Run ``policy`` (a :class:`conseq.deploy.policy.TrainedPolicy`, checked by :func:`check_policy`
    against its run's config ``trained_on``) on the arm for the episodes seeded ``seeds`` (the same
    goals and starts as ``env.reset(seed=s)`` and ``conseq evaluate``), one after the other, each
    to its termination or 50 steps; ``servoStop`` at the end, whatever happened. ``options``:
    :class:`RtdeBackend`'s (``lookahead_time``, ``gain``)."""
    check_policy(policy, trained_on)
    arm = RtdeBackend(control, receive, **options)
    batch = TaskBatch(policy.task, 1, arm, policy.task_options)
    episodes = []
    try:
        for seed in seeds:
            batch.reset(np.array([0]), [seeding.np_random(seed)[0]])
            clock, flange, success, steps = EpisodeClock(1), [arm.ee_pos[0].copy()], False, 0
            while True:
                action = np.clip(policy.act(batch.observation()), -1.0, 1.0).astype(np.float64)
                _, terminated, succ, _ = batch.step(action)
                steps += 1
                flange.append(arm.ee_pos[0].copy())
                success |= bool(succ[0])
                if terminated[0] or clock.tick()[0]:
                    break
            episodes.append(Episode(seed, success, steps, np.array(flange)))
    finally:
        control.servoStop()
    return episodes
