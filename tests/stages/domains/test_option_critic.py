"""Option-critic learns four-rooms options that reach the goal."""

from __future__ import annotations

import numpy as np
from scipy.special import expit, softmax

from stages.domains.four_rooms.option_critic import OptionCriticConfig, learn_options
from stages.domains.four_rooms.world import FourRooms
from stages.learners.rollouts import call_and_return


def test_option_critic_learns_options_that_reach_the_goal():
    env = FourRooms()
    config = OptionCriticConfig(episodes=300)
    learned = learn_options(env, config, np.random.default_rng(0))
    first, last = learned.episode_lengths[:20].mean(), learned.episode_lengths[-50:].mean()
    assert last < first / 3
    pi = softmax(learned.theta / config.temperature, axis=2)
    beta = expit(learned.vartheta)
    pi_omega = softmax(learned.q_omega / config.temperature_omega, axis=1)
    rng = np.random.default_rng(1)
    demos = call_and_return(env, pi=pi, beta=beta, pi_omega=pi_omega, n_episodes=100, max_steps=1000, rng=rng)
    assert demos.absorbed.all()
    uniform = call_and_return(
        env, pi=np.full_like(pi, 0.25), beta=beta, pi_omega=pi_omega, n_episodes=100, max_steps=1000, rng=rng
    )
    assert demos.lengths.mean() < 100
    assert demos.lengths.mean() < uniform.lengths.mean() / 3


def test_learned_options_are_seed_deterministic():
    env = FourRooms()
    config = OptionCriticConfig(episodes=20)
    a = learn_options(env, config, np.random.default_rng(5))
    b = learn_options(env, config, np.random.default_rng(5))
    for x, y in ((a.theta, b.theta), (a.vartheta, b.vartheta), (a.q_omega, b.q_omega)):
        np.testing.assert_array_equal(x, y)
