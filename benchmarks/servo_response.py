"""The MuJoCo servos' step response: commanded and measured joints over a few policy steps.

For each servo model (:data:`conseq.env.sim.mujoco.SERVOS`) an arm at rest (joints 0.2, -1.2, 1.2 rad)
gets four full steps (action +1 on base, shoulder and elbow: 0.125 rad each per 0.2 s), then two
zero actions. Recorded every 0.002 s physics step (through MuJoCo's control callback): the servo
setpoint and the measured joint of shoulder_lift, its torque and speed. Printed per servo: the
share of each step's command carried out (measured change / commanded change), the tracking lag
at the end of the run [rad and s], the peak torque [N m] and joint speed [rad/s] against the
UR5e's 150 N m and pi rad/s. Then the same over random actions (uniform in [-1, 1]^3, 2,000 steps
from valid starts, episodes of 50): the mean share carried out once an action repeats.

Run: ``.venv/bin/python benchmarks/servo_response.py --out docs/figures/servo_response.png``
(seconds). The figure is the one in docs/mujoco.md.
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

from conseq.env import robot
from conseq.env.sim.mujoco import SERVOS, MujocoBackend

START = np.array([[0.2, -1.2, 1.2]])
ACTIONS = [1.0] * 4 + [0.0] * 2
JOINT = 1  # shoulder_lift


def step_response(servo: str) -> dict:
    """Trace and summary of the scripted steps on ``servo``."""
    arm = MujocoBackend(1, servo=servo)
    arm.reset(np.array([0]), START)
    trace: list[tuple[float, float, float, float, float]] = []

    def record(model, data):
        trace.append(
            (data.time, data.act[JOINT], data.qpos[JOINT], data.actuator_force[JOINT], data.qvel[JOINT])
        )

    mujoco.set_mjcb_control(record)
    shares, commands, measured = [], [START[0, JOINT]], [START[0, JOINT]]
    try:
        for a in ACTIONS:
            before_q, before_c = arm.q.copy(), arm.command.copy()
            arm.move_to(robot.joint_step(arm.step_origin, np.full((1, 3), a)))
            commanded = (arm.command - before_c)[0, JOINT] if arm.servo.streamed else 0.125 * a
            if a:
                shares.append(float((arm.q - before_q)[0, JOINT] / commanded))
            commands.append(float(arm.command[0, JOINT]))
            measured.append(float(arm.q[0, JOINT]))
    finally:
        mujoco.set_mjcb_control(None)
    t, setpoint, q, torque, speed = (np.array(c) for c in zip(*trace))
    speed_now = 0.125 / arm.control_period
    lag = float(
        setpoint[len(ACTIONS[:4]) * arm.control_steps - 1] - q[len(ACTIONS[:4]) * arm.control_steps - 1]
    )
    return {
        "servo": servo,
        "about": SERVOS[servo].about,
        "share_carried_out_per_step": [round(s, 3) for s in shares],
        "lag_rad_at_speed": round(lag, 4),
        "lag_s_at_speed": round(lag / speed_now, 4),
        "peak_torque_nm": round(float(np.abs(torque).max()), 1),
        "peak_speed_rad_s": round(float(np.abs(speed).max()), 3),
        "trace": {"t": t, "setpoint": setpoint, "q": q},
        "steps": {"command": commands, "measured": measured},
    }


def random_shares(servo: str, steps: int = 2000, seed: int = 0) -> float:
    """Mean share of a repeated random action's command carried out (the step after the first)."""
    rng = np.random.default_rng(seed)
    arm = MujocoBackend(1, servo=servo)
    shares = []
    for episode in range(steps // 50):
        start = robot.sample_joints([np.random.default_rng(seed + episode)])
        arm.reset(np.array([0]), start)
        for t in range(50):
            if t % 2 == 0:
                action = rng.uniform(-1, 1, (1, 3))
            before_q, origin = arm.q.copy(), arm.step_origin.copy()
            target = robot.joint_step(origin, action)
            arm.move_to(target)
            change = target - origin
            if t % 2 == 1:
                ok = np.abs(change) > 0.02
                shares.extend(((arm.q - before_q)[ok] / change[ok]).tolist())
    return float(np.mean(shares))


def plot(results: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 3.6), sharey=True)
    for ax, r in zip(np.atleast_1d(axes), results):
        tr = r["trace"]
        ax.plot(tr["t"], tr["setpoint"], color="tab:orange", lw=1.5, label="servo setpoint")
        ax.plot(tr["t"], tr["q"], color="tab:blue", lw=1.5, label="measured joint")
        # A streamed command is due at the end of its step, the soft servo's at once.
        due = np.arange(len(r["steps"]["command"])) * 0.2 - (0.0 if SERVOS[r["servo"]].streamed else 0.2)
        ax.plot(
            due[1:], r["steps"]["command"][1:], "o", color="tab:red", ms=4, label="policy command, when due"
        )
        ax.set_title(f"servo={r['servo']}: {r['about']}", fontsize=8)
        ax.set_xlabel("time [s] (policy step every 0.2 s)")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("shoulder_lift [rad]")
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="upper left")
    fig.suptitle("Four full steps (+0.125 rad each), then two zero actions", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/servo_response.png", help="the figure (PNG)")
    parser.add_argument("--json", default=None, help="also write the summary here")
    args = parser.parse_args()
    results = [step_response(s) for s in SERVOS]
    summary = []
    for r in results:
        row = {k: v for k, v in r.items() if k not in ("trace", "steps")}
        row["random_actions_share_once_repeated"] = round(random_shares(r["servo"]), 3)
        summary.append(row)
        print(json.dumps(row))
    plot(results, args.out)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
