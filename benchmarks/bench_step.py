"""The strong recipe's training step on each task: against Stable-Baselines3, sbx and the roofline.

For each task, in one process and at one thread count (``--core N`` pins the process to a core):
- conseq: a population of the strong study's size (5 agents) on ``--config strong`` (its
  per-task settings: velocity's mixture actor), in the precision ``auto`` picks here (each step:
  every agent's environment step, then the config's ``updates_per_step`` gradient steps), eager
  and with ``compile = true`` (the whole update as one torch.compile graph; compiled before
  timing);
- SB3: Stable-Baselines3's SAC on the same task and task options with the same networks (the
  config's: 128-128, velocity 64-64), batch and updates per step, one agent (SB3 has neither
  the critics' layer norm nor the mixture actor: its update is the Gaussian SAC's);
- sbx: sbx's SAC (JAX; ``pip install sbx-rl``), the same settings as SB3's, where it is installed
  (XLA on one thread with ``--threads 1``);
- the roofline: one update counts 2 x batch x (4 x actor MACs + (8 + 4K) x critic MACs) FLOPs,
  K the actor's components (1 for a Gaussian): the actor forward twice and backward once, the
  twin critics for the target, forward and backward, and the actor loss's forward and
  input-backward through K draws. It is divided by the rate of a 1024 x 1024 matrix product in
  the same precision and thread count, measured in the same run.

Every learner is built and warmed up first, then timed in ``--rounds`` interleaved rounds of
``--steps`` environment steps each (the median round kept), so that a slow spell of the machine
falls on all of them. Prints per task and learner the agent-steps per second (the median round)
and the ratio to sbx per agent (to SB3 where sbx is missing): the median over rounds of the
ratio within a round, with its quartiles, which the machine's drift over minutes does not move as
it moves each learner's own median; ``--json FILE`` writes the numbers.

    .venv/bin/python benchmarks/bench_step.py [--steps 100] [--rounds 3] [--threads 1] [--core 1]
        [--tasks reach via_point velocity] [--config strong | thesis | FILE] [--population P]

``--config thesis --population 8`` times the thesis's networks (512-256-64, one update per step,
SAC's defaults) at the paper study's population instead.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import statistics
import tempfile
import time

import gymnasium as gym
import torch
from peers import xla_on_one_thread  # benchmarks/peers.py
from stable_baselines3 import SAC

import conseq
from conseq.env.robot import ACTION_DIM
from conseq.env.tasks import TASKS
from conseq.learn.precision import resolve
from conseq.learn.process import prepare_cpu_process
from conseq.run.config import load_config
from conseq.run.rundir import provenance
from conseq.run.train import Trainer

#: Agents per population in the strong study.
POPULATION = {"reach": 5, "via_point": 5, "velocity": 5}


def mlp_macs(sizes) -> int:
    """Multiply-accumulates of one forward pass of an MLP with these layer sizes, per sample."""
    return sum(a * b for a, b in itertools.pairwise(sizes))


def update_flops(obs_dim: int, hidden: tuple[int, ...], batch: int, components: int) -> float:
    """The roofline's FLOPs of one update of one agent (see the module's docstring)."""
    head = 2 * ACTION_DIM if components == 1 else components * (2 * ACTION_DIM + 1)
    actor = mlp_macs((obs_dim, *hidden, head))
    critic = mlp_macs((obs_dim + ACTION_DIM, *hidden, 1))
    return 2.0 * batch * (4 * actor + (8 + 4 * components) * critic)


def matmul_rate(dtype: torch.dtype, seconds: float = 1.5) -> float:
    """FLOP/s of a 1024 x 1024 matrix product in ``dtype`` at the current thread count."""
    a, b = torch.randn(1024, 1024, dtype=dtype), torch.randn(1024, 1024, dtype=dtype)
    a @ b
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        count += 1
    return 2 * 1024**3 * count / (time.perf_counter() - start)


def step_config(
    task: str,
    warmup: int,
    compile: bool = False,
    config: str | None = "strong",
    population: int | None = None,
    extra: tuple[str, ...] = (),
):
    """The benchmarked config: ``config`` (a shipped name or path; None: the thesis's defaults) on
    ``task`` with ``population`` agents (default: the strong study's, :data:`POPULATION`) and
    the ``extra`` assignments (key=value)."""
    agents = population or POPULATION[task]
    return load_config(
        config,
        assignments=[
            f"task={task}",
            f'seeds="0-{agents - 1}"',
            "episodes=100000",
            f"sac.warmup_steps={warmup}",
            "eval_episodes=0",
            "log_steps=false",
            "tensorboard=false",
            f"compile={str(compile).lower()}",
            *extra,
        ],
    )


def conseq_stepper(config, untimed: int, workdir: str):
    """A fresh Trainer for ``config`` after ``untimed`` steps (the warm-up, then updates, which
    also compile where ``compile`` is on); returns ``run(steps)``."""
    trainer = Trainer(config, workdir)
    trainer.start()
    for _ in range(untimed):
        trainer.train_step()

    def run(steps: int) -> None:
        for _ in range(steps):
            trainer.train_step()

    return run


def peer_stepper(algorithm, config, untimed: int):
    """SB3's or sbx's SAC (``algorithm``) on the config's task, networks and updates, after
    ``untimed`` steps (half of them random warm-up); returns ``run(steps)``."""
    sac = config.sac
    env = gym.make(conseq.ENV_IDS[config.task], **config.task_options)
    model = algorithm(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": list(sac.hidden)},
        learning_rate=sac.lr,
        buffer_size=100_000,
        batch_size=sac.batch_size,
        tau=sac.tau,
        gamma=sac.gamma,
        ent_coef="auto",
        target_entropy=sac.target_entropy,
        learning_starts=untimed // 2,
        train_freq=1,
        gradient_steps=sac.updates_per_step,
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=untimed)

    def run(steps: int) -> None:
        model.learn(total_timesteps=steps, reset_num_timesteps=False)

    return run


def sbx_sac():
    """sbx's SAC class, or None where sbx is not installed."""
    try:
        from sbx import SAC
    except ImportError:
        return None
    return SAC


def interleaved(steppers: dict, steps: int, rounds: int) -> dict[str, list[float]]:
    """Seconds per environment step of each stepper in each of ``rounds`` interleaved rounds (the
    order reversed every other round, so that no learner always runs first)."""
    times = {name: [] for name in steppers}
    for r in range(rounds):
        for name in list(steppers)[:: 1 if r % 2 == 0 else -1]:
            start = time.perf_counter()
            steppers[name](steps)
            times[name].append((time.perf_counter() - start) / steps)
    return times


def paired_ratios(times: dict[str, list[float]], agents: dict[str, int], reference: str) -> dict:
    """Each learner's agent-steps per second over the reference's, per round (the two timed
    seconds apart, so that the machine's slow spells fall on both): the median and quartiles."""
    out = {}
    for name, t in times.items():
        ratios = [agents[name] * ref / own for own, ref in zip(t, times[reference])]
        q1, median, q3 = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios * 3
        out[name] = {"median": median, "q1": q1, "q3": q3}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="timed environment steps per round")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds")
    parser.add_argument("--warmup", type=int, default=300, help="untimed steps first (half uniform)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--core", type=int, default=None, help="pin the process to this CPU core")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument(
        "--config", default="strong", help="a shipped config or file; 'thesis': the defaults (512-256-64)"
    )
    parser.add_argument("--population", type=int, default=None, help="agents (default: the strong study's)")
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args()
    if args.core is not None:
        os.sched_setaffinity(0, {args.core})
    if args.threads == 1:  # before jax is imported: XLA's CPU client on one thread, as torch
        xla_on_one_thread()
    torch.set_num_threads(args.threads)
    prepare_cpu_process()  # all sides: flushed denormals, and glibc keeping freed memory
    config_name = None if args.config == "thesis" else args.config
    rates_of = {}  # precision -> FLOP/s of the roofline's matmul, measured once
    sbx = sbx_sac()
    print(
        f"threads {args.threads}, core {args.core}, cpu {torch.backends.cpu.get_cpu_capability()}, "
        f"{platform.processor() or platform.machine()}; sbx {'installed' if sbx else 'not installed'}"
    )
    reference = "sbx" if sbx else "SB3"
    print(
        f"{'task':<10}{'learner':<18}{'agents':>7}{'ms/step':>9}{'agent steps/s':>15}"
        f"{'vs ' + reference:>9}{'of roofline':>13}{'quartiles':>12}"
    )
    rows = []
    for task in args.tasks:
        config = step_config(task, args.warmup // 2, config=config_name, population=args.population)
        p, sac = len(config.seeds), config.sac
        precision = resolve(config.precision)
        if precision not in rates_of:
            rates_of[precision] = matmul_rate(torch.bfloat16 if precision == "bfloat16" else torch.float32)
            print(f"precision {precision}: 1024x1024 matmul {rates_of[precision] / 1e9:.1f} GFLOP/s")
        rate = rates_of[precision]
        with tempfile.TemporaryDirectory() as tmp:
            steppers = {
                "conseq": conseq_stepper(config, args.warmup, f"{tmp}/eager"),
                "conseq compiled": conseq_stepper(
                    step_config(task, args.warmup // 2, True, config_name, args.population),
                    args.warmup,
                    f"{tmp}/compiled",
                ),
                "SB3": peer_stepper(SAC, config, args.warmup),
            }
            if sbx:
                steppers["sbx"] = peer_stepper(sbx, config, args.warmup)
            times = interleaved(steppers, args.steps, args.rounds)
        seconds = {name: statistics.median(t) for name, t in times.items()}
        obs_dim = gym.make(conseq.ENV_IDS[task], **config.task_options).observation_space.shape[0]
        flops = (
            p * sac.updates_per_step * update_flops(obs_dim, sac.hidden, sac.batch_size, sac.actor_components)
        )
        agents = {name: (p if name.startswith("conseq") else 1) for name in seconds}
        rates = {name: agents[name] / seconds[name] for name in seconds}
        ratios = paired_ratios(times, agents, reference)
        for name in seconds:
            row = {
                "task": task,
                "learner": name,
                "agents": agents[name],
                "precision": precision if name.startswith("conseq") else "float32",
                "ms_per_step": 1e3 * seconds[name],
                "agent_steps_per_s": rates[name],
                f"vs_{reference.lower()}_per_agent": ratios[name]["median"],
                f"vs_{reference.lower()}_quartiles": [ratios[name]["q1"], ratios[name]["q3"]],
                "ms_per_step_rounds": [1e3 * t for t in times[name]],
                "of_roofline": flops / seconds[name] / rate if name.startswith("conseq") else None,
            }
            rows.append(row)
            roof = f"{row['of_roofline']:>12.0%}" if row["of_roofline"] is not None else f"{'':>12}"
            print(
                f"{task:<10}{name:<18}{agents[name]:>7}{row['ms_per_step']:>9.1f}{rates[name]:>15.1f}"
                f"{ratios[name]['median']:>8.2f}x {roof}"
                f"{ratios[name]['q1']:>8.2f}-{ratios[name]['q3']:.2f}"
            )
    if args.json:
        meta = {
            "threads": args.threads,
            "core": args.core,
            "matmul_gflops": {k: v / 1e9 for k, v in rates_of.items()},
            "config": args.config,
            "population": args.population,
            **provenance(),
        }
        with open(args.json, "w") as f:
            json.dump({**meta, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
