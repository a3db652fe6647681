"""The default backend: exact kinematics, or a servo's tracking lag modelled in closed form.

With ``lag = 0`` (the default) the joints go exactly where they are commanded and the flange
follows by forward kinematics, deterministic to the bit.

With ``lag > 0`` the arm is driven as a UR5e streaming ``servoj`` setpoints (the MuJoCo backend's
``servo="ur5e"``, docs/mujoco.md) and follows them as a first-order servo: each step's command
accumulates from the previous command, the setpoint ramps to it over the control period T
(:data:`CONTROL_PERIOD`), and the joints trail the setpoint by an offset e that obeys
de/dt = v - e / lag for a ramp of speed v. Its exact solution over one step,

    e' = (lag / T) dc + (e - (lag / T) dc) exp(-T / lag),    q' = c' - e',

puts a first step from rest at 1 - (lag/T)(1 - exp(-T/lag)) of its command and leaves a steady
offset of lag * v in motion, a tracking lag and not a loss. At :data:`UR5E_LAG` it follows the
MuJoCo UR5e servo (a second-order PD servo whose slow pole dominates) to a fraction of a
millimetre (``benchmarks/bench_mujoco.py``) at the kinematic backend's cost. A latency of d
seconds in the setpoint stream adds about d to the lag.

``lag_max > lag`` randomises the dynamics for training: every episode draws its lag uniformly
from [lag, lag_max] with the episode's own generator (:meth:`KinematicBackend.randomise`), so a
policy meets the servo gains and latencies it may find on a real arm (servo gains +-30% and up
to 8 ms of latency span about 0.035-0.08 s around the UR5e's 0.048 s).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from conseq.env import robot
from conseq.env.array_state import ArrayState
from conseq.env.sim.options import check_number

#: Seconds of one step (the MuJoCo backend's dynamic mode: 100 physics steps of 2 ms).
CONTROL_PERIOD = 0.2
#: The lag [s] at which the model follows the MuJoCo backend's UR5e servo (kp 8000, kd 400,
#: kd/kp = 0.05 s; its measured lag is 0.030 rad at 0.625 rad/s, 0.048 s, docs/mujoco.md).
UR5E_LAG = 0.048


class KinematicBackend(ArrayState):
    """``num_envs`` arms on exact kinematics, or with a streamed servo's lag.

    Args:
        num_envs: number of arms N.
        lag: the servo's tracking lag [s], 0 to the control period; 0: exact kinematics.
        lag_max: the top of the range each episode draws its lag from [s] (at least ``lag``);
            ``None``: every episode has ``lag``.

    Attributes ``q`` (N, 3) [rad] and ``ee_pos`` (N, 3) [m] are the measured joints and flange,
    ``command`` (N, 3) [rad] the last commanded joints and ``lags`` (N,) [s] each arm's lag.
    """

    name = "kinematic"

    def __init__(self, num_envs: int, lag: float = 0.0, lag_max: float | None = None) -> None:
        self.lag = check_number("lag", lag, 0.0, CONTROL_PERIOD)
        self.lag_max = (
            self.lag if lag_max is None else check_number("lag_max", lag_max, self.lag, CONTROL_PERIOD)
        )
        if self.lag_max > 0 and self.lag == 0:
            raise ValueError("lag must be positive where lag_max is given (0 means exact kinematics)")
        #: The arrays that make the arms' resumable state (what :meth:`get_state` returns).
        self.state_attributes = (
            ("q", "ee_pos") if self.exact else ("q", "ee_pos", "setpoint", "offset", "lags")
        )
        self.q = np.zeros((num_envs, 3))
        self.ee_pos = robot.flange_position(self.q)
        #: Lag model: the setpoint at the end of the last step (= the command) and how far the
        #: joints trail it [rad], both (N, 3); each arm's lag [s] (N,).
        self.setpoint = self.q.copy()
        self.offset = np.zeros((num_envs, 3))
        self.lags = np.full(num_envs, self.lag)

    @property
    def exact(self) -> bool:
        """Whether the joints reach every command exactly (``lag == 0``)."""
        return self.lag == 0.0

    @property
    def command(self) -> np.ndarray:
        """The last commanded joints [rad] (N, 3): where exact arms are."""
        return self.q if self.exact else self.setpoint

    @property
    def step_origin(self) -> np.ndarray:
        """The joints [rad] (N, 3) a step's change is added to: the command (streamed)."""
        return self.command

    def reset(self, rows: np.ndarray, q: np.ndarray) -> None:
        """Place arms ``rows`` at rest at joints ``q`` (len(rows), 3) [rad], with the nominal lag."""
        self.q[rows] = q
        self.ee_pos[rows] = robot.flange_position(q)
        self.setpoint[rows] = q
        self.offset[rows] = 0.0
        self.lags[rows] = self.lag

    def randomise(self, rows: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Draw the lag of arms ``rows`` from [lag, lag_max], one draw from each episode's
        generator; nothing (and no draw) where the range is a single value."""
        if self.lag_max > self.lag:
            self.lags[rows] = [rng.uniform(self.lag, self.lag_max) for rng in rngs]

    def move_to(self, target: np.ndarray) -> None:
        """Command joints ``target`` (N, 3) [rad] and advance one step."""
        if self.exact:
            self.q = target
        else:
            share = (self.lags / CONTROL_PERIOD)[:, None]
            ramp = share * (target - self.setpoint)  # the steady offset of this step's ramp
            self.offset = ramp + (self.offset - ramp) * np.exp(-1.0 / share)
            self.setpoint = np.array(target, dtype=np.float64)
            self.q = self.setpoint - self.offset
        self.ee_pos = robot.flange_position(self.q)
