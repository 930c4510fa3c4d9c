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


def naive_forest_mean(forest, X_fit, y_fit, X):
    """The forest's prediction at X with each leaf's value the mean of y_fit over the fitted
    samples in it, by dictionaries, tree by tree."""
    out = np.zeros(len(X))
    for tree in forest.estimators_:
        fit_leaves, leaves = tree.apply(X_fit), tree.apply(X)
        means = {leaf: y_fit[fit_leaves == leaf].mean() for leaf in np.unique(fit_leaves)}
        out += np.array([means[leaf] for leaf in leaves])
    return out / len(forest.estimators_)


def test_frozen_structure_fqi_against_a_naive_loop_on_the_same_trees():
    """structure "frozen": the trees are grown once on uniform noise (output-independent) and
    each iteration refits the leaf means; against dictionaries of leaf means on the very same
    trees (grown again from the same generator), Q_k at fresh states for k = 1..4, by the
    vectorised traversal (50 states) and by scikit-learn's apply (1,200)."""
    from stages.fqi import grow_frozen_forest

    rng = np.random.default_rng(3)
    s, s2 = rng.uniform(-1, 1, size=(300, 2)), rng.uniform(-1, 1, size=(300, 2))
    a, r = rng.integers(0, 2, size=300), rng.normal(size=300)
    done = rng.random(300) < 0.1
    config = FQIConfig(iterations=4, gamma=0.8, n_estimators=7, structure="frozen")
    query = rng.uniform(-1, 1, size=(1200, 2))  # above FlatForest.LARGE: the apply path
    seen = []
    fitted_q_iteration(
        s,
        a,
        r,
        s2,
        done,
        n_actions=2,
        config=config,
        rng=np.random.default_rng(9),
        callback=lambda k, q: seen.append(np.vstack([q.values(query[:50]), q.values(query)[50:]])),
    )
    again = np.random.default_rng(9)
    forests = [grow_frozen_forest(s[a == u], s2, config, again).flat.forest for u in (0, 1)]
    y = r.copy()
    for k in range(4):
        expected = np.stack([naive_forest_mean(forests[u], s[a == u], y[a == u], query) for u in (0, 1)], 1)
        assert_allclose(seen[k], expected, rtol=1e-10, atol=1e-12)
        nxt = np.stack([naive_forest_mean(forests[u], s[a == u], y[a == u], s2) for u in (0, 1)], 1)
        y = r + 0.8 * (~done) * nxt.max(axis=1)
    assert len(seen) == 4
