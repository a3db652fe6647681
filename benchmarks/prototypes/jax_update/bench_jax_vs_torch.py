"""Time conseq's torch PopulationSAC.update against the JAX prototype (jax_sac.py), in one
process, interleaved block by block so that both see the same machine load.

    PYTHONPATH=/tmp/jaxsite .venv/bin/python \
        benchmarks/prototypes/jax_update/bench_jax_vs_torch.py --threads 1   # pinned to one core
    ... --threads 2                                                          # both cores

--threads 1 pins the process to one core (os.sched_setaffinity, before jax and torch start: XLA's
CPU thread pool is sized by the affinity mask) and sets torch.set_num_threads(1) and
XLA_FLAGS=--xla_cpu_multi_thread_eigen=false. --threads 2: torch.set_num_threads(2), XLA's
defaults on both cores.

Variants timed:
  torch        PopulationSAC.update(batch): eager, its own per-agent generators (the product's).
  jax          one jitted update, noise passed in (precomputed), state donated.
  jax scan2    both updates of an environment step (updates_per_step=2) in one jit via lax.scan,
               noise drawn inside from one PRNG key per agent; reported per update.
Every call is waited for (block_until_ready): the next environment step needs the new actor.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

parser = argparse.ArgumentParser()
parser.add_argument("--threads", type=int, choices=(1, 2), default=1)
parser.add_argument("--cpu", type=int, default=None, help="core for --threads 1 (default: the first allowed)")
parser.add_argument("--configs", default="velocity,reach")
parser.add_argument("--batch", type=int, default=256, help="transitions per agent per update")
parser.add_argument("--rounds", type=int, default=5)
parser.add_argument("--per-round", type=int, default=20, help="updates per variant per round")
parser.add_argument("--matmul-seconds", type=float, default=1.5)
parser.add_argument(
    "--no-ftz", action="store_true", help="leave torch's denormals on (training flushes them)"
)
args = parser.parse_args()

if args.threads == 1:
    core = args.cpu if args.cpu is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    ).strip()
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import itertools  # noqa: E402
import statistics  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jax_sac  # noqa: E402
import torch  # noqa: E402
from common import make_batch, make_noise, make_sac, to_jax  # noqa: E402

torch.set_num_threads(args.threads)
if not args.no_ftz:
    torch.set_flush_denormal(True)  # as conseq's train CLI and study do


def macs(sizes):
    return sum(a * b for a, b in itertools.pairwise(sizes))


def update_flops(sac) -> float:
    """Matrix-product FLOPs of one population update: actor forward on next_obs (A), target
    twins (2C), critic twins forward+backward (6C), actor forward+backward (3A), twins on the
    actor's K draws forward + input-only backward (4KC)."""
    h, o, a = sac.config.hidden, sac.obs_dim, sac.act_dim
    am = macs((o, *h, sac.head.output_size))
    cm = macs((o + a, *h, 1))
    k = sac.head.components
    return 2.0 * sac.num_agents * args.batch * (4 * am + 8 * cm + 4 * k * cm)


def matmul_gflops(n: int = 1024, seconds: float = 1.5):
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    count, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        count += 1
    tt = 2 * n**3 * count / (time.perf_counter() - t0) / 1e9
    ja, jb = jnp.asarray(a.numpy()), jnp.asarray(b.numpy())
    mm = jax.jit(jnp.matmul)
    for _ in range(3):
        mm(ja, jb).block_until_ready()
    count, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        mm(ja, jb).block_until_ready()
        count += 1
    jt = 2 * n**3 * count / (time.perf_counter() - t0) / 1e9
    return tt, jt


def timed(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e3


def bench(name):
    sac = make_sac(name)
    cfg = jax_sac.config_from_torch(sac)
    p = sac.num_agents
    tbatch = make_batch(sac, args.batch)
    jbatch = to_jax(tbatch)
    an, nn = make_noise(sac, args.batch)
    jan, jnn = jnp.asarray(an.numpy()), jnp.asarray(nn.numpy())

    # --- compile (timed) ---
    upd = jax_sac.make_update(cfg)
    state = jax_sac.from_torch(cfg, sac)
    t0 = time.perf_counter()
    upd_c = upd.lower(state, jbatch, jan, jnn).compile()
    compile_1 = time.perf_counter() - t0

    scan2 = jax_sac.make_keyed_update(cfg, args.batch, updates=2)
    kstate = dict(jax_sac.from_torch(cfg, sac), key=jax.vmap(jax.random.PRNGKey)(jnp.arange(p)))
    batches2 = jax.tree.map(lambda x: jnp.stack([x, x]), jbatch)
    t0 = time.perf_counter()
    scan2_c = scan2.lower(kstate, batches2).compile()
    compile_2 = time.perf_counter() - t0

    box = {"s": state, "k": kstate}

    def torch_step():
        sac.update(tbatch)

    def jax_step():
        box["s"], losses = upd_c(box["s"], jbatch, jan, jnn)
        jax.block_until_ready((box["s"], losses))

    def jax_scan2():
        box["k"], losses = scan2_c(box["k"], batches2)
        jax.block_until_ready((box["k"], losses))

    # converting a sampled torch batch to JAX arrays (what a product would pay per update)
    def convert():
        jax.block_until_ready(to_jax(tbatch))

    for fn in (torch_step, jax_step, jax_scan2, convert):  # warm-up
        for _ in range(5):
            fn()
    res = {"torch": [], "jax": [], "jax scan2": [], "convert": []}
    n = args.per_round
    for _ in range(args.rounds):
        res["torch"].append(timed(torch_step, n))
        res["jax"].append(timed(jax_step, n))
        res["jax scan2"].append(timed(jax_scan2, max(1, n // 2)) / 2)
        res["convert"].append(timed(convert, n))
    return sac, res, compile_1, compile_2


def main():
    print(
        f"threads={args.threads} affinity={sorted(os.sched_getaffinity(0))} torch={torch.__version__} "
        f"jax={jax.__version__} ftz={not args.no_ftz} XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r} "
        f"loadavg={os.getloadavg()}"
    )
    tt, jt = matmul_gflops(seconds=args.matmul_seconds)
    print(f"matmul 1024x1024 float32: torch {tt:.1f} GFLOP/s, jax {jt:.1f} GFLOP/s")
    for name in args.configs.split(","):
        t_start = time.perf_counter()
        sac, res, c1, c2 = bench(name)
        fl = update_flops(sac)
        print(
            f"== {name}: P={sac.num_agents} head={type(sac.head).__name__} batch={args.batch} "
            f"hidden={sac.config.hidden}; {fl / 1e6:.0f} MFLOP of matmul per update; "
            f"compile: jax {c1:.2f} s, jax scan2 {c2:.2f} s; bench wall {time.perf_counter() - t_start:.0f} s"
        )
        tmed = statistics.median(res["torch"])
        for k, v in res.items():
            med = statistics.median(v)
            extra = (
                "" if k == "convert" else f"  {fl / med / 1e6:6.1f} GFLOP/s  torch/this {tmed / med:5.2f}x"
            )
            print(f"  {k:10s} ms/update median {med:7.2f}  min {min(v):7.2f}  max {max(v):7.2f}{extra}")
    print(f"loadavg at end={os.getloadavg()}")


if __name__ == "__main__":
    main()
