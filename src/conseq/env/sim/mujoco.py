"""MuJoCo physics backend: joint servos carry out each commanded joint change, as a UR5e's do.

The model (``assets/ur5e.xml``, written from ``docs/ur5e_facts.md``) is a six-joint UR5e whose body
tree follows the DH chain, so its ``flange`` site is the analytic :func:`conseq.env.robot.flange_position`
to rounding. Each step receives the new joint *command* of shoulder_pan, shoulder_lift and elbow
(the caller's ``command + 0.125 a``, or the task-space step's inverse kinematics, clipped to the
limits) and advances the physics; the wrist servos hold :data:`conseq.env.robot.WRIST_POSE`.
Observations are measured: joint angles from ``qpos`` and the flange from the site, recomputed
after the last physics step. :attr:`MujocoBackend.command` is the joint vector the next step's
change is added to.

How a UR5e is driven at a fixed rate (``servo="ur5e"``, the default): the controller streams one
joint setpoint every 2 ms (URScript ``servoj``, ur_rtde ``servoJ(q, speed, acceleration, time=0.002,
lookahead_time, gain)``; a joint trajectory controller interpolates between commanded waypoints
the same way). So here a step's command accumulates from the previous *command*, not from the
measured joints, and the servo setpoint ramps linearly from the previous command to the new one
over the control period, one interpolated target per 0.002 s physics step. The servos (kp 8000
N m/rad, kd 400 N m s/rad, :data:`SERVOS`) track a ramp of speed v with a constant lag
kd/kp * v: a time lag of 0.05 s, inside ``servoj``'s lookahead range 0.03-0.2 s, within the
published 150 N m torque limit and pi rad/s joint speed (the fastest command, 0.125 rad per
0.2 s, is 0.625 rad/s). A lag shows up as a tracking offset, not as a loss: a run of identical
steps carries out 100% of each once moving, and the first step from rest about 75%.

``servo="soft"`` keeps the first backend's servo as a named stress setting: kp 2000, kd 400
(tau = kd/kp = 0.2 s, the gains of public MuJoCo UR models), the setpoint jumps to *measured* q +
step at once, so each 0.2 s step carries out about 63% of its command, moving or not.

Modes (``mode=``):

* ``"dynamic"`` (default): every step advances a fixed control period, :data:`CONTROL_PERIOD` =
  0.2 s (100 physics steps of 0.002 s) unless ``control_period`` says otherwise. The arm carries
  momentum between steps (joint velocities are not in the observation; the task option
  ``command_in_obs`` adds the commanded joints, what the controller knows).
* ``"settle"``: every step sets the setpoint to the command at once and runs until all six joint
  speeds are below ``settle_velocity`` (:data:`SETTLE_VELOCITY` = 0.005 rad/s, checked every
  0.01 s) or ``settle_max_time`` (:data:`SETTLE_MAX_TIME` = 2 s) of simulated time has passed.
  Near rest the residual joint error is about kd/kp * |qdot|, well under a milliradian, so a
  settled step lands where the kinematic backend would put it.

Perturbations, for robustness studies (docs/mujoco.md): ``gain_scale`` multiplies kp (the servo
stiffness, as ``servoj``'s ``gain``), ``payload`` [kg] hangs a mass at the flange (up to the rated
5 kg; compensated, as the controller does for a configured payload), ``latency`` delays the
setpoint stream by that many physics steps, and ``joint_noise`` [rad] adds Gaussian noise to the
measured joints (seeded by ``noise_seed``; the command, the controller's own value, stays exact).

The simulation without ``joint_noise`` has no randomness: the same start and the same commands give
bitwise the same trajectory, and :meth:`MujocoBackend.reset` restores the whole state
(``mj_resetData``, joints, zero velocities, setpoints at the start pose, ``mj_forward``). Floor
contact is off unless ``floor_contact=True`` (the arm then passes through the floor, as on the
kinematic backend).

Physics never needs OpenGL: ``mujoco`` is imported with its GL set-up switched off, whatever
``MUJOCO_GL`` says, so importing this module, building a backend and stepping work on a machine
without any GL library. Only :meth:`MujocoBackend.render` needs one, and it picks the GL backend
when its first renderer is made: ``MUJOCO_GL`` if set (``osmesa``, ``egl`` or ``glfw``), else
``glfw`` where a display is present and ``osmesa`` (Debian package ``libosmesa6`` plus PyOpenGL)
on a headless machine (``egl`` is faster where a GPU driver is present). If that backend cannot
be loaded or cannot make a context, rendering raises :class:`RenderingUnavailable`, one line
naming the package and ``MUJOCO_GL``; :func:`rendering_unavailable` asks without raising.
"""

from __future__ import annotations

import importlib
import itertools
import os
import sys
from dataclasses import dataclass
from importlib import resources

import numpy as np


def _import_mujoco():
    """``import mujoco`` with its GL set-up off: ``mujoco`` reads ``MUJOCO_GL`` once, at import,
    and loads that GL library then (``osmesa`` without libOSMesa dies inside PyOpenGL). Rendering
    makes its own context later (:func:`_gl_context_class`), so the import never needs OpenGL."""
    saved = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco
    finally:
        if saved is None:
            del os.environ["MUJOCO_GL"]
        else:
            os.environ["MUJOCO_GL"] = saved
    return mujoco


mujoco = _import_mujoco()

from conseq.env import robot  # noqa: E402
from conseq.env.array_state import ArrayState  # noqa: E402
from conseq.env.sim.options import check_number  # noqa: E402

#: Path of the packaged MJCF model.
MODEL_PATH = resources.files("conseq.env.sim") / "assets" / "ur5e.xml"
#: Physics timestep [s] (set in the model): one servo setpoint per step, ``servoj``'s 500 Hz
#: (URScript manual, servoj ``t = 0.002``; ur_rtde's servoJ examples stream at 500 Hz).
TIMESTEP = 0.002
#: Control period [s] of the dynamic mode: one policy step, 100 physics steps.
CONTROL_PERIOD = 0.2
#: Settle mode: a step ends when every joint speed is below this [rad/s] ...
SETTLE_VELOCITY = 0.005
#: ... or after this much simulated time [s].
SETTLE_MAX_TIME = 2.0
#: Settle mode checks the joint speeds every this many physics steps (0.01 s).
SETTLE_CHECK_STEPS = 5
MODES = ("dynamic", "settle")
#: The UR5e's rated payload [kg] (docs/ur5e_facts.md): the largest ``payload`` accepted.
RATED_PAYLOAD = 5.0
#: Radius [m] of the payload's solid sphere, centred 0.05 m out from the flange (its inertia).
PAYLOAD_RADIUS = 0.05


@dataclass(frozen=True)
class Servo:
    """A servo model of shoulder_pan, shoulder_lift and elbow.

    ``kp`` [N m/rad] and ``kd`` [N m s/rad]: tau = kp (setpoint - q) - kd qdot, clipped to 150 N m
    (docs/ur5e_facts.md). ``streamed``: the step's command accumulates from the previous command and
    the setpoint ramps to it over the control period (as ``servoj`` streaming); otherwise the
    command is measured q + step and the setpoint jumps there at once.
    """

    kp: float
    kd: float
    streamed: bool
    about: str

    @property
    def lag(self) -> float:
        """Tracking lag [s] of a ramp at steady state: kd / kp."""
        return self.kd / self.kp


#: The servo models (``servo=``). "ur5e": streamed setpoints, a 0.05 s tracking lag, inside
#: servoj's lookahead_time range 0.03-0.2 s (URScript manual), well within 150 N m and pi rad/s.
#: "soft": the first backend's servo (public MuJoCo UR models' kp 2000, kd 400; tau 0.2 s), kept
#: as a named stress setting: each 0.2 s step carries out about 63% of its command.
SERVOS = {
    "ur5e": Servo(8000.0, 400.0, True, "streamed setpoints, kp 8000, kd 400 (lag 0.05 s)"),
    "soft": Servo(2000.0, 400.0, False, "setpoint jumps to measured q + step, kp 2000, kd 400 (tau 0.2 s)"),
}

_ACTIVE = slice(0, 3)
_WRISTS = slice(3, 6)
_MARKER_BODIES = {"goal": "goal_marker", "via point": "via_marker"}
_HIDDEN = np.array([0.0, 0.0, -5.0])


def load_model() -> mujoco.MjModel:
    """The packaged UR5e model."""
    with resources.as_file(MODEL_PATH) as path:
        return mujoco.MjModel.from_xml_path(str(path))


class MujocoBackend(ArrayState):
    """``num_envs`` simulated UR5e arms, one ``MjData`` each, sharing one model.

    Args:
        num_envs: number of arms N.
        mode: ``"dynamic"`` (fixed control period) or ``"settle"`` (run until at rest).
        servo: the servo model, a key of :data:`SERVOS` (``"ur5e"``, default; ``"soft"``).
        control_period: seconds of simulation per step in dynamic mode (a multiple of 0.002).
        settle_velocity: joint-speed bound [rad/s] that ends a settle-mode step.
        settle_max_time: cap [s] on the simulated time of one settle-mode step.
        floor_contact: whether the arm collides with the floor. Off by default: the arm passes
            through the floor like the kinematic backend (goals lie 0.242 m or more above it),
            and a step is about 40% cheaper; on, a pose pressed into the floor stops short of FK.
        gain_scale: factor on kp (0.1-10; 1: the servo's own).
        payload: mass [kg] at the flange, 0 to :data:`RATED_PAYLOAD`.
        latency: physics steps (0.002 s each) by which the setpoints reach the servos late,
            fewer than a control period's.
        joint_noise: standard deviation [rad] of Gaussian noise on the measured joints ``q``.
        noise_seed: seed of that noise.

    Attributes ``q`` (N, 3) [rad] and ``ee_pos`` (N, 3) [m, base_link] are the measured joint
    angles and flange positions, ``command`` (N, 3) [rad] the last commanded joints (what the
    controller knows) and ``step_origin`` the joints the next step's change is added to (the
    command; measured ``q`` on the soft servo). ``move_to`` replaces these with new arrays
    (callers may keep the old ones, as the step distance does).
    """

    name = "mujoco"

    def __init__(
        self,
        num_envs: int,
        mode: str = "dynamic",
        servo: str = "ur5e",
        control_period: float = CONTROL_PERIOD,
        settle_velocity: float = SETTLE_VELOCITY,
        settle_max_time: float = SETTLE_MAX_TIME,
        floor_contact: bool = False,
        gain_scale: float = 1.0,
        payload: float = 0.0,
        latency: int = 0,
        joint_noise: float = 0.0,
        noise_seed: int = 0,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown MuJoCo mode {mode!r}; valid modes: {', '.join(MODES)}")
        if not isinstance(servo, str) or servo not in SERVOS:
            raise ValueError(f"unknown servo {servo!r}; valid servos: {', '.join(SERVOS)}")
        self.model = load_model()
        self.mode = mode
        self.servo_name = servo
        self.servo = SERVOS[servo]
        self.floor_contact = bool(floor_contact)
        if not self.floor_contact:
            # Without contacts the only constraints left are the model's joint ranges (+-2 pi,
            # elbow +-pi), which targets clipped to the thesis's limits never come near.
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        steps = control_period / self.model.opt.timestep
        if control_period <= 0 or abs(steps - round(steps)) > 1e-6:
            raise ValueError(
                f"control_period must be a positive multiple of {self.model.opt.timestep} s, got "
                f"{control_period}"
            )
        if settle_velocity <= 0 or settle_max_time <= 0:
            raise ValueError("settle_velocity and settle_max_time must be positive")
        self.control_period = float(control_period)
        self.control_steps = round(steps)
        self.settle_velocity = float(settle_velocity)
        self.settle_max_steps = int(np.ceil(settle_max_time / self.model.opt.timestep))
        self.gain_scale = check_number("gain_scale", gain_scale, 0.1, 10.0)
        self.payload = check_number("payload", payload, 0.0, RATED_PAYLOAD)
        self.latency = check_number("latency", latency, 0, self.control_steps - 1, integer=True)
        self.joint_noise = check_number("joint_noise", joint_noise, 0.0, 0.1)
        self._noise = np.random.default_rng(check_number("noise_seed", noise_seed, 0, 2**63, integer=True))
        self._set_drives()
        self.data = [mujoco.MjData(self.model) for _ in range(num_envs)]
        if self.payload > 0:
            mujoco.mj_setConst(self.model, self.data[0])
        self._flange = self.model.site("flange").id
        #: Simulated seconds the last step took per arm (the control period in dynamic mode).
        self.last_step_time = np.zeros(num_envs)
        self.q = np.zeros((num_envs, 3))
        self.ee_pos = np.zeros((num_envs, 3))
        self.command = np.zeros((num_envs, 3))
        #: Setpoint speed [rad/s] of each arm's last streamed step (continued during ``latency``).
        self.setpoint_speed = np.zeros((num_envs, 3))
        self.reset(np.arange(num_envs), np.zeros((num_envs, 3)))
        self._renderer: _Offscreen | None = None
        self._render_data: mujoco.MjData | None = None

    def _set_drives(self) -> None:
        """The servo's gains on the three big joints, the payload's mass and inertia."""
        m, kp = self.model, self.servo.kp * self.gain_scale
        m.actuator_gainprm[_ACTIVE, 0] = kp
        m.actuator_biasprm[_ACTIVE, 1] = -kp
        m.actuator_biasprm[_ACTIVE, 2] = -self.servo.kd
        if self.payload > 0:
            body = m.body("payload").id
            m.body_mass[body] = self.payload
            m.body_inertia[body] = 0.4 * self.payload * PAYLOAD_RADIUS**2

    #: The arrays checkpointed by the trainer (the MjData are not: see docs/design.md, Checkpoints).
    state_attributes: tuple[str, ...] = ("last_step_time", "q", "ee_pos", "command", "setpoint_speed")

    @property
    def num_envs(self) -> int:
        return len(self.data)

    @property
    def step_origin(self) -> np.ndarray:
        """The joints [rad] (N, 3) a step's change is added to: the command, or on the soft servo
        the measured joints."""
        return self.command if self.servo.streamed else self.q

    def reset(self, rows: np.ndarray, q: np.ndarray) -> None:
        """Restore arms ``rows`` to rest at joints ``q`` (len(rows), 3) [rad], wrists at WRIST_POSE."""
        q = np.asarray(q, dtype=np.float64).reshape(len(rows), 3)
        for row, q_row in zip(np.asarray(rows).tolist(), q):
            d = self.data[row]
            mujoco.mj_resetData(self.model, d)
            d.qpos[_ACTIVE] = q_row
            d.qpos[_WRISTS] = robot.WRIST_POSE
            d.qvel[:] = 0.0
            d.act[_ACTIVE] = q_row
            d.act[_WRISTS] = robot.WRIST_POSE
            d.ctrl[:] = 0.0
            mujoco.mj_forward(self.model, d)
            self.q[row] = self._measured(d)
            self.ee_pos[row] = d.site_xpos[self._flange]
            self.command[row] = q_row
            self.setpoint_speed[row] = 0.0

    def _measured(self, d: mujoco.MjData) -> np.ndarray:
        q = d.qpos[_ACTIVE]
        return q + self._noise.normal(0.0, self.joint_noise, 3) if self.joint_noise else q.copy()

    def move_to(self, target: np.ndarray) -> None:
        """Command joint targets (N, 3) [rad] and advance every arm by one control step."""
        m, lag = self.model, self.latency
        q = np.empty((self.num_envs, 3))
        ee = np.empty((self.num_envs, 3))
        speed = self.setpoint_speed.copy()
        for row, d in enumerate(self.data):
            t0 = d.time
            if self.mode == "dynamic" and self.servo.streamed:
                # The setpoint ramps from the previous command to the new one, reaching the
                # servos ``latency`` physics steps late (the old ramp goes on meanwhile).
                speed[row] = (target[row] - self.command[row]) / self.control_period
                d.act[_ACTIVE] = self.command[row] - lag * m.opt.timestep * self.setpoint_speed[row]
                if lag:
                    d.ctrl[_ACTIVE] = self.setpoint_speed[row]
                    mujoco.mj_step(m, d, nstep=lag)
                d.ctrl[_ACTIVE] = speed[row]
                mujoco.mj_step(m, d, nstep=self.control_steps - lag)
            else:
                if lag:  # the old setpoint holds until the new one arrives
                    mujoco.mj_step(m, d, nstep=lag)
                d.act[_ACTIVE] = target[row]
                if self.mode == "dynamic":
                    mujoco.mj_step(m, d, nstep=self.control_steps - lag)
                else:
                    self._settle(d)
            self.last_step_time[row] = d.time - t0
            mujoco.mj_kinematics(m, d)  # positions of the state reached, not of the last substep
            q[row] = self._measured(d)
            ee[row] = d.site_xpos[self._flange]
        self.q, self.ee_pos, self.setpoint_speed = q, ee, speed
        self.command = np.array(target, dtype=np.float64)

    def servo_to(self, setpoint: np.ndarray, seconds: float, row: int = 0) -> None:
        """Hold the three servo setpoints of arm ``row`` at ``setpoint`` (3,) [rad] for ``seconds``
        (a multiple of the 0.002 s timestep): one streamed target, as a UR's ``servoj`` takes it.
        Updates ``q`` and ``ee_pos`` of that arm; the step API (``move_to``) is not involved."""
        d = self.data[row]
        d.act[_ACTIVE] = setpoint
        d.ctrl[_ACTIVE] = 0.0
        mujoco.mj_step(self.model, d, nstep=round(seconds / self.model.opt.timestep))
        mujoco.mj_kinematics(self.model, d)
        self.q[row] = self._measured(d)
        self.ee_pos[row] = d.site_xpos[self._flange]

    def _settle(self, d: mujoco.MjData) -> None:
        steps = 0
        while steps < self.settle_max_steps:
            n = min(SETTLE_CHECK_STEPS, self.settle_max_steps - steps)
            mujoco.mj_step(self.model, d, nstep=n)
            steps += n
            if np.abs(d.qvel).max() < self.settle_velocity:
                break

    def state(self, row: int) -> np.ndarray:
        """The full physics state of arm ``row`` (``mjSTATE_PHYSICS``: time, qpos, qvel, act)."""
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        out = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data[row], out, spec)
        return out

    def render(
        self,
        markers: dict[str, np.ndarray],
        path: np.ndarray | None = None,
        row: int = 0,
        width: int = 480,
        height: int = 480,
    ) -> np.ndarray:
        """RGB frame (height, width, 3) uint8 of arm ``row`` from the model's ``overview`` camera.

        ``markers`` maps 'goal' and 'via point' to positions [m] (others are ignored); ``path``
        (T, 3) [m], if given, is drawn as a red flange trail. Rendering uses its own ``MjData``,
        so it never changes the simulation.
        """
        m = self.model
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None
            self._renderer = _Offscreen(m, width, height)
            self._render_data = mujoco.MjData(m)
        rd, d = self._render_data, self.data[row]
        rd.qpos[:] = d.qpos
        rd.qvel[:] = d.qvel
        for name, body in _MARKER_BODIES.items():
            mocap = m.body(body).mocapid[0]
            rd.mocap_pos[mocap] = np.asarray(markers[name], dtype=np.float64) if name in markers else _HIDDEN
        mujoco.mj_kinematics(m, rd)
        mujoco.mj_camlight(m, rd)  # camera and light poses
        self._renderer.update_scene(rd)
        if path is not None and len(path) > 1:
            _add_trail(self._renderer.scene, np.asarray(path, dtype=np.float64))
        return self._renderer.render().copy()

    def close(self) -> None:
        """Free the offscreen renderer, if one was made."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self) -> None:  # the GL context is not freed by garbage collection alone
        try:
            self.close()
        except Exception:
            pass


#: What a machine without a usable GL backend is told (with the backend that was tried).
GL_HELP = (
    "MuJoCo rendering needs an OpenGL library: install OSMesa (Debian/Ubuntu: apt-get install libosmesa6) "
    "or set MUJOCO_GL to a GL backend this machine has (egl with a GPU driver, glfw with a display)"
)
_GL_MODULES = {"osmesa": "mujoco.osmesa", "egl": "mujoco.egl", "glfw": "mujoco.glfw", "glx": "mujoco.glfw"}
_gl_failure: str | None = None
_gl_checked: bool = False


class RenderingUnavailable(RuntimeError):
    """No usable OpenGL backend for MuJoCo's offscreen rendering (physics is unaffected)."""


def gl_backend() -> str:
    """The GL backend rendering uses: ``MUJOCO_GL`` if set, else glfw with a display, else osmesa."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    headless = not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")
    return "osmesa" if sys.platform.startswith("linux") and headless else "glfw"


def _unavailable(name: str, exc: BaseException) -> RenderingUnavailable:
    cause = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return RenderingUnavailable(
        f"{GL_HELP} (MUJOCO_GL={name}: {type(exc).__name__}{': ' + cause if cause else ''})"
    )


def _gl_context_class() -> type:
    """The ``GLContext`` class of :func:`gl_backend`, imported now (the first render) and not before."""
    name = gl_backend()
    if name not in _GL_MODULES:
        raise RenderingUnavailable(f"{GL_HELP} (MUJOCO_GL={name} is not one of {', '.join(_GL_MODULES)})")
    try:
        return importlib.import_module(_GL_MODULES[name]).GLContext
    except Exception as exc:  # PyOpenGL without its library fails with AttributeError, OSError, ...
        raise _unavailable(name, exc) from exc


def _make_gl_context(width: int, height: int):
    global _gl_failure, _gl_checked
    if _gl_failure is not None:  # a failed GL import leaves PyOpenGL half set up: fail the same way
        raise RenderingUnavailable(_gl_failure)
    try:
        try:
            context = _gl_context_class()(width, height)
        except RenderingUnavailable:
            raise
        except Exception as exc:  # e.g. glfw without a display, EGL without a device
            raise _unavailable(gl_backend(), exc) from exc
    except RenderingUnavailable as exc:
        _gl_failure = str(exc)
        raise
    _gl_checked = True
    return context


def rendering_unavailable() -> str | None:
    """None when MuJoCo can render here, else the one-line reason (what to install)."""
    if _gl_failure is None and not _gl_checked:
        try:
            _make_gl_context(1, 1).free()
        except RenderingUnavailable:
            pass
    return _gl_failure


class _Offscreen:
    """An offscreen RGB renderer of the model's ``overview`` camera on its own GL context."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        buffer = (model.vis.global_.offwidth, model.vis.global_.offheight)
        if width > buffer[0] or height > buffer[1]:
            raise ValueError(
                f"image {width}x{height} is larger than the model's offscreen buffer {buffer[0]}x{buffer[1]}"
            )
        self.width, self.height, self.model = width, height, model
        self._gl = _make_gl_context(width, height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self.scene = mujoco.MjvScene(model, maxgeom=10000)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = model.camera("overview").id
        self._rect = mujoco.MjrRect(0, 0, width, height)

    def update_scene(self, data: mujoco.MjData) -> None:
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )

    def render(self) -> np.ndarray:
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._context)
        out = np.empty((self.height, self.width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(out, None, self._rect, self._context)
        return np.flipud(out)

    def close(self) -> None:
        if self._context is not None:
            self._context.free()
            self._context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None


_TRAIL_RGBA = np.array([0.85, 0.1, 0.1, 1.0], dtype=np.float32)


def _add_trail(scene: mujoco.MjvScene, path: np.ndarray, width: float = 0.006) -> None:
    """Append the polyline ``path`` (T, 3) to ``scene`` as thin capsules, as many as fit."""
    for a, b in itertools.pairwise(path):
        if scene.ngeom >= scene.maxgeom:
            return
        if np.linalg.norm(b - a) < 1e-6:
            continue
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(
            geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), _TRAIL_RGBA
        )
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, width, a, b)
        scene.ngeom += 1
