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
state's non-zero features), so one-hot features cost one entry per state. The shapes of the
derivatives, and the row helpers on those tables, are in `stages.method.derivatives`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import expit, log_expit, log_softmax, softmax

from stages.method.derivatives import (
    KroneckerHessians,
    RankOneHessians,
    SparseRows,
    block_support,
    every_option_and_state,
    padded_sparse_features,
    rows_of,
    scaled_rows_of,
    table_dot,
)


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
