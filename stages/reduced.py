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

Known limit (measured): the projection agrees with the dense path's to 1e-12 when the singular
values of Psi_raw are well separated from rounding noise (car on the hill, 497 points: 6e-15). On
four rooms Psi_raw has singular values from 5e-9 down to 1e-12: the dense path keeps what passes
its range tolerance, LSQR resolves every direction it reaches, and the two rewards differ by 7% to
25% (relative, by LSQR's condition limit). Matching them needs an explicit spectral cut in the
reduced path (e.g. a truncated SVD of L P on a Krylov basis), not yet written.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stages.phase1 import nonzero_rows_dense, numerical_rank, singular_values
from stages.select import TrajectoryHessians


def constraint_row_space(
    X1: sp.spmatrix, X2: sp.spmatrix, *, rank_tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Q (n, r): orthonormal basis of the row space of [X1/||X1||_2 ; X2/||X2||_2], and the singular
    values, by a thin SVD (the complement of Phase 1's Phi, with the same rank rule)."""
    n = X1.shape[1]
    blocks = []
    for X in (X1, X2):
        d = nonzero_rows_dense(X)
        sv = singular_values(d)
        if len(sv) and sv[0] > 0:
            blocks.append(d / sv[0])
    if not blocks:
        return np.zeros((n, 0)), np.zeros(0)
    _, sv, Vt = scipy.linalg.svd(np.vstack(blocks), full_matrices=False)
    return Vt[: numerical_rank(sv, rank_tol)].T.copy(), sv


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


def all_kept_reward(L: sp.spmatrix, Q: np.ndarray, u_theta: np.ndarray, u_vartheta: np.ndarray) -> np.ndarray:
    """The reward select gives when every feature is kept, R = -P_Psi z / ||P_Psi z||."""
    z = np.zeros(L.shape[0])
    for u in (u_theta, u_vartheta):
        pu = project_onto_features(L, Q, u) if np.any(u) else np.zeros_like(u)
        norm = np.linalg.norm(pu)
        if norm > 0:
            z += u / norm
    pz = project_onto_features(L, Q, z)
    return -pz / np.linalg.norm(pz)
