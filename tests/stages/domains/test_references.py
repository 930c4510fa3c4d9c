"""The references of `evaluate --env` (the demonstrator, a random policy, BC) and the returns
normalised between them, against hand computations; the terminations SARSA records."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from stages.common.report import last_tenth, normalised_return
from stages.domains.base import demonstrator_reference, reference_scores
from stages.domains.envs import toy_text_table
from stages.learners.rollouts import Demonstrations
from stages.learners.sarsa import Condition, SarsaConfig, sarsa_conditions


def test_normalised_returns_over_the_last_tenth_and_over_training_by_hand():
    """Two conditions, two runs of 20 episodes: the last 10% is the last 2 episodes. R_random = -10,
    R_demonstrator = 30 (span 40). Condition a: every episode 10, the last two 30 and 50 in run 0
    and 10, 30 in run 1 -> last 10% mean 30 -> (30 + 10) / 40 = 1; over training (18 x 10 + 30 +
    50 + 18 x 10 + 10 + 30) / 40 = 480 / 40 = 12 -> (12 + 10) / 40 = 0.55. Condition b: all -10 -> 0."""
    returns = np.full((2, 2, 20), 10.0)
    returns[0, 0, -2:], returns[0, 1, -2:] = (30, 50), (10, 30)
    returns[1] = -10.0
    terminated = np.zeros((2, 2, 20))
    terminated[0, :, -2:] = 1.0  # a ends its last episodes by termination: 4 of 40 over training
    references = {
        "random": {"mean_return": -10.0},
        "demonstrator": {"mean_return": 30.0},
        "bc": {"mean_return": 20.0},
    }
    scores = reference_scores(returns, terminated, ["a", "b"], references)
    n = scores["normalised_return"]
    assert n["a"]["last_10_percent"] == pytest.approx(1.0, abs=1e-12)
    assert n["a"]["over_training"] == pytest.approx(0.55, abs=1e-12)
    assert n["b"] == {"last_10_percent": 0.0, "over_training": 0.0}
    assert n["bc"]["last_10_percent"] == n["bc"]["over_training"] == pytest.approx(0.75, abs=1e-12)
    assert scores["terminated_share"]["a"] == {"last_10_percent": 1.0, "over_training": 0.1}
    assert last_tenth(20) == 2 and last_tenth(9) == 1 and last_tenth(200) == 20


def test_no_scale_without_a_demonstrator_better_than_random():
    assert normalised_return(5.0, 0.0, None) is None  # the import held no rewards
    assert normalised_return(5.0, 3.0, 3.0) is None  # the demonstrator no better than random
    assert normalised_return(5.0, 3.0, 1.0) is None
    assert normalised_return(2.0, 1.0, 5.0) == pytest.approx(0.25, abs=1e-15)


def test_the_demonstrators_return_is_the_mean_of_its_episodes_sums():
    demos = Demonstrations(
        offsets=np.array([0, 2, 5, 6]),
        option=np.zeros(6, np.int64),
        state=np.zeros(6, np.int64),
        action=np.zeros(6, np.int64),
        termination=np.array([1, 0, 1, 0, 0, 1], bool),
        reward=np.array([1.0, 2.0, 0.0, 0.0, 3.0, -6.0]),  # episodes: 3, 3, -6
        final_state=np.zeros(3, np.int64),
        absorbed=np.array([True, True, False]),
    )
    ref = demonstrator_reference(demos, has_rewards=True)
    assert ref["mean_return"] == pytest.approx(0.0, abs=1e-15) and ref["episodes"] == 3
    assert ref["terminated_share"] == pytest.approx(2 / 3, abs=1e-15)
    assert demonstrator_reference(demos, has_rewards=False)["mean_return"] is None


def test_sarsa_records_which_episodes_ended_by_termination():
    """On FrozenLake's table an episode ends in a hole or at the goal (terminated) or at the cap:
    every episode shorter than the cap terminated, every other did not unless its last step
    did; with a cap of one step nothing terminates (no hole or goal is one step from the start)."""
    table = toy_text_table(gym.make("FrozenLake-v1"))
    for cap in (1, 8, 100):
        config = SarsaConfig(runs=4, episodes=30, max_steps=cap)
        returns, steps, terminated = sarsa_conditions(
            table, [Condition(None, config, np.random.default_rng(0))], terminations=True
        )[0]
        assert terminated.shape == steps.shape == (4, 30)
        assert terminated[steps < cap].all() and (steps[~terminated] == cap).all()
        assert (returns[~terminated] == 0).all()  # the goal's reward comes only with its termination
        if cap == 1:
            assert not terminated.any()
        else:
            assert terminated.any() and (~terminated).any() if cap == 8 else terminated.mean() > 0.9
    plain = sarsa_conditions(table, [Condition(None, config, np.random.default_rng(0))])[0]
    np.testing.assert_array_equal(plain[0], returns)  # the flag changes nothing else
    assert len(plain) == 2
