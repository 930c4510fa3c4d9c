"""Points, occupancy weights, arrivals and the aggregation operators against naive loops."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from numpy.testing import assert_allclose

from stages.learners.rollouts import Demonstrations
from stages.method.points import tabular_aggregation, tabular_arrivals, tabular_points


def random_demos(rng, *, N=6, S=7, A=3, K=2, max_len=9):
    lengths = rng.integers(1, max_len, size=N)
    T = lengths.sum()
    termination = rng.random(T) < 0.4
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    termination[offsets[:-1]] = True
    option = rng.integers(K, size=T)
    for t in range(T):  # an option only changes where b_t = 1
        if not termination[t]:
            option[t] = option[t - 1]
    return Demonstrations(
        offsets=offsets,
        option=option,
        state=rng.integers(S, size=T),
        action=rng.integers(A, size=T),
        termination=termination,
        reward=np.zeros(T),
        final_state=np.zeros(N, dtype=int),
        absorbed=np.zeros(N, dtype=bool),
    )


def test_points_and_mu_against_naive_loop():
    rng = np.random.default_rng(0)
    d = random_demos(rng)
    gamma = 0.9
    pts = tabular_points(d, n_states=7, n_actions=3, gamma=gamma)
    mu = defaultdict(float)
    for tau in range(d.n_trajectories):
        for t, i in enumerate(range(d.offsets[tau], d.offsets[tau + 1])):
            mu[(d.option[i], d.state[i], d.action[i])] += gamma**t / d.n_trajectories
    got = {(w, s, a): m for w, s, a, m in zip(pts.option, pts.state, pts.action, pts.mu, strict=True)}
    assert got.keys() == mu.keys()
    for key, value in mu.items():
        assert_allclose(got[key], value, rtol=1e-12)
    for i in range(len(d.state)):  # every step maps to its own triple
        p = pts.sample_point[i]
        assert (pts.option[p], pts.state[p], pts.action[p]) == (d.option[i], d.state[i], d.action[i])


def test_arrivals_against_naive_loop():
    rng = np.random.default_rng(1)
    d = random_demos(rng)
    gamma = 0.8
    arr = tabular_arrivals(d, n_states=7, gamma=gamma)
    mu1 = defaultdict(float)
    for tau in range(d.n_trajectories):
        idx = list(range(d.offsets[tau], d.offsets[tau + 1]))
        for t in range(len(idx) - 1):
            mu1[(d.option[idx[t]], d.state[idx[t + 1]])] += gamma**t / d.n_trajectories
    got = {(w, s): m for w, s, m in zip(arr.option, arr.state, arr.mu1, strict=True)}
    assert got.keys() == mu1.keys()
    for key, value in mu1.items():
        assert_allclose(got[key], value, rtol=1e-12)


def test_aggregation_against_naive_formulas():
    rng = np.random.default_rng(2)
    S, A, K = 7, 3, 2
    d = random_demos(rng, S=S, A=A, K=K, N=10)
    pts = tabular_points(d, n_states=S, n_actions=A, gamma=0.9)
    pi_table = rng.dirichlet(np.ones(A), size=(K, S))
    pi_omega = rng.dirichlet(np.ones(K), size=S)
    agg = tabular_aggregation(
        pts, pi_at_points=pi_table[pts.option, pts.state, pts.action], pi_omega_table=pi_omega
    )
    q = rng.normal(size=pts.n)
    Pi, PiO = agg.pi.toarray(), agg.pi_omega.toarray()
    assert_allclose(Pi.sum(axis=1), 1.0, rtol=1e-12)
    assert_allclose(PiO.sum(axis=1), 1.0, rtol=1e-12)

    def qhat(w, s):
        js = [j for j in range(pts.n) if pts.option[j] == w and pts.state[j] == s]
        weights = np.array([pi_table[w, s, pts.action[j]] for j in js])
        return weights @ q[js] / weights.sum()

    def vhat(s):
        opts = sorted({pts.option[j] for j in range(pts.n) if pts.state[j] == s})
        weights = np.array([pi_omega[s, w] for w in opts])
        return weights @ np.array([qhat(w, s) for w in opts]) / weights.sum()

    for i in range(pts.n):
        assert_allclose((Pi @ q)[i], qhat(pts.option[i], pts.state[i]), rtol=1e-10)
        assert_allclose((PiO @ q)[i], vhat(pts.state[i]), rtol=1e-10)
    # a q constant over the visited actions of each (w, s) is a fixed point of Pi
    const = rng.normal(size=(K, S))[pts.option, pts.state]
    assert_allclose(Pi @ const, const, rtol=1e-12)
    # advantage rows: visited pairs get Qhat - Vhat, unvisited ones are reported
    B, ok = agg.advantage_rows(
        np.array([pts.option[0], (pts.option[0] + 1) % K]), np.array([pts.state[0]] * 2)
    )
    assert ok[0]
    assert_allclose((B @ q)[0], qhat(pts.option[0], pts.state[0]) - vhat(pts.state[0]), rtol=1e-10)
    visited_other = any(
        pts.option[j] == (pts.option[0] + 1) % K and pts.state[j] == pts.state[0] for j in range(pts.n)
    )
    assert ok[1] == visited_other
