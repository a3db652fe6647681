"""The strong recipe's ingredients, each switched on and off: goal-relative observations,
hindsight relabeling, n-step returns, colored noise, critic layer norm, several updates per step,
the policy average."""

import numpy as np
import pytest
import torch

from conseq.env import tasks
from conseq.env.batch import TaskBatch
from conseq.learn.noise import EpisodeNoise, colored_noise
from conseq.learn.replay import PopulationReplay
from conseq.learn.sac import PopulationSAC, SACConfig
from conseq.learn.sampler import BatchSampler
from conseq.run.config import load_config
from conseq.run.train import Trainer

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


@pytest.mark.parametrize("goal_relative", [False, True])
@pytest.mark.parametrize("task", list(tasks.TASKS))
def test_relabeled_transitions_match_stepping_the_environment(task, goal_relative):
    """Relabel an episode with a goal it passed; stepping an environment whose goal is that
    goal, from the same start with the same actions, gives the same observations, rewards and
    terminations (via phase and velocity condition included)."""
    options = {**TASK_OPTIONS[task], "goal_relative": goal_relative}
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


def test_a_gathered_batch_holds_each_fields_values_and_is_a_copy():
    replay = PopulationReplay(2, 8, 4, 3)
    for i in range(5):
        value = torch.tensor([float(i), 10.0 + i])
        replay.add(
            value[:, None].expand(2, 4),
            value[:, None].expand(2, 3) + 0.5,
            value + 0.25,
            value[:, None].expand(2, 4) + 1,
            value * 0,
            value * 0 + 1,
            value + 2,
        )
    index = torch.tensor([[4, 0], [2, 3]])
    batch = replay.gather(index)
    agent = torch.tensor([[0.0], [10.0]])
    assert torch.equal(batch["obs"], (agent + index)[..., None].expand(2, 2, 4))
    assert torch.equal(batch["action"], (agent + index + 0.5)[..., None].expand(2, 2, 3))
    assert torch.equal(batch["reward"], agent + index + 0.25)
    assert torch.equal(batch["next_obs"][..., 0], agent + index + 1)
    assert torch.equal(batch["ended"], torch.ones(2, 2)) and torch.equal(batch["phase"], agent + index + 2)
    batch["obs"] += 100.0
    assert torch.equal(replay.gather(index)["obs"], (agent + index)[..., None].expand(2, 2, 4))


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


def _step_by_step(sampler, batch_size, generators):
    """The n-step, hindsight batch gathered and relabeled one step at a time (the sampler's
    algorithm before its steps were gathered together): the reference for its batches."""
    index = sampler.replay.sample_index(batch_size, generators)
    newer = sampler.replay.newer(index)
    relabel, goal = sampler._hindsight_goals(index, generators)
    first = sampler._step(index, relabel, goal)
    reward, done, next_obs = first["reward"].clone(), first["done"].clone(), first["next_obs"].clone()
    discount = torch.full_like(reward, sampler.gamma)
    alive = (first["ended"] == 0) & (newer >= 1)
    for k in range(1, sampler.n_step):
        step = sampler._step(index + k, relabel, goal)
        reward = torch.where(alive, reward + sampler.gamma**k * step["reward"], reward)
        done = torch.where(alive, step["done"], done)
        next_obs = torch.where(alive[..., None], step["next_obs"], next_obs)
        discount = torch.where(alive, torch.full_like(discount, sampler.gamma ** (k + 1)), discount)
        alive = alive & (step["ended"] == 0) & (newer >= k + 1)
    return {"obs": first["obs"], "action": first["action"], "reward": reward, "next_obs": next_obs}, {
        "done": done,
        "discount": discount,
    }


@pytest.mark.parametrize(
    "task, replay_size", [("reach", 250), ("via_point", 1_000_000), ("velocity", 1_000_000)]
)
def test_n_step_hindsight_batches_equal_gathering_one_step_at_a_time(tmp_path, task, replay_size):
    """The strong recipe's sampler (3-step returns, 80% hindsight goals) gathers and relabels its
    n steps together; its batches are those of gathering and relabeling step by step, to the bit
    and in the same layout, on a replay that warm-up episodes filled (reach's ring of 250 slots
    wrapped: n-step windows run across its end)."""
    values = {
        "task": task,
        "seeds": [0, 1],
        "episodes": 40,
        "eval_episodes": 0,
        "sac.replay_size": replay_size,
    }
    trainer = Trainer(load_config("strong", values), tmp_path / "run")
    trainer.start()
    for _ in range(600):
        trainer.train_step()
    sampler = trainer.sampler
    assert sampler.n_step == 3 and sampler.her_ratio == 0.8
    assert sampler.replay.position < sampler.replay.size or replay_size > 600  # reach's ring wrapped
    seeds = [7, 8]
    batch = sampler.sample(256, [torch.Generator().manual_seed(s) for s in seeds])
    fields, flags = _step_by_step(sampler, 256, [torch.Generator().manual_seed(s) for s in seeds])
    for name, expected in {**fields, **flags}.items():
        assert torch.equal(batch[name], expected), name
    for name, expected in fields.items():  # laid out alike, so a compiled update sees the same strides
        assert batch[name].stride() == expected.stride(), name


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


@pytest.mark.learning
def test_the_strong_recipe_learns_reach_from_its_first_episodes(tmp_path):
    """Reach's warm-up of 100 steps (2 episodes of random actions, where 1,000 gave 20) learns
    sooner: reach, 70 episodes, seeds 0-1, float32. Measured when the recipe changed (15 seeds:
    0-9 and 45-49, compiled): training success over episodes 0-29 was 40-63 % per seed with 100
    steps against 10-23 % with 1,000, and 93-100 % against 83-97 % over episodes 40-69."""
    import pandas as pd

    from conseq.run.train import train

    config = load_config(
        "strong",
        assignments=[
            "task=reach", "episodes=70", "seeds=0-1", "eval_episodes=0", "log_steps=false",
            "tensorboard=false", "precision=float32",
        ],
    )  # fmt: skip
    assert (config.sac.updates_per_step, config.sac.warmup_steps) == (1, 100)
    train(config, tmp_path / "run")
    episodes = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    early = episodes[episodes.episode < 30].groupby("seed").is_success.mean()
    late = episodes[episodes.episode >= 40].groupby("seed").is_success.mean()
    assert (early >= 0.3).all(), early  # 0.47 / 0.60 here; at most 0.23 with 1,000 steps
    assert (late >= 0.85).all(), late  # 0.97 / 0.93 here


@pytest.mark.learning
def test_the_strong_recipe_learns_via_point_at_half_the_batch(tmp_path):
    """Via point's batch of 128 (half of every update's FLOPs) keeps the batch of 256 before it on
    a short run: via point, 100 episodes, seeds 0-1, float32. Measured when the recipe changed (the
    same protocol, 150 episodes): training success over episodes 80-109 was 97 / 97 % at 128
    against 100 / 97 % at 256, and 90 / 93 % against 100 / 90 % over episodes 50-79."""
    import pandas as pd

    from conseq.run.train import train

    config = load_config(
        "strong",
        assignments=[
            "task=via_point", "episodes=100", "seeds=0-1", "eval_episodes=0", "log_steps=false",
            "tensorboard=false", "precision=float32",
        ],
    )  # fmt: skip
    assert config.sac.batch_size == 128
    train(config, tmp_path / "run")
    episodes = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    late = episodes[episodes.episode >= 70].groupby("seed").is_success.mean()
    assert (late >= 0.85).all(), late
