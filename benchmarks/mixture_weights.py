"""How a finished mixture-actor run spreads its weights, and whether its critics agree with them.

For every agent of each run given (its ``checkpoint.pt``: final actor, critics, replay), on the
last ``--states`` observations of the agent's replay: the entropy coefficient α; in how many
states each component is the heaviest; the mean heaviest weight; the median log-weight of the
second-heaviest component (a collapse shows as a value far below -20: the weights have left
every other component); and how much higher [return units] the critics rate one draw of the
component they like best than one draw of the heaviest component (mean and 90th percentile).
The draws are reparameterised samples of each component (seed ``--seed``), as in the actor loss.

Run: ``.venv/bin/python benchmarks/mixture_weights.py runs/v_mix [more runs]`` (options:
``--states``, ``--seed``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from conseq import mixture
from conseq.rundir import RunDir
from conseq.sac import LOG_STD_MAX, LOG_STD_MIN
from conseq.train import Trainer, run_config


def load_trainer(run: Path, scratch: Path) -> Trainer:
    """The run's trainer at its last checkpoint (writing nothing into ``run``)."""
    trainer = Trainer(run_config(RunDir(run)), scratch)
    trainer.load_state_dict(RunDir(run).load_checkpoint())
    return trainer


@torch.no_grad()
def weight_report(trainer: Trainer, states: int, seed: int) -> list[dict]:
    """Per agent: α, heaviest-component counts, weights and the critics' view of them."""
    sac, replay = trainer.sac, trainer.replay
    if sac.components == 1:
        raise SystemExit("not a mixture run (sac.actor_components = 1)")
    index = torch.arange(max(0, replay.size - states), replay.size)
    obs = replay.data["obs"][:, index].float()
    means, log_stds, log_weights = mixture.split(
        sac.actor(obs), sac.act_dim, sac.components, (LOG_STD_MIN, LOG_STD_MAX)
    )
    generator = torch.Generator().manual_seed(seed)
    noise = torch.randn(means.shape, generator=generator)
    actions = torch.tanh(means + log_stds.exp() * noise)  # (P, B, M, a): one draw per component
    p, b, m, a = actions.shape
    per_state = obs[:, :, None].expand(-1, -1, m, -1).reshape(p, b * m, -1)
    q = sac.q_value(per_state, actions.reshape(p, b * m, a), detach_params=True).view(p, b, m)
    rows = []
    for agent in range(p):
        heaviest = log_weights[agent].argmax(-1)
        gap = q[agent].max(-1).values - q[agent].gather(-1, heaviest[:, None])[:, 0]
        rows.append(
            {
                "alpha": float(sac.alpha.flatten()[agent]),
                "heaviest_counts": torch.bincount(heaviest, minlength=m).tolist(),
                "mean_heaviest_weight": float(log_weights[agent].exp().max(-1).values.mean()),
                "second_log_weight_median": float(log_weights[agent].sort(-1).values[:, -2].median()),
                "critic_gap_mean": float(gap.mean()),
                "critic_gap_p90": float(torch.quantile(gap, 0.9)),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished mixture-actor run directories")
    parser.add_argument("--states", type=int, default=2000, help="last replay observations per agent")
    parser.add_argument("--seed", type=int, default=0, help="seed of the components' draws")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        with tempfile.TemporaryDirectory() as scratch:
            trainer = load_trainer(run, Path(scratch))
        print(f"{run}:")
        for seed, row in zip(trainer.config.seeds, weight_report(trainer, args.states, args.seed)):
            print(
                f"  seed {seed}: alpha {row['alpha']:.3f}; heaviest per component {row['heaviest_counts']}; "
                f"mean heaviest weight {row['mean_heaviest_weight']:.3f}; second-heaviest log-weight "
                f"(median) {row['second_log_weight_median']:.1f}; critics' best draw over the heaviest's "
                f"{row['critic_gap_mean']:.3f} (90%: {row['critic_gap_p90']:.3f})"
            )


if __name__ == "__main__":
    main()
