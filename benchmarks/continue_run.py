"""Continue a finished training run to a larger episode budget: a cheap screen of a longer budget.

Loads the run's last checkpoint (written when it finished), raises ``episodes`` in its
config.json (recording the old budget and commit under ``extended_from``) and trains on until
every agent has completed the new budget; ``policy.pt`` is then each agent's actor at its new
end. The agents' streams go on from where they stopped, so the result is the run that the larger
budget would have trained, but for the training evaluations at the old end and the steps an agent
that had finished took before the slowest one did (they train on; only its episodes went
unlogged). Confirm what a screen finds with a fresh run of the config (``conseq train``).

    .venv/bin/python benchmarks/continue_run.py RUN --episodes 4500 [--threads 1]

Copy the run directory first to keep the shorter run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import torch

from conseq.run import train
from conseq.run.rundir import RunDir


def continue_run(out: Path, episodes: int) -> train.Trainer:
    """Train the finished run in ``out`` on to ``episodes`` episodes per agent; the trainer."""
    run = RunDir(out)
    config = train.run_config(run)
    if episodes <= config.episodes:
        raise SystemExit(f"error: --episodes {episodes} is not above the run's {config.episodes}")
    trainer = train.Trainer(config, out)
    trainer.load_state_dict(run.load_checkpoint())
    trainer.config = dataclasses.replace(config, episodes=episodes)
    raw = json.loads(run.config.read_text())
    raw["extended_from"] = {"episodes": config.episodes, "git_commit": raw.get("git_commit")}
    raw["episodes"] = episodes
    run.config.write_text(json.dumps(raw, indent=2))
    run.set_status("running")
    trainer.done[:] = trainer.episode >= episodes
    trainer.run_until_done(lambda t, s: t.step_count % 2000 or print(f"step {t.step_count}", flush=True))
    return trainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a finished run directory (conseq train --out)")
    parser.add_argument("--episodes", type=int, required=True, help="the new budget per agent")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    trainer = continue_run(args.run, args.episodes)
    print(f"finished: episodes per agent {trainer.episode.tolist()} -> {args.run}")


if __name__ == "__main__":
    main()
