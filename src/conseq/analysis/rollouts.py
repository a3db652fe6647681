"""The numbers of policies rolled out on fresh episodes (:class:`conseq.env.rollout.Rollout` per
agent): success with its 95% interval per agent (Wilson) and over agents (the report's percentile
bootstrap), time-outs, stalls and steps; what ``conseq evaluate`` prints and writes."""

from __future__ import annotations

import numpy as np

from conseq.analysis import stats as S


def summarize(per_agent: dict, reps: int | None = None, rng: int | None = None) -> dict:
    """Per agent and over agents: success with its 95% interval, time-outs, stalls, steps (JSON)."""
    agents = {}
    for seed, r in per_agent.items():
        successes, episodes = int(r.success.sum()), len(r.success)
        wilson = S.wilson_ci(successes, episodes)
        timed_out = int(r.timed_out.sum())
        agents[str(seed)] = {
            "success": wilson.value,
            "low": wilson.low,
            "high": wilson.high,
            "successes": successes,
            "episodes": episodes,
            "timed_out": float(r.timed_out.mean()),
            "stalled_of_timed_out": float(r.stalled.sum() / max(timed_out, 1)),
            "mean_steps": float(r.steps.mean()),
            "mean_final_distance": float(r.final_distance.mean()),
        }
    rates = np.array([a["success"] for a in agents.values()])
    timed_out = np.concatenate([r.timed_out for r in per_agent.values()])
    stalled = np.concatenate([r.stalled for r in per_agent.values()])
    over = S.bootstrap_ci(rates, reps=reps or S.DEFAULT_REPS, rng=rng)
    several = len(rates) > 1
    mean = {
        "success": over.value,
        "low": over.low if several else None,
        "high": over.high if several else None,
        "agents": len(rates),
        "timed_out": float(timed_out.mean()),
        "stalled_of_timed_out": float(stalled.sum() / max(int(timed_out.sum()), 1)),
    }
    return {"agents": agents, "mean": mean}
