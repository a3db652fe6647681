"""Consequential action selection: definitions 1 and 2, the omega schedule, rejection sampling."""

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from conseq.approx import FKApproximator
from conseq.cli import app
from conseq.env.batch import TaskBatch
from conseq.learn.selection import (
    CriticSelector,
    GoalAwareSelector,
    NonBrownianSelector,
    PlainSelector,
    SelectionContext,
    make_selector,
    omega,
)
from conseq.run.config import load_config
from conseq.run.train import Trainer


class Linear:
    """A made-up approximator: the flange moves 0.1 m per unit of action along x, y, z."""

    def predict(self, obs, action):
        return obs[..., 3:6] + 0.1 * action


def _context(p, target=None, episode=0):
    obs = np.zeros((p, 9))
    return SelectionContext(
        obs, obs[:, 3:6].copy(), np.zeros((p, 3)) if target is None else target, np.full(p, episode)
    )


def test_def1_takes_the_first_consequential_draw():
    candidates = np.array(
        [
            [[0.1, 0, 0], [0.6, 0, 0], [0.9, 0, 0]],  # displacements 0.01, 0.06, 0.09 m
            [[0.1, 0, 0], [0.3, 0, 0], [0.2, 0, 0]],  # none above 0.05 m
            [[0.5, 0, 0], [0.9, 0, 0], [0.1, 0, 0]],  # 0.05 exactly is not above the threshold
        ]
    )
    chosen = NonBrownianSelector(Linear(), num_draws=3).select(candidates, _context(3))
    np.testing.assert_array_equal(chosen.action, [[0.6, 0, 0], [0.3, 0, 0], [0.9, 0, 0]])
    np.testing.assert_array_equal(chosen.draws, [2, 3, 2])
    np.testing.assert_array_equal(chosen.qualified, [True, False, True])
    np.testing.assert_allclose(chosen.predicted_pos, [[0.06, 0, 0], [0.03, 0, 0], [0.09, 0, 0]])


def test_def1_decay_threshold_reaches_zero_at_the_configured_episode_then_draws_once():
    selector = NonBrownianSelector(Linear(), num_draws=3, decay_episodes=100)
    # The threshold falls linearly: 0.05 m at episode 0, 0.025 m at 50, nothing from 100 on.
    np.testing.assert_allclose(selector.threshold(_context(2, episode=0)), [0.05, 0.05])
    np.testing.assert_allclose(selector.threshold(_context(1, episode=50)), [0.025])
    assert np.all(selector.threshold(_context(1, episode=100)) == -np.inf)
    candidates = np.array([[[0.0, 0, 0], [0.3, 0, 0], [0.9, 0, 0]]])  # 0, 0.03, 0.09 m
    early = selector.select(candidates, _context(1, episode=0))  # 0.05 m: the third draw
    middle = selector.select(candidates, _context(1, episode=50))  # 0.025 m: the second
    late = [selector.select(candidates, _context(1, episode=n)) for n in (100, 101, 5000)]
    np.testing.assert_array_equal(early.draws, [3])
    np.testing.assert_array_equal(middle.draws, [2])
    for chosen in late:  # decayed: the first draw, even one that does not move the arm at all
        np.testing.assert_array_equal(chosen.draws, [1])
        np.testing.assert_array_equal(chosen.action, [[0.0, 0, 0]])
    with pytest.raises(ValueError, match="decay_episodes must not be negative"):
        NonBrownianSelector(Linear(), decay_episodes=-1)


def test_def1_decay_is_switched_by_config(tmp_path):
    config = load_config(overrides={"selection.name": "def1", "selection.threshold_decay_episodes": 40})
    trainer = Trainer(config, tmp_path / "run")
    assert trainer.selector.decay_episodes == 40
    plain = Trainer(load_config(overrides={"selection.name": "def1"}), tmp_path / "plain")
    assert plain.selector.decay_episodes == 0


def test_def2_adds_the_change_of_distance_to_the_target():
    # target 1 m along y. A move along y changes the distance as much as it moves; along x barely.
    target = np.array([[0.0, 1.0, 0.0]])
    candidates = np.array([[[0.5, 0, 0], [0, 0.5, 0]]])  # both move 0.05 m
    selector = GoalAwareSelector(Linear(), num_draws=2)
    # episode 500: omega = 0.075. x-move scores 0.05 + (sqrt(1.0025) - 1) = 0.05125 -> rejected;
    # y-move scores 0.05 + 0.05 = 0.1 -> taken.
    chosen = selector.select(candidates, _context(1, target, episode=500))
    np.testing.assert_array_equal(chosen.action, [[0, 0.5, 0]])
    assert chosen.draws[0] == 2 and chosen.qualified[0]
    # episode 1000: omega = 0, any moving draw qualifies: the first one.
    chosen = selector.select(candidates, _context(1, target, episode=1000))
    np.testing.assert_array_equal(chosen.action, [[0.5, 0, 0]])
    assert chosen.draws[0] == 1


def test_omega_schedule():
    np.testing.assert_allclose(omega(np.array([0, 500, 1000, 2000])), [0.15, 0.075, 0.0, 0.0])
    np.testing.assert_allclose(omega(np.array([250]), start=0.2, decay_episodes=500), [0.1])


def test_plain_selector_executes_the_policy_draw():
    candidates = np.random.default_rng(0).uniform(-1, 1, (4, 1, 3))
    chosen = PlainSelector().select(candidates, _context(4))
    np.testing.assert_array_equal(chosen.action, candidates[:, 0])
    assert chosen.draws.tolist() == [1] * 4 and chosen.predicted_pos is None


def test_with_fk_the_executed_action_is_non_brownian_whenever_a_draw_was():
    rng = np.random.default_rng(1)
    env = TaskBatch("reach", 64)
    env.reset(np.arange(64), [np.random.default_rng(s) for s in range(64)])
    selector = NonBrownianSelector(FKApproximator(), num_draws=10)
    for _ in range(20):
        obs = env.observation()
        candidates = rng.uniform(-1, 1, (64, 10, 3)) * rng.uniform(0, 0.5, (64, 1, 1))  # often small moves
        any_consequential = (
            np.linalg.norm(
                FKApproximator().predict(np.broadcast_to(obs[:, None], (64, 10, 9)), candidates)
                - env.ee_pos[:, None],
                axis=-1,
            )
            > 0.05
        ).any(1)
        chosen = selector.select(
            candidates, SelectionContext(obs, env.ee_pos.copy(), env.task.target, np.zeros(64))
        )
        _, _, _, info = env.step(chosen.action)
        assert np.all(info["step_distance"][any_consequential] > 0.05 - 1e-6)
        np.testing.assert_array_equal(chosen.qualified, any_consequential)
        np.testing.assert_allclose(chosen.predicted_pos, info["ee_pos"], atol=1e-5)
        env.reset(np.arange(64), [np.random.default_rng(s + 100) for s in range(64)])
    assert 0 < any_consequential.mean() < 1


def test_selection_is_independent_per_agent():
    rng = np.random.default_rng(2)
    candidates = rng.uniform(-1, 1, (5, 10, 3)) * 0.4
    context = SelectionContext(
        rng.uniform(-1, 1, (5, 9)),
        rng.uniform(-1, 1, (5, 3)),
        rng.uniform(0, 1, (5, 3)),
        np.array([0, 100, 400, 900, 2000]),
    )
    context.obs[:, 3:6] = context.ee_pos
    for selector in (NonBrownianSelector(Linear()), GoalAwareSelector(Linear())):
        together = selector.select(candidates, context)
        for i in range(5):
            alone = selector.select(
                candidates[i : i + 1],
                SelectionContext(
                    context.obs[i : i + 1],
                    context.ee_pos[i : i + 1],
                    context.target[i : i + 1],
                    context.episode[i : i + 1],
                ),
            )
            np.testing.assert_array_equal(alone.action[0], together.action[i])
            assert alone.draws[0] == together.draws[i]


def test_training_logs_selection_statistics_counted_correctly(tmp_path):
    cfg = load_config(
        assignments=[
            "episodes=6",
            'seeds="0-1"',
            "sac.hidden=[16]",
            "sac.warmup_steps=2000",
            "selection.name=def1",
            "selection.approx=fk",
            "eval_episodes=0",
        ]
    )
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.start()
    seen = {0: [], 1: []}
    real_select = trainer.selector.select

    def spy(candidates, context):
        chosen = real_select(candidates, context)
        for agent in (0, 1):
            if not trainer.done[agent]:
                seen[agent].append((context.episode[agent], chosen.draws[agent], chosen.qualified[agent]))
        return chosen

    trainer.selector.select = spy
    trainer.run_until_done()
    episodes = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    for agent, records in seen.items():
        log = pd.DataFrame(records, columns=["episode", "draws", "qualified"])
        expected = log.groupby("episode").agg(
            mean_draws=("draws", "mean"), unqualified=("qualified", lambda q: 1 - q.mean())
        )
        mine = episodes[episodes.agent == agent].set_index("episode")
        np.testing.assert_allclose(mine.mean_draws, expected.mean_draws)
        np.testing.assert_allclose(mine.no_qualified_fraction, expected.unqualified)
        assert (mine.mean_prediction_error < 1e-5).all()  # fk predicts the kinematic backend exactly
    # warm-up draws are uniform: with def1, few executed steps are Brownian
    assert episodes.brownian_fraction.mean() < 0.15


def test_critic_selector_takes_the_best_valued_draw():
    values = np.array([[0.0, 3.0, 1.0], [5.0, -1.0, 4.9]])
    candidates = np.arange(2 * 3 * 3, dtype=float).reshape(2, 3, 3)
    chosen = CriticSelector(lambda obs, cands: values, num_draws=3).select(candidates, _context(2))
    np.testing.assert_array_equal(chosen.action, [candidates[0, 1], candidates[1, 0]])
    assert chosen.draws.tolist() == [3, 3] and chosen.qualified.all()


def test_training_with_the_critic_selector_executes_the_draw_its_critics_value_most(tmp_path):
    """``selection.name=critic`` needs no approximator; after warm-up, every executed action is
    the draw of highest value under that agent's own critics at that moment."""
    cfg = load_config(
        assignments=[
            "episodes=3",
            'seeds="0-1"',
            "sac.hidden=[16]",
            "sac.warmup_steps=20",
            "selection.name=critic",
            "selection.num_draws=4",
            "eval_episodes=0",
        ]
    )
    trainer = Trainer(cfg, tmp_path / "run")
    trainer.start()
    checked = []
    real_select = trainer.selector.select

    def spy(candidates, context):
        chosen = real_select(candidates, context)
        obs = torch.from_numpy(context.obs)
        for agent in (0, 1):
            values = [
                trainer.sac.candidate_values(obs, torch.from_numpy(candidates[:, [k]]).float())[agent, 0]
                for k in range(4)
            ]
            best = int(np.argmax([float(v) for v in values]))
            np.testing.assert_array_equal(chosen.action[agent], candidates[agent, best])
            checked.append(best)
        return chosen

    trainer.selector.select = spy
    trainer.run_until_done()
    assert len(checked) > 40 and len(set(checked)) > 1  # not always the first draw
    episodes = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    assert (episodes.mean_draws == 4).all()


def test_make_selector_errors():
    with pytest.raises(ValueError, match="valid selections: none, def1, def2, critic"):
        make_selector("def3")
    with pytest.raises(ValueError, match="needs a state approximator"):
        make_selector("def1")


def test_bad_approx_name_on_the_command_line(tmp_path):
    result = CliRunner().invoke(
        app,
        [
            "train",
            "--out",
            str(tmp_path / "run"),
            "--selection",
            "def1",
            "--approx",
            "oracle",
            "--episodes",
            "1",
        ],
    )
    assert result.exit_code == 2
    assert "oracle" in result.output and "fk" in result.output
    assert not (tmp_path / "run").exists()
