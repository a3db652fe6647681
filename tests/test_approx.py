"""State approximators: fk exactness, the thesis MLP's architecture, save/load, errors, fitting."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from conseq import approx
from conseq.env.batch import TaskBatch
from conseq.env.envs import UR5eTaskVectorEnv

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def small_data():
    return approx.collect_transitions("reach", 4000, seed=3)


def test_fk_matches_env_transitions_on_kinematic_backend():
    # Step a vector env (NEXT_STEP autoreset: skip the restart steps) and compare fk's prediction
    # with the flange position the env reports after each step.
    env = UR5eTaskVectorEnv(8, task="via_point")
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(0)
    fk = approx.make_approximator("fk")
    restarting = np.zeros(8, dtype=bool)
    checked = 0
    for _ in range(120):
        action = rng.uniform(-1.3, 1.3, size=(8, 3)).astype(np.float32)  # some out of range: clipped
        pred = fk.predict(obs, action)
        next_obs, _, term, trunc, info = env.step(action)
        live = ~restarting
        np.testing.assert_allclose(pred[live], info["ee_pos"][live], atol=1e-6, rtol=0)
        checked += live.sum()
        restarting = term | trunc
        obs = next_obs
    assert checked > 800


def test_fk_is_bitwise_exact_from_float64_joints():
    batch = TaskBatch("reach", 16)
    batch.reset(np.arange(16), [np.random.default_rng(i) for i in range(16)])
    action = np.random.default_rng(1).uniform(-1, 1, size=(16, 3))
    expected = approx.fk_next_position(batch.q.copy(), action)
    batch.step(action)
    assert np.array_equal(expected, batch.ee_pos)


def test_collected_transitions_are_consistent(small_data):
    assert small_data.obs.shape == (4000, 9) and small_data.action.shape == (4000, 3)
    # Every pair is one real step: fk reproduces it (no obs paired with the next episode's start).
    err = approx.evaluate(approx.FKApproximator(), small_data).errors
    assert err.max() < 1e-6
    again = approx.collect_transitions("reach", 4000, seed=3)
    assert np.array_equal(again.obs, small_data.obs) and np.array_equal(again.action, small_data.action)
    test = approx.collect_transitions("reach", 500, seed=3, split="test")
    train_rows = {row.tobytes() for row in small_data.obs}
    assert not any(row.tobytes() in train_rows for row in test.obs)  # held-out stream


def test_thesis_mlp_architecture():
    model = approx.make_approximator("mlp")
    layers = list(model.module.net)
    linears = [m for m in layers if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(9, 50), (50, 25), (25, 5), (5, 3)]
    kinds = [type(m).__name__ for m in layers]
    assert kinds == [
        "Linear",
        "ReLU",  # hidden 1, no dropout
        "Linear",
        "ReLU",
        "Dropout",  # hidden 2
        "Linear",
        "ReLU",
        "Dropout",  # hidden 3
        "Linear",
        "ReLU",  # output through a ReLU (the flaw: no negative coordinates)
    ]
    assert all(m.p == pytest.approx(0.1) for m in layers if isinstance(m, nn.Dropout))
    assert (model.lr, model.batch_size, model.batches) == (1e-3, 256, 400)
    out = model.predict(np.full((4, 9), -1.0, dtype=np.float32), np.zeros((4, 3)))
    assert (out >= 0).all()


def test_mlp_fit_runs_400_batches(small_data):
    """The thesis's fit: 400 Adam steps on mini-batches of 256, successive shuffled passes."""
    model = approx.MLPApproximator()
    seen = []
    hook = model.module.register_forward_hook(lambda _m, args, _out: seen.append(args[0].detach().clone()))
    weights = [p.detach().clone() for p in model.module.parameters()]
    try:
        losses = model.fit(small_data, seed=0)
    finally:
        hook.remove()
    assert losses.shape == (400,) and np.isfinite(losses).all()
    assert len(seen) == 400 and all(batch.shape == (256, 9) for batch in seen)
    per_pass = len(small_data.obs) // 256  # 15 batches, then a new shuffle
    first_pass = torch.cat(seen[:per_pass]).numpy()
    assert len(np.unique(first_pass, axis=0)) == per_pass * 256  # a pass draws no row twice
    assert not torch.equal(seen[0], seen[per_pass])  # each pass is shuffled anew
    # every batch is a step that learns: seed 0 ends near 0.09x its first losses (the ReLU output
    # can stall other seeds, the thesis's flaw)
    assert losses[-20:].mean() < 0.5 * losses[:5].mean()
    assert all(not torch.equal(w, p) for w, p in zip(weights, model.module.parameters()))
    again = approx.MLPApproximator()
    np.testing.assert_array_equal(again.fit(small_data, seed=0), losses)  # seeded


@pytest.mark.learning
def test_learned_fit_beats_no_movement(small_data):
    test = approx.collect_transitions("reach", 2000, seed=3, split="test")
    model = approx.make_approximator("learned", members=1, epochs=30, hidden=64)
    losses = model.fit(small_data, seed=0)
    assert losses[-20:].mean() < 0.2 * losses[:5].mean()
    learned = approx.evaluate(model, test).summary["mean"]
    still = np.linalg.norm(test.next_ee_pos - test.ee_pos, axis=-1).mean()
    assert learned < 0.45 * still, (learned, still)  # measured: about 0.25x


@pytest.mark.parametrize("name", ["mlp", "learned"])
def test_save_load_round_trip(tmp_path, small_data, name):
    options = {"batches": 5} if name == "mlp" else {"members": 2, "epochs": 1, "hidden": 16}
    model = approx.make_approximator(name, **options)
    model.fit(small_data.subset(slice(0, 1000)), seed=1)
    path = model.save(tmp_path / "m.pt")
    loaded = approx.make_approximator(name, path=path)
    assert type(loaded) is type(model) and loaded.config() == model.config()
    obs, act = small_data.obs[:300], small_data.action[:300]
    assert np.array_equal(loaded.predict(obs, act), model.predict(obs, act))
    assert approx.load_approximator(path).name == name


def test_predict_batches_over_leading_dims(small_data):
    model = approx.make_approximator("learned", members=2, hidden=16, epochs=1)
    model.fit(small_data.subset(slice(0, 1000)), seed=0)
    obs, act = small_data.obs[:24], small_data.action[:24]
    for m in (model, approx.make_approximator("fk"), approx.make_approximator("mlp")):
        flat = m.predict(obs, act)
        shaped = m.predict(obs.reshape(4, 6, 9), act.reshape(4, 6, 3))
        assert shaped.shape == (4, 6, 3)
        np.testing.assert_allclose(shaped.reshape(24, 3), flat, atol=1e-6)
        assert m.predict_displacement(obs.reshape(2, 12, 9), act.reshape(2, 12, 3)).shape == (2, 12)
        # (P, K) candidates sharing one observation per agent, by broadcasting the obs
        p_obs = np.broadcast_to(obs[:3, None, :], (3, 5, 9))
        assert m.predict(p_obs, np.zeros((3, 5, 3))).shape == (3, 5, 3)


def test_bad_name_and_bad_files(tmp_path):
    with pytest.raises(ValueError, match=r"unknown approximator 'nope'; valid: fk, mlp, learned"):
        approx.make_approximator("nope")
    # Weights of another shape under the 'learned' name.
    small = approx.LearnedApproximator(members=1, hidden=8)
    path = small.save(tmp_path / "small.pt")
    blob = torch.load(path, weights_only=True)
    blob["config"]["hidden"] = 32
    torch.save(blob, tmp_path / "wrong_shape.pt")
    with pytest.raises(ValueError, match=r"wrong_shape\.pt.*do not fit"):
        approx.load_approximator(tmp_path / "wrong_shape.pt")
    # A file of the other kind.
    with pytest.raises(ValueError, match=r"small\.pt: holds a 'learned' model, not 'mlp'"):
        approx.make_approximator("mlp", path=path)
    # Not an approximator file at all.
    torch.save({"weight": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"other\.pt: not a conseq approximator file"):
        approx.load_approximator(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_text("not torch")
    with pytest.raises(ValueError, match=r"junk\.pt: not a loadable torch file"):
        approx.load_approximator(tmp_path / "junk.pt")
    with pytest.raises(ValueError, match=r"missing\.pt: no such model file"):
        approx.load_approximator(tmp_path / "missing.pt")


def test_evaluation_summary_and_agreement():
    data = approx.collect_transitions("reach", 1000, seed=5, split="test")
    exact = approx.evaluate(approx.FKApproximator(), data).summary
    assert exact["def1_agreement"] == 1.0 and exact["mean"] < 1e-6

    class Still(approx.Approximator):
        def predict(self, obs, action):
            return np.asarray(obs)[..., 3:6].astype(np.float64)

    still = approx.evaluate(Still(), data).summary
    assert still["def1_rate_model"] == 0.0
    assert still["def1_agreement"] == pytest.approx(1.0 - exact["def1_rate_fk"])
    assert still["median"] <= still["p95"]


def test_cli_fit_eval_and_bad_model(tmp_path):
    from conseq.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["approx", "fit", "--model", "bogus", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "bogus" in res.output
    out = tmp_path / "mlp"
    res = runner.invoke(app, ["approx", "fit", "--model", "mlp", "--samples", "3000", "--out", str(out)])
    assert res.exit_code == 0, res.output
    for name in ("model.pt", "loss.csv", "loss.png", "fit.json"):
        assert (out / name).is_file()
    res = runner.invoke(
        app,
        ["approx", "eval", "--model-path", str(out / "model.pt"), "--test-samples", "500", "--out", str(out)],
    )
    assert res.exit_code == 0, res.output
    assert "mean" in res.output and "agreement" in res.output
    assert (out / "error_density.png").is_file() and (out / "errors.parquet").is_file()
    summary = json.loads((out / "eval.json").read_text())
    assert summary["model"] == "mlp" and summary["n"] == 500 and summary["mean_error"] == summary["mean"]
    (tmp_path / "bad.pt").write_text("x")
    res = runner.invoke(app, ["approx", "eval", "--model-path", str(tmp_path / "bad.pt"), "--out", str(out)])
    assert res.exit_code == 2 and "bad.pt" in res.output
