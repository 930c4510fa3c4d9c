"""Toy-text tables as arrays (stages.common.tables): a hand-written model's arrays, and Q* of a
random stochastic model against policy iteration by linear solves."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from stages.common.tables import (
    goal_probability,
    goal_reward,
    live_states,
    optimal_advantage,
    optimal_q,
    table_arrays,
    trapped_states,
)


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


def test_the_no_trap_check_on_a_corridor_written_out():
    """A corridor 0 - 1 - 2 - goal, action 1 right, action 0 stay; from 2, right reaches the goal
    (reward 1, terminating). A reward that pays staying at 1 traps states 0 and 1 (its optimal
    policy stays at 1 for ever), not 2 (already past)."""
    model = {
        s: {0: [(1.0, s, 0.0, False)], 1: [(1.0, s + 1, 0.0, False)] if s < 2 else [(1.0, 3, 1.0, True)]}
        for s in range(3)
    }
    model[3] = {0: [(1.0, 3, 0.0, True)], 1: [(1.0, 3, 0.0, True)]}  # the goal's absorbing dummy
    assert goal_reward(model, 4, 2) == 1.0
    assert live_states(model, 4, 2).tolist() == [True, True, True, False]
    pays_staying = np.full((4, 2), -0.1)
    pays_staying[1, 0] = 0.0
    reached, trapped = trapped_states(model, pays_staying, 0.9)
    assert reached.tolist() == [True, True, True, False]
    assert trapped.tolist() == [True, True, False, False]
    reached, trapped = trapped_states(model, np.full((4, 2), -0.1), 0.9)  # a step cost: no trap
    assert not trapped.any()
    assert_allclose(goal_probability(model, np.array([1, 1, 1, 0]), 1.0), [1, 1, 1, 0])
