"""L2-regularised maximum-likelihood fits of the expert's parametrisation (`--fit-expert`, and the
expert of `ocrirl demos import`).

Each fit minimises the convex objective

    F(x) = -(1/W) sum_i c_i log p(choice_i | w_i, s_i; x) + (l2 / 2) ||x||^2              (1)

over the parameters x of a `LinearBoltzmann` (intra-option policies, the policy over options) or a
`LinearSigmoid` (terminations) of `stages.method.policies`; `c_i` are sample counts (or weights) and W
their sum. Samples with the same option and state are pooled into counts of each choice, so every
evaluation is one product of each option's feature rows with its parameters (BLAS, or a sparse
product for one-hot features) instead of per-sample gathers:

- Boltzmann, z_u = phi(s_u) . theta[w] / T (u's logits over the A choices, pooled pair u with
  choice counts N_u (A,) and total n_u):
      F = -(1/W) sum_u N_u . log softmax(z_u) + (l2/2) ||theta||^2,
      dF/dtheta[w] = -(1/(T W)) Phi_w^T (N - n pi) + l2 theta[w],                          (2)
      (Hess F) v   =  (1/(T^2 W)) Phi_w^T [n (pi * dz - pi (pi . dz))] + l2 v,  dz = Phi_w v[w]; (3)
- sigmoid, z_u = phi(s_u) . vartheta[w], N_u the count of b = 1:
      F = -(1/W) sum_u [N_u log sigmoid(z_u) + (n_u - N_u) log sigmoid(-z_u)] + (l2/2) ||vartheta||^2,
      dF/dvartheta[w] = -(1/W) Phi_w^T (N - n beta) + l2 vartheta[w],                          (4)
      (Hess F) v      =  (1/W) Phi_w^T [n beta (1 - beta) dz] + l2 v.                           (5)

The optimiser is truncated Newton (`newton_cg`: conjugate gradients on the exact Hessian-vector
products (3)/(5) for each step, Armijo backtracking on F) from x = 0 until ||grad F||_2 <= `GTOL`;
F is l2-strongly convex, so the result is within ||grad F||_2 / l2 of the unique optimum in the
2-norm (`METHOD` records this for the artifacts' info). For Boltzmann models the fit runs in the
reduced parameters of `PooledLikelihood` (A - 1 instead of A logit columns), where the optimum lies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.special import expit, log_expit, log_softmax, softmax

from stages.method.policies import LinearBoltzmann, LinearSigmoid

GTOL = 1e-10  # on ||grad F||_2 of objective (1)
MAX_ITER = 500  # Newton steps
METHOD = {
    "optimiser": "newton-cg (truncated Newton: conjugate gradients on exact Hessian-vector products, "
    "Armijo backtracking)",
    "gtol": GTOL,
    "max_iter": MAX_ITER,
}


def method_summary(method: dict) -> str:
    """One line for a summary table: the optimiser of `METHOD` and where it stops."""
    return f"{method['optimiser'].split(' (')[0]}, until ||grad||_2 <= {method['gtol']:g}"


@dataclass(frozen=True)
class FitResult:
    """A fit's parameters (k,), its Newton steps and ||grad F||_2 at the end (reduced parameters:
    the gradient's norm in theta is the same, B being orthonormal)."""

    params: np.ndarray
    iterations: int
    grad_norm: float

    @property
    def converged(self) -> bool:
        return self.grad_norm <= GTOL

    def info(self) -> dict:
        return {"iterations": self.iterations, "grad_norm": self.grad_norm, "converged": self.converged}


DENSE_SHARE = 0.25  # feature tables with a larger share of non-zeros are multiplied as dense arrays


def feature_table(features: np.ndarray) -> np.ndarray | sp.csr_matrix:
    """The (S, f) feature table as a dense float array, or CSR when at most `DENSE_SHARE` of its
    entries are non-zero (one-hot, tabular features: S nonzeros instead of S^2)."""
    table = np.asarray(features, float)
    if table.size and np.count_nonzero(table) <= DENSE_SHARE * table.size:
        return sp.csr_matrix(table)
    return table


@dataclass(frozen=True)
class OptionBlock:
    """The pooled samples of one option: feature rows `rows` (u, f) (dense or CSR; the table itself
    when the option's samples cover at least half of its rows, with zero counts elsewhere), choice
    counts `counts` (u, C) and totals `totals` (u,)."""

    option: int
    rows: np.ndarray | sp.csr_matrix
    counts: np.ndarray
    totals: np.ndarray


def pooled_blocks(
    table: np.ndarray | sp.csr_matrix,
    w: np.ndarray,
    s: np.ndarray,
    choice: np.ndarray,
    c: np.ndarray,
    *,
    n_options: int,
    n_choices: int,
) -> list[OptionBlock]:
    """One `OptionBlock` per option with samples: the weights c (n,) of samples (w, s, choice),
    each (n,), summed per (state, choice). Summation is np.bincount's, in sample order."""
    S = table.shape[0]
    blocks = []
    for k in range(n_options):
        mine = np.flatnonzero(w == k)
        if not len(mine):
            continue
        states, inverse = np.unique(s[mine], return_inverse=True)
        whole = 2 * len(states) >= S
        cell = (states[inverse] if whole else inverse) * n_choices + choice[mine]
        rows_n = S if whole else len(states)
        counts = np.bincount(cell, weights=c[mine], minlength=rows_n * n_choices).reshape(rows_n, n_choices)
        rows = table if whole else table[states]
        blocks.append(OptionBlock(k, rows, counts, counts.sum(axis=1)))
    return blocks


def contrast_basis(n_choices: int) -> np.ndarray:
    """(A, A - 1) orthonormal columns orthogonal to the ones vector (Helmert's contrasts): a basis
    of the logits' directions that change the softmax."""
    basis = np.zeros((n_choices, max(n_choices - 1, 0)))
    for j in range(1, n_choices):
        basis[:j, j - 1] = -1.0 / np.sqrt(j * (j + 1))
        basis[j, j - 1] = j / np.sqrt(j * (j + 1))
    return basis


class PooledLikelihood:
    """Objective (1) on pooled samples, its gradient (2)/(4) and Hessian-vector products (3)/(5),
    in the reduced parameters `eta`.

    Boltzmann: the gradient (2) of every theta[w, j, :] sums to zero over the actions, so from
    theta = 0 every iterate and the optimum of (1) lie in the subspace theta = eta B^T, B the
    (A, A - 1) `contrast_basis`; as B is orthonormal, ||theta|| = ||eta||, and the objective is
    minimised over eta (K, f, A - 1): products of the feature rows with A - 1 columns instead of A
    (one instead of two for two actions). Sigmoid: eta = vartheta (K, f, 1).
    `value_and_grad` keeps the last point's probabilities for `hessp` at that point."""

    def __init__(
        self, model: LinearBoltzmann | LinearSigmoid, blocks: list[OptionBlock], total: float, l2: float
    ):
        self.boltzmann = isinstance(model, LinearBoltzmann)
        if self.boltzmann:
            self.scale, self.basis = 1.0 / model.temperature, contrast_basis(model.n_actions)
        else:
            self.scale, self.basis = 1.0, np.ones((1, 1))
        self.shape = (model.n_options, model.n_features, self.basis.shape[1])
        self.blocks, self.total, self.l2 = blocks, total, l2
        self._at: np.ndarray | None = None
        self._probs: list[np.ndarray] = []

    @property
    def n_reduced(self) -> int:
        return int(np.prod(self.shape))

    def reduce(self, params: np.ndarray) -> np.ndarray:
        """(K * f * (A - 1),) eta = theta B, the projection of theta (K * f * A,) on the subspace."""
        return (params.reshape(*self.shape[:2], -1) @ self.basis).ravel()

    def expand(self, eta: np.ndarray) -> np.ndarray:
        """(K * f * A,) theta = eta B^T (sigmoid: eta itself)."""
        return (eta.reshape(self.shape) @ self.basis.T).ravel()

    def _logits(self, rows: np.ndarray | sp.csr_matrix, eta: np.ndarray) -> np.ndarray:
        """(u, A) Boltzmann logits (rows @ eta) B^T / T, or (u,) sigmoid logits rows @ eta."""
        z = np.asarray(rows @ eta)
        return (z @ self.basis.T) * self.scale if self.boltzmann else z[:, 0]

    def _back(self, rows: np.ndarray | sp.csr_matrix, resid: np.ndarray) -> np.ndarray:
        """(f, A - 1) rows^T resid B * scale / W for logit-space residuals resid (u, A) or (u,)."""
        r = resid @ self.basis if self.boltzmann else resid[:, None]
        return np.asarray(rows.T @ r) * (self.scale / self.total)

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """F (1) at eta = x and its gradient (2) or (4) in eta, shape (n_reduced,)."""
        eta = x.reshape(self.shape)
        grad = self.l2 * eta
        value, probs = 0.0, []
        for b in self.blocks:
            z = self._logits(b.rows, eta[b.option])
            if self.boltzmann:
                value -= float(np.sum(b.counts * log_softmax(z, axis=1)))
                p = softmax(z, axis=1)
                resid = b.counts - b.totals[:, None] * p
            else:
                value -= float(b.counts[:, 1] @ log_expit(z) + b.counts[:, 0] @ log_expit(-z))
                p = expit(z)
                resid = b.counts[:, 1] - b.totals * p
            grad[b.option] -= self._back(b.rows, resid)
            probs.append(p)
        self._at, self._probs = x.copy(), probs
        return value / self.total + 0.5 * self.l2 * float(x @ x), grad.ravel()

    def hessp(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(Hess F)(eta = x) v, (3) or (5) in eta, shape (n_reduced,)."""
        if self._at is None or not np.array_equal(self._at, x):
            self.value_and_grad(x)
        direction = v.reshape(self.shape)
        out = self.l2 * direction
        for b, p in zip(self.blocks, self._probs, strict=True):
            dz = self._logits(b.rows, direction[b.option])
            if self.boltzmann:
                curv = b.totals[:, None] * p * (dz - np.sum(p * dz, axis=1, keepdims=True))
            else:
                curv = b.totals * p * (1.0 - p) * dz
            out[b.option] += self._back(b.rows, curv)
        return out.ravel()


def fit_max_likelihood(
    model: LinearBoltzmann | LinearSigmoid,
    w: np.ndarray,
    s: np.ndarray,
    choice: np.ndarray,
    *,
    l2: float,
    counts: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> np.ndarray:
    """Parameters (k,) minimising objective (1): `maximise_likelihood(...).params`."""
    return maximise_likelihood(model, w, s, choice, l2=l2, counts=counts, x0=x0).params


def maximise_likelihood(
    model: LinearBoltzmann | LinearSigmoid,
    w: np.ndarray,
    s: np.ndarray,
    choice: np.ndarray,
    *,
    l2: float,
    counts: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> FitResult:
    """The minimiser (k,) of objective (1) for samples (option w, state row s, choice), each (n,),
    with weights `counts` (n,) (default 1), from `x0` (default 0; Boltzmann: its projection on the
    subspace of `PooledLikelihood`, where the optimum lies) by `METHOD`.

    The same inputs give the same parameters: pooling sums in sample order and the optimiser is
    deterministic. With l2 = 0 and separable data there is no optimum; the fit stops where the
    gradient falls below `GTOL` (large parameters) or after `MAX_ITER` steps."""
    if not isinstance(model, LinearBoltzmann | LinearSigmoid):
        raise TypeError(
            f"maximise_likelihood fits LinearBoltzmann or LinearSigmoid, not {type(model).__name__}"
        )
    c = np.ones(len(w)) if counts is None else np.asarray(counts, float)
    total = float(c.sum())
    if len(w) == 0 or total == 0:
        return FitResult(np.zeros(model.n_params) if x0 is None else x0, 0, 0.0)
    n_choices = model.n_actions if isinstance(model, LinearBoltzmann) else 2
    blocks = pooled_blocks(
        feature_table(model.features),
        np.asarray(w, np.int64),
        np.asarray(s, np.int64),
        np.asarray(choice, np.int64),
        c,
        n_options=model.n_options,
        n_choices=n_choices,
    )
    objective = PooledLikelihood(model, blocks, total, l2)
    if objective.n_reduced == 0:  # one choice: log p = 0 whatever the parameters
        return FitResult(np.zeros(model.n_params), 0, 0.0)
    start = np.zeros(objective.n_reduced) if x0 is None else objective.reduce(np.asarray(x0, float))
    x, iterations, grad_norm = newton_cg(objective, start, gtol=GTOL, max_iter=MAX_ITER)
    return FitResult(objective.expand(x), iterations, grad_norm)


def conjugate_gradients(hessp, rhs: np.ndarray, *, tol: float, max_iter: int) -> np.ndarray:
    """An approximate solution d (k,) of H d = rhs (k,) by conjugate gradients from d = 0 until
    ||H d - rhs||_2 <= tol, `hessp(v)` = H v; at a direction of non-positive curvature (H only
    semi-definite, l2 = 0) the iterate so far, or rhs itself if there is none."""
    d, r = np.zeros_like(rhs), rhs.copy()
    p, rr = r.copy(), float(r @ r)
    for _ in range(max_iter):
        if np.sqrt(rr) <= tol:
            break
        hp = hessp(p)
        curvature = float(p @ hp)
        if curvature <= 0:
            return d if d.any() else rhs.copy()
        alpha = rr / curvature
        d += alpha * p
        r -= alpha * hp
        rr_next = float(r @ r)
        p = r + (rr_next / rr) * p
        rr = rr_next
    return d


def newton_cg(
    objective: PooledLikelihood, x0: np.ndarray, *, gtol: float, max_iter: int
) -> tuple[np.ndarray, int, float]:
    """(x, Newton steps, ||grad F(x)||_2): truncated Newton on F from x0 until ||grad F||_2 <=
    gtol. Each step solves (Hess F) d = -grad F by `conjugate_gradients` to the relative residual
    min(0.5, ||grad F||^(1/2)) (superlinear convergence) and backtracks from x + d (halving) to
    Armijo's sufficient decrease F(x + t d) <= F(x) + 1e-4 t grad F . d. Near the optimum F's
    decrease falls below its rounding error: a step that leaves F unchanged to that rounding
    (1e-12 relative) is taken when it lowers ||grad F||."""
    x = x0.copy()
    value, grad = objective.value_and_grad(x)
    grad_norm = float(np.linalg.norm(grad))
    for it in range(max_iter):
        if grad_norm <= gtol:
            return x, it, grad_norm
        step = conjugate_gradients(
            lambda v, at=x: objective.hessp(at, v),
            -grad,
            tol=min(0.5, np.sqrt(grad_norm)) * grad_norm,
            max_iter=len(x),
        )
        slope, t = float(grad @ step), 1.0
        for _ in range(60):
            trial = x + t * step
            trial_value, trial_grad = objective.value_and_grad(trial)
            trial_norm = float(np.linalg.norm(trial_grad))
            if trial_value <= value + 1e-4 * t * slope or (
                trial_value <= value + 1e-12 * (1.0 + abs(value)) and trial_norm < grad_norm
            ):
                break
            t *= 0.5
        else:  # no decrease along the step: the rounding floor
            return x, it, grad_norm
        x, value, grad, grad_norm = trial, trial_value, trial_grad, trial_norm
    return x, max_iter, grad_norm
