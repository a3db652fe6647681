"""The strong recipe's ingredients, each switched on and off: goal-relative observations, corner
steps in the observation, hindsight relabeling, n-step returns, colored noise, critic layer norm,
several updates per step, quantile critics (TQC)."""

import itertools

import numpy as np
import pytest
import torch

from conseq import robot, step_features, tasks
from conseq.batch import TaskBatch
from conseq.config import load_config
from conseq.noise import EpisodeNoise, colored_noise
from conseq.replay import PopulationReplay
from conseq.sac import PopulationSAC, SACConfig, quantile_huber_loss, search_targets, truncated_target
from conseq.sampler import BatchSampler
from conseq.train import Trainer

TASK_OPTIONS = {"reach": {}, "via_point": {"phase_in_obs": True}, "velocity": {}}


def _rollout(task, options, seed, actions):
    """Observations, rewards, terminations and phases of one episode under ``actions``."""
    env = TaskBatch(task, 1, task_options=options)
    env.reset(np.array([0]), [np.random.default_rng(seed)])
    obs, next_obs, rewards, terminated, phases = [], [], [], [], []
    for action in actions:
        obs.append(env.observation()[0])
        phases.append(env.task.phase()[0])
        r, term, _, _ = env.step(action[None])
        next_obs.append(env.observation()[0])
        rewards.append(r[0])
        terminated.append(term[0])
        if term[0]:
            break
    return env, np.array(obs), np.array(next_obs), np.array(rewards), np.array(terminated), np.array(phases)


@pytest.mark.parametrize("goal_relative, corners", [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize("task", list(tasks.TASKS))
def test_relabeled_transitions_match_stepping_the_environment(task, goal_relative, corners):
    """Relabel an episode with a goal it passed; stepping an environment whose goal is that
    goal, from the same start with the same actions, gives the same observations, rewards and
    terminations (via phase and velocity condition included)."""
    options = {**TASK_OPTIONS[task], "goal_relative": goal_relative, "corner_steps": corners}
    rng = np.random.default_rng(3)
    checked = 0
    for seed in range(12):
        actions = rng.uniform(-1, 1, (50, 3))
        actions[:, 0] = np.sign(rng.normal())  # sweep the base joint: long paths
        env, obs, next_obs, _, _, phases = _rollout(task, options, seed, actions)
        t = len(obs) // 2
        new_goal = next_obs[t, 3:6].astype(np.float64)
        o, no, reward, term = env.task.relabel(obs, next_obs, phases, new_goal)
        # The same episode, with the goal moved to new_goal before the first step.
        replay_env = TaskBatch(task, 1, task_options=options)
        replay_env.reset(np.array([0]), [np.random.default_rng(seed)])
        replay_env.task.goal[0] = next_obs[t, 3:6]
        for i in range(len(obs)):
            np.testing.assert_allclose(replay_env.observation()[0], o[i], atol=1e-6)
            r, done, _, _ = replay_env.step(actions[i][None])
            np.testing.assert_allclose(replay_env.observation()[0], no[i], atol=1e-6)
            assert r[0] == pytest.approx(reward[i], abs=1e-5)
            assert bool(done[0]) == bool(term[i])
            checked += 1
            if done[0]:
                break
        assert term[t] or (task == "via_point" and not phases[t]) or task == "velocity"
    assert checked > 50


def test_relabeling_scores_the_velocity_condition_and_the_via_phase():
    velocity = tasks.VelocityTask(1)
    obs = np.zeros((2, 10), dtype=np.float32)
    nxt = np.zeros((2, 10), dtype=np.float32)
    nxt[:, 3:6] = [0.5, 0.2, 0.5]
    nxt[:, 6] = [0.08, 0.03]  # fast, slow arrival
    _, _, reward, term = velocity.relabel(obs, nxt, np.zeros(2), np.array([0.5, 0.2, 0.5]))
    assert reward.tolist() == [10.0, 1.0] and term.tolist() == [True, True]
    via = tasks.ViaPointTask(1)
    obs = np.zeros((2, 12), dtype=np.float32)
    nxt = np.zeros((2, 12), dtype=np.float32)
    nxt[:, 3:6] = [0.5, 0.2, 0.5]
    nxt[:, 9:12] = [0.5, 0.6, 0.5]  # via point 0.4 m away
    _, _, reward, term = via.relabel(obs, nxt, np.array([0.0, 1.0]), np.array([0.5, 0.2, 0.5]))
    # via phase: the goal does not count; goal phase: +10 and done
    assert reward[0] == pytest.approx(-0.4) and not term[0]
    assert reward[1] == 10.0 and term[1]


def test_goal_relative_columns_and_phase_flag_are_in_the_observation():
    env = TaskBatch("via_point", 2, task_options={"phase_in_obs": True, "goal_relative": True})
    env.reset(np.arange(2), [np.random.default_rng(s) for s in range(2)])
    obs = env.observation()
    assert obs.shape == (2, 19) and env.task.observation_dim == 19
    np.testing.assert_allclose(obs[:, 13:16], env.task.goal - env.ee_pos, atol=1e-6)
    np.testing.assert_allclose(obs[:, 16:19], env.task.via - env.ee_pos, atol=1e-6)
    assert (obs[:, 12] == 0).all()
    low, high = env.observation_bounds()
    assert ((obs >= low) & (obs <= high)).all()
    assert TaskBatch("reach", 1).observation().shape == (1, 9)


@pytest.mark.parametrize("task", list(tasks.TASKS))
def test_corner_steps_preview_the_steps_the_corner_actions_take(task):
    """The 24 last columns are, corner by corner, the flange step that action takes when the
    environment is stepped with it, joint limits included; without the option they are absent."""
    options = {**TASK_OPTIONS[task], "goal_relative": True}
    plain = TaskBatch(task, 1, task_options=options).task.observation_dim
    starts = [np.random.default_rng(s) for s in range(4)]
    env = TaskBatch(task, 4, task_options={**options, "corner_steps": True})
    env.reset(np.arange(4), starts)
    env.backend.move_to(np.array([robot.JOINT_HIGH, robot.JOINT_LOW, *env.q[2:]]))  # two at the limits
    obs = env.observation()
    assert obs.shape == (4, plain + 24) and env.task.observation_dim == plain + 24
    low, high = env.observation_bounds()
    assert ((obs >= low) & (obs <= high)).all()
    previews = obs[:, plain:].reshape(4, 8, 3)
    assert np.abs(previews[:2]).min(axis=(1, 2)).max() < 1e-9  # some corners cannot move at the limits
    for k, corner in enumerate(tasks.ACTION_CORNERS):
        moved = TaskBatch(task, 4, task_options=options)
        moved.backend.reset(np.arange(4), env.q.copy())
        before = moved.ee_pos.copy()
        moved.step(np.tile(corner, (4, 1)))
        np.testing.assert_allclose(previews[:, k], moved.ee_pos - before, atol=1e-6)


def _replay_with(rewards, ended, obs_dim=9):
    """A one-agent replay holding len(rewards) transitions; next_obs[..., 0] is the step index."""
    replay = PopulationReplay(1, 64, obs_dim, 3)
    for i, (r, e) in enumerate(zip(rewards, ended)):
        next_obs = torch.full((1, obs_dim), float(i))
        replay.add(
            torch.zeros(1, obs_dim),
            torch.zeros(1, 3),
            torch.tensor([r]),
            next_obs,
            torch.tensor([0.0]),
            torch.tensor([float(e)]),
            torch.tensor([0.0]),
        )
    return replay


def test_n_step_targets_sum_the_right_rewards():
    rewards = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0]
    ended = [0, 0, 1, 0, 0, 0]  # episode 1: steps 0-2; episode 2: steps 3-5 (still running)
    replay = _replay_with(rewards, ended)
    sampler = BatchSampler(replay, tasks.ReachTask(1), gamma=0.5, n_step=3)
    index = torch.tensor([[0, 1, 2, 3, 4, 5]])
    replay.sample_index = lambda batch_size, generators: index
    batch = sampler.sample(6, [torch.Generator()])
    expected = [1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4, 8 + 0.5 * 16 + 0.25 * 32, 16 + 0.5 * 32, 32]
    np.testing.assert_allclose(batch["reward"][0].numpy(), expected)
    np.testing.assert_allclose(batch["discount"][0].numpy(), [0.125, 0.25, 0.5, 0.125, 0.25, 0.5])
    np.testing.assert_allclose(batch["next_obs"][0, :, 0].numpy(), [2, 2, 2, 5, 5, 5])
    one_step = BatchSampler(replay, tasks.ReachTask(1), gamma=0.5, n_step=1)
    assert one_step.plain and torch.equal(
        one_step.sample(6, [torch.Generator()])["reward"], torch.tensor([rewards])
    )


def test_hindsight_goals_come_from_the_same_episode_and_later():
    replay = _replay_with([0.0] * 6, [0, 0, 1, 0, 0, 0])
    for i in range(6):  # achieved position of step i: (i, i, i)
        replay.data["next_obs"][0, i, 3:6] = float(i)
    sampler = BatchSampler(replay, tasks.ReachTask(1), gamma=0.9, her_ratio=1.0)
    index = torch.tensor([[0, 1, 2, 3, 4, 5] * 50])
    replay.sample_index = lambda batch_size, generators: index
    batch = sampler.sample(300, [torch.Generator().manual_seed(0)])
    goals = batch["obs"][0, :, 6].numpy()
    for start, stop in [(0, 2), (1, 2), (2, 2), (3, 5), (4, 5), (5, 5)]:
        chosen = set(goals[index[0].numpy() == start].tolist())
        assert chosen == {float(j) for j in range(start, stop + 1)}
    # a hindsight goal at the step's own achieved position scores the goal reward
    own = goals == index[0].numpy()
    assert (batch["reward"][0].numpy()[own] == 1.0).all()


def test_colored_noise_is_correlated_and_white_noise_is_not():
    def lag1(beta):
        x = torch.stack([colored_noise(beta, 50, 3, torch.Generator().manual_seed(s)) for s in range(200)])
        x = x - x.mean(dim=1, keepdim=True)
        return float((x[:, 1:] * x[:, :-1]).mean() / x.pow(2).mean())

    assert lag1(1.0) > 0.4
    assert abs(lag1(0.0)) < 0.1
    seq = colored_noise(1.0, 50, 3, torch.Generator().manual_seed(0))
    assert seq.shape == (50, 3)
    np.testing.assert_allclose(seq.std(dim=0).numpy(), 1.0, rtol=1e-4)
    noise = EpisodeNoise(1.0, 2, 50, 3)
    noise.restart([0, 1], [torch.Generator().manual_seed(s) for s in range(2)])
    assert torch.equal(noise.at(torch.tensor([4, 7]))[1], noise.sequences[1, 7])


def test_critic_layer_norm_changes_the_critic():
    obs, act = torch.randn(1, 5, 9), torch.rand(1, 5, 3)
    plain = PopulationSAC(9, 3, [0], SACConfig(hidden=(16, 16)))
    normed = PopulationSAC(9, 3, [0], SACConfig(hidden=(16, 16), critic_layer_norm=True))
    assert torch.equal(plain.critic.weights[0], normed.critic.weights[0])  # same initial weights
    assert not torch.allclose(plain._twin_q(plain.critic, obs, act), normed._twin_q(normed.critic, obs, act))
    assert normed.critic.layer_norm and not normed.actor.layer_norm


def _tiny(tmp_path, *extra):
    cfg = load_config(
        assignments=[
            "episodes=6",
            "seeds=[0]",
            "sac.hidden=[16,16]",
            "sac.batch_size=16",
            "sac.warmup_steps=20",
            "eval_episodes=0",
            "log_steps=false",
            *extra,
        ]
    )
    return Trainer(cfg, tmp_path / "run")


def test_updates_per_step_takes_that_many_gradient_steps(tmp_path):
    counts = {}
    for k in (1, 3):
        trainer = _tiny(tmp_path / str(k), f"sac.updates_per_step={k}")
        trainer.start()
        for _ in range(30):
            trainer.train_step()
        counts[k] = trainer.sac.critic_optim.state_dict()["state"][0]["step"].item()
    assert counts == {1: 10, 3: 30}  # 30 steps, the first 20 warm-up


def test_policy_average_follows_the_actor_and_is_what_the_run_deploys(tmp_path):
    """With ``sac.policy_average`` = r the averaged weights move by r towards the actor's at each
    gradient step; evaluations and the saved policy use the average, exploration the actor."""
    trainer = _tiny(tmp_path, "sac.policy_average=0.1", "eval_episodes=2", "eval_every=3")
    trainer.start()
    sac = trainer.sac
    for _ in range(21):  # warm-up, then the first gradient step
        trainer.train_step()
    before = [w.clone() for w in sac.actor_average.parameters()]
    trainer.train_step()
    for w_avg, w_old, w in zip(sac.actor_average.parameters(), before, sac.actor.parameters()):
        torch.testing.assert_close(w_avg, w_old + 0.1 * (w - w_old))
    assert not torch.equal(sac.actor_average.weights[0], sac.actor.weights[0])
    obs = torch.zeros(1, 4, 9)
    torch.testing.assert_close(sac.deterministic_action(obs), torch.tanh(sac.actor_average(obs)[..., :3]))
    trainer.run_until_done()
    saved = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)["actor"]["weights.0"]
    # taken when the agent ended its last episode, one gradient step before the run's end
    to_average = (saved - sac.actor_average.weights[0]).abs().max()
    assert to_average < 1e-3 < (saved - sac.actor.weights[0]).abs().max()
    assert _tiny(tmp_path / "off").sac.actor_average is None


def test_lr_end_lowers_every_learning_rate_linearly_over_the_run(tmp_path):
    """With ``sac.lr_end`` = 0.1 the actor's, critics' and α's step sizes fall from lr to lr / 10
    as the agents' episodes go from 0 to the run's count; by default they stay at lr."""
    trainer = _tiny(tmp_path, "sac.lr_end=0.1", "sac.lr=1e-3", "episodes=4", "sac.warmup_steps=0")
    trainer.start()
    sac = trainer.sac

    def rates():
        return [g["lr"] for o in (sac.actor_optim, sac.critic_optim, sac.alpha_optim) for g in o.param_groups]

    trainer.train_step()
    assert rates() == pytest.approx([1e-3] * 3)
    while trainer.episode[0] < 2:
        trainer.train_step()
    trainer.train_step()
    assert rates() == pytest.approx([1e-3 * (1 - 0.5 * 0.9)] * 3)
    sac.set_progress(1.0)
    assert rates() == pytest.approx([1e-4] * 3)
    constant = _tiny(tmp_path / "off", "sac.warmup_steps=0")
    constant.start()
    constant.sac.set_progress(0.9)
    assert {g["lr"] for g in constant.sac.actor_optim.param_groups} == {3e-4}


@pytest.mark.parametrize("components", [1, 4])
def test_pink_noise_run_draws_correlated_actions(tmp_path, components):
    """With noise_beta=1 the executed actions of a fresh policy move in runs (correlated), for
    the Gaussian actor and for the mixture (its Gaussian step and its pick of the component both
    colored). Lag-1 autocorrelation over each of 4 agents' first 20 steps, averaged."""
    lags = {}
    for beta in (0.0, 1.0):
        trainer = _tiny(
            tmp_path / str(beta),
            f"sac.noise_beta={beta}",
            "sac.warmup_steps=0",
            f"sac.actor_components={components}",
            "seeds=[0,1,2,3]",
        )
        trainer.start()
        for _ in range(20):  # within the first episode (reach episodes last >= 20 steps here)
            trainer.env_step()
        a = trainer.replay.data["action"][:, :20].clone()  # (agents, steps, 3)
        a = a - a.mean(dim=1, keepdim=True)
        lags[beta] = float(((a[:, 1:] * a[:, :-1]).mean(dim=(1, 2)) / a.pow(2).mean(dim=(1, 2))).mean())
    assert lags[1.0] > lags[0.0] + 0.15, lags


def test_truncated_target_pools_the_critics_and_drops_the_top_atoms():
    # Agent 0, one sample: critic 0 has quantiles 0, 2, 4, 6; critic 1 has 1, 3, 5, 100.
    quantiles = torch.tensor([[[[0.0, 2, 4, 6]], [[1.0, 3, 5, 100]]]])  # (P=1, C=2, B=1, M=4)
    assert truncated_target(quantiles, 0).tolist() == [[[0, 1, 2, 3, 4, 5, 6, 100]]]
    assert truncated_target(quantiles, 1).tolist() == [[[0, 1, 2, 3, 4, 5]]]  # the 2 largest go


def test_quantile_huber_loss_matches_its_definition():
    gen = torch.Generator().manual_seed(0)
    quantiles, target = torch.randn(2, 2, 3, 4, generator=gen) * 2, torch.randn(2, 3, 5, generator=gen) * 2
    expected = torch.zeros(2)
    for p, c, b, m, t in itertools.product(range(2), range(2), range(3), range(4), range(5)):
        u = target[p, b, t] - quantiles[p, c, b, m]
        huber = 0.5 * u**2 if abs(u) <= 1 else abs(u) - 0.5
        expected[p] += abs((m + 0.5) / 4 - float(u < 0)) * huber / (2 * 3 * 4 * 5)
    torch.testing.assert_close(quantile_huber_loss(quantiles, target), expected)


def test_quantile_critics_learn_the_quantiles_of_a_two_valued_return():
    """Terminal rewards of 1 (70%) and 10 (30%) from the same state and action: the critic's 10
    quantiles must split there (7 near 1, 3 near 10), where a scalar critic learns the mean 3.7."""
    sac = PopulationSAC(5, 3, [0], SACConfig(hidden=(32, 32), lr=3e-3, quantiles=10, drop_quantiles=1))
    obs, act = torch.zeros(1, 100, 5), torch.zeros(1, 100, 3)
    reward = torch.where(torch.arange(100) < 70, 1.0, 10.0)[None]
    batch = {"obs": obs, "action": act, "reward": reward, "next_obs": obs, "done": torch.ones(1, 100)}
    for _ in range(1500):
        sac.update(batch)
    z = sac._twin_q(sac.critic, obs[:, :1], act[:, :1])[0, :, 0].sort(dim=-1).values  # (2 critics, 10)
    assert (z[:, :7] < 2).all() and (z[:, 7:] > 9).all()  # the Huber loss pulls them in a little
    # The value the actor maximises is their mean, the expected return 3.7.
    assert sac.q_value(obs[:, :1], act[:, :1]).item() == pytest.approx(3.7, abs=0.3)


def test_quantile_critics_train_in_the_trainer(tmp_path):
    trainer = _tiny(tmp_path, "task=velocity", "sac.quantiles=5", "sac.drop_quantiles=1")
    assert trainer.sac.critic.weights[-1].shape[-1] == 5  # 5 quantiles per critic
    trainer.start()
    for _ in range(40):
        trainer.train_step()
    assert all(torch.isfinite(w).all() for w in trainer.sac.critic.parameters())


def test_torch_flange_position_matches_the_numpy_one():
    q = np.random.default_rng(0).uniform(robot.JOINT_LOW, robot.JOINT_HIGH, (200, 3))
    np.testing.assert_allclose(
        step_features.flange_position(torch.tensor(q)).numpy(), robot.flange_position(q)
    )


def test_predicted_step_is_the_step_the_environment_takes():
    """From seeded states, with actions that push some joints past their limits (clipped)."""
    env = TaskBatch("velocity", 64)
    env.reset(np.arange(64), [np.random.default_rng(s) for s in range(64)])
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs, action = env.observation(), rng.choice([-1.0, -0.3, 0.5, 1.0], size=(64, 3))
        before = env.backend.ee_pos.copy()
        env.step(action)
        predicted = step_features.predicted_step(torch.tensor(obs, dtype=torch.float64), torch.tensor(action))
        # obs holds theta and xyz as float32: agreement to float32 rounding, far below the 0.07 m threshold
        np.testing.assert_allclose(predicted.numpy(), env.backend.ee_pos - before, atol=1e-6)
    assert (env.backend.q == robot.JOINT_HIGH).any() or (env.backend.q == robot.JOINT_LOW).any()


def test_step_features_feed_the_critics_and_are_differentiable():
    plain = PopulationSAC(10, 3, [0], SACConfig(hidden=(16, 16)))
    informed = PopulationSAC(10, 3, [0], SACConfig(hidden=(16, 16), step_features=True))
    assert plain.critic.weights[0].shape[1] == 13 and informed.critic.weights[0].shape[1] == 13 + 4
    obs = torch.tensor(np.random.default_rng(0).uniform(-1, 1, (1, 8, 10)))
    # joints well inside their limits, so that no step is clipped (a clip has no gradient)
    obs[..., :3] = torch.tensor(
        np.random.default_rng(2).uniform(robot.JOINT_LOW + 0.2, robot.JOINT_HIGH - 0.2)
    )
    obs[..., 3:6] = step_features.flange_position(obs[..., :3])
    action = torch.tensor(np.random.default_rng(1).uniform(-0.9, 0.9, (1, 8, 3)), requires_grad=True)
    # the actor's gradient passes through the features: autograd agrees with finite differences
    assert torch.autograd.gradcheck(lambda a: step_features.step_features(obs, a).double(), (action,))
    features = step_features.step_features(obs, action).detach()
    np.testing.assert_allclose(features[..., 3], features[..., :3].norm(dim=-1), rtol=1e-6)


def test_search_targets_take_the_best_candidate_where_it_clearly_beats_the_mean():
    values = torch.tensor([[[1.0, 5.0, 2.0], [1.0, 1.2, 0.0]]])  # (P=1, S=2, K=3), candidate 0: the mean
    candidates = torch.arange(18.0).view(1, 2, 3, 3)
    target, better = search_targets(values, candidates, margin=0.5)
    assert target.tolist() == [[[3.0, 4.0, 5.0], [12.0, 13.0, 14.0]]]  # the argmax of each state
    assert better.tolist() == [[True, False]]  # 1.2 does not beat 1.0 by more than 0.5


@pytest.mark.parametrize("seed", [0, 2])
def test_actor_search_leaves_a_local_optimum_that_the_gradient_cannot(seed):
    """A one-step task: reward 10 in the corner a1, a2 > 0.6 of the action square, else -a1 - a2,
    whose slope leads away from it to the corner (-1, -1) worth 2. From these seeds the actor's
    gradient alone ends at (-1, -1); with 16 searched candidates per state it finds the 10."""
    gen = torch.Generator().manual_seed(1)
    batches = []
    for _ in range(800):
        act = torch.rand(1, 256, 3, generator=gen) * 2 - 1
        corner = (act[..., 0] > 0.6) & (act[..., 1] > 0.6)
        reward = torch.where(corner, 10.0, -act[..., 0] - act[..., 1])
        batches.append({"action": act, "reward": reward})
    obs, done = torch.zeros(1, 256, 5), torch.ones(1, 256)
    ends = {}
    for candidates in (0, 16):
        config = SACConfig(hidden=(32, 32), lr=3e-3, alpha=0.01, search_actions=candidates, search_states=32)
        sac = PopulationSAC(5, 3, [seed], config)
        for batch in batches:
            sac.update({**batch, "obs": obs, "next_obs": obs, "done": done})
        ends[candidates] = torch.tanh(sac.policy(obs[:, :1])[0])[0, 0, :2]
    assert (ends[0] < -0.9).all() and (ends[16] > 0.9).all()


def test_search_candidates_are_uniform_or_local_around_the_mean():
    mean = torch.full((2, 4, 3), 0.5)
    for spread, expect_mean, expect_std in ((0.0, 0.0, 2 / 12**0.5), (0.1, 0.5, 0.1)):
        sac = PopulationSAC(5, 3, [0, 1], SACConfig(hidden=(8,), search_actions=2000, search_spread=spread))
        candidates = sac.search_candidates(mean)
        assert candidates.shape == (2, 4, 2001, 3)
        assert torch.equal(candidates[:, :, 0], mean)  # the mean action comes first
        drawn = candidates[:, :, 1:]
        assert drawn.abs().max() <= 1.0
        assert drawn.mean().item() == pytest.approx(expect_mean, abs=0.02)
        assert drawn.std().item() == pytest.approx(expect_std, rel=0.05)
