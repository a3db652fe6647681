"""benchmarks/eval_noise.py: a policy whose mean action is a fixed point stalls when deterministic;
the definition-1 fallback at deployment moves it on."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

from conseq.batch import TaskBatch
from conseq.config import load_config
from conseq.sac import StackedMLP

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "eval_noise.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("eval_noise", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_deterministic_policy_stalls_and_def1_fallback_moves_on():
    eval_noise = _load_script()
    config = load_config(assignments=["task=via_point"]).to_dict()
    obs_dim = TaskBatch("via_point", 1, "kinematic").observation().shape[1]
    actor = StackedMLP(2, (obs_dim, 8, 6), [torch.Generator().manual_seed(s) for s in range(2)])
    with torch.no_grad():  # mean 0 and log std 0 everywhere: the mean action never moves the arm
        for p in (*actor.weights, *actor.biases):
            p.zero_()
    runs = {mode: eval_noise.rollout(actor, config, 2, 6, 0, mode, torch.Generator().manual_seed(0), 0.005)
            for mode in eval_noise.MODES}
    still = runs["deterministic"]
    assert still["timed_out"].all() and still["stalled"].all() and not still["success"].any()
    for mode in ("stochastic", "deterministic + def1"):
        assert not runs[mode]["stalled"].any(), mode
