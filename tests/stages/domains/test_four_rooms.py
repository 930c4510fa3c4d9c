"""The four-rooms model of SPEC section 7."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from stages.domains.four_rooms.world import HALLWAYS, FourRooms, wall_grid


def test_layout_and_counts():
    env = FourRooms()
    assert env.n_states == 104
    assert (~wall_grid()).sum() == 104
    assert env.goal_state == env.state_of(11, 11)
    assert len(env.start_states) == 25
    for r, c in HALLWAYS:
        assert env.index[r, c] >= 0
    assert np.bincount(env.room).tolist() == [27, 31, 26, 20]


def test_transition_model():
    env = FourRooms()
    P = env.transitions
    assert_allclose(P.sum(axis=2), 1.0)
    s = env.state_of(2, 2)  # an interior cell: every direction is open
    up, down, left, right = env.state_of(1, 2), env.state_of(3, 2), env.state_of(2, 1), env.state_of(2, 3)
    assert_allclose(P[s, 0, [up, down, left, right]], [2 / 3, 1 / 9, 1 / 9, 1 / 9])
    corner = env.state_of(1, 1)  # up and left are walls: they leave the agent in place
    assert_allclose(P[corner, 0, corner], 2 / 3 + 1 / 9)
    assert_allclose(P[env.goal_state, :, env.goal_state], 1.0)
    expected = -1.0 + P[:, :, env.goal_state]
    assert_allclose(env.default_reward_table(), expected)


def test_vectorised_step_samples_the_model():
    env = FourRooms()
    rng = np.random.default_rng(0)
    s0 = env.state_of(3, 6)  # the upper hallway
    n = 60_000
    s2, r, done = env.step(np.full(n, s0), np.full(n, 3), rng)
    freq = np.bincount(s2, minlength=env.n_states) / n
    assert_allclose(freq, env.transitions[s0, 3], atol=0.01)
    assert not done.any() and (r == -1).all()
    near_goal = env.state_of(10, 11)
    s2, r, done = env.step(np.full(n, near_goal), np.full(n, 1), rng)
    assert_allclose(done.mean(), env.transitions[near_goal, 1, env.goal_state], atol=0.01)
    assert (r[done] == 0).all() and (r[~done] == -1).all()


def test_the_compact_transition_draw_equals_the_full_rows():
    """`step` draws from K = 6 entries per (s, a) instead of S: the same next state as counting
    the full cumulative row, for random u and for u exactly at, just above every cumulative
    value, and at 0."""
    env = FourRooms()
    positions, values = env.compact_transitions
    c = env.cumulative_transitions
    S, A = env.n_states, env.n_actions
    s, a, j = (x.ravel() for x in np.meshgrid(np.arange(S), np.arange(A), np.arange(S), indexing="ij"))
    rng = np.random.default_rng(0)
    top = np.nextafter(1.0, 0.0)  # the largest value rng.random can return
    for u in (rng.random(len(s)), c[s, a, j], np.nextafter(c[s, a, j], 2.0), np.zeros(len(s))):
        u = np.minimum(u, top)
        full = np.count_nonzero(c[s, a] < u[:, None], axis=1)
        np.testing.assert_array_equal(
            positions[s, a, np.count_nonzero(values[s, a] < u[:, None], axis=1)], full
        )
    assert positions.shape[2] < S / 10
