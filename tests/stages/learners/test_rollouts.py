"""Call-and-return rollouts: layout, semantics and the sampled frequencies of the model."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from stages.domains.four_rooms.world import FourRooms
from stages.learners.rollouts import call_and_return


def test_call_and_return_semantics_and_layout():
    env = FourRooms()
    rng = np.random.default_rng(0)
    K = 3
    pi = rng.dirichlet(np.ones(4), size=(K, env.n_states))
    beta = rng.random((K, env.n_states))
    pi_omega = rng.dirichlet(np.ones(K), size=env.n_states)
    d = call_and_return(env, pi=pi, beta=beta, pi_omega=pi_omega, n_episodes=40, max_steps=30, rng=rng)
    assert d.offsets[0] == 0 and d.offsets[-1] == len(d.state)
    assert (d.lengths >= 1).all() and (d.lengths <= 30).all()
    assert d.termination[d.offsets[:-1]].all()  # b_0 = 1
    later = d.time >= 1
    same = d.option[1:] == d.option[:-1]
    assert same[(~d.termination[1:]) & later[1:]].all()  # no termination: the option runs on
    truncated = ~d.absorbed
    assert (d.lengths[truncated] == 30).all()
    assert (d.final_state[d.absorbed] == env.goal_state).all()
    # the next recorded state follows the model: it is reachable from the previous (s, a)
    i = np.flatnonzero(later)
    assert (env.transitions[d.state[i - 1], d.action[i - 1], d.state[i]] > 0).all()


def test_termination_frequency_matches_beta():
    env = FourRooms()
    rng = np.random.default_rng(1)
    K = 2
    pi = np.full((K, env.n_states, 4), 0.25)
    beta = np.full((K, env.n_states), 0.3)
    pi_omega = np.full((env.n_states, K), 0.5)
    d = call_and_return(env, pi=pi, beta=beta, pi_omega=pi_omega, n_episodes=200, max_steps=100, rng=rng)
    assert_allclose(d.termination[d.time >= 1].mean(), 0.3, atol=0.02)


def test_same_seed_same_rollouts():
    env = FourRooms()
    pi = np.full((2, env.n_states, 4), 0.25)
    beta = np.full((2, env.n_states), 0.5)
    po = np.full((env.n_states, 2), 0.5)
    a = call_and_return(
        env, pi=pi, beta=beta, pi_omega=po, n_episodes=5, max_steps=50, rng=np.random.default_rng(7)
    )
    b = call_and_return(
        env, pi=pi, beta=beta, pi_omega=po, n_episodes=5, max_steps=50, rng=np.random.default_rng(7)
    )
    for key, value in a.as_arrays().items():
        np.testing.assert_array_equal(value, b.as_arrays()[key])


def test_noisy_expert_takes_random_actions():
    env = FourRooms()
    pi = np.zeros((1, env.n_states, 4))
    pi[:, :, 3] = 1.0  # always "right"
    beta = np.zeros((1, env.n_states))
    po = np.ones((env.n_states, 1))
    rng = np.random.default_rng(2)
    clean = call_and_return(env, pi=pi, beta=beta, pi_omega=po, n_episodes=20, max_steps=50, rng=rng)
    assert (clean.action == 3).all()
    noisy = call_and_return(
        env, pi=pi, beta=beta, pi_omega=po, n_episodes=200, max_steps=50, rng=rng, noise=0.4
    )
    # a random action is "right" a quarter of the time: P(a != right) = 0.4 * 3/4
    assert_allclose(np.mean(noisy.action != 3), 0.3, atol=0.02)
