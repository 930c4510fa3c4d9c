"""The return-relevant reward without a feature basis (SPEC section 8): the kernel of the
reduced path (`phase1 --path reduced`).

With every feature kept, select's reward does not depend on the basis of range(Psi):
each feature's Hessian trace is linear in the feature, `tr_i = psi_i . u` with
`u = C^T (t - baseline weights) / N` (C maps points to discounted trajectory returns, t_tau is
tr(g g^T + H)_tau), and the trace weights give

    R = -P_Psi z / ||P_Psi z||,   z = u_theta / ||P_Psi u_theta|| + u_vartheta / ||P_Psi u_vartheta||

(a zero vector contributes nothing). P_Psi is the orthogonal projector onto range(Psi) =
range(L P) with `L = I - Pi + diag(beta) (Pi - PiOmega)` (sparse) and `P = I - Q Q^T` the projector
onto the Phase-1 null space (Q: orthonormal basis of the constraints' row space, n x r, r <= k + k').
Neither Phi (n x p) nor Psi is ever formed. Shapes: n points, N trajectories.

Three ways to apply P_Psi (`phase2 --projection`, measured on the tests' artifacts):
- `truncated_projection`: Golub-Kahan bidiagonalisation with full reorthogonalisation and phase 2's
  own cut, equal to the dense path to eps * kappa of the kept spectrum (four rooms 2.4e-8 with
  kappa = 1.2e8; car 3e-15), at O(n m^2) for m bidiagonalisation steps (m grows with n): for
  moderate n only.
- `complement_projection`: P_Psi v = v - W W^T v with W an orthonormal basis of range(L P)^perp
  (dimension about r) from one sparse LU of L bordered by its closed classes (`range_complement`),
  close to linear in n. It projects onto the exact range, which is phase 2's cut when no singular
  value of Psi_raw lies between rounding level and the cut: car on the hill 3e-12 (n = 300) and
  1.3e-9 (n = 2,174) from the dense path. On four rooms Psi_raw's spectrum decays without a gap
  from 1e-8 to 1e-16, the exact range is not defined in double precision and the complement is
  not the cut's (it stays orthogonal to every feature the cut keeps).
- `lsqr_projection`: LSQR on x -> L P x, the exact range too, O(nnz(L) + n r) an iteration: where
  the complement refuses (chains whose L is near-singular beyond its closed classes, as CartPole's
  truncated episodes: the solves stretch rounding by 1 / sigma_min(L) = 2e13) and A's spectrum has
  a gap above rounding; its convergence is checked (`lsqr_onto_features`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stages.common.errors import UserError
from stages.method.phase1 import constraint_spectra, numerical_rank, scaled_constraints
from stages.method.row_space import FactoredConstraints, row_space_by_blocks
from stages.method.select import NUMERICAL_ZERO, TrajectoryHessians


@dataclass(frozen=True)
class RowSpace:
    """Phase 1 on the reduced path: the complement of Phi, without Phi."""

    q: np.ndarray  # (n, r) orthonormal basis of the constraints' row space
    singular_values: np.ndarray
    singular_values_x1: np.ndarray
    singular_values_x2: np.ndarray
    rank: int
    nullity_x1: int
    nullity_x2: int
    pinned: int  # points every compatible Q-feature is zero at: ||(I - Q Q^T) e_i|| ~ 0


QR_ROW_SPACE_MIN = 3000  # points from which the row space comes from the block QR (row_space.py)
# ||(I - Q Q^T) e_i||^2 = 1 - ||q_i||^2 below which point i is pinned: the dense path's ||phi_i|| < 1e-8,
# widened to the rounding of 1 - ||q_i||^2 (a few 1e-16)
PINNED_LEFTOVER = 1e-14


def row_space_of(constraints: FactoredConstraints, *, rank_tol: float) -> RowSpace:
    """Orthonormal basis of the row space of [X1/||X1||_2 ; X2/||X2||_2], with the rank rule of
    Phase 1's `compatible_q_features` (whose Phi is its orthogonal complement): by the same thin
    SVD as the dense path up to QR_ROW_SPACE_MIN points, beyond by Householder QRs that use the
    option blocks of X1 (`row_space.row_space_by_blocks`: n (k_c + k') numbers instead of the
    dense path's three n x n arrays). Empties `constraints` as it goes."""
    n = constraints.a1.shape[0]
    if n >= QR_ROW_SPACE_MIN:
        q, sv, sv1, sv2 = row_space_by_blocks(constraints, rank_of=lambda sv: numerical_rank(sv, rank_tol))
    else:
        M, sv1, sv2 = scaled_constraints(*constraints.materialised())
        constraints.a1 = constraints.x2_factors = None
        if M.shape[0]:
            _, sv, Vt = scipy.linalg.svd(M, full_matrices=False, overwrite_a=True)
        else:
            sv, Vt = np.zeros(0), np.zeros((0, n))
        del M
        q = Vt[: numerical_rank(sv, rank_tol)].T.copy()
    leftover = 1.0 - np.einsum("ij,ij->i", q, q)  # ||(I - Q Q^T) e_i||^2
    spectra = constraint_spectra(n, sv, sv1, sv2, rank_tol=rank_tol)
    return RowSpace(q=q, pinned=int(np.sum(leftover < PINNED_LEFTOVER)), **spectra)


def shaping_operator(pi: sp.spmatrix, pi_omega: sp.spmatrix, beta: np.ndarray, shaping: str) -> sp.csr_matrix:
    """L (n, n) with Psi_raw = L Phi (phase 2): I - Pi + diag(beta) (Pi - PiOmega), or I - Pi."""
    n = pi.shape[0]
    L = sp.eye(n) - pi
    if shaping == "paper":
        L = L + sp.diags(beta) @ (pi - pi_omega)
    return sp.csr_matrix(L)


def trace_vector(th: TrajectoryHessians, C: sp.spmatrix, *, baseline_kind: str) -> np.ndarray:
    """u (n,) with tr(H_psi) = psi . u for every feature psi (select's estimator and baseline)."""
    N = th.n_traj
    t = th.traces()
    if baseline_kind == "none":
        a = t
    elif baseline_kind == "mean":
        a = t - t.mean()
    elif baseline_kind == "weighted":
        f = th.frobenius_sq()
        a = t - t.sum() * f / f.sum() if f.sum() > 0 else t
    else:
        raise ValueError(f"unknown baseline '{baseline_kind}'")
    return np.asarray(C.T @ (a / N)).ravel()


def features_operator(L: sp.spmatrix, Q: np.ndarray) -> spla.LinearOperator:
    """A = L P (n, n) with P = I - Q Q^T (Q (n, r) orthonormal), whose range is the reward
    features' span: x -> L (x - Q Q^T x) and its transpose y -> P L^T y, neither P nor Psi formed."""
    n = L.shape[0]

    def null_projector(x: np.ndarray) -> np.ndarray:
        return x - Q @ (Q.T @ x)

    return spla.LinearOperator(
        (n, n),
        matvec=lambda x: L @ null_projector(np.ravel(x)),
        rmatvec=lambda y: null_projector(L.T @ np.ravel(y)),
        dtype=float,
    )


LSQR_TOL = 1e-14  # LSQR's atol and btol (`project_onto_features`)
LSQR_MAX_ITERATIONS = 20_000
LSQR_ERROR_MAX = 1e-8  # largest accepted bound tol x cond(L P on its range) of the projection's error


@dataclass(frozen=True)
class LsqrProjection:
    """P_Psi v by LSQR and what its convergence says about it."""

    value: np.ndarray  # (n,)
    iterations: int
    cond: float  # LSQR's estimate of the condition of L P on its range
    converged: bool  # LSQR stopped on its tolerance, and tol x cond <= LSQR_ERROR_MAX


def lsqr_onto_features(
    L: sp.spmatrix, Q: np.ndarray, v: np.ndarray, *, tol: float = LSQR_TOL, max_iterations: int | None = None
) -> LsqrProjection:
    """P_Psi v = A x* with x* = argmin ||A x - v||, A = L P, by LSQR (Paige & Saunders 1982) on
    x -> L (x - Q Q^T x): O(nnz(L) + n r) per iteration, no n x n matrix. It stops when
    ||A^T r|| <= tol ||A|| ||r|| (r = v - A x); then the error of A x is at most about
    tol cond(A) ||v||, cond over A's non-zero singular values, which LSQR estimates. Where A's
    spectrum has no gap above rounding (four rooms) that bound is large: not converged. On the
    6,000 CartPole points of docs/performance.md: 347 iterations to an error of 1.8e-13 against a
    dense SVD's null space at tol 1e-14."""
    n = L.shape[0]
    op = features_operator(L, Q)
    limit = max_iterations if max_iterations is not None else min(20 * n, LSQR_MAX_ITERATIONS)
    result = spla.lsqr(op, v, atol=tol, btol=tol, conlim=0.0, iter_lim=limit)  # conlim 0: no condition stop
    x, istop, itn, acond = result[0], result[1], result[2], result[6]
    converged = istop in (0, 1, 2) and tol * acond <= LSQR_ERROR_MAX
    return LsqrProjection(value=op.matvec(x), iterations=int(itn), cond=float(acond), converged=converged)


def project_onto_features(
    L: sp.spmatrix, Q: np.ndarray, v: np.ndarray, *, tol: float = LSQR_TOL
) -> np.ndarray:
    """P_Psi v, the orthogonal projection of v onto range(L P), by LSQR (`lsqr_onto_features`);
    a UserError when LSQR does not converge."""
    out = lsqr_onto_features(L, Q, v, tol=tol)
    if not out.converged:
        raise UserError(
            f"LSQR did not resolve the projection onto the reward features ({out.iterations} "
            f"iterations, condition estimate {out.cond:.2g}): use phase2 --projection truncated"
        )
    return out.value


def project_truncated(
    L: sp.spmatrix, Q: np.ndarray, v: np.ndarray, *, range_tol: float, floor: float
) -> np.ndarray:
    """P_tau v: the projection of v onto the left singular directions of A = L P whose singular
    values exceed tau = max(range_tol * sigma_max(A), floor), the cut phase 2 applies to Psi_raw
    (whose singular values are A's, P = Phi Phi^T).

    Golub-Kahan bidiagonalisation started at v, with full reorthogonalisation, until the Krylov
    space is invariant: it then holds exactly the components of v along each distinct singular
    subspace, and the small bidiagonal's SVD gives them with their singular values. O(n m^2) for
    m steps (m <= the number of distinct singular values v touches): exact at moderate n.
    """
    n = L.shape[0]
    operator = features_operator(L, Q)
    apply, apply_t = operator.matvec, operator.rmatvec
    norm_v = np.linalg.norm(v)
    if norm_v == 0:
        return np.zeros(n)
    U, alphas, betas = [v / norm_v], [], []
    if n > 2:  # sigma_max(A), the scale of phase 2's relative tolerance
        v0 = np.ones(n) / np.sqrt(n)  # a fixed start: the same arrays on every run
        scale = float(spla.svds(operator, k=1, v0=v0, return_singular_vectors=False)[0])
    else:
        scale = float(np.linalg.norm(np.column_stack([apply(e) for e in np.eye(n)]), 2))
    eps = 1e-13 * max(scale, 1e-300)
    # the Lanczos vectors as rows; full reorthogonalisation by two passes of classical
    # Gram-Schmidt against all of them at once (CGS2: two matrix-vector products each, instead
    # of a Python loop over the vectors, which took minutes at n = 6,000)
    Ub, Vb = np.empty((n + 1, n)), np.empty((n, n))
    Ub[0], nu, nv = U[0], 1, 0
    for _ in range(n):
        w = apply_t(Ub[nu - 1]) - (betas[-1] * Vb[nv - 1] if nv else 0.0)
        for _ in range(2 if nv else 0):
            w -= Vb[:nv].T @ (Vb[:nv] @ w)
        alpha = np.linalg.norm(w)
        if alpha <= eps:
            break
        Vb[nv], nv = w / alpha, nv + 1
        alphas.append(alpha)
        u = apply(Vb[nv - 1]) - alpha * Ub[nu - 1]
        for _ in range(2):
            u -= Ub[:nu].T @ (Ub[:nu] @ u)
        beta = np.linalg.norm(u)
        if beta <= eps:
            betas.append(0.0)
            break
        Ub[nu], nu = u / beta, nu + 1
        betas.append(beta)
    U = Ub[:nu]
    m = len(alphas)
    if m == 0:
        return np.zeros(n)
    B = np.zeros((len(U), m))  # A V = U B: alphas on the diagonal, betas below it
    B[np.arange(m), np.arange(m)] = alphas
    below = np.arange(min(m, len(U) - 1))
    B[below + 1, below] = np.asarray(betas)[below]
    Usvd, sb, _ = np.linalg.svd(B, full_matrices=False)
    keep = sb > max(range_tol * scale, floor)
    # v = norm_v U e_1, so its coordinates on the kept left singular vectors are norm_v Usvd[0, keep]
    return U.T @ (Usvd[:, keep] @ (norm_v * Usvd[0, keep]))


def complement_projection(W: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """v -> P_Psi v = v - W W^T v for W from `range_complement`."""
    return lambda v: v - W @ (W.T @ v)


def lsqr_projection(L: sp.spmatrix, Q: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """v -> P_Psi v by LSQR (`project_onto_features`): the exact range, O(nnz(L) + n r) an iteration."""
    return lambda v: project_onto_features(L, Q, v)


def truncated_projection(
    L: sp.spmatrix, Q: np.ndarray, *, range_tol: float, floor: float
) -> Callable[[np.ndarray], np.ndarray]:
    return lambda v: project_truncated(L, Q, v, range_tol=range_tol, floor=floor)


def all_kept_reward(
    project: Callable[[np.ndarray], np.ndarray], u_theta: np.ndarray, u_vartheta: np.ndarray
) -> np.ndarray:
    """The reward select gives when every feature is kept, R = -P_Psi z / ||P_Psi z||, for a
    projection onto the features' span: `truncated_projection` (phase 2's cut, exact),
    `complement_projection` (the exact range, scalable) or `lsqr_projection`. A trace vector
    whose projection is below NUMERICAL_ZERO of its norm (the termination traces where every
    feature's Pi psi vanishes: stages.method.select_stage.expected_over_actions) counts as zero,
    as the dense path's zero trace vector does."""
    z = np.zeros(len(u_theta))
    for u in (u_theta, u_vartheta):
        pu = project(u) if np.any(u) else np.zeros_like(u)
        norm = np.linalg.norm(pu)
        if norm > NUMERICAL_ZERO * np.linalg.norm(u):  # below: no feature carries this trace
            z += u / norm
    pz = project(z)
    return -pz / np.linalg.norm(pz)
