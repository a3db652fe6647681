"""Training throughput: Stable-Baselines3 SAC vs conseq's population SAC, side by side.

Same task (reach), same networks (512-256-64), same hyperparameters, one gradient step per
environment step, measured after warm-up. Prints aggregate environment steps per second, the
ratio to SB3, and GFLOP/s achieved against this machine's measured float32 matmul peak.

    .venv/bin/python benchmarks/bench_sac_throughput.py [--steps 300] [--threads 2]
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time

import gymnasium as gym
import torch

import conseq  # noqa: F401
from conseq.learn.process import prepare_cpu_process
from conseq.run.config import load_config
from conseq.run.train import Trainer

HIDDEN = (512, 256, 64)


def mlp_macs(sizes) -> int:
    return sum(a * b for a, b in itertools.pairwise(sizes))


def update_flops(
    obs_dim: int, act_dim: int = 3, batch: int = 256, critic_weight_grads_for_actor: bool = False
) -> float:
    """FLOPs of one SAC update: actor 2 forwards + 1 backward (4A), critics: target (2C), current
    forward+backward (6C), policy forward (2C) and backward (2C input-only, 4C with weight grads)."""
    a = mlp_macs((obs_dim, *HIDDEN, 2 * act_dim))
    c = mlp_macs((obs_dim + act_dim, *HIDDEN, 1))
    critic_terms = 14 if critic_weight_grads_for_actor else 12
    return 2.0 * batch * (4 * a + critic_terms * c)


def matmul_peak(seconds: float = 2.0) -> float:
    n = 2048
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        count += 1
    return 2 * n**3 * count / (time.perf_counter() - start) / 1e9


def bench_sb3(steps: int, warmup: int) -> float:
    from stable_baselines3 import SAC

    env = gym.make("conseq/UR5eReach-v0")
    model = SAC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": list(HIDDEN)},
        learning_rate=3e-4,
        buffer_size=100_000,
        batch_size=256,
        tau=0.01,
        gamma=0.99,
        ent_coef=0.2,
        learning_starts=warmup,
        train_freq=1,
        gradient_steps=1,
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=warmup + 20)  # warm-up, then a few updates to settle
    start = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def bench_conseq(population: int, steps: int, warmup: int, precision: str, selection: str = "none") -> float:
    cfg = load_config(
        assignments=[
            "episodes=100000",
            f'seeds="0-{population - 1}"',
            f"sac.warmup_steps={warmup}",
            f"precision={precision}",
            "eval_episodes=0",
            "log_steps=false",
            f"selection.name={selection}",
            "selection.approx=fk",
            "selection.num_draws=10",
        ]
    )
    return population / seconds_per_step(cfg, warmup + 20, steps)


def seconds_per_step(config, untimed: int, steps: int) -> float:
    """Seconds per population step of a fresh Trainer for ``config``: ``untimed`` steps (the
    warm-up, then a few updates to settle), then ``steps`` timed ones."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(config, tmp)
        trainer.start()
        for _ in range(untimed):
            trainer.train_step()
        start = time.perf_counter()
        for _ in range(steps):
            trainer.train_step()
        return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="timed steps (with one update each)")
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    prepare_cpu_process()  # both sides, as conseq's training: flushed denormals, freed memory kept
    peak = matmul_peak()
    rows = [
        (
            "SB3 SAC (1 agent)",
            bench_sb3(args.steps, args.warmup),
            update_flops(9, critic_weight_grads_for_actor=True),
        )
    ]
    for p, precision, selection in (
        (1, "float32", "none"),
        (8, "float32", "none"),
        (8, "float32", "def1"),
        (8, "bfloat16", "none"),
    ):
        label = f"conseq P={p} {precision}" + (" def1/fk K=10" if selection != "none" else "")
        rows.append((label, bench_conseq(p, args.steps, args.warmup, precision, selection), update_flops(9)))
    base = rows[0][1]
    print(f"threads {args.threads}, float32 matmul peak {peak:.0f} GFLOP/s (2048x2048)")
    print(f"{'implementation':<36}{'env steps/s':>12}{'vs SB3':>8}{'GFLOP/s':>9}{'of peak':>9}")
    for name, rate, flops in rows:
        gflops = rate * flops / 1e9
        print(f"{name:<36}{rate:>12.1f}{rate / base:>7.2f}x{gflops:>9.1f}{gflops / peak:>8.0%}")
    plain, selected = rows[2][1], rows[3][1]
    print(f"selection overhead (def1/fk, K=10): {selected / plain:.1%} of plain SAC's throughput at P=8")


if __name__ == "__main__":
    main()
