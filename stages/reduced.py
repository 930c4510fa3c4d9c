"""The return-relevant reward without a feature basis (SPEC section 8; the kernel of the reduced
path, not yet wired into the command line).

With every feature kept, select's reward does not depend on the basis of range(Psi):
each feature's Hessian trace is linear in the feature, `tr_i = psi_i . u` with
`u = C^T (t - baseline weights) / N` (C maps points to discounted trajectory returns, t_tau is
tr(g g^T + H)_tau), and the trace weights give

    R = -P_Psi z / ||P_Psi z||,   z = u_theta / ||P_Psi u_theta|| + u_vartheta / ||P_Psi u_vartheta||

(a zero vector contributes nothing). P_Psi, the orthogonal projector onto range(Psi) =
range(L P) with `L = I - Pi + diag(beta) (Pi - PiOmega)` (sparse) and `P = I - Q Q^T` the projector
onto the Phase-1 null space (Q: orthonormal basis of the constraints' row space, n x r, r <= k + k'),
is applied by LSQR on the operator `x -> L P x`: O(nnz(L) + n r) an iteration, and neither Phi
(n x p) nor Psi is ever formed. Shapes: n points, N trajectories.

Two ways to apply P_Psi (measured on the tests' artifacts):
- `project_onto_features`, LSQR: cheap an iteration, and it resolves every singular direction it
  reaches. Where Psi_raw's spectrum is well separated from rounding noise (car on the hill) the
  reward equals the dense path's to 4e-15; on four rooms Psi_raw has singular values from 5e-9
  down to 1e-12, the dense path keeps only those above its range tolerance, and the two differ by
  7% to 17%.
- `project_truncated`, Golub-Kahan bidiagonalisation with full reorthogonalisation and phase 2's
  own cut: equal to the dense path to eps * kappa of the kept spectrum (four rooms 2.4e-8 with
  kappa = 1.2e8; car 3e-15), at O(n m^2) for m bidiagonalisation steps, so for moderate n only.
A scalable cut (a bounded number of steps, or a restarted bidiagonalisation) is not written yet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stages.phase1 import numerical_rank, scaled_constraints
from stages.select import TrajectoryHessians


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


def constraint_row_space(X1: sp.spmatrix, X2: sp.spmatrix, *, rank_tol: float) -> RowSpace:
    """Orthonormal basis of the row space of [X1/||X1||_2 ; X2/||X2||_2] by a thin SVD, with the
    rank rule of Phase 1's `compatible_q_features` (whose Phi is its orthogonal complement)."""
    n = X1.shape[1]
    M, sv1, sv2 = scaled_constraints(X1, X2)
    if M.shape[0]:
        _, sv, Vt = scipy.linalg.svd(M, full_matrices=False)
    else:
        sv, Vt = np.zeros(0), np.zeros((0, n))
    rank = numerical_rank(sv, rank_tol)
    q = Vt[:rank].T.copy()
    leftover = 1.0 - np.einsum("ij,ij->i", q, q)  # ||(I - Q Q^T) e_i||^2
    return RowSpace(
        q=q,
        singular_values=sv,
        singular_values_x1=sv1,
        singular_values_x2=sv2,
        rank=rank,
        nullity_x1=n - numerical_rank(sv1, rank_tol),
        nullity_x2=n - numerical_rank(sv2, rank_tol),
        pinned=int(np.sum(leftover < 1e-16)),
    )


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


def project_onto_features(L: sp.spmatrix, Q: np.ndarray, v: np.ndarray, *, tol: float = 1e-15) -> np.ndarray:
    """P_Psi v, the orthogonal projection of v onto range(L P), by LSQR on x -> L P x."""
    n = L.shape[0]

    def null_projector(x: np.ndarray) -> np.ndarray:
        return x - Q @ (Q.T @ x)

    op = spla.LinearOperator(
        (n, n),
        matvec=lambda x: L @ null_projector(np.ravel(x)),
        rmatvec=lambda y: null_projector(L.T @ np.ravel(y)),
        dtype=float,
    )
    x = spla.lsqr(op, v, atol=tol, btol=tol, iter_lim=20 * n)[0]
    return op.matvec(x)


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

    def apply(x: np.ndarray) -> np.ndarray:
        return L @ (x - Q @ (Q.T @ x))

    def apply_t(y: np.ndarray) -> np.ndarray:
        x = L.T @ y
        return x - Q @ (Q.T @ x)

    norm_v = np.linalg.norm(v)
    if norm_v == 0:
        return np.zeros(n)
    U, V, alphas, betas = [v / norm_v], [], [], []
    operator = spla.LinearOperator((n, n), matvec=apply, rmatvec=apply_t, dtype=float)
    if n > 2:  # sigma_max(A), the scale of phase 2's relative tolerance
        v0 = np.ones(n) / np.sqrt(n)  # a fixed start: the same arrays on every run
        scale = float(spla.svds(operator, k=1, v0=v0, return_singular_vectors=False)[0])
    else:
        scale = float(np.linalg.norm(np.column_stack([apply(e) for e in np.eye(n)]), 2))
    eps = 1e-13 * max(scale, 1e-300)
    for _ in range(n):
        w = apply_t(U[-1]) - (betas[-1] * V[-1] if V else 0.0)
        for x in V:  # full reorthogonalisation
            w -= (x @ w) * x
        alpha = np.linalg.norm(w)
        if alpha <= eps:
            break
        V.append(w / alpha)
        alphas.append(alpha)
        u = apply(V[-1]) - alpha * U[-1]
        for y in U:
            u -= (y @ u) * y
        beta = np.linalg.norm(u)
        if beta <= eps:
            betas.append(0.0)
            break
        U.append(u / beta)
        betas.append(beta)
    m = len(alphas)
    if m == 0:
        return np.zeros(n)
    B = np.zeros((len(U), m))  # A V = U B: alphas on the diagonal, betas below it
    B[np.arange(m), np.arange(m)] = alphas
    below = np.arange(min(m, len(U) - 1))
    B[below + 1, below] = np.asarray(betas)[below]
    Ub, sb, _ = np.linalg.svd(B, full_matrices=False)
    keep = sb > max(range_tol * scale, floor)
    # v = norm_v U e_1, so its coordinates on the kept left singular vectors are norm_v Ub[0, keep]
    return np.column_stack(U) @ (Ub[:, keep] @ (norm_v * Ub[0, keep]))


def all_kept_reward(
    L: sp.spmatrix,
    Q: np.ndarray,
    u_theta: np.ndarray,
    u_vartheta: np.ndarray,
    *,
    range_tol: float | None = None,
    floor: float = 0.0,
) -> np.ndarray:
    """The reward select gives when every feature is kept, R = -P_Psi z / ||P_Psi z||.

    With `range_tol` the projection applies phase 2's spectral cut exactly (`project_truncated`);
    without, LSQR resolves every direction it reaches (`project_onto_features`)."""

    def project(v: np.ndarray) -> np.ndarray:
        if range_tol is None:
            return project_onto_features(L, Q, v)
        return project_truncated(L, Q, v, range_tol=range_tol, floor=floor)

    z = np.zeros(L.shape[0])
    for u in (u_theta, u_vartheta):
        pu = project(u) if np.any(u) else np.zeros_like(u)
        norm = np.linalg.norm(pu)
        if norm > 0:
            z += u / norm
    pz = project(z)
    return -pz / np.linalg.norm(pz)
