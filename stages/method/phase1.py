"""Phase 1: Q-features compatible with the expert (paper section 3, Algorithm 1 steps 1-7).

Shapes: n points, k intra-option parameters (theta), k' termination parameters (vartheta),
r arrival rows.
- `G` (n, k): row i is grad_theta log pi_{w_i}(a_i | s_i); `mu` (n,).
- `X1 = G^T diag(mu)` (k, n): the intra-option policy gradient condition (eq. "policy gradient").
- `dbeta` (r, k'): row r is grad_vartheta beta_{w_r}(s'_r); `mu1` (r,); `B` (r, n): row r is
  `Qhat(s'_r, w_r) - Vhat(s'_r)` as a functional of q.
- `X2 = dbeta^T diag(mu1) B` (k', n): the termination gradient condition (eq. "termination
  gradient").
- `phi` (n, p): orthonormal basis of null([X1 / ||X1||_2 ; X2 / ||X2||_2]), p = n - rank.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from stages.common.errors import UserError


def policy_gradient_condition(G: sp.spmatrix, mu: np.ndarray) -> sp.csr_matrix:
    """X1 = G^T diag(mu), (k, n): the rows of G scaled, then one transposition."""
    return (sp.diags(mu) @ sp.csr_matrix(G)).T.tocsr()


DENSE_PRODUCT_DENSITY = 0.05  # dbeta denser than this: X2 is formed densely


def termination_gradient_condition(
    dbeta: sp.spmatrix, mu1: np.ndarray, B: sp.spmatrix
) -> sp.csr_matrix | np.ndarray:
    """X2 = dbeta^T diag(mu1) B, (k', n): sparse for sparse dbeta (tabular features); for dense
    features (RBF) X2 is dense anyway and is formed as (B^T (diag(mu1) dbeta))^T, one sparse-dense
    product, instead of a sparse-sparse product with as many entries."""
    dbeta = sp.csr_matrix(dbeta)
    density = dbeta.nnz / max(dbeta.shape[0] * dbeta.shape[1], 1)
    if density > DENSE_PRODUCT_DENSITY:
        weighted = dbeta.multiply(mu1[:, None]).toarray()
        return np.asarray(sp.csr_matrix(B).T @ weighted).T
    return sp.csr_matrix(dbeta.T @ sp.diags(mu1) @ sp.csr_matrix(B))


def nonzero_rows(X: sp.spmatrix | np.ndarray) -> sp.csr_matrix | np.ndarray:
    """The rows of a sparse or dense constraint block that hold a non-zero (zero rows change no
    null space), in the block's own kind; no copy when every row counts."""
    if isinstance(X, np.ndarray):
        keep = np.any(X != 0, axis=1)
        return X if keep.all() else X[keep]
    X = sp.csr_matrix(X)
    X.eliminate_zeros()
    rows = np.flatnonzero(np.diff(X.indptr) > 0)
    return X if len(rows) == X.shape[0] else X[rows]


def nonzero_rows_dense(X: sp.spmatrix | np.ndarray) -> np.ndarray:
    """`nonzero_rows` as a dense array."""
    rows = nonzero_rows(X)
    return rows if isinstance(rows, np.ndarray) else rows.toarray()


EXACT_SPECTRUM_MAX = 4_000_000  # entries of a constraint block up to which its spectrum is an SVD's


def singular_values(X: np.ndarray) -> np.ndarray:
    """Singular values of a (k, n) constraint block, largest first: by SVD up to
    EXACT_SPECTRUM_MAX entries, beyond from the k x k Gram matrix (k^2 n flops by BLAS instead of
    an SVD's), which resolves them only above GRAM_RESOLUTION of the largest (smaller ones are
    reported as 0): the block's scale is exact to rounding either way, the nullity diagnostics
    of large blocks count the values below that resolution as null."""
    if X.size == 0:
        return np.zeros(0)
    if X.size <= EXACT_SPECTRUM_MAX:
        return scipy.linalg.svd(X, compute_uv=False)
    return singular_values_from_gram(X @ X.T)


GRAM_RESOLUTION = 1e-7  # singular values from a Gram matrix below this fraction of the largest are 0


def singular_values_from_gram(gram: np.ndarray) -> np.ndarray:
    """Singular values of X from its Gram matrix (X X^T or X^T X), largest first, those below
    GRAM_RESOLUTION of the largest set to 0: rounding in the Gram matrix leaves them
    undetermined, and a spurious small value would count as rank."""
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(gram)[::-1], 0.0, None))
    if len(sv) and sv[0] > 0:
        sv[sv < GRAM_RESOLUTION * sv[0]] = 0.0
    return sv


def numerical_rank(sv: np.ndarray, rank_tol: float) -> int:
    """Number of singular values above rank_tol times the largest."""
    if len(sv) == 0 or sv[0] == 0:
        return 0
    return int(np.sum(sv > rank_tol * sv[0]))


def constraint_spectra(n: int, sv: np.ndarray, sv1: np.ndarray, sv2: np.ndarray, *, rank_tol: float) -> dict:
    """What both Phase-1 routes report of M = [X1/||X1|| ; X2/||X2||] over n points: the spectra
    of M, X1 and X2, M's numerical rank and the nullities of X1 and X2 alone (the shared fields
    of `NullSpace` and the reduced path's `RowSpace`)."""
    return {
        "singular_values": sv,
        "singular_values_x1": sv1,
        "singular_values_x2": sv2,
        "rank": numerical_rank(sv, rank_tol),
        "nullity_x1": n - numerical_rank(sv1, rank_tol),
        "nullity_x2": n - numerical_rank(sv2, rank_tol),
    }


@dataclass(frozen=True)
class NullSpace:
    phi: np.ndarray  # (n, p)
    singular_values: np.ndarray  # of the stacked, scaled constraint matrix
    singular_values_x1: np.ndarray
    singular_values_x2: np.ndarray
    rank: int
    nullity_x1: int
    nullity_x2: int
    pinned: int  # points every compatible Q-feature is zero at


def dense_path_bytes(n: int) -> int:
    """Peak memory of the dense path for n points: the n x n right singular vectors of Phase 1 and
    the n x p bases of Phase 1 and 2 (about three n x n float64 arrays)."""
    return 3 * 8 * n * n


def check_dense_path(n: int, max_bytes: float) -> None:
    """Refuse, before any large allocation, a dense path that would not fit in `max_bytes`."""
    need = dense_path_bytes(n)
    if need > max_bytes:
        raise UserError(
            f"the dense path keeps n x n matrices: about {need / 2**30:.2g} GiB for n = {n} points, more "
            f"than --max-memory {max_bytes / 2**30:.2g} GiB; use --path reduced (linear in n), fewer "
            "demonstrations or a larger --max-memory"
        )


def scaled_constraints(X1: sp.spmatrix, X2: sp.spmatrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M = [X1/||X1||_2 ; X2/||X2||_2] over the non-zero rows (dense, (rows, n)) and the singular
    values of X1 and X2; each block is scaled by its largest singular value so that one relative
    tolerance serves both (a zero block is left out)."""
    d1, d2 = nonzero_rows_dense(X1), nonzero_rows_dense(X2)
    sv1, sv2 = singular_values(d1), singular_values(d2)
    keep = [(d, sv[0]) for d, sv in ((d1, sv1), (d2, sv2)) if len(sv) and sv[0] > 0]
    M = np.empty((sum(d.shape[0] for d, _ in keep), X1.shape[1]))
    start = 0
    for d, top in keep:  # scaled into one array (no list of scaled copies)
        np.divide(d, top, out=M[start : start + d.shape[0]])
        start += d.shape[0]
    return M, sv1, sv2


def compatible_q_features(X1: sp.spmatrix, X2: sp.spmatrix, *, rank_tol: float) -> NullSpace:
    """Orthonormal basis of null([X1/||X1||_2 ; X2/||X2||_2]) by SVD (Algorithm 1, step 7).

    Each block is scaled by its largest singular value so that one relative tolerance serves both.
    """
    n = X1.shape[1]
    M, sv1, sv2 = scaled_constraints(X1, X2)
    if M.shape[0] == 0:
        sv, Vt = np.zeros(0), np.eye(n)
    else:
        _, sv, Vt = scipy.linalg.svd(M, full_matrices=True)
    spectra = constraint_spectra(n, sv, sv1, sv2, rank_tol=rank_tol)
    phi = Vt[spectra["rank"] :].T.copy()
    pinned = int(np.sum(np.linalg.norm(phi, axis=1) < 1e-8)) if phi.shape[1] else n
    return NullSpace(phi=phi, pinned=pinned, **spectra)
