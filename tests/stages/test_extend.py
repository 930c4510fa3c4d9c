"""Kernel k-NN extension against a naive all-pairs kernel loop."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from stages.extend import extend_tabular, kernel_knn, merge_options, tabular_coordinates
from stages.four_rooms import FourRooms


def naive_kernel_knn(support, values, query, k):
    out = np.zeros(len(query))
    for q, x in enumerate(query):
        d2 = np.array([np.sum((x - y) ** 2) for y in support])
        nearest = np.argsort(d2, kind="stable")[:k]
        weights = np.exp(-0.5 * d2[nearest])
        out[q] = weights @ values[nearest] / weights.sum()
    return out


def test_kernel_knn_against_all_pairs_loop():
    rng = np.random.default_rng(0)
    support, values, query = rng.normal(size=(40, 3)), rng.normal(size=40), rng.normal(size=(15, 3))
    for k in (1, 5, 40):
        assert_allclose(
            kernel_knn(support, values, query, k=k), naive_kernel_knn(support, values, query, k), rtol=1e-10
        )


def test_kernel_knn_far_queries_do_not_underflow():
    support, values = np.array([[0.0], [1.0]]), np.array([2.0, 4.0])
    out = kernel_knn(support, values, np.array([[1e3]]), k=2)
    assert np.isfinite(out).all()
    assert_allclose(out, [4.0], rtol=1e-12)


def test_tabular_extension_keeps_visited_and_fills_the_rest():
    env = FourRooms()
    rng = np.random.default_rng(1)
    n = 30
    option, state, action = (
        rng.integers(2, size=n),
        rng.choice(env.n_states, size=n, replace=False),
        rng.integers(4, size=n),
    )
    reward = rng.normal(size=n)
    zero, visited = extend_tabular(
        option=option,
        state=state,
        action=action,
        reward=reward,
        cells=env.cells,
        n_options=2,
        n_actions=4,
        method="zero",
        k=3,
        sigma_s=1.0,
        sigma_a=1.0,
    )
    assert_allclose(zero[option, state, action], reward)
    assert visited.sum() == n and zero[~visited].tolist() == [0.0] * int((~visited).sum())
    knn, _ = extend_tabular(
        option=option,
        state=state,
        action=action,
        reward=reward,
        cells=env.cells,
        n_options=2,
        n_actions=4,
        method="knn",
        k=3,
        sigma_s=2.0,
        sigma_a=0.5,
    )
    assert_allclose(knn[option, state, action], reward)
    w, s, a = 0, 5, 2
    if not visited[w, s, a]:
        mine = option == w
        sup = tabular_coordinates(env.cells[state[mine]], action[mine], n_actions=4, sigma_s=2.0, sigma_a=0.5)
        q = tabular_coordinates(env.cells[[s]], np.array([a]), n_actions=4, sigma_s=2.0, sigma_a=0.5)
        assert_allclose(knn[w, s, a], naive_kernel_knn(sup, reward[mine], q, 3)[0], rtol=1e-10)


def test_merge_options_is_the_policy_over_options_average():
    rng = np.random.default_rng(2)
    table = rng.normal(size=(3, 5, 4))
    pi_omega = rng.dirichlet(np.ones(3), size=5)
    merged = merge_options(table, pi_omega)
    for s in range(5):
        for a in range(4):
            assert_allclose(merged[s, a], sum(pi_omega[s, w] * table[w, s, a] for w in range(3)))
