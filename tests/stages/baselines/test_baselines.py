"""ME-IRL and LPAL against brute force and independent computations on tiny MDPs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import logsumexp

from stages.baselines.irl import (
    feature_expectations_sa,
    lpal,
    me_irl,
    me_irl_objective,
    soft_policy,
    state_visitation,
)
from tests.exact import finite_difference_gradient


def tiny(seed, S=5, A=3):
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S) * 0.5, size=(S, A))
    terminal = np.zeros(S, dtype=bool)
    terminal[-1] = True
    p0 = np.zeros(S)
    p0[:2] = 0.5
    return rng, P, terminal, p0


def occupancy(P, pi, p0, gamma, terminal):
    """(S, A) discounted occupancy of (s, a) by a linear solve on the (s, a) chain."""
    S, A, _ = P.shape
    M = np.einsum("sat,tb->satb", P * (~terminal)[None, None, :], pi).reshape(S * A, S * A)
    start = (p0[:, None] * pi).ravel()
    return np.linalg.solve((np.eye(S * A) - gamma * M).T, start).reshape(S, A)


@pytest.mark.parametrize("seed", [0, 1])
def test_soft_policy_is_the_soft_bellman_fixed_point(seed):
    rng, P, terminal, _ = tiny(seed)
    r = rng.normal(size=5)
    Q, pi = soft_policy(P, r, gamma=0.9, terminal=terminal)
    V = logsumexp(Q, axis=1)
    assert_allclose(Q, r[:, None] + 0.9 * (P * ~terminal[None, None, :]) @ V, atol=1e-10)
    assert_allclose(pi.sum(axis=1), 1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_me_irl_gradient_matches_finite_differences(seed):
    rng, P, terminal, _ = tiny(seed)
    features = rng.normal(size=(5, 3))
    counts = rng.random((5, 3))
    counts[terminal] = 0
    w = rng.normal(size=3)
    _, g = me_irl_objective(w, P, features, counts, gamma=0.9, terminal=terminal, l2=0.05)
    fd = finite_difference_gradient(
        lambda x: me_irl_objective(x, P, features, counts, gamma=0.9, terminal=terminal, l2=0.05)[0], w
    )
    assert_allclose(g, fd, atol=1e-8)
    # F = dQ/dw, checked directly
    F = feature_expectations_sa(
        P,
        soft_policy(P, features @ w, gamma=0.9, terminal=terminal)[1],
        features,
        gamma=0.9,
        terminal=terminal,
    )
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1e-6
        dq = (
            soft_policy(P, features @ (w + e), gamma=0.9, terminal=terminal)[0]
            - soft_policy(P, features @ (w - e), gamma=0.9, terminal=terminal)[0]
        ) / 2e-6
        assert_allclose(F[:, :, j], dq, atol=1e-6)
    # and against the (S A) x (S A) system of F itself, F = Phi + gamma M F, M[(s,a),(t,b)] = P_l pi
    pi = soft_policy(P, features @ w, gamma=0.9, terminal=terminal)[1]
    Pl = P * (~terminal)[None, None, :]
    M = np.einsum("sat,tb->satb", Pl, pi).reshape(15, 15)
    direct = np.linalg.solve(np.eye(15) - 0.9 * M, np.repeat(features, 3, axis=0)).reshape(5, 3, 3)
    assert_allclose(F, direct, rtol=1e-12, atol=1e-12)


def test_state_visitation_against_monte_carlo_of_the_soft_optimal_policy():
    rng, P, terminal, p0 = tiny(3)
    gamma = 0.8
    _, pi = soft_policy(P, rng.normal(size=5), gamma=gamma, terminal=terminal)
    D = state_visitation(P, pi, p0, gamma=gamma, terminal=terminal)
    n, T = 20000, 60
    s = rng.choice(5, size=n, p=p0)
    alive = np.ones(n, dtype=bool)
    est = np.zeros(5)
    for t in range(T):
        np.add.at(est, s[alive], gamma**t)
        a = (np.cumsum(pi[s], axis=1) < rng.random(n)[:, None]).sum(axis=1)
        s = (np.cumsum(P[s, a], axis=1) < rng.random(n)[:, None]).sum(axis=1)
        alive &= ~terminal[s]
    assert_allclose(est / n, D, atol=0.03)
    assert_allclose(D, occupancy(P, pi, p0, gamma, terminal).sum(axis=1), rtol=1e-10)


def test_me_irl_recovers_the_policy_of_exact_soft_optimal_demonstrations():
    rng, P, terminal, p0 = tiny(4)
    gamma = 0.9
    features = np.eye(5)
    w_true = rng.normal(size=5)
    _, pi_true = soft_policy(P, features @ w_true, gamma=gamma, terminal=terminal)
    counts = occupancy(P, pi_true, p0, gamma, terminal)
    result = me_irl(P, features, counts, gamma=gamma, terminal=terminal, l2=0.0, max_iter=500)
    live = ~terminal
    assert_allclose(result.policy[live], pi_true[live], atol=1e-4)


def enumerate_deterministic(P, features, p0, gamma, terminal):
    """Feature expectations (f,) of every deterministic stationary policy."""
    S, A, _ = P.shape
    out = []
    for choice in itertools.product(range(A), repeat=S):
        pi = np.eye(A)[list(choice)]
        out.append(occupancy(P, pi, p0, gamma, terminal).sum(axis=1) @ features)
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lpal_against_constraints_enumeration_and_duality(seed):
    rng, P, terminal, p0 = tiny(seed, S=4, A=2)
    gamma = 0.85
    features = np.hstack([np.eye(4)[:, :3], rng.random((4, 1))])  # three state indicators and a random one
    _, pi_e = soft_policy(P, rng.normal(size=4), gamma=gamma, terminal=terminal)
    mu_e = occupancy(P, pi_e, p0, gamma, terminal).sum(axis=1) @ features
    res = lpal(P, features, mu_e, p0, gamma=gamma, terminal=terminal)
    x = res.occupancy
    # the solution is an occupancy measure: Bellman flow, non-negative, zero at terminal states
    inflow = p0 + gamma * np.einsum("sa,sat->t", x, P)
    assert_allclose(x.sum(axis=1)[~terminal], inflow[~terminal], atol=1e-9)
    assert (x >= -1e-12).all() and np.allclose(x[terminal], 0)
    mu_x = x.sum(axis=1) @ features
    assert_allclose(res.value, np.min(mu_x - mu_e), atol=1e-9)
    # no deterministic policy does better than the LP's mixed optimum, and the best one is close
    det = enumerate_deterministic(P, features, p0, gamma, terminal)
    assert res.value >= np.max(np.min(det - mu_e, axis=1)) - 1e-9
    # strong duality: the worst-case weighting is a distribution whose best response earns B*
    assert_allclose(res.weights.sum(), 1.0, atol=1e-9)
    assert (res.weights >= -1e-12).all()
    assert_allclose(np.max(det @ res.weights) - mu_e @ res.weights, res.value, atol=1e-8)
