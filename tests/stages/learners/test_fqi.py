"""Fitted Q iteration: the flattened forest against scikit-learn, FQI against exact value
iteration on a tiny deterministic chain, and the car reaching the top."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose
from sklearn.ensemble import ExtraTreesRegressor

from stages.learners.fqi import FlatForest, FQIConfig, fitted_q_iteration


def test_flat_forest_matches_sklearn_predict():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(3000, 3))
    y = np.sin(X[:, 0]) * X[:, 1] + rng.normal(size=3000) * 0.1
    forest = ExtraTreesRegressor(20, min_samples_split=5, min_samples_leaf=2, random_state=1).fit(X, y)
    flat = FlatForest(forest)
    for n in (1, 17, 999):
        Q = rng.normal(size=(n, 3))
        assert_allclose(flat.predict(Q), forest.predict(Q), rtol=1e-12, atol=1e-12)


def test_the_compiled_traversal_reaches_the_numpy_traversals_leaves():
    """numba's traversal (FlatForest.leaves where numba is installed, a dependency) against the
    vectorised numpy one: the same leaf in every tree for random states, for states lying exactly
    on split thresholds (x <= threshold goes left in both), and for NaN (right in both); and the
    numba path is the one taken."""
    from stages.learners import fqi

    assert fqi.COMPILED is not None
    rng = np.random.default_rng(4)
    x = rng.normal(size=(3000, 3))
    forest = ExtraTreesRegressor(20, min_samples_leaf=2, random_state=1).fit(x, rng.normal(size=3000))
    flat = FlatForest(forest)
    query = rng.normal(size=(257, 3))
    internal = np.flatnonzero(~flat.is_leaf)[:40]
    on_split = rng.normal(size=(len(internal), 3))
    on_split[np.arange(len(internal)), flat.feature[internal]] = flat.threshold[internal]
    query = np.vstack([query, on_split, np.full((1, 3), np.nan)])
    assert flat.nodes is not None  # scikit-learn's depth-first order: the packed records serve
    np.testing.assert_array_equal(flat.leaves(query), flat.numpy_leaves(query))
    assert flat.is_leaf[flat.leaves(query)].all()


def test_packed_nodes_drop_the_left_child_only_where_it_follows_its_parent():
    """A tree 0 -> (1, 4), 1 -> (2, 3) in depth-first order: 16-byte records with the right child
    and the feature, -1 at the leaves; the same tree numbered otherwise (a left child not just
    after its parent) is refused (None), and the forest's leaves then come from the numpy
    traversal."""
    from stages.learners.fqi import NODE, packed_nodes

    left = np.array([1, 2, 2, 3, 4])  # leaves point to themselves, as FlatForest's do
    right = np.array([4, 3, 2, 3, 4])
    feature, threshold = np.array([1, 0, 0, 0, 0]), np.array([0.5, -1.0, 0.0, 0.0, 0.0])
    is_leaf = np.array([False, False, True, True, True])
    nodes = packed_nodes(left, right, feature, threshold, is_leaf)
    assert NODE.itemsize == 16 and nodes.dtype == NODE
    np.testing.assert_array_equal(nodes["right"], [4, 3, 0, 0, 0])
    np.testing.assert_array_equal(nodes["feature"], [1, 0, -1, -1, -1])
    np.testing.assert_array_equal(nodes["threshold"], threshold)
    swapped = np.array([4, 2, 2, 3, 4]), np.array([1, 3, 2, 3, 4])  # node 0's children swapped
    assert packed_nodes(*swapped, feature, threshold, is_leaf) is None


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
    from stages.learners.fqi import grow_frozen_forest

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


def test_regrow_grows_on_the_jittered_targets_at_its_schedule_and_refits_leaves_between():
    """structure "frozen", regrow_every 2, jitter: forests grown on the (jittered) targets at
    iterations 1 and 3, the leaf means refitted at 2 and 4; against the naive leaf means on the
    same trees, grown again from the same generator in the same order."""
    from stages.learners.fqi import grow_frozen_forest

    rng = np.random.default_rng(4)
    s, s2 = rng.uniform(-1, 1, size=(300, 2)), rng.uniform(-1, 1, size=(300, 2))
    a, r = rng.integers(0, 2, size=300), rng.normal(size=300)
    done = rng.random(300) < 0.1
    config = FQIConfig(
        iterations=4, gamma=0.8, n_estimators=5, structure="frozen", regrow_every=2, jitter=1e-6
    )
    query = rng.uniform(-1, 1, size=(60, 2))
    seen = []
    fitted_q_iteration(
        s,
        a,
        r,
        s2,
        done,
        n_actions=2,
        config=config,
        rng=np.random.default_rng(5),
        callback=lambda k, q: seen.append(q.values(query)),
    )
    again, y = np.random.default_rng(5), r.copy()
    for k in range(4):
        if k in (0, 2):
            forests = [
                grow_frozen_forest(s[a == u], s2, config, again, y[a == u]).flat.forest for u in (0, 1)
            ]
        expected = np.stack([naive_forest_mean(forests[u], s[a == u], y[a == u], query) for u in (0, 1)], 1)
        assert_allclose(seen[k], expected, rtol=1e-10, atol=1e-12)
        nxt = np.stack([naive_forest_mean(forests[u], s[a == u], y[a == u], s2) for u in (0, 1)], 1)
        y = r + 0.8 * (~done) * nxt.max(axis=1)


def test_the_jitter_splits_a_region_of_equal_targets_as_noise_would():
    """Extra-trees stop at a node whose targets are all equal: on targets 0 except a corner, one
    leaf keeps hundreds of samples. With the jitter the leaves are as small as those of trees
    grown on pure noise (mean size within 10%; a leaf of a few samples also ends where no random
    threshold leaves min_samples_leaf on both sides)."""
    from stages.learners.fqi import grow_frozen_forest, jittered

    rng = np.random.default_rng(6)
    s = rng.uniform(0, 1, size=(2000, 2))
    y = (s[:, 0] > 0.9).astype(float)
    sizes = {}
    for jitter, targets in ((0.0, y), (1e-6, y), (None, None)):
        config = FQIConfig(n_estimators=3, structure="frozen", regrow_every=5, jitter=jitter or 0.0)
        forest = grow_frozen_forest(s, s, config, np.random.default_rng(7), targets)
        sizes[jitter] = forest.counts[forest.flat.is_leaf]
    assert sizes[0.0].max() > 500
    assert 0.9 < sizes[1e-6].mean() / sizes[None].mean() < 1.1
    noisy = jittered(y, 1e-6, np.random.default_rng(8))
    assert np.all((noisy - y >= 0) & (noisy - y < 1e-6))  # the range of y is 1
    assert np.all(jittered(np.zeros(5), 1e-3, np.random.default_rng(8)) < 1e-3)  # range 0: x 1
