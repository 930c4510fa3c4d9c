"""Phase-2 features against a naive per-point loop of the shaping formula, and the reduction to
CR-IRL's Q - V with one option."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from stages.method import phase2 as p2
from stages.method.points import tabular_aggregation, tabular_points
from tests.stages.method.test_points import random_demos


def build(rng, K):
    S, A = 6, 3
    d = random_demos(rng, S=S, A=A, K=K, N=12)
    pts = tabular_points(d, n_states=S, n_actions=A, gamma=0.9)
    pi_table = rng.dirichlet(np.ones(A), size=(K, S))
    pi_omega = rng.dirichlet(np.ones(K), size=S)
    agg = tabular_aggregation(
        pts, pi_at_points=pi_table[pts.option, pts.state, pts.action], pi_omega_table=pi_omega
    )
    return pts, pi_table, pi_omega, agg


def test_paper_shaping_against_naive_loop():
    rng = np.random.default_rng(0)
    pts, pi_table, pi_omega, agg = build(rng, K=2)
    phi = rng.normal(size=(pts.n, 4))
    beta = rng.random(pts.n)
    got = p2.shaped_reward_features(phi, pi=agg.pi, pi_omega=agg.pi_omega, beta=beta, shaping="paper")
    naive = np.zeros_like(phi)
    for i in range(pts.n):
        w, s = pts.option[i], pts.state[i]
        group = [j for j in range(pts.n) if pts.option[j] == w and pts.state[j] == s]
        pw = np.array([pi_table[w, s, pts.action[j]] for j in group])
        q_omega = pw @ phi[group] / pw.sum()
        opts = sorted({pts.option[j] for j in range(pts.n) if pts.state[j] == s})
        v = np.zeros(phi.shape[1])
        for w2 in opts:
            g2 = [j for j in range(pts.n) if pts.option[j] == w2 and pts.state[j] == s]
            p2w = np.array([pi_table[w2, s, pts.action[j]] for j in g2])
            v += pi_omega[s, w2] * (p2w @ phi[g2] / p2w.sum())
        v /= sum(pi_omega[s, w2] for w2 in opts)
        naive[i] = phi[i] - q_omega + beta[i] * (q_omega - v)
    assert_allclose(got, naive, atol=1e-12)


def test_one_option_reduces_to_q_minus_v():
    rng = np.random.default_rng(1)
    pts, pi_table, _, agg = build(rng, K=1)
    phi = rng.normal(size=(pts.n, 3))
    for shaping in ("paper", "exact"):
        got = p2.shaped_reward_features(
            phi, pi=agg.pi, pi_omega=agg.pi_omega, beta=rng.random(pts.n), shaping=shaping
        )
        for i in range(pts.n):
            s = pts.state[i]
            group = [j for j in range(pts.n) if pts.state[j] == s]
            pw = np.array([pi_table[0, s, pts.action[j]] for j in group])
            assert_allclose(got[i], phi[i] - pw @ phi[group] / pw.sum(), atol=1e-12)


def test_orthonormal_range_keeps_the_span_and_drops_zeros():
    rng = np.random.default_rng(2)
    base = rng.normal(size=(20, 3))
    raw = np.hstack([base, base @ rng.normal(size=(3, 2)), np.zeros((20, 1))])
    rf = p2.orthonormal_range(raw, range_tol=1e-10)
    assert rf.psi.shape == (20, 3)
    assert rf.dropped == 3
    assert_allclose(rf.psi.T @ rf.psi, np.eye(3), atol=1e-12)
    assert_allclose(rf.psi @ (rf.psi.T @ raw), raw, atol=1e-10)  # the span is kept
