"""MuJoCo backend: agreement with the analytic kinematics, and speed.

Agreement
  (1) model: the ``flange`` site vs :func:`conseq.env.robot.flange_position` at random joint
      configurations (uniform within the joint limits; target: within 1 mm);
  (2) settle mode: the flange after a step vs FK of the commanded joints q + 0.125 a, random
      actions from valid starts (target: within 5 mm on 99% of steps), with floor contact off
      (the default) and on;
  (3) dynamic mode, for each servo model (``ur5e``, the default, and ``soft``): how well FK of the
      commanded joints (the ``fk`` approximator) predicts where the flange ends up after one
      control period; for reference also the planner's one-line lag model, FK(o + f (c - o)) with
      o the step's origin (the previous command; the measured joints on the soft servo), c the
      command and f the share of a step from rest carried out (:func:`conseq.env.planner.step_fraction`),
      and on the UR5e servo the kinematic backend's closed-form lag (``lag=UR5E_LAG``) given the
      same actions;
  (4) dynamic mode: the ``learned`` approximator fitted on dynamic-mode transitions, against
      ``fk``, on held-out dynamic-mode transitions: where a learned model earns its place.
Speed
  env steps per second of one environment through ``gymnasium.make`` (default wrappers), random
  pre-generated actions, reset when an episode ends; best of ``--repeats`` (target for the dynamic
  mode: 2,000 steps/s).

Run: ``.venv/bin/python benchmarks/bench_mujoco.py`` (options ``--configs``, ``--steps``,
``--speed-steps``, ``--repeats``; about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

import conseq
from conseq.env import robot
from conseq.env.planner import step_fraction
from conseq.env.sim.kinematic import UR5E_LAG, KinematicBackend
from conseq.env.sim.mujoco import CONTROL_PERIOD, SERVOS, MujocoBackend, load_model


def site_vs_fk(configs: int, seed: int = 0) -> np.ndarray:
    """Distances [m] between the model's flange site and the analytic FK at random joints."""
    model = load_model()
    data = mujoco.MjData(model)
    site = model.site("flange").id
    q = np.random.default_rng(seed).uniform(robot.JOINT_LOW, robot.JOINT_HIGH, size=(configs, 3))
    out = np.empty(configs)
    for i, q_i in enumerate(q):
        data.qpos[:3], data.qpos[3:] = q_i, robot.WRIST_POSE
        mujoco.mj_kinematics(model, data)
        out[i] = np.linalg.norm(data.site_xpos[site] - robot.flange_position(q_i))
    return out


def step_errors(steps: int, seed: int = 0, **options) -> dict[str, np.ndarray]:
    """Random-action rollouts (50-step episodes from valid starts) on one arm.

    Returns per-step distances [m] from the reached flange to FK of the commanded joints (``fk``)
    and to the lag model (``lag``), to the kinematic backend's lag model (``kinematic``, NaN where
    it does not model the servo), the step distance, and whether the arm touched the floor.
    """
    backend = MujocoBackend(1, **options)
    mirror = KinematicBackend(1, lag=UR5E_LAG)  # compared where it models the servo: streamed, 0.2 s
    modelled = (
        backend.servo.streamed and backend.mode == "dynamic" and backend.control_period == CONTROL_PERIOD
    )
    rng = np.random.default_rng(seed)
    fraction = step_fraction("mujoco", options)
    fk, lag, kinematic, travel, contact = (np.full(steps, np.nan) for _ in range(5))
    for i in range(steps):
        if i % 50 == 0:
            start = robot.sample_joints([rng])
            backend.reset(np.array([0]), start)
            mirror.reset(np.array([0]), start)
        action = rng.uniform(-1.0, 1.0, size=(1, 3))
        if modelled:
            mirror.move_to(robot.joint_step(mirror.step_origin, action))
        origin = backend.step_origin
        target = robot.joint_step(origin, action)
        lagged = origin + fraction * (target - origin)
        previous = backend.ee_pos
        backend.move_to(target)
        fk[i] = np.linalg.norm(backend.ee_pos - robot.flange_position(target))
        lag[i] = np.linalg.norm(backend.ee_pos - robot.flange_position(lagged))
        travel[i] = np.linalg.norm(backend.ee_pos - previous)
        contact[i] = backend.data[0].ncon > 0
        if modelled:
            kinematic[i] = np.linalg.norm(backend.ee_pos - mirror.ee_pos)
    return {"fk": fk, "lag": lag, "kinematic": kinematic, "travel": travel, "contact": contact}


def env_rate(steps: int, repeats: int, backend: str = "mujoco", **options) -> tuple[float, float]:
    """Best steps per second of one reach environment made with ``gymnasium.make``: per wall-clock
    second and per second of this process's CPU time (the latter is less sensitive to other
    programs sharing the cores)."""
    kwargs = {"backend_options": options} if options else {}
    env = gym.make("conseq/UR5eReach-v0", backend=backend, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    best, best_cpu = 0.0, 0.0
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        best = max(best, steps / (time.perf_counter() - start))
        best_cpu = max(best_cpu, steps / (time.process_time() - start_cpu))
    env.close()
    return best, best_cpu


def _mm(x: np.ndarray) -> str:
    return (
        f"mean {1e3 * x.mean():6.2f}  median {1e3 * np.median(x):6.2f}  "
        f"p95 {1e3 * np.percentile(x, 95):6.2f}  p99 {1e3 * np.percentile(x, 99):6.2f}  max "
        f"{1e3 * x.max():6.2f} mm"
    )


def learned_vs_fk(samples: int, test_samples: int = 10000) -> None:
    """(4): fit ``learned`` on dynamic-mode MuJoCo transitions; compare with ``fk`` on held-out ones."""
    from conseq.approx import FKApproximator, collect_transitions, evaluate, make_approximator

    start = time.perf_counter()
    train = collect_transitions("reach", samples, seed=0, split="train", backend="mujoco")
    test = collect_transitions("reach", test_samples, seed=0, split="test", backend="mujoco")
    learned = make_approximator("learned")
    learned.fit(train, seed=0)
    print(
        f"(4) dynamic, period {CONTROL_PERIOD} s: {samples} training / {test_samples} test transitions "
        f"({time.perf_counter() - start:.0f} s to collect and fit)"
    )
    for name, model in (("fk", FKApproximator()), ("learned", learned)):
        print(f"      {name:7s} approximator error: {_mm(evaluate(model, test).errors)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=1000, help="random configurations for (1)")
    parser.add_argument("--steps", type=int, default=2000, help="steps per agreement rollout (2), (3)")
    parser.add_argument("--speed-steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--approx-samples", type=int, default=30000, help="training transitions for (4)")
    args = parser.parse_args()

    print("Agreement with analytic FK")
    site = site_vs_fk(args.configs)
    print(
        f"(1) flange site vs FK, {args.configs} configs: {_mm(site)}  [target max < 1 mm: "
        f"{'met' if site.max() < 1e-3 else 'MISSED'}]"
    )
    for contact in (False, True):
        s = step_errors(args.steps, mode="settle", floor_contact=contact)
        within = np.mean(s["fk"] < 5e-3)
        print(
            f"(2) settle, floor contact {'on ' if contact else 'off'}, {args.steps} steps: {_mm(s['fk'])}; "
            f"within 5 mm {100 * within:.2f}% [target 99%: {'met' if within >= 0.99 else 'MISSED'}]; "
            f"steps touching the floor {100 * s['contact'].mean():.1f}%"
        )
    for servo, period in [(servo, period) for servo in SERVOS for period in (CONTROL_PERIOD, 0.05)]:
        s = step_errors(args.steps, mode="dynamic", servo=servo, control_period=period)
        print(f"(3) dynamic, servo {servo}, period {period} s, {args.steps} steps:")
        print(f"      fk  approximator error: {_mm(s['fk'])}")
        print(f"      lag model error:        {_mm(s['lag'])}")
        if not np.isnan(s["kinematic"]).all():
            print(f"      kinematic lag {UR5E_LAG} s:   {_mm(s['kinematic'])}")
        print(
            f"      step distance: mean {s['travel'].mean():.3f} m, max {s['travel'].max():.3f} m, "
            f"> 0.07 m on {100 * np.mean(s['travel'] > 0.07):.1f}% of steps"
        )

    learned_vs_fk(args.approx_samples)

    print(f"\nSpeed, one environment through gymnasium.make (conseq/UR5eReach-v0), best of {args.repeats}")
    rows = [
        ("dynamic 0.2 s (default, servo ur5e)", {"mode": "dynamic"}, 2000),
        ("dynamic 0.2 s, servo soft", {"mode": "dynamic", "servo": "soft"}, None),
        ("dynamic 0.2 s, floor contact", {"mode": "dynamic", "floor_contact": True}, None),
        ("dynamic 0.05 s", {"mode": "dynamic", "control_period": 0.05}, None),
        ("settle", {"mode": "settle"}, None),
    ]
    print(f"  {'mode':34s} {'steps/s':>9s} {'per CPU s':>9s}  target")
    for label, options, target in rows:
        n = args.speed_steps if options["mode"] == "dynamic" else max(200, args.speed_steps // 10)
        rate, cpu_rate = env_rate(n, args.repeats, **options)
        verdict = "" if target is None else f">= {target}: {'met' if rate >= target else 'MISSED'}"
        print(f"  {label:34s} {rate:9.0f} {cpu_rate:9.0f}  {verdict}")
    rate, cpu_rate = env_rate(args.speed_steps, args.repeats, backend="kinematic")
    print(f"  {'kinematic backend, for reference':34s} {rate:9.0f} {cpu_rate:9.0f}")


if __name__ == "__main__":
    assert conseq.ENV_IDS  # registers the environments
    main()
