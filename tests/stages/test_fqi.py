"""Fitted Q iteration: the flattened forest against scikit-learn, FQI against exact value
iteration on a tiny deterministic chain, and the car reaching the top."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose
from sklearn.ensemble import ExtraTreesRegressor

from stages.fqi import FlatForest, FQIConfig, fitted_q_iteration


def test_flat_forest_matches_sklearn_predict():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(3000, 3))
    y = np.sin(X[:, 0]) * X[:, 1] + rng.normal(size=3000) * 0.1
    forest = ExtraTreesRegressor(20, min_samples_split=5, min_samples_leaf=2, random_state=1).fit(X, y)
    flat = FlatForest(forest)
    for n in (1, 17, 999):
        Q = rng.normal(size=(n, 3))
        assert_allclose(flat.predict(Q), forest.predict(Q), rtol=1e-12, atol=1e-12)


def test_fqi_equals_value_iteration_on_a_deterministic_chain():
    """States 0..5 on a line, actions left/right, +1 for arriving at 5 (absorbing). With every
    (s, a) sampled many times the trees fit the targets exactly, so Q_k is value iteration's."""
    n_states, gamma = 6, 0.9
    s = np.repeat(np.arange(n_states - 1), 40).astype(float)
    a = np.tile([0, 1], len(s) // 2)
    s2 = np.clip(s + np.where(a == 1, 1, -1), 0, n_states - 1)
    r = (s2 == n_states - 1).astype(float)
    done = s2 == n_states - 1
    q = fitted_q_iteration(
        s[:, None],
        a,
        r,
        s2[:, None],
        done,
        n_actions=2,
        config=FQIConfig(iterations=8, gamma=gamma),
        rng=np.random.default_rng(0),
    )
    V = np.zeros(n_states)
    Q = np.zeros((n_states, 2))
    for _ in range(8):
        for x in range(n_states - 1):
            for act, nxt in ((0, max(x - 1, 0)), (1, x + 1)):
                Q[x, act] = (nxt == n_states - 1) + gamma * (nxt != n_states - 1) * V[nxt]
        V = Q.max(axis=1)
        V[n_states - 1] = 0.0
    assert_allclose(q.values(np.arange(n_states - 1, dtype=float)[:, None]), Q[:-1], atol=1e-10)
