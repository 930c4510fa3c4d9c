"""The sparse shapes of a policy's derivatives, one sample a row (`stages.method.policies`): gradients
as `SparseRows`, Hessians as dense blocks (`HessianBlocks`), rank-one terms (`RankOneHessians`)
or Kronecker products (`KroneckerHessians`) on each sample's small index set, and the row
helpers on the padded sparse feature tables they are read from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


def increasing_rows(idx: np.ndarray) -> bool:
    """Whether every row of an (n, m) index table is strictly increasing (sorted, no duplicates),
    with a boolean temporary only."""
    return bool(np.all(idx[:, 1:] > idx[:, :-1]))


def index_dtype(n_cols: int) -> type:
    """int32 for column indices below 2^31 (half the memory of int64), else int64."""
    return np.int32 if n_cols < 2**31 else np.int64


def rows_of(table: np.ndarray, s: np.ndarray) -> np.ndarray:
    """table[s], without a copy when s is 0, 1, ..., len(table) - 1 (continuous domains: a
    point per sample, so the feature rows are the table itself). The result is read only."""
    n = len(table)
    if len(s) == n and n and s[0] == 0 and s[-1] == n - 1 and np.all(np.diff(s) == 1):
        return table
    return table[s]


def block_support(w: np.ndarray, n_features: int) -> np.ndarray:
    """(n, f) parameter indices w_i * f + j of every feature j of sample i's option (dense
    features: every column), int32 while the parameters fit."""
    index = index_dtype((int(w.max(initial=0)) + 1) * n_features)
    return w.astype(index)[:, None] * index(n_features) + np.arange(n_features, dtype=index)


def option_dot(rows: np.ndarray, params: np.ndarray, n_options: int, w: np.ndarray) -> np.ndarray:
    """(n,) rows[i] . params[w_i] for dense feature rows (n, f) and params (K * f,): one product
    with every option's parameters (n K f flops, no (n, f) gather of parameters)."""
    scores = rows @ params.reshape(n_options, -1).T
    return scores[np.arange(len(w)), w]


def table_dot(
    table: np.ndarray, s: np.ndarray, params: np.ndarray, n_options: int, w: np.ndarray
) -> np.ndarray:
    """(n,) table[s_i] . params[w_i] for a dense feature table (S, f): every table row against
    every option's parameters and the (s_i, w_i) entries picked (S K f flops, no (n, f) gather of
    feature rows) when the samples cover at least half as many rows as the table has, else
    `option_dot` on the gathered rows."""
    if 2 * len(s) < len(table):
        return option_dot(table[s], params, n_options, w)
    scores = table @ params.reshape(n_options, -1).T
    return scores[s, w]


def scaled_rows_of(table: np.ndarray, s: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """(n, f) table[s] * coef[:, None] as one new array: gathered rows are scaled in place, and
    the table itself (s the identity, `rows_of`) is never written."""
    rows = rows_of(table, s)
    if rows is table:
        return table * coef[:, None]
    rows *= coef[:, None]
    return rows


@dataclass(frozen=True)
class SparseRows:
    """Row i has values `vals[i]` at columns `idx[i]` (duplicates add). Shapes (n, m)."""

    idx: np.ndarray
    vals: np.ndarray
    n_cols: int

    def to_csr(self) -> sp.csr_matrix:
        n, m = self.idx.shape
        if m and increasing_rows(self.idx):  # sorted, no duplicates: CSR as it is
            index = index_dtype(self.n_cols)
            return sp.csr_matrix(
                (
                    self.vals.ravel(),
                    self.idx.ravel().astype(index, copy=False),
                    np.arange(0, n * m + 1, m, dtype=index),
                ),
                shape=(n, self.n_cols),
            )
        rows = np.repeat(np.arange(n), m)
        return sp.csr_matrix((self.vals.ravel(), (rows, self.idx.ravel())), shape=(n, self.n_cols))

    def dense(self) -> np.ndarray:
        return self.to_csr().toarray()

    def scaled(self, factor: np.ndarray) -> SparseRows:
        return SparseRows(self.idx, self.vals * factor[:, None], self.n_cols)


@dataclass(frozen=True)
class HessianBlocks:
    """Sample i's Hessian is `blocks[i]` (m, m) at rows and columns `idx[i]` (m,) of a k x k
    matrix. Shapes: idx (n, m), blocks (n, m, m)."""

    idx: np.ndarray
    blocks: np.ndarray
    n_params: int

    def block_slice(self, sl: slice) -> np.ndarray:
        """(len, m, m) the dense blocks of the samples in `sl`."""
        return self.blocks[sl]

    def touched(self) -> np.ndarray:
        """(n, m) bool: the entries of idx a non-zero Hessian entry sits on."""
        return np.any(self.blocks != 0, axis=2)

    def remapped(self, remap: np.ndarray, n_params: int) -> HessianBlocks:
        return HessianBlocks(remap[self.idx], self.blocks, n_params)

    def weighted_sum(self, d: np.ndarray) -> np.ndarray:
        """sum_i d[i] * H_i as a dense (k, k) matrix; d (n,)."""
        k = self.n_params
        flat = (self.idx[:, :, None] * k + self.idx[:, None, :]).ravel()
        out = np.bincount(flat, weights=(d[:, None, None] * self.blocks).ravel(), minlength=k * k)
        return out.reshape(k, k)

    def traces(self) -> np.ndarray:
        """(n,) trace of each sample's Hessian (repeated indices inside a block are not used)."""
        return np.einsum("ijj->i", self.blocks)

    def quadratic_forms(self, x: np.ndarray) -> np.ndarray:
        """(n,) x_i^T H_i x_i for local vectors x (n, m) on each sample's idx."""
        return np.einsum("im,imn,in->i", x, self.blocks, x)

    def matvec(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(sum_i d[i] H_i) v for v (k,) -> (k,)."""
        local = np.einsum("imn,in->im", self.blocks, v[self.idx]) * d[:, None]
        return np.bincount(self.idx.ravel(), weights=local.ravel(), minlength=self.n_params)

    def dense(self, i: int) -> np.ndarray:
        return self.weighted_sum(np.eye(len(self.idx))[i])


@dataclass(frozen=True)
class RankOneHessians:
    """Sample i's Hessian is `coef[i] * v_i v_i^T`, with v_i holding `vecs[i]` (m,) at `idx[i]`
    of a k-vector (duplicates add): the Hessians of the linear Gaussian and sigmoid classes,
    stored in O(n m) instead of the O(n m^2) of dense blocks. Shapes: idx, vecs (n, m); coef (n,)."""

    idx: np.ndarray
    vecs: np.ndarray
    coef: np.ndarray
    n_params: int

    def block_slice(self, sl: slice) -> np.ndarray:
        v = self.vecs[sl]
        return self.coef[sl, None, None] * v[:, :, None] * v[:, None, :]

    def touched(self) -> np.ndarray:
        return (self.vecs != 0) & (self.coef != 0)[:, None]

    def remapped(self, remap: np.ndarray, n_params: int) -> RankOneHessians:
        return RankOneHessians(remap[self.idx], self.vecs, self.coef, n_params)

    def weighted_sum(self, d: np.ndarray) -> np.ndarray:
        """sum_i d[i] H_i = V^T diag(d coef) V as a dense (k, k) matrix; d (n,)."""
        V = SparseRows(self.idx, self.vecs, self.n_params).to_csr()
        return np.asarray((V.T @ sp.diags(d * self.coef) @ V).todense())

    def traces(self) -> np.ndarray:
        """(n,) coef_i ||v_i||^2 (with duplicate indices summed first, as in v_i itself)."""
        return self.coef * self.squared_norms()

    def squared_norms(self) -> np.ndarray:
        """(n,) ||v_i||^2 of the k-vectors v_i."""
        if self.idx.shape[1] and increasing_rows(self.idx):  # no duplicate index: the local norms
            return np.einsum("im,im->i", self.vecs, self.vecs)
        V = SparseRows(self.idx, self.vecs, self.n_params).to_csr()
        return np.asarray(V.multiply(V).sum(axis=1)).ravel()

    def quadratic_forms(self, x: np.ndarray) -> np.ndarray:
        """(n,) x_i^T H_i x_i = coef_i (vecs_i . x_i)^2 for local vectors x (n, m) on idx."""
        return self.coef * np.einsum("im,im->i", self.vecs, x) ** 2

    def matvec(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(sum_i d[i] H_i) v for v (k,) -> (k,): O(n m)."""
        proj = np.einsum("im,im->i", self.vecs, v[self.idx]) * d * self.coef
        return np.bincount(
            self.idx.ravel(), weights=(self.vecs * proj[:, None]).ravel(), minlength=self.n_params
        )

    def gram_factors(self) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
        """(idx, vecs, k, coef (n, 1)): <H_i, H_j>_F = (v_i . v_j)^2 coef_i coef_j."""
        return self.idx, self.vecs, self.n_params, self.coef[:, None]

    def dense(self, i: int) -> np.ndarray:
        return self.weighted_sum(np.eye(len(self.idx))[i])


@dataclass(frozen=True)
class KroneckerHessians:
    """Sample i's Hessian is `kron(v_i v_i^T, cov[i])` (m A, m A) at rows and columns `idx[i]`
    (m A,) of a k x k matrix, entry (j A + b, j' A + c) = v_ij v_ij' cov[i, b, c]: the Hessian
    -(diag(pi) - pi pi^T) (x) phi phi^T / T^2 of the linear Boltzmann class (SPEC section 5,
    H_tau = sum_t hess log pi), stored in O(n (m A + A^2)) numbers instead of the O(n m^2 A^2) of
    dense blocks. `feat` (n, m) places v_i on a feature grid of `n_feat` columns that `remapped`
    leaves alone (the Frobenius norms' Gram matrices use it). Shapes: idx (n, m A); vecs, feat
    (n, m); cov (n, A, A)."""

    idx: np.ndarray
    vecs: np.ndarray
    cov: np.ndarray
    feat: np.ndarray
    n_feat: int
    n_params: int

    @property
    def n_actions(self) -> int:
        return self.cov.shape[1]

    def block_slice(self, sl: slice) -> np.ndarray:
        """(len, m A, m A) the dense blocks of the samples in `sl`."""
        v, c = self.vecs[sl], self.cov[sl]
        n, m, A = len(v), v.shape[1], self.n_actions
        return np.einsum("ni,nj,nbc->nibjc", v, v, c).reshape(n, m * A, m * A)

    def touched(self) -> np.ndarray:
        """(n, m A) bool: the entries of idx a non-zero Hessian entry sits on."""
        rows = (self.vecs != 0)[:, :, None] & np.any(self.cov != 0, axis=2)[:, None, :]
        return rows.reshape(len(self.vecs), -1) & np.any(self.vecs != 0, axis=1)[:, None]

    def remapped(self, remap: np.ndarray, n_params: int) -> KroneckerHessians:
        return KroneckerHessians(remap[self.idx], self.vecs, self.cov, self.feat, self.n_feat, n_params)

    def _local(self, x: np.ndarray) -> np.ndarray:
        """(n, A) y_i = sum_j v_ij x_i[j, :] for local vectors x (n, m A) on idx."""
        return np.einsum("nm,nma->na", self.vecs, x.reshape(len(self.vecs), -1, self.n_actions))

    def weighted_sum(self, d: np.ndarray) -> np.ndarray:
        """sum_i d[i] * H_i = sum_{b,c} V_b^T diag(d cov[:, b, c]) V_c as a dense (k, k) matrix,
        V_b (n, k) holding v_i at the columns idx[i, b::A] of action b; d (n,)."""
        A, k = self.n_actions, self.n_params
        V = [SparseRows(self.idx[:, b::A], self.vecs, k).to_csr() for b in range(A)]
        out = np.zeros((k, k))
        for b in range(A):
            for c in range(A):
                out += (V[b].T @ sp.diags(d * self.cov[:, b, c]) @ V[c]).toarray()
        return out

    def traces(self) -> np.ndarray:
        """(n,) ||v_i||^2 tr(cov_i) (repeated indices inside a block are not used)."""
        return np.einsum("nm,nm->n", self.vecs, self.vecs) * np.einsum("nbb->n", self.cov)

    def quadratic_forms(self, x: np.ndarray) -> np.ndarray:
        """(n,) x_i^T H_i x_i = y_i^T cov_i y_i, y_i = `_local(x)`, for local vectors x (n, m A)."""
        y = self._local(x)
        return np.einsum("na,nab,nb->n", y, self.cov, y)

    def matvec(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(sum_i d[i] H_i) v for v (k,) -> (k,): O(n m A)."""
        z = np.einsum("nab,nb->na", self.cov, self._local(v[self.idx])) * d[:, None]
        local = self.vecs[:, :, None] * z[:, None, :]
        return np.bincount(self.idx.ravel(), weights=local.ravel(), minlength=self.n_params)

    def gram_factors(self) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
        """(feat, vecs, n_feat, c (n, A^2)): <H_i, H_j>_F = (v_i . v_j)^2 (c_i . c_j) with v_i
        on the feature grid (`TrajectoryHessians.hessian_frobenius_sq`)."""
        return self.feat, self.vecs, self.n_feat, self.cov.reshape(len(self.cov), -1)

    def dense(self, i: int) -> np.ndarray:
        return self.weighted_sum(np.eye(len(self.idx))[i])


def every_option_and_state(n_options: int, n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """(K * S,) option and state indices of every pair, option major."""
    return np.repeat(np.arange(n_options), n_states), np.tile(np.arange(n_states), n_options)


def padded_sparse_features(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, f) features -> (S, m) column indices and values of each state's non-zero entries,
    padded with (0, 0.0) to the largest count m (at least 1)."""
    nz = features != 0
    S = features.shape[0]
    if features.shape[1] and nz.all():  # dense features (RBF): every column, no sorting
        return np.broadcast_to(np.arange(features.shape[1]), features.shape), features
    m = max(int(nz.sum(axis=1).max(initial=0)), 1)
    idx = np.zeros((S, m), dtype=np.int64)
    val = np.zeros((S, m))
    order = np.argsort(~nz, axis=1, kind="stable")[:, :m]
    take = np.take_along_axis(nz, order, axis=1)
    idx[:] = np.where(take, order, 0)
    val[:] = np.where(take, np.take_along_axis(features, order, axis=1), 0.0)
    return idx, val
