"""Correctness: the JAX prototype's update against conseq's PopulationSAC.update, from the same
weights, on the same batches and noise, for a few consecutive updates (so Adam's state and the
targets' averaging are checked past the first step).

    PYTHONPATH=/tmp/jaxsite .venv/bin/python \
        benchmarks/prototypes/jax_update/check_jax_sac.py [--updates 3] [--x64]

--x64 runs both sides in float64: implementation differences then show up far above rounding.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

parser = argparse.ArgumentParser()
parser.add_argument("--updates", type=int, default=3)
parser.add_argument("--x64", action="store_true")
parser.add_argument("--configs", default="velocity,reach")
args = parser.parse_args()

import jax  # noqa: E402

if args.x64:
    jax.config.update("jax_enable_x64", True)
import jax_sac  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from common import feed_noise, make_batch, make_noise, make_sac, to_jax  # noqa: E402

torch.set_num_threads(1)
DT = torch.float64 if args.x64 else torch.float32


def torch_tree(sac):
    """The torch state in the JAX layout, as numpy."""
    p = sac.num_agents
    n = lambda x: x.detach().numpy()  # noqa: E731
    out = {
        "actor": [(n(w), n(b)) for w, b in zip(sac.actor.weights, sac.actor.biases)],
        "critic": [
            (n(w).reshape(p, 2, *w.shape[1:]), n(b).reshape(p, 2, *b.shape[1:]))
            for w, b in zip(sac.critic.weights, sac.critic.biases)
        ],
        "critic_target": [
            (n(w).reshape(p, 2, *w.shape[1:]), n(b).reshape(p, 2, *b.shape[1:]))
            for w, b in zip(sac.critic_target.weights, sac.critic_target.biases)
        ],
        "log_alpha": n(sac.log_alpha),
    }
    if sac.actor_average is not None:
        out["actor_average"] = [
            (n(w), n(b)) for w, b in zip(sac.actor_average.weights, sac.actor_average.biases)
        ]
    return out


def compare(name, t, j, lr):
    """Per-leaf max |diff|, that relative to the leaf's max |value|, and in units of an Adam step."""
    rows = []
    tl, _ = jax.tree.flatten_with_path(t)
    jl = jax.tree.leaves(j)
    for (path, a), b in zip(tl, jl):
        b = np.asarray(b)
        d = np.abs(a - b)
        rel = d.max() / max(np.abs(a).max(), 1e-30)
        elem_rel = (d / (np.abs(a) + 1e-6)).max()
        rows.append((jax.tree_util.keystr(path), d.max(), rel, elem_rel, d.max() / lr))
    return rows


def main():
    worst = {}
    for name in args.configs.split(","):
        sac = make_sac(name, DT)
        cfg = jax_sac.config_from_torch(sac)
        state = jax_sac.from_torch(cfg, sac)
        update = jax_sac.make_update(cfg, donate=False)
        print(f"== {name}: P={sac.num_agents} head={type(sac.head).__name__} dtype={DT}")
        for u in range(args.updates):
            batch = make_batch(sac, seed=10 + u, dtype=DT)
            an, nn = make_noise(sac, seed=100 + u, dtype=DT)
            feed_noise(sac, [an, nn])
            tl = sac.update(batch)
            state, jl = update(
                state, to_jax(batch), jax.numpy.asarray(an.numpy()), jax.numpy.asarray(nn.numpy())
            )
            print(f"  update {u + 1}: losses per agent (torch | jax | max |diff| | max rel diff)")
            for k in ("critic_loss", "actor_loss", "alpha_loss"):
                a, b = tl[k].numpy(), np.asarray(jl[k])
                d = np.abs(a - b)
                r = (d / np.maximum(np.abs(a), 1e-12)).max()
                print(
                    f"    {k:12s} {np.array2string(a, precision=6)} | {np.array2string(b, precision=6)}"
                    f" | {d.max():.3e} | {r:.3e}"
                )
                worst[(name, k)] = max(worst.get((name, k), 0), r)
            rows = compare(name, torch_tree(sac), {k: state[k] for k in torch_tree(sac)}, cfg.lr)
            print(
                "    weights: leaf, max|diff|, / max|w|, max elementwise |diff|/(|w|+1e-6), "
                "max|diff| in Adam steps (lr)"
            )
            for path, dmax, rel, erel, steps in rows:
                print(f"      {path:22s} {dmax:.3e}  {rel:.3e}  {erel:.3e}  {steps:.3e}")
                key = (name, "weights")
                worst[key] = max(worst.get(key, 0), rel)
    print("== worst relative differences over all updates:")
    for k, v in worst.items():
        print(f"  {k[0]:9s} {k[1]:12s} {v:.3e}")


if __name__ == "__main__":
    main()
