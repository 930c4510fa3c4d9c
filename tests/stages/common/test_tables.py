"""Toy-text tables as arrays (stages.common.tables): a hand-written model's arrays, and Q* of a
random stochastic model against policy iteration by linear solves."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from stages.common.tables import optimal_advantage, optimal_q, table_arrays


def test_table_arrays_of_a_hand_written_model():
    model = {
        0: {0: [(0.5, 1, 1.0, False), (0.5, 2, 3.0, True)], 1: [(1.0, 0, 0.0, False)]},
        1: {0: [(1.0, 2, -1.0, True)], 1: [(0.25, 1, 0.0, False), (0.75, 1, 2.0, False)]},
        2: {0: [(1.0, 2, 0.0, True)], 1: [(1.0, 2, 0.0, True)]},
    }
    reward, moves, going_on = table_arrays(model, 3, 2)
    assert_allclose(reward, [[2.0, 0.0], [-1.0, 1.5], [0.0, 0.0]])
    assert_allclose(moves[0, 0], [0, 0.5, 0.5])
    assert_allclose(going_on[0, 0], [0, 0.5, 0])  # the move to 2 terminates
    assert_allclose(moves[1, 1], [0, 1, 0]) and assert_allclose(going_on[2], 0)


def test_optimal_q_against_policy_iteration():
    rng = np.random.default_rng(0)
    S, A, gamma = 6, 3, 0.9
    going_on = rng.dirichlet(np.ones(S + 1), size=(S, A))[:, :, :S]  # the rest terminates
    reward = rng.normal(size=(S, A))
    policy = np.zeros(S, dtype=int)
    for _ in range(50):  # policy iteration: evaluate by a linear solve, improve greedily
        P = going_on[np.arange(S), policy]
        v = np.linalg.solve(np.eye(S) - gamma * P, reward[np.arange(S), policy])
        q = reward + gamma * going_on @ v
        if np.array_equal(q.argmax(axis=1), policy):
            break
        policy = q.argmax(axis=1)
    assert_allclose(optimal_q(reward, going_on, gamma), q, atol=1e-10)


def test_optimal_advantage_is_zero_at_the_optimal_actions_only():
    model = {
        0: {0: [(1.0, 1, 0.0, False)], 1: [(1.0, 0, 0.0, True)]},
        1: {0: [(1.0, 1, 1.0, True)], 1: [(1.0, 0, 0.0, False)]},
    }
    adv = optimal_advantage(model, 2, 2, gamma=0.5)
    assert_allclose(adv, [[0.0, -0.5], [0.0, -1.0 + 0.25]])
