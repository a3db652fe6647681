"""The training loop: P agents (one per seed) learn one task in lockstep.

Each environment step: every agent proposes K candidate actions (uniform during warm-up, its
policy afterwards), the selector picks one per agent, all arms step together, the transitions go
into the agents' replay buffers, and (after warm-up) every agent takes one gradient step. An
agent is done when it has completed ``config.episodes`` episodes; its actor is kept as it was
then, and the population runs until the last agent is done. Runs checkpoint everything (weights,
optimisers, replay buffers, random states, environment state, logs) and resume bit for bit.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from gymnasium.utils import seeding

import conseq
from conseq.env.batch import TaskBatch
from conseq.env.robot import ACTION_DIM
from conseq.env.rollout import rollout
from conseq.env.tasks import MAX_EPISODE_STEPS, EpisodeClock
from conseq.learn import precision as precisions
from conseq.learn.noise import EpisodeNoise
from conseq.learn.replay import PopulationReplay
from conseq.learn.sac import PopulationSAC
from conseq.learn.sampler import BatchSampler
from conseq.learn.selection import Selection, SelectionContext, make_selector
from conseq.run import ownership
from conseq.run.config import ConfigError, TrainConfig, config_from_dict
from conseq.run.episode_log import STATE_KEYS as EPISODE_LOG_KEYS
from conseq.run.episode_log import EpisodeLog
from conseq.run.rundir import RunDir, RunDirError, RunFinished, atomic_write, git_commit, write_json
from conseq.run.tensorboard import TrainingBoard


class TrainingDiverged(RuntimeError):
    """A loss became NaN or infinite; the last good checkpoint is kept."""


def _make_selector(config: TrainConfig, critic_values):
    """The config's action selector, with its state approximator loaded (ConfigError if bad);
    ``critic_values`` is what the ``critic`` selector ranks draws by."""
    sel = config.selection
    if sel.name == "none":
        return make_selector("none")
    if sel.name == "critic":
        return make_selector("critic", values=critic_values, num_draws=sel.num_draws)
    from conseq.approx import make_approximator

    try:
        space = config.task_options.get("action_space", "joint")
        approximator = make_approximator(sel.approx, path=sel.approx_path, action_space=space)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    options = (
        {"threshold": sel.threshold, "decay_episodes": sel.threshold_decay_episodes}
        if sel.name == "def1"
        else {"omega_start": sel.omega_start, "omega_decay_episodes": sel.omega_decay_episodes}
    )
    return make_selector(sel.name, approximator, num_draws=sel.num_draws, **options)


class Trainer:
    """One population run of ``config`` writing into ``run_dir``."""

    def __init__(self, config: TrainConfig, run_dir: Path) -> None:
        #: Called with the run directory after every checkpoint (and the last save), once its files
        #: are written: where a worker copies them to storage.
        self.on_save: Callable[[RunDir], None] | None = None
        # "auto" is decided here, once: config.json records the precision the run trains in.
        config = dataclasses.replace(config, precision=precisions.resolve(config.precision, config.device))
        self.config = config
        self.run = RunDir(run_dir)
        self.device = torch.device(config.device)
        p = self.num_agents = len(config.seeds)
        self.env = TaskBatch(config.task, p, config.backend, config.task_options, config.backend_options)
        self.obs_dim = self.env.task.observation_dim
        self.env_rngs = [seeding.np_random(int(s))[0] for s in config.seeds]
        self.sac = PopulationSAC(
            self.obs_dim, ACTION_DIM, list(config.seeds), config.sac, self.device, compiled=config.compile
        )
        capacity = min(config.sac.replay_size, config.episodes * MAX_EPISODE_STEPS + MAX_EPISODE_STEPS)
        self.replay = PopulationReplay(p, capacity, self.obs_dim, ACTION_DIM, self.device)
        sac = config.sac
        self.sampler = BatchSampler(
            self.replay, self.env.task, sac.gamma, sac.n_step, sac.her_ratio, sac.bootstrap_at_goal
        )
        self.exploration = EpisodeNoise(sac.noise_beta, p, MAX_EPISODE_STEPS, self.sac.head.noise_width)
        self.selector = _make_selector(config, self._critic_values)
        # Counters and per-episode accumulators, one entry per agent.
        self.step_count = 0
        self.episode = np.zeros(p, dtype=np.int64)
        self.clock = EpisodeClock(p)
        self.done = np.zeros(p, dtype=bool)
        # Each agent's actor and twin critics as they were when it finished its episodes.
        self.final_actor = {k: v.detach().clone() for k, v in self.sac.deployed_actor.state_dict().items()}
        self.final_critic = {k: v.detach().clone() for k, v in self.sac.critic.state_dict().items()}
        self.log = EpisodeLog(config.seeds, config.selection.name != "none", config.log_steps)
        self.board = TrainingBoard(self.run.tensorboard, config.seeds, enabled=config.tensorboard)

    @property
    def episode_rows(self) -> list[dict]:
        return self.log.episode_rows

    @property
    def eval_rows(self) -> list[dict]:
        return self.log.eval_rows

    # ----- setup and persistence ----------------------------------------------------------
    def start(self) -> None:
        """Begin a new run: config.json first, then the first episodes."""
        write_json(
            self.run.config,
            {**self.config.to_dict(), "conseq_version": conseq.__version__, "git_commit": git_commit()},
        )
        self.run.set_status("running")
        self.env.reset(np.arange(self.num_agents), self.env_rngs)
        self.exploration.restart(range(self.num_agents), self.sac.generators)

    def state_dict(self) -> dict:
        """The checkpoint: exactly the entries of :data:`CHECKPOINT_KEYS`."""
        env_state = {
            "backend": _tensors(self.env.backend.get_state()),
            "task": _tensors(self.env.task.get_state()),
            "step_distance": torch.from_numpy(self.env.step_distance.copy()),
        }
        state = {
            "step_count": self.step_count,
            "sac": self.sac.state_dict(),
            "actor_optim": self.sac.actor_optim.state_dict(),
            "critic_optim": self.sac.critic_optim.state_dict(),
            "alpha_optim": self.sac.alpha_optim.state_dict(),
            "torch_rng": [g.get_state() for g in self.sac.generators],
            "env_rng": [r.bit_generator.state for r in self.env_rngs],
            "env": env_state,
            "replay": self.replay.state_dict(),
            "episode": torch.from_numpy(self.episode.copy()),
            "elapsed": torch.from_numpy(self.clock.elapsed.copy()),
            "done": torch.from_numpy(self.done.copy()),
            "exploration": self.exploration.sequences.clone(),
            "final_actor": self.final_actor,
            "final_critic": self.final_critic,
            **self.log.state_dict(),
        }
        assert tuple(state) == CHECKPOINT_KEYS, "CHECKPOINT_KEYS lists what a checkpoint holds"
        return state

    def load_state_dict(self, state: dict) -> None:
        missing = [k for k in CHECKPOINT_KEYS if k not in state and k not in _OPTIONAL_KEYS]
        if missing:
            raise KeyError(f"the checkpoint lacks {missing[0]!r}")
        self.step_count = int(state["step_count"])
        self.sac.load_state_dict(state["sac"])
        self.sac.actor_optim.load_state_dict(state["actor_optim"])
        self.sac.critic_optim.load_state_dict(state["critic_optim"])
        self.sac.alpha_optim.load_state_dict(state["alpha_optim"])
        for g, s in zip(self.sac.generators, state["torch_rng"]):
            g.set_state(s)
        for r, s in zip(self.env_rngs, state["env_rng"]):
            r.bit_generator.state = s
        self.env.backend.set_state(_arrays(state["env"]["backend"]))
        self.env.task.set_state(_arrays(state["env"]["task"]))
        self.env.step_distance = state["env"]["step_distance"].numpy().copy()
        self.replay.load_state_dict(state["replay"])
        self.episode = state["episode"].numpy().copy()
        self.clock.elapsed = state["elapsed"].numpy().copy()
        self.done = state["done"].numpy().copy()
        if "exploration" in state:
            self.exploration.sequences = state["exploration"].clone()
        self.final_actor = state["final_actor"]
        if "final_critic" in state:
            self.final_critic = state["final_critic"]
        self.log.load_state_dict(state)

    def save(self, finished: bool = False) -> None:
        """Write the logs, then the checkpoint (each atomically)."""
        self.write_logs()
        self.board.flush(self.step_count)
        state = self.state_dict()
        atomic_write(self.run.checkpoint, lambda tmp: torch.save(state, tmp))
        if finished:
            atomic_write(
                self.run.policy,
                lambda tmp: torch.save(
                    {
                        "actor": self.final_actor,
                        "critic": self.final_critic,  # for TrainedPolicy(selection="critic")
                        "sac": dataclasses.asdict(self.config.sac),
                        "obs_dim": self.obs_dim,
                        "act_dim": self.sac.act_dim,
                        "hidden": list(self.config.sac.hidden),
                        "seeds": list(self.config.seeds),
                        "task": self.config.task,
                        "task_options": dict(self.config.task_options),
                    },
                    tmp,
                ),
            )
            self.run.set_status("finished", steps=self.step_count)
        if self.on_save is not None:
            self.on_save(self.run)

    def write_logs(self) -> None:
        self.log.write(self.run)

    # ----- the loop -----------------------------------------------------------------------
    def run_until_done(self, progress: Callable[[Trainer, float], None] | None = None) -> None:
        """Train until every agent has completed its episodes, checkpointing on the way."""
        started = time.perf_counter()
        last_save = self.step_count
        self.board.start(self.step_count, self.episode_rows)
        while not self.done.all():
            self.train_step()
            if self.step_count - last_save >= self.config.checkpoint_every and not self.done.all():
                self.save()
                last_save = self.step_count
            if progress is not None:
                progress(self, time.perf_counter() - started)
        self.save(finished=True)
        self.board.close(self.step_count)

    def train_step(self) -> None:
        """One environment step of every agent, then (after warm-up) one gradient step each."""
        self.env_step()
        if self.step_count <= self.config.sac.warmup_steps:
            return
        for _ in range(self.config.sac.updates_per_step):
            with precisions.autocast(self.config.precision, self.device):
                losses = self.sac.update(self.sampler.sample(self.config.sac.batch_size, self.sac.generators))
        bad = ~torch.isfinite(losses["critic_loss"] + losses["actor_loss"])
        if bad.any():
            raise TrainingDiverged(
                f"loss became NaN/inf at step {self.step_count} for seeds "
                f"{[self.config.seeds[i] for i in np.flatnonzero(bad.cpu().numpy())]}; "
                f"the last good checkpoint is {self.run.checkpoint}"
            )
        self.board.losses(
            self.step_count, losses["critic_loss"], losses["actor_loss"], self.sac.alpha, ~self.done
        )

    def _critic_values(self, obs: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """The agents' critic values (P, K) of candidate actions (P, K, 3) in observations (P, o),
        in float32 (the ranking should not hinge on bfloat16 rounding)."""
        values = self.sac.candidate_values(
            torch.from_numpy(obs).to(self.device), torch.from_numpy(candidates).float().to(self.device)
        )
        return values.cpu().numpy()

    def env_step(self) -> None:
        """One environment step of every agent, with logging and episode ends."""
        cfg = self.config
        obs = self.env.observation()
        k = self.selector.num_draws
        if self.step_count < cfg.sac.warmup_steps:
            candidates = (
                torch.stack(
                    [torch.rand((k, ACTION_DIM), generator=g, device=g.device) for g in self.sac.generators]
                )
                * 2
                - 1
            )
        else:
            colored = self.exploration.colored
            first_noise = self.exploration.at(torch.from_numpy(self.clock.elapsed)) if colored else None
            candidates = self.sac.act(
                torch.from_numpy(obs).to(self.device), num_draws=k, first_noise=first_noise
            )
        phase = self.env.task.phase()
        context = SelectionContext(
            obs, self.env.ee_pos.copy(), self.env.task.target.copy(), self.episode.copy()
        )
        chosen = self.selector.select(candidates.cpu().numpy().astype(np.float64), context)
        reward, terminated, success, info = self.env.step(chosen.action)
        next_obs = self.env.observation()
        no_bootstrap = terminated & ~cfg.sac.bootstrap_at_goal
        self.step_count += 1
        ended = terminated | self.clock.tick()
        self.replay.add(
            torch.from_numpy(obs),
            torch.from_numpy(chosen.action.astype(np.float32)),
            torch.from_numpy(reward.astype(np.float32)),
            torch.from_numpy(next_obs),
            torch.from_numpy(no_bootstrap.astype(np.float32)),
            torch.from_numpy(ended.astype(np.float32)),
            torch.from_numpy(phase.astype(np.float32)),
        )
        self._record(reward, info["step_distance"], chosen)
        if ended.any():
            self._end_episodes(np.flatnonzero(ended), success, info)

    def _record(self, reward: np.ndarray, step_distance: np.ndarray, chosen: Selection) -> None:
        pred_error = (
            None
            if chosen.predicted_pos is None
            else np.linalg.norm(chosen.predicted_pos - self.env.ee_pos, axis=1)
        )
        self.log.accumulate(
            reward,
            step_distance,
            chosen.draws,
            chosen.qualified,
            pred_error,
            ~self.done,
            self.episode,
            self.clock.elapsed,
        )

    def _end_episodes(self, rows: np.ndarray, success: np.ndarray, info: dict) -> None:
        logged = len(self.episode_rows)
        self.log.end_episodes(
            rows, ~self.done, self.episode, self.clock.elapsed, self.step_count, success, info["distance"]
        )
        self.board.episodes(self.episode_rows[logged:])
        self.episode[rows] += 1
        self.clock.restart(rows)
        finished_now = rows[(self.episode[rows] >= self.config.episodes) & ~self.done[rows]]
        due = rows[(self.episode[rows] % self.config.eval_every == 0) & ~self.done[rows]]
        due = np.union1d(due, finished_now)
        if len(due) and self.config.eval_episodes:
            self._evaluate(due)
        if len(finished_now):
            for name, value in self.sac.deployed_actor.state_dict().items():
                self.final_actor[name][finished_now] = value[finished_now]
            twins = np.concatenate([2 * finished_now, 2 * finished_now + 1])  # critic 2a + k of agent a
            for name, value in self.sac.critic.state_dict().items():
                self.final_critic[name][twins] = value[twins]
            self.done[finished_now] = True
        self.env.reset(rows, [self.env_rngs[i] for i in rows])
        self.exploration.restart(rows, self.sac.generators)

    @torch.no_grad()
    def _evaluate(self, agents: np.ndarray) -> None:
        """Deterministic episodes (policy mean) on fixed evaluation seeds for ``agents``."""
        self.log.add_evaluation(
            agents, self.episode, self.step_count, evaluate_policy(self.sac, self.config, self.device)
        )
        self.board.evals(self.eval_rows[-len(agents) :])


@torch.no_grad()
def evaluate_policy(sac: PopulationSAC, config: TrainConfig, device: torch.device) -> dict[str, np.ndarray]:
    """Success rate, mean return and mean final distance [m] (P,) of each agent's deterministic
    policy over ``config.eval_episodes`` episodes seeded ``eval_seed + e`` (the same for all)."""
    p, e = sac.num_agents, config.eval_episodes

    def act(obs: np.ndarray) -> np.ndarray:  # (P * E, obs) -> (P * E, 3): agent a acts on rows a*E...
        action = sac.deterministic_action(torch.from_numpy(obs).to(device).view(p, e, -1))
        return action.reshape(p * e, -1).cpu().numpy()

    seeds = [config.eval_seed + j for _ in range(p) for j in range(e)]
    result = rollout(
        act,
        config.task,
        p * e,
        config.eval_seed,
        config.task_options,
        config.backend,
        config.backend_options,
        seeds=seeds,
    )
    return {
        "eval_success": result.success.reshape(p, e).mean(1),
        "eval_return": result.returns.reshape(p, e).mean(1),
        "eval_final_distance": result.final_distance.reshape(p, e).mean(1),
    }


def _tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.array(v)) for k, v in arrays.items()}


def _arrays(tensors: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
    return {k: v.numpy().copy() for k, v in tensors.items()}


#: What a checkpoint holds, in order (as Stable-Baselines3 lists what it saves): counters, the
#: learner (weights, optimisers, generators), the environments (backend and task state as their
#: ``get_state`` says, generators), the replay buffers, the episode counters and exploration noise,
#: the actors kept at each agent's end, and the logs (:data:`conseq.run.episode_log.STATE_KEYS`).
CHECKPOINT_KEYS = (
    "step_count",
    "sac",
    "actor_optim",
    "critic_optim",
    "alpha_optim",
    "torch_rng",
    "env_rng",
    "env",
    "replay",
    "episode",
    "elapsed",
    "done",
    "exploration",
    "final_actor",
    "final_critic",
    *EPISODE_LOG_KEYS,
)
#: Entries older checkpoints may lack.
_OPTIONAL_KEYS = ("exploration", "final_critic")


def train(config: TrainConfig, out: Path, force: bool = False, progress=None, on_save=None) -> Trainer:
    """Start a run of ``config`` in ``out`` and train it to the end (``on_save``: see
    :attr:`Trainer.on_save`).

    A directory holding a finished run is refused unless ``force``; one holding an unfinished run
    must be continued with :func:`resume` (or overwritten with ``force``); one that another live
    process writes raises :class:`conseq.run.ownership.Owned` (``force`` or not), and nothing is written.
    """
    run = RunDir(out)
    ownership.check(run.root)
    _refuse_existing(run, out, force)
    trainer = Trainer(config, out)
    trainer.on_save = on_save
    with ownership.own(run.root, "conseq train"):
        _refuse_existing(run, out, force)  # again, now that no one else writes it
        if force and run.checkpoint.exists():
            run.checkpoint.unlink()
        trainer.start()
        trainer.run_until_done(progress)
    return trainer


def _refuse_existing(run: RunDir, out: Path, force: bool) -> None:
    state = run.status()
    if state is not None and not force:
        hint = "pass --force to overwrite" + (", or --resume to continue it" if state == "running" else "")
        raise ConfigError(f"{str(out)!r} already holds a {state} run; {hint}")


def run_config(run: RunDir) -> TrainConfig:
    """The training config a run directory's ``config.json`` holds (without the version and
    commit it was written with); raises ConfigError if it is not one."""
    values = run.read_config()
    values.pop("conseq_version", None)
    values.pop("git_commit", None)
    return config_from_dict(values)


def resume(out: Path, progress=None, on_save=None) -> Trainer:
    """Continue the run in ``out`` from its last checkpoint (or from the start if it has none;
    ``on_save``: see :attr:`Trainer.on_save`).

    Everything is read and checked before anything is written: a missing, damaged or foreign
    run directory raises :class:`RunDirError` (or ConfigError) naming the file; a finished run
    raises :class:`RunFinished`; a run that another live process writes raises
    :class:`conseq.run.ownership.Owned`. A stale lock (its process is gone) is taken over.
    """
    run = RunDir(out)
    if not run.root.is_dir():
        raise RunDirError(f"{str(out)!r} is not a directory (--resume takes a run directory)")
    ownership.check(run.root)  # before reading: a live writer's files change under us
    read = _signature(run)
    if not run.config.exists():
        hint = (
            ": it is a study directory (continue it with conseq study --out)"
            if (run.root / "study.json").exists()
            else " (no config.json)"
        )
        raise RunDirError(f"{str(out)!r} holds no run to resume{hint}")
    try:
        config = run_config(run)
    except ConfigError as exc:
        raise RunDirError(f"{str(run.config)!r} is not a training run's config: {exc}") from None
    state = run.status()
    if state == "finished":
        raise RunFinished(
            f"{str(out)!r} holds a finished run ({len(config.seeds)} agents x {config.episodes} "
            "episodes); nothing to resume"
        )
    checkpoint = run.load_checkpoint() if run.checkpoint.exists() else None
    trainer = Trainer(config, out)
    trainer.on_save = on_save
    if checkpoint is not None:
        try:
            trainer.load_state_dict(checkpoint)
        except (KeyError, IndexError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
            raise RunDirError(
                f"{str(run.checkpoint)!r} does not fit {str(run.config)!r} "
                f"({type(exc).__name__}: "
                f"{str(exc).strip().splitlines()[0][:120] if str(exc).strip() else ''})"
            ) from None
    with ownership.own(run.root, "conseq train --resume"):
        if _signature(run) != read:
            raise RunDirError(f"{str(out)!r} was written to while it was being read; run again")
        if checkpoint is None:
            trainer.start()
        trainer.run_until_done(progress)
    return trainer


def _signature(run: RunDir) -> tuple:
    """What tells whether a run directory changed: its status and its checkpoint's identity."""
    status = run.status_file.read_bytes() if run.status_file.exists() else None
    try:
        info = run.checkpoint.stat()
    except FileNotFoundError:
        return status, None
    return status, info.st_ino, info.st_size, info.st_mtime_ns


def rolling_success(trainer: Trainer, window: int = 100) -> float:
    """Mean over agents of the success rate of their last ``window`` episodes (NaN before any)."""
    return trainer.log.rolling_success(window)
