"""Policy parametrisations: log-probability, gradient and Hessian, vectorised over samples.

Every member answers for a batch of samples `(w, s, a)` (option, state, choice), each `(n,)`:
- `log_prob(params, w, s, a) -> (n,)`;
- `grad_log_prob(params, w, s, a) -> SparseRows`: row i is grad_params log p(a_i | w_i, s_i);
- `hess_log_prob(params, w, s, a) -> HessianBlocks | RankOneHessians`: sample i's Hessian,
  supported on the same small index set as its gradient: for the linear Boltzmann class the
  Kronecker product `kron(phi phi^T, cov_i)` of its two factors, for the linear Gaussian and
  sigmoid classes the rank-one `coef_i v_i v_i^T` (`HessianBlocks` holds general dense blocks), so
  no `(n, k, k)` tensor and no `(n, m, m)` blocks exist: O(n (m A + A^2)) numbers.

Members (SPEC sections 3 and 7):
- `LinearBoltzmann`: intra-option policies `pi_w(a|s) = softmax_a(phi(s) . theta[w, :, a] / T)`,
  `theta` of shape `(K, f, A)` flattened; with one-hot state features it is the tabular Boltzmann
  policy `theta[w, s, a]` of option-critic (`tabular_boltzmann`), with one option and the options
  as choices it is the Boltzmann policy over options on `Q_Omega` (`boltzmann_over_q`).
- `LinearSigmoid`: terminations `beta_w(s) = sigmoid(phi(s) . vartheta[w])`, `vartheta` of shape
  `(K, f)`; the choice is the termination indicator b in {0, 1}; with one-hot features it is
  tabular (`tabular_sigmoid`).
- `LinearGaussian`: `pi_w(a|s) = N(phi(s) . theta[w], sigma^2)` with Gaussian RBF features
  (car on the hill), `theta` of shape `(K, f)`.
The `s` argument indexes rows of the member's feature table: a state number in tabular domains,
a sample number in continuous ones. State features are held as a padded sparse table (each
state's non-zero features), so one-hot features cost one entry per state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.special import expit, log_expit, log_softmax, softmax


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


@dataclass(frozen=True)
class LinearBoltzmann:
    """pi_w(a|s) = softmax_a(phi(s) . theta[w, :, a] / T); params `theta` (K * f * A,)."""

    features: np.ndarray  # (S, f)
    n_options: int
    n_actions: int
    temperature: float = 1.0
    _sparse: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_sparse", padded_sparse_features(np.asarray(self.features, float)))

    @property
    def n_features(self) -> int:
        return self.features.shape[1]

    @property
    def n_params(self) -> int:
        return self.n_options * self.n_features * self.n_actions

    def logits(self, params: np.ndarray, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(n, A) logits phi(s) . theta[w] / T."""
        theta = params.reshape(self.n_options, self.n_features, self.n_actions)
        fidx, fval = self._sparse[0][s], self._sparse[1][s]  # (n, m)
        rows = theta[w[:, None], fidx]  # (n, m, A)
        return np.einsum("nm,nma->na", fval, rows) / self.temperature

    def probs(self, params: np.ndarray, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        return softmax(self.logits(params, w, s), axis=1)

    def table(self, params: np.ndarray) -> np.ndarray:
        """(K, S, A) probabilities at every option and state."""
        w, s = every_option_and_state(self.n_options, self.features.shape[0])
        return self.probs(params, w, s).reshape(self.n_options, -1, self.n_actions)

    def log_prob(self, params: np.ndarray, w: np.ndarray, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        logp = log_softmax(self.logits(params, w, s), axis=1)
        return logp[np.arange(len(a)), a]

    def _support(self, w: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, m*A) parameter indices (w, feature, action) and (n, m) feature values."""
        fidx, fval = self._sparse[0][s], self._sparse[1][s]
        A = self.n_actions
        base = (w[:, None] * self.n_features + fidx) * A  # (n, m)
        idx = (base[:, :, None] + np.arange(A)[None, None, :]).reshape(len(w), base.shape[1] * A)
        return idx, fval

    def grad_log_prob(self, params: np.ndarray, w: np.ndarray, s: np.ndarray, a: np.ndarray) -> SparseRows:
        """d log pi(a|s) / d theta[w, j, b] = phi_j(s) (1[a = b] - pi(b|s)) / T."""
        pi = self.probs(params, w, s)
        onehot = np.eye(self.n_actions)[a]
        idx, fval = self._support(w, s)
        vals = fval[:, :, None] * (onehot - pi)[:, None, :] / self.temperature
        return SparseRows(idx, vals.reshape(len(w), -1), self.n_params)

    def hess_log_prob(
        self, params: np.ndarray, w: np.ndarray, s: np.ndarray, a: np.ndarray
    ) -> KroneckerHessians:
        """-phi phi^T (x) (diag(pi) - pi pi^T) / T^2, independent of the action taken: the two
        factors, never the (n, m A, m A) blocks."""
        pi = self.probs(params, w, s)
        idx, fval = self._support(w, s)
        cov = pi[:, :, None] * pi[:, None, :] - pi[:, :, None] * np.eye(self.n_actions)
        cov /= self.temperature**2
        feat = w[:, None] * self.n_features + self._sparse[0][s]
        return KroneckerHessians(idx, fval, cov, feat, self.n_options * self.n_features, self.n_params)


@dataclass(frozen=True)
class LinearSigmoid:
    """beta_w(s) = sigmoid(phi(s) . vartheta[w]); params `vartheta` (K * f,). The choice b = 1
    means "terminate"."""

    features: np.ndarray  # (S, f)
    n_options: int
    _sparse: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_sparse", padded_sparse_features(np.asarray(self.features, float)))

    @property
    def n_features(self) -> int:
        return self.features.shape[1]

    @property
    def n_params(self) -> int:
        return self.n_options * self.n_features

    @property
    def _dense(self) -> bool:
        """Dense features (RBF): `padded_sparse_features` returned every column, unpadded."""
        return self._sparse[0].strides[0] == 0

    def _indices(self, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(n, m) parameter indices of each sample's features."""
        if self._dense:  # every column of the option's block
            return block_support(w, self.n_features)
        return w[:, None] * self.n_features + self._sparse[0][s]

    def _support(self, w: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fval = self._sparse[1]
        return self._indices(w, s), rows_of(fval, s) if self._dense else fval[s]

    def _scaled_support(
        self, w: np.ndarray, s: np.ndarray, coef: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(idx, features * coef[:, None]) of `_support`, the values made as one (n, m) array."""
        return self._indices(w, s), scaled_rows_of(self._sparse[1], s, coef)

    def logit(self, params: np.ndarray, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        if self._dense:
            return table_dot(self._sparse[1], s, params, self.n_options, w)
        idx, fval = self._support(w, s)
        return np.einsum("nm,nm->n", fval, params[idx])

    def beta(self, params: np.ndarray, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        return expit(self.logit(params, w, s))

    def table(self, params: np.ndarray) -> np.ndarray:
        """(K, S) termination probabilities."""
        w, s = every_option_and_state(self.n_options, self.features.shape[0])
        return self.beta(params, w, s).reshape(self.n_options, -1)

    def log_prob(self, params: np.ndarray, w: np.ndarray, s: np.ndarray, b: np.ndarray) -> np.ndarray:
        x = self.logit(params, w, s)
        return np.where(b.astype(bool), log_expit(x), log_expit(-x))

    def grad_log_prob(self, params: np.ndarray, w: np.ndarray, s: np.ndarray, b: np.ndarray) -> SparseRows:
        """d log P(b) / d vartheta[w, j] = phi_j(s) (b - beta)."""
        beta = self.beta(params, w, s)
        return SparseRows(*self._scaled_support(w, s, b.astype(float) - beta), self.n_params)

    def grad_beta(self, params: np.ndarray, w: np.ndarray, s: np.ndarray) -> SparseRows:
        """d beta_w(s) / d vartheta[w, j] = phi_j(s) beta (1 - beta)."""
        beta = self.beta(params, w, s)
        return SparseRows(*self._scaled_support(w, s, beta * (1 - beta)), self.n_params)

    def hess_log_prob(
        self, params: np.ndarray, w: np.ndarray, s: np.ndarray, b: np.ndarray
    ) -> RankOneHessians:
        """-phi phi^T beta (1 - beta), the same for b = 0 and b = 1: rank one."""
        idx, fval = self._support(w, s)
        beta = self.beta(params, w, s)
        return RankOneHessians(idx, fval, -beta * (1 - beta), self.n_params)


@dataclass(frozen=True)
class LinearGaussian:
    """pi_w(a|s) = N(a; phi(s) . theta[w], sigma2) for a scalar action; params `theta` (K * f,).

    The Hessian of the log-density is `-phi phi^T / sigma2`, independent of the action (SPEC
    section 10: the CR-IRL reference multiplied it by (a - mean) / sigma2).
    """

    features: np.ndarray  # (S, f): feature rows, indexed by the `s` argument
    n_options: int
    sigma2: float = 0.01

    @property
    def n_features(self) -> int:
        return self.features.shape[1]

    @property
    def n_params(self) -> int:
        return self.n_options * self.n_features

    def _support(self, w: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return block_support(w, self.n_features), rows_of(self.features, s)

    def mean(self, params: np.ndarray, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        return table_dot(self.features, s, params, self.n_options, w)

    def log_prob(self, params: np.ndarray, w: np.ndarray, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        r = a - self.mean(params, w, s)
        return -0.5 * r**2 / self.sigma2 - 0.5 * np.log(2 * np.pi * self.sigma2)

    def grad_log_prob(self, params: np.ndarray, w: np.ndarray, s: np.ndarray, a: np.ndarray) -> SparseRows:
        """(a - mean) phi / sigma2."""
        r = a - self.mean(params, w, s)
        vals = scaled_rows_of(self.features, s, r / self.sigma2)
        return SparseRows(block_support(w, self.n_features), vals, self.n_params)

    def hess_log_prob(
        self, params: np.ndarray, w: np.ndarray, s: np.ndarray, a: np.ndarray
    ) -> RankOneHessians:
        """-phi phi^T / sigma2, rank one."""
        idx, phi = self._support(w, s)
        return RankOneHessians(idx, phi, np.full(len(w), -1.0 / self.sigma2), self.n_params)


def rbf_features(x: np.ndarray, centres: np.ndarray, width: float, *, bias: bool = True) -> np.ndarray:
    """exp(-||x - c||^2 / (2 width^2)) for coordinates already scaled per dimension (SPEC
    section 10), plus a constant column when `bias`: x (n, d), centres (m, d) -> (n, m [+1])."""
    m = len(centres)
    out = np.empty((len(x), m + 1 if bias else m))
    d2 = out[:, :m]  # squared distances summed one dimension at a time, in place
    np.subtract(x[:, :1], centres[None, :, 0], out=d2)
    np.square(d2, out=d2)
    for j in range(1, x.shape[1]):
        diff = x[:, j : j + 1] - centres[None, :, j]
        d2 += diff * diff
    d2 *= -1.0 / (2 * width**2)
    np.exp(d2, out=d2)
    if bias:
        out[:, m] = 1.0
    return out


def grid_rbf_features(
    x: np.ndarray, per_dim: int, width: float, *, low: float = -1.0, high: float = 1.0, bias: bool = True
) -> np.ndarray:
    """`rbf_features(x, uniform_grid(per_dim, d, low, high), width, bias=bias)` by separability:
    on a grid the Gaussian is the product of one factor per dimension, so the (n, per_dim^d)
    table is an outer product of d (n, per_dim) tables of exp(-(x_j - c)^2 / (2 width^2)): d n
    per_dim exponentials instead of n per_dim^d, and no (n, m) temporary (equal to the direct
    formula within a few ulps)."""
    n, dims = x.shape
    axis = np.linspace(low, high, per_dim)
    m = per_dim**dims
    out = np.empty((n, m + 1 if bias else m))
    factors = [np.exp(-np.square(x[:, j : j + 1] - axis) / (2 * width**2)) for j in range(dims)]
    table = factors[0]  # the columns of centre (i_1, ..., i_j), index i_1 per_dim^(j-1) + ... + i_j
    for j, factor in enumerate(factors[1:], start=2):
        last = j == dims  # the last product is written into the output itself
        target = out[:, :m].reshape(n, -1, per_dim) if last else np.empty((n, table.shape[1], per_dim))
        np.multiply(table[:, :, None], factor[:, None, :], out=target)
        table = target.reshape(n, -1)
    if dims == 1:
        out[:, :m] = table
    if bias:
        out[:, m] = 1.0
    return out


def uniform_grid(per_dim: int, dims: int = 2, low: float = -1.0, high: float = 1.0) -> np.ndarray:
    """(per_dim**dims, dims) centres on a uniform grid over [low, high]^dims."""
    axes = [np.linspace(low, high, per_dim)] * dims
    return np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)


def tabular_boltzmann(n_states: int, n_options: int, n_actions: int, temperature: float) -> LinearBoltzmann:
    """theta[w, s, a] with pi_w(a|s) = softmax(theta[w, s, :] / T) (option-critic's policy)."""
    return LinearBoltzmann(np.eye(n_states), n_options, n_actions, temperature)


def tabular_sigmoid(n_states: int, n_options: int) -> LinearSigmoid:
    """vartheta[w, s] with beta_w(s) = sigmoid(vartheta[w, s])."""
    return LinearSigmoid(np.eye(n_states), n_options)


def boltzmann_over_q(n_states: int, n_options: int, temperature: float) -> LinearBoltzmann:
    """pi_Omega(w|s) = softmax_w(Q_Omega[s, w] / T): params are the table Q_Omega (S, K)
    flattened; the option index of the samples is always 0 and the choice is the option."""
    return LinearBoltzmann(np.eye(n_states), 1, n_options, temperature)
