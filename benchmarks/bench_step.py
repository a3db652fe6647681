"""The strong recipe's training step on each task: against Stable-Baselines3 and the FLOP roofline.

For each task, in one process and at one thread count:
- conseq: a population of the strong study's size (5 agents; velocity 3, the larger of its two
  populations) on ``--config strong`` (its per-task settings: velocity's mixture actor), in the
  precision ``auto`` picks here, timed over ``--steps`` environment steps after warm-up (each
  step: every agent's environment step, then ``updates_per_step`` = 2 gradient steps);
- SB3: Stable-Baselines3's SAC on the same task and task options with the same networks
  (128-128), batch (256) and updates per step (2), one agent (SB3 has neither the critics' layer
  norm nor the mixture actor: its update is the Gaussian SAC's);
- the roofline: one update counts 2 x batch x (4 x actor MACs + (8 + 4K) x critic MACs) FLOPs,
  K the actor's components (1 for a Gaussian): the actor forward twice and backward once, the
  twin critics for the target, forward and backward, and the actor loss's forward and
  input-backward through K draws. It is divided by the rate of a 1024 x 1024 matrix product in
  the same precision and thread count, measured in the same run.

Prints per task: ms per population step, agent steps/s, the ratio to SB3 per agent, and the share
of the roofline; ``--json FILE`` writes the numbers.

    .venv/bin/python benchmarks/bench_step.py [--steps 200] [--threads 1] [--tasks reach via_point velocity]
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import gymnasium as gym
import torch
from bench_sac_throughput import seconds_per_step

import conseq
from conseq.env.robot import ACTION_DIM
from conseq.env.tasks import TASKS
from conseq.learn.precision import resolve
from conseq.run.config import load_config

#: Agents per population in the strong study (velocity: the larger of its split populations).
POPULATION = {"reach": 5, "via_point": 5, "velocity": 3}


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


def strong_config(task: str, warmup: int):
    return load_config(
        "strong",
        assignments=[
            f"task={task}",
            f'seeds="0-{POPULATION[task] - 1}"',
            "episodes=100000",
            f"sac.warmup_steps={warmup}",
            "eval_episodes=0",
            "log_steps=false",
            "tensorboard=false",
        ],
    )


def sb3_seconds_per_step(config, untimed: int, steps: int) -> float:
    """Seconds per environment step of SB3's SAC on the config's task, networks and updates."""
    from stable_baselines3 import SAC

    sac = config.sac
    env = gym.make(conseq.ENV_IDS[config.task], **config.task_options)
    model = SAC(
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
    start = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="timed environment steps per side")
    parser.add_argument("--warmup", type=int, default=300, help="untimed steps first (half uniform)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # both sides; without it SB3 and conseq slow down alike
    precision = resolve("auto")
    rate = matmul_rate(torch.bfloat16 if precision == "bfloat16" else torch.float32)
    print(
        f"threads {args.threads}, precision {precision}, 1024x1024 matmul {rate / 1e9:.1f} GFLOP/s, "
        f"cpu {torch.backends.cpu.get_cpu_capability()}"
    )
    print(
        f"{'task':<10}{'agents':>7}{'ms/step':>9}{'agent steps/s':>15}{'SB3 steps/s':>13}"
        f"{'vs SB3':>8}{'GFLOP/s':>9}{'of roofline':>12}"
    )
    rows = []
    for task in args.tasks:
        config = strong_config(task, args.warmup // 2)
        p, sac = len(config.seeds), config.sac
        ours = seconds_per_step(config, args.warmup, args.steps)
        theirs = sb3_seconds_per_step(config, args.warmup, args.steps)
        obs_dim = gym.make(conseq.ENV_IDS[task], **config.task_options).observation_space.shape[0]
        flops = (
            p * sac.updates_per_step * update_flops(obs_dim, sac.hidden, sac.batch_size, sac.actor_components)
        )
        achieved = flops / ours
        row = {
            "task": task,
            "agents": p,
            "ms_per_step": 1e3 * ours,
            "agent_steps_per_s": p / ours,
            "sb3_steps_per_s": 1 / theirs,
            "vs_sb3_per_agent": (p / ours) / (1 / theirs),
            "gflops": achieved / 1e9,
            "of_roofline": achieved / rate,
        }
        rows.append(row)
        print(
            f"{task:<10}{p:>7}{row['ms_per_step']:>9.1f}{row['agent_steps_per_s']:>15.1f}"
            f"{row['sb3_steps_per_s']:>13.1f}{row['vs_sb3_per_agent']:>7.2f}x{row['gflops']:>9.1f}"
            f"{row['of_roofline']:>11.0%}"
        )
    if args.json:
        meta = {"threads": args.threads, "precision": precision, "matmul_gflops": rate / 1e9}
        with open(args.json, "w") as f:
            json.dump({**meta, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
