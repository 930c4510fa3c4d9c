"""Every parametrisation's gradient and Hessian against finite differences of its log-probability,
and the sparse containers against dense naive loops."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from stages.method.derivatives import (
    HessianBlocks,
    KroneckerHessians,
    RankOneHessians,
    SparseRows,
    padded_sparse_features,
)
from stages.method.policies import (
    LinearBoltzmann,
    LinearGaussian,
    LinearSigmoid,
    boltzmann_over_q,
    rbf_features,
    tabular_boltzmann,
    tabular_sigmoid,
    uniform_grid,
)
from tests.exact import finite_difference_gradient, finite_difference_hessian

rng0 = np.random.default_rng(0)
S, K, A = 6, 3, 4
MEMBERS = {
    "linear-boltzmann": LinearBoltzmann(rng0.normal(size=(S, 3)), K, A, 0.7),
    "sparse-features-boltzmann": LinearBoltzmann(
        np.where(rng0.random((S, 5)) < 0.4, rng0.normal(size=(S, 5)), 0), K, A
    ),
    "tabular-boltzmann": tabular_boltzmann(S, K, A, 0.5),
    "boltzmann-over-q": boltzmann_over_q(S, K, 0.3),
    "linear-sigmoid": LinearSigmoid(rng0.normal(size=(S, 3)), K),
    "linear-gaussian": LinearGaussian(
        rbf_features(rng0.uniform(-1, 1, (S, 2)), uniform_grid(2), 0.7), K, 0.3
    ),
    "tabular-sigmoid": tabular_sigmoid(S, K),
}


def samples(model, rng, n=4):
    n_opt = model.n_options
    w = rng.integers(n_opt, size=n)
    s = rng.integers(S, size=n)
    if isinstance(model, LinearGaussian):
        return w, s, rng.normal(size=n) * 2
    c = rng.integers(2 if isinstance(model, LinearSigmoid) else model.n_actions, size=n)
    return w, s, c


@pytest.mark.parametrize("name", sorted(MEMBERS))
def test_gradient_and_hessian_match_finite_differences(name):
    model = MEMBERS[name]
    rng = np.random.default_rng(1)
    x = rng.normal(size=model.n_params)
    w, s, c = samples(model, rng)
    G = model.grad_log_prob(x, w, s, c).dense()
    H = model.hess_log_prob(x, w, s, c)
    for i in range(len(w)):
        f = lambda y, i=i: model.log_prob(y, w[i : i + 1], s[i : i + 1], c[i : i + 1])[0]  # noqa: E731
        assert_allclose(G[i], finite_difference_gradient(f, x), atol=1e-7)
        assert_allclose(H.dense(i), finite_difference_hessian(f, x), atol=1e-5)


@pytest.mark.parametrize("name", ["linear-sigmoid", "tabular-sigmoid"])
def test_grad_beta_matches_finite_differences(name):
    model = MEMBERS[name]
    rng = np.random.default_rng(2)
    x = rng.normal(size=model.n_params)
    w, s, _ = samples(model, rng)
    G = model.grad_beta(x, w, s).dense()
    for i in range(len(w)):
        f = lambda y, i=i: model.beta(y, w[i : i + 1], s[i : i + 1])[0]  # noqa: E731
        assert_allclose(G[i], finite_difference_gradient(f, x), atol=1e-8)


@pytest.mark.parametrize("name", ["linear-boltzmann", "tabular-boltzmann", "boltzmann-over-q"])
def test_probabilities_sum_to_one_and_match_log_prob(name):
    model = MEMBERS[name]
    x = np.random.default_rng(3).normal(size=model.n_params)
    table = model.table(x)
    assert_allclose(table.sum(axis=2), 1.0, rtol=1e-12)
    w, s, a = np.array([0, 0]), np.array([1, 4]), np.array([2, 1])
    assert_allclose(np.exp(model.log_prob(x, w, s, a)), table[w, s, a], rtol=1e-12)


def test_tabular_boltzmann_is_softmax_of_theta_over_temperature():
    model = tabular_boltzmann(S, K, A, 0.25)
    theta = np.random.default_rng(4).normal(size=(K, S, A))
    expected = np.exp(theta / 0.25)
    expected /= expected.sum(axis=2, keepdims=True)
    assert_allclose(model.table(theta.ravel()), expected, rtol=1e-12)


@pytest.mark.parametrize("density", [0.5, 1.0])  # 1.0: dense features take the no-sorting path
def test_padded_sparse_features_reconstruct_the_matrix(density):
    rng = np.random.default_rng(5)
    F = np.where(rng.random((8, 6)) < density, rng.normal(size=(8, 6)), 0.0)
    idx, val = padded_sparse_features(F)
    back = np.zeros_like(F)
    for s in range(8):
        for j in range(idx.shape[1]):
            back[s, idx[s, j]] += val[s, j]
    assert_allclose(back, F)


def test_hessian_blocks_against_naive_loops():
    rng = np.random.default_rng(6)
    n, m, k = 9, 3, 7
    idx = np.stack([rng.choice(k, size=m, replace=False) for _ in range(n)])
    blocks = rng.normal(size=(n, m, m))
    hb = HessianBlocks(idx, blocks, k)
    d, v = rng.normal(size=n), rng.normal(size=k)
    naive = np.zeros((k, k))
    for i in range(n):
        for p in range(m):
            for q in range(m):
                naive[idx[i, p], idx[i, q]] += d[i] * blocks[i, p, q]
    assert_allclose(hb.weighted_sum(d), naive, atol=1e-12)
    assert_allclose(hb.matvec(d, v), naive @ v, atol=1e-12)
    assert_allclose(hb.traces(), [np.trace(hb.dense(i)) for i in range(n)], atol=1e-12)


def test_rank_one_hessians_against_naive_loops():
    """coef_i v_i v_i^T with duplicate indices (which add, as in the padded feature tables)."""
    rng = np.random.default_rng(12)
    n, m, k = 9, 4, 7
    idx = rng.integers(k, size=(n, m))
    idx[0, 1] = idx[0, 0]  # a duplicate index
    vecs, coef = rng.normal(size=(n, m)), rng.normal(size=n)
    H1 = RankOneHessians(idx, vecs, coef, k)
    dense = []
    for i in range(n):
        v = np.zeros(k)
        for j in range(m):
            v[idx[i, j]] += vecs[i, j]
        dense.append(coef[i] * np.outer(v, v))
    dense = np.array(dense)
    d, v = rng.normal(size=n), rng.normal(size=k)
    assert_allclose(H1.weighted_sum(d), np.einsum("i,ijk->jk", d, dense), atol=1e-12)
    assert_allclose(H1.matvec(d, v), np.einsum("i,ijk->jk", d, dense) @ v, atol=1e-12)
    assert_allclose(H1.traces(), np.trace(dense, axis1=1, axis2=2), atol=1e-12)
    assert_allclose(H1.dense(3), dense[3], atol=1e-12)
    # quadratic forms take each sample's full vector gathered on its indices
    x_full = rng.normal(size=(n, k))
    gathered = np.take_along_axis(x_full, idx, axis=1)
    assert_allclose(
        H1.quadratic_forms(gathered), np.einsum("ij,ijk,ik->i", x_full, dense, x_full), atol=1e-10
    )
    blocks = H1.block_slice(slice(2, 5))
    for j, i in enumerate(range(2, 5)):
        assert_allclose(HessianBlocks(idx[i : i + 1], blocks[j : j + 1], k).dense(0), dense[i], atol=1e-12)


@pytest.mark.parametrize("name", ["linear-boltzmann", "sparse-features-boltzmann", "boltzmann-over-q"])
def test_boltzmann_kronecker_hessians_against_dense_blocks(name):
    """The Boltzmann class's two factors against the dense blocks -phi phi^T (x) (diag(pi) -
    pi pi^T) / T^2 formed per sample by loops, and every container operation against those."""
    model = MEMBERS[name]
    rng = np.random.default_rng(13)
    x = rng.normal(size=model.n_params)
    w, s, a = samples(model, rng, n=7)
    H = model.hess_log_prob(x, w, s, a)
    assert isinstance(H, KroneckerHessians)
    pi = model.probs(x, w, s)
    k, f, nA = model.n_params, model.n_features, model.n_actions
    dense = np.zeros((len(w), k, k))
    for i in range(len(w)):
        phi = model.features[s[i]]
        for j in range(f):
            for jj in range(f):
                for b in range(nA):
                    for c in range(nA):
                        cov = pi[i, b] * (b == c) - pi[i, b] * pi[i, c]
                        row, col = (w[i] * f + j) * nA + b, (w[i] * f + jj) * nA + c
                        dense[i, row, col] = -phi[j] * phi[jj] * cov / model.temperature**2
    for i in range(len(w)):
        assert_allclose(H.dense(i), dense[i], atol=1e-13)
    d, v = rng.normal(size=len(w)), rng.normal(size=k)
    assert_allclose(H.weighted_sum(d), np.einsum("i,ijk->jk", d, dense), atol=1e-12)
    assert_allclose(H.matvec(d, v), np.einsum("i,ijk->jk", d, dense) @ v, atol=1e-12)
    assert_allclose(H.traces(), np.trace(dense, axis1=1, axis2=2), atol=1e-12)
    x_full = rng.normal(size=(len(w), k))
    gathered = np.take_along_axis(x_full, H.idx, axis=1)
    assert_allclose(H.quadratic_forms(gathered), np.einsum("ij,ijk,ik->i", x_full, dense, x_full), atol=1e-10)
    blocks = H.block_slice(slice(2, 5))
    for j, i in enumerate(range(2, 5)):
        assert_allclose(HessianBlocks(H.idx[i : i + 1], blocks[j : j + 1], k).dense(0), dense[i], atol=1e-13)
    touched = np.zeros((len(w), k), dtype=bool)  # the rows a non-zero entry sits on
    for i in range(len(w)):
        touched[i, H.idx[i][H.touched()[i]]] = True
    np.testing.assert_array_equal(touched, np.any(dense != 0, axis=2))
    feat, vecs, width, c = H.gram_factors()  # <H_i, H_j>_F = (v_i . v_j)^2 (c_i . c_j)
    V = SparseRows(feat, vecs, width).dense()
    inner = (V @ V.T) ** 2 * (c @ c.T)
    assert_allclose(inner, np.einsum("ijk,ljk->il", dense, dense), rtol=1e-12, atol=1e-14)


def test_gaussian_hessian_does_not_depend_on_the_action():
    model = MEMBERS["linear-gaussian"]
    x = np.random.default_rng(7).normal(size=model.n_params)
    w, s = np.array([1, 1]), np.array([2, 2])
    H = model.hess_log_prob(x, w, s, np.array([-3.0, 5.0]))
    assert_allclose(H.dense(0), H.dense(1))
    phi = model.features[2]
    f = model.n_features
    assert_allclose(H.dense(0)[f : 2 * f, f : 2 * f], -np.outer(phi, phi) / model.sigma2)


def test_rbf_features_against_naive_loop():
    rng = np.random.default_rng(8)
    x, c = rng.uniform(-1, 1, (5, 2)), uniform_grid(3)
    phi = rbf_features(x, c, 0.4)
    for i in range(5):
        for j in range(len(c)):
            assert_allclose(phi[i, j], np.exp(-np.sum((x[i] - c[j]) ** 2) / (2 * 0.4**2)))
    assert_allclose(phi[:, -1], 1.0)


@pytest.mark.parametrize("dims, per_dim", [(1, 4), (2, 3), (3, 2)])
def test_grid_rbf_features_against_a_naive_loop(dims, per_dim):
    """The separable grid table equals exp of the summed squared distances to each centre of
    `uniform_grid`, in its centre order, with and without the constant column."""
    from stages.method.policies import grid_rbf_features

    rng = np.random.default_rng(dims)
    x, c = rng.uniform(-1.2, 1.2, (6, dims)), uniform_grid(per_dim, dims)
    phi = grid_rbf_features(x, per_dim, 0.45)
    naive = [[np.exp(-np.sum((x[i] - c[j]) ** 2) / (2 * 0.45**2)) for j in range(len(c))] for i in range(6)]
    assert phi.shape == (6, per_dim**dims + 1)
    assert_allclose(phi[:, :-1], naive, rtol=1e-13, atol=0)
    assert_allclose(phi[:, -1], 1.0)
    assert_allclose(grid_rbf_features(x, per_dim, 0.45, bias=False), naive, rtol=1e-13, atol=0)


def test_option_dot_against_a_loop():
    from stages.method.derivatives import option_dot

    rng = np.random.default_rng(7)
    rows, params, w = rng.normal(size=(20, 6)), rng.normal(size=3 * 6), rng.integers(0, 3, 20)
    naive = [rows[i] @ params[6 * w[i] : 6 * w[i] + 6] for i in range(20)]
    np.testing.assert_allclose(option_dot(rows, params, 3, w), naive, rtol=1e-13)


def test_table_dot_and_scaled_rows_against_loops():
    from stages.method.derivatives import scaled_rows_of, table_dot

    rng = np.random.default_rng(8)
    table, params = rng.normal(size=(10, 4)), rng.normal(size=2 * 4)
    for s in (np.arange(10), rng.integers(0, 10, 7), np.array([3, 3])):  # whole table, most, few rows
        w = rng.integers(0, 2, len(s))
        naive = [table[s[i]] @ params[4 * w[i] : 4 * w[i] + 4] for i in range(len(s))]
        np.testing.assert_allclose(table_dot(table, s, params, 2, w), naive, rtol=1e-13)
        coef = rng.normal(size=len(s))
        before = table.copy()
        scaled = scaled_rows_of(table, s, coef)
        np.testing.assert_array_equal(table, before)  # the table itself is never written
        np.testing.assert_allclose(scaled, [table[s[i]] * coef[i] for i in range(len(s))], rtol=1e-15)


def test_rows_of_and_block_support():
    from stages.method.derivatives import block_support, rows_of

    table = np.arange(12.0).reshape(4, 3)
    assert rows_of(table, np.arange(4)) is table  # the identity: no copy
    np.testing.assert_array_equal(rows_of(table, np.array([2, 0])), table[[2, 0]])
    idx = block_support(np.array([1, 0]), 3)
    assert idx.dtype == np.int32
    np.testing.assert_array_equal(idx, [[3, 4, 5], [0, 1, 2]])
