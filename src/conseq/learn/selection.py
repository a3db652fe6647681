"""Consequential action selection (thesis section 3.4): reject the policy's small moves.

A selector gets K candidate actions per agent, drawn from the current policy (or uniformly during
warm-up), and picks one per agent. Drawing the K candidates at once and taking the first that
qualifies is the thesis's rejection sampling ("draw again while not consequential, at most K
draws") with the same distribution; if no draw qualifies, the one with the largest predicted
displacement is taken. The ``critic`` selector takes instead the draw the agent's own critics
value most. All arrays are batched over P agents; distances are metres.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from conseq.env.robot import BROWNIAN_STEP, distance

if TYPE_CHECKING:
    from conseq.approx.base import Approximator


@dataclass
class SelectionContext:
    """What a selector may look at: observations (P, o), flange (P, 3), target (P, 3) [m] and
    each agent's episode index (P,)."""

    obs: np.ndarray
    ee_pos: np.ndarray
    target: np.ndarray
    episode: np.ndarray


@dataclass
class Selection:
    """The chosen actions (P, 3) and what it took: draws used (P,), whether the chosen action
    qualified (P,), and its predicted next flange position (P, 3) (None without a model)."""

    action: np.ndarray
    draws: np.ndarray
    qualified: np.ndarray
    predicted_pos: np.ndarray | None = None


class Selector(Protocol):
    name: str
    num_draws: int

    def select(self, candidates: np.ndarray, context: SelectionContext) -> Selection: ...


class PlainSelector:
    """``none``: plain SAC, the first (only) draw is executed."""

    name = "none"
    num_draws = 1

    def select(self, candidates: np.ndarray, context: SelectionContext) -> Selection:
        p = candidates.shape[0]
        return Selection(candidates[:, 0], np.ones(p, dtype=np.int64), np.ones(p, dtype=bool))


class _RejectionSelector(ABC):
    """Shared rejection sampling; subclasses define the score and its threshold."""

    name = ""

    def __init__(self, approximator: Approximator, num_draws: int = 10) -> None:
        if num_draws < 1:
            raise ValueError(f"num_draws must be at least 1, got {num_draws}")
        self.approximator = approximator
        self.num_draws = num_draws

    @abstractmethod
    def score(self, displacement: np.ndarray, predicted: np.ndarray, context: SelectionContext) -> np.ndarray:
        """How consequential each candidate is (P, K), from its predicted displacement [m]."""

    @abstractmethod
    def threshold(self, context: SelectionContext) -> np.ndarray:
        """Per-agent threshold (P,) the score must exceed."""

    def select(self, candidates: np.ndarray, context: SelectionContext) -> Selection:
        p, k, _ = candidates.shape
        obs = np.broadcast_to(context.obs[:, None, :], (p, k, context.obs.shape[-1]))
        predicted = self.approximator.predict(obs, candidates)
        displacement = distance(predicted, context.ee_pos[:, None, :])
        ok = self.score(displacement, predicted, context) > self.threshold(context)[:, None]
        any_ok = ok.any(axis=1)
        pick = np.where(any_ok, ok.argmax(axis=1), displacement.argmax(axis=1))
        rows = np.arange(p)
        draws = np.where(any_ok, pick + 1, k)
        return Selection(candidates[rows, pick], draws, any_ok, predicted[rows, pick])


class NonBrownianSelector(_RejectionSelector):
    """``def1`` (eq 3.13): consequential when the predicted displacement exceeds ``threshold``.

    With ``decay_episodes`` > 0 (this project's variant ``def1_decay``, not the thesis's) the
    threshold falls linearly from ``threshold`` to 0 over that many episodes: selection filters
    the Brownian moves of early training and then switches itself off (one draw per step), so
    that it cannot cost anything late in training.
    """

    name = "def1"

    def __init__(
        self,
        approximator: Approximator,
        num_draws: int = 10,
        threshold: float = BROWNIAN_STEP,
        decay_episodes: float = 0.0,
    ) -> None:
        super().__init__(approximator, num_draws)
        if decay_episodes < 0:
            raise ValueError(f"decay_episodes must not be negative, got {decay_episodes}")
        self.min_displacement = threshold
        self.decay_episodes = decay_episodes

    def score(self, displacement, predicted, context):
        return displacement

    def threshold(self, context):
        episode = np.asarray(context.episode, dtype=np.float64)
        if self.decay_episodes <= 0:
            return np.full(len(episode), self.min_displacement)
        threshold = self.min_displacement * np.maximum(1.0 - episode / self.decay_episodes, 0.0)
        return np.where(threshold > 0, threshold, -np.inf)  # decayed: the first draw always qualifies


def omega(episode: np.ndarray, start: float = 0.15, decay_episodes: float = 1000.0) -> np.ndarray:
    """Eq 3.16: the definition-2 threshold [m], linear from ``start`` to 0 over
    ``decay_episodes`` episodes, 0 afterwards."""
    return np.maximum(start - start / decay_episodes * np.asarray(episode, dtype=np.float64), 0.0)


class GoalAwareSelector(_RejectionSelector):
    """``def2`` (eqs 3.14-3.16): consequential when displacement + |change of distance to the
    target| exceeds omega(episode)."""

    name = "def2"

    def __init__(
        self,
        approximator: Approximator,
        num_draws: int = 10,
        omega_start: float = 0.15,
        omega_decay_episodes: float = 1000.0,
    ) -> None:
        super().__init__(approximator, num_draws)
        self.omega_start = omega_start
        self.omega_decay_episodes = omega_decay_episodes

    def score(self, displacement, predicted, context):
        target = context.target[:, None, :]
        delta_reward = np.abs(distance(context.ee_pos[:, None, :], target) - distance(predicted, target))
        return displacement + delta_reward

    def threshold(self, context):
        return omega(context.episode, self.omega_start, self.omega_decay_episodes)


class CriticSelector:
    """``critic``: of the policy's draws, the one the agent's own twin critics value most.

    The thesis's device (choose among the policy's draws) with the learned value in place of the
    predicted step: no model of the arm, and no threshold. ``values(obs, candidates)`` gives the
    critic value (P, K) of candidates (P, K, 3) in observations (P, o); the trainer passes its
    agents' critics (:meth:`conseq.learn.sac.PopulationSAC.candidate_values`). Every chosen action
    counts as qualified.
    """

    name = "critic"

    def __init__(self, values: Callable[[np.ndarray, np.ndarray], np.ndarray], num_draws: int = 10) -> None:
        self.values = values
        self.num_draws = num_draws

    def select(self, candidates: np.ndarray, context: SelectionContext) -> Selection:
        p, k = candidates.shape[:2]
        best = self.values(context.obs, candidates).argmax(axis=1)
        return Selection(candidates[np.arange(p), best], np.full(p, k), np.ones(p, dtype=bool))


SELECTORS = {
    "none": PlainSelector,
    "def1": NonBrownianSelector,
    "def2": GoalAwareSelector,
    "critic": CriticSelector,
}
#: The selectors that score draws with a model of the arm (a state approximator).
MODEL_SELECTORS = ("def1", "def2")


def make_selector(name: str, approximator: Approximator | None = None, **options) -> Selector:
    """Build a selector by name ('none', 'def1', 'def2', 'critic'); def1/def2 need an
    approximator, critic the ``values`` of the agents' critics."""
    if name not in SELECTORS:
        raise ValueError(f"unknown selection {name!r}; valid selections: {', '.join(SELECTORS)}")
    if name == "none":
        return PlainSelector()
    if name == "critic":
        return CriticSelector(**options)
    if approximator is None:
        raise ValueError(f"selection {name!r} needs a state approximator")
    return SELECTORS[name](approximator, **options)
