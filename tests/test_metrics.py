"""The SPEC's convergence episode (docs/spec.md section 6), and the floor it puts under every run."""

from __future__ import annotations

import numpy as np
import pytest

from conseq.analysis.metrics import convergence_episode, rolling_success_rate


@pytest.mark.parametrize(("failures", "episode"), [(0, 0), (1, 19), (3, 59), (5, 99), (6, 100), (20, 114)])
def test_a_run_that_fails_only_its_first_episodes_converges_at_the_measure_s_floor(failures, episode):
    # 20k - 1 while the trailing window holds the whole run (k <= 5), then k + 94 (window 100, 95%).
    success = np.ones(failures + 300)
    success[:failures] = 0.0
    assert convergence_episode(success) == episode


def test_convergence_is_the_episode_after_the_last_dip_below_95_percent_of_the_final_rate():
    success = np.ones(400)
    success[200:210] = 0.0  # a late relapse: the window falls to 90% until episode 304
    rate = rolling_success_rate(success)
    assert rate[303] < 0.95 <= rate[304]
    assert convergence_episode(success) == 304


def test_a_run_that_never_succeeds_has_no_convergence_episode():
    assert convergence_episode(np.zeros(50)) is None
