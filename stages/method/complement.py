"""An orthonormal basis W of range(L P)^perp, the complement of range(Psi), from one sparse LU of L
bordered by its closed classes (`range_complement`; `stages.method.reduced` applies it as
P_Psi v = v - W W^T v), with the refined solves, norms and in-place products it uses
(SPEC section 8)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stages.common.arrays import touched_zeros
from stages.common.errors import UserError
from stages.method.chain_lu import (
    SOLVE_COLUMNS,
    BlockTriangularLU,
    chain_components,
    class_indicators,
    over_column_chunks,
)

CHECK_COLUMNS = 16  # columns of W per block of range_complement's a-posteriori check


REFINE_ABOVE = 4 * np.finfo(float).eps  # backward error of the solves beyond which they are refined


GRAM_COND_LIMIT = 1e-10  # smallest / largest eigenvalue of the Gram matrix below which SVQB is not trusted


ROW_BLOCK = 65_536  # rows per block of the in-place products (`multiply_row_blocks`)


def multiply_row_blocks(A: np.ndarray, M: np.ndarray, out: np.ndarray, buffer: np.ndarray) -> None:
    """out = A M (A (n, r), M (r, c), out (n, c), which may share A's memory: each row block is
    read before it is written), ROW_BLOCK rows at a time through `buffer` (at least
    (min(ROW_BLOCK, n), c), from `touched_zeros`): no fresh temporary per block for OpenBLAS's
    threads to fault in."""
    n = A.shape[0]
    for start in range(0, n, ROW_BLOCK):
        rows = slice(start, min(start + ROW_BLOCK, n))
        product = buffer[: rows.stop - start, : M.shape[1]]
        np.matmul(A[rows], M, out=product)
        out[rows] = product


def orthonormal_columns(B: np.ndarray) -> np.ndarray:
    """An orthonormal basis of range(B) for B (n, c) of full column rank, in B's memory, by
    passes of SVQB (Stathopoulos & Wu 2002): the Gram matrix of the unit-scaled columns,
    G = D B^T B D with D = diag(B^T B)^-1/2, its eigenpairs G = V diag(lam) V^T, and
    B <- B D V diag(lam)^-1/2 — BLAS-3 products, blocked, about three times faster than a
    Householder QR of a tall matrix. One pass leaves an orthogonality error of about
    eps cond(B D)^2, a second removes it. When cond(B D)^2 exceeds 1 / GRAM_COND_LIMIT (the Gram
    matrix has lost B's smallest directions; phase 2's solutions at 935,289 car points have
    cond(B D) = 3e8 and column norms from 0.1 to 3e10), the first pass is shifted, lam -> lam + s
    with s = 11 (n c + c (c + 1)) eps lam_max — shifted Cholesky QR (Fukaya, Kannan, Nakatsukasa,
    Yamamoto & Yanagisawa 2020), whose result has cond about (11 n c eps)^-1/2 and a residual
    ||B - W W^T B|| of rounding level — and two plain passes follow. Should a Gram matrix still
    be out of reach after that (B numerically rank-deficient), a Householder QR is used."""
    n, c = B.shape
    if c == 0:
        return B
    plain, shifted = 0, False
    buffer = touched_zeros((min(ROW_BLOCK, n), c))
    while plain < 2:
        G = np.zeros((c, c))
        for start in range(0, n, ROW_BLOCK):
            block = B[start : start + ROW_BLOCK]
            G += block.T @ block
        d = np.sqrt(np.diag(G))
        if not np.all(d > 0):
            return scipy.linalg.qr(B, mode="economic", overwrite_a=True, check_finite=False)[0]
        lam, V = np.linalg.eigh(G / np.outer(d, d))
        if lam[0] > GRAM_COND_LIMIT * lam[-1]:
            plain += 1
        elif not shifted and plain == 0:
            lam = lam + 11 * (n * c + c * (c + 1)) * np.finfo(float).eps * lam[-1]
            shifted = True
        else:
            return scipy.linalg.qr(B, mode="economic", overwrite_a=True, check_finite=False)[0]
        multiply_row_blocks(B, V / np.sqrt(lam) / d[:, None], B, buffer)
    return B


def solve_refined(
    lu: spla.SuperLU,
    K: sp.spmatrix,
    rhs_columns: Callable[[slice], np.ndarray],
    n_columns: int,
    *,
    threads: int | None = None,
    split_at: int | None = None,
) -> np.ndarray:
    """(m, n_columns) Fortran x with K x = b, b's columns built SOLVE_COLUMNS at a time by
    `rhs_columns(slice)`: each chunk solved, its residual formed and, when its backward error is
    above rounding level, refined once — so no whole b or residual is ever held beside x (at
    935,289 points each is 0.9 GB). Chunks go to `threads` threads (default: the usable cores);
    each writes its own columns, so the result depends on nothing but K and b (and `split_at`,
    `over_column_chunks`)."""
    k_norm = line_sum_norm(K, np.inf)
    x = np.empty((K.shape[0], n_columns), order="F")

    def solve(cs: slice) -> None:
        b = rhs_columns(cs)
        b_norm = np.abs(b).max(axis=0)
        xc = lu.solve(b)
        b -= K @ xc  # the residual, in place
        if backward_error(k_norm, xc, b, b_norm) > REFINE_ABOVE:
            xc += lu.solve(b)  # one step of iterative refinement
        x[:, cs] = xc

    over_column_chunks(solve, n_columns, threads=threads, split_at=split_at)
    return x


def combine_in_place(sol: np.ndarray, C: np.ndarray, *, n: int, r: int) -> np.ndarray:
    """[sol[:n, :r] C, sol[:n, r:]] (n, c + d) written over sol's first columns, row block by row
    block (C is (r, c), c <= r), and returned as a view of sol: no second n x (r + d) array."""
    c, d = C.shape[1], sol.shape[1] - r
    multiply_row_blocks(sol[:n, :r], C, sol[:n, :c], touched_zeros((min(ROW_BLOCK, n), c)))
    for j in range(d):  # left to right: the source column r + j is never left of its target c + j
        sol[:n, c + j] = sol[:n, r + j]
    return sol[:n, : c + d]


def subtract_product(K: sp.spmatrix, x: np.ndarray, out: np.ndarray) -> None:
    """out -= K x for Fortran x and out (m, c), SOLVE_COLUMNS columns at a time (no whole-array
    C-order copy of x or of the product)."""
    for start in range(0, x.shape[1], SOLVE_COLUMNS):
        cs = slice(start, start + SOLVE_COLUMNS)
        out[:, cs] -= K @ x[:, cs]


def line_sum_norm(A: sp.spmatrix, ord: float) -> float:
    """||A||_inf (largest absolute row sum, ord inf) or ||A||_1 (column sum, ord 1) of a sparse A
    by one bincount over its stored entries (scipy.sparse.linalg.norm forms |A| and sums it:
    1.41 s against 0.26 s for a 935,306-square matrix with 10 million entries)."""
    A = A if A.format in ("csr", "csc") else sp.csr_matrix(A)
    want_rows = ord == np.inf
    size = A.shape[0] if want_rows else A.shape[1]
    if (A.format == "csr") != want_rows:  # the stored indices name the lines summed along
        line = A.indices
    else:
        line = np.repeat(np.arange(len(A.indptr) - 1), np.diff(A.indptr))
    return float(np.bincount(line, weights=np.abs(A.data), minlength=size).max(initial=0.0))


def backward_error(k_norm: float, x: np.ndarray, residual: np.ndarray, b_norm: np.ndarray) -> float:
    """Largest normwise backward error over the columns of K x = b (Rigal-Gaches):
    ||r||_inf / (||K||_inf ||x||_inf + ||b||_inf), r = b - K x; x, residual (m, c), b_norm (c,).
    At rounding level a step of iterative refinement in the same precision cannot improve the
    solution (LAPACK's refinement stops there too)."""
    if x.size == 0:
        return 0.0
    scale = k_norm * np.abs(x).max(axis=0) + b_norm
    err = np.abs(residual).max(axis=0) / np.where(scale > 0, scale, 1.0)
    return float(err.max())


class UnresolvedComplement(UserError):
    """`range_complement`'s refusal: its a-posteriori residual is above the check's tolerance.
    `basis` holds the W it found, for `phase2 --projection auto`'s cross-check against LSQR."""

    def __init__(self, message: str, *, basis: np.ndarray) -> None:
        super().__init__(message)
        self.basis = basis


def range_complement(L: sp.spmatrix, Q: np.ndarray, *, check_tol: float = 1e-6) -> np.ndarray:
    """W (n, c): an orthonormal basis of range(L P)^perp = null(P L^T), the orthogonal complement
    of the span of the reward features (P = I - Q Q^T), so that P_Psi v = v - W W^T v.

    y is in null(P L^T) exactly when L^T y lies in range(Q). L = I - P_eff with
    P_eff = (I - diag(beta)) Pi + diag(beta) PiOmega (or Pi) a stochastic matrix, so L is singular
    with one null direction per closed class of that chain: null(L) holds the absorption
    probabilities, null(L^T) the classes' stationary distributions. With E (n, d) the classes'
    indicators (`closed_classes`, sparse), the bordered matrix K = [[L^T, E], [E^T, 0]] is
    non-singular, and one sparse LU of it gives
    - Y, Lambda with L^T Y + E Lambda = Q, E^T Y = 0: Lambda C = 0 exactly for the combinations
      C with Q C orthogonal to null(L) = range(L^T)^perp, and then L^T (Y C) = Q C;
    - S, the stationary distributions: K [S; 0] = [0; I].
    null(P L^T) = span([Y C, S]), orthonormalised (`orthonormal_columns`). Cost: one sparse LU
    of K by the blocks of the chain's components (`BlockTriangularLU`), r + d sparse solves
    (refined once if their backward error is above rounding level) and O(n (r + d)^2); no
    n x n dense matrix.

    This projects onto the exact range of Psi_raw: equal to phase 2's cut when no singular value
    of Psi_raw lies between rounding level and the cut (as on car on the hill), and checked a
    posteriori, ||P L^T W||_F <= check_tol ||L||_1 sqrt(c), else an `UnresolvedComplement` (a
    UserError) names `--projection truncated`.
    """
    n, r = Q.shape
    L = sp.csr_matrix(L)
    P_eff = sp.eye(n, format="csr") - L
    P_eff.eliminate_zeros()
    if P_eff.nnz and P_eff.data.min() < -1e-12:
        raise UserError(
            "the shaping operator is not I minus a stochastic matrix (a termination probability "
            "outside [0, 1]?): use phase2 --projection truncated"
        )
    components = chain_components(P_eff)
    del P_eff
    E = class_indicators(components)
    d = E.shape[1]
    K = sp.bmat([[L.T, E], [E.T, None]], format="csc")
    try:
        lu = BlockTriangularLU(K, components)
    except RuntimeError as err:
        raise UserError(
            f"the bordered shaping operator is singular ({err}): use phase2 --projection truncated"
        ) from None
    del K
    order = lu.perm[:n]  # the system is solved with its rows in the components' order

    def rhs_columns(cs: slice) -> np.ndarray:  # columns cs of [[Q, 0], [0, I]], rows in that order
        columns = range(*cs.indices(r + d))
        b = np.zeros((n + d, len(columns)), order="F")
        of_q = [j for j in columns if j < r]
        if of_q:  # Q's rows gathered for the chunk's columns at once (a column at a time: 8x slower)
            b[:n, : len(of_q)] = Q[order, of_q[0] : of_q[-1] + 1]
        for k, j in enumerate(columns):
            if j >= r:
                b[n + j - r, k] = 1.0
        return b

    # the border's columns chunked apart from Q's: zero outside the last block, they skip the others
    sol = solve_refined(lu, lu.matrix, rhs_columns, r + d, split_at=r)
    del lu  # the factors (0.7 GB at 935,289 points) are not needed any more
    if r and d:
        _, sv, Vt = np.linalg.svd(sol[n:, :r])
        tol = 1e-12 * max(1.0, sv[0] if len(sv) else 0.0)
        C = Vt[int(np.sum(sv > tol)) :].T  # the combinations with Lambda C = 0
        basis = combine_in_place(sol, C, n=n, r=r)
    else:
        basis = sol[:n]
    W = orthonormal_columns(basis)
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = np.arange(n)
    for j in range(W.shape[1]):  # back to the points' order, column by column in W's memory
        W[:, j] = W[:, j][inverse]
    del basis
    # ||P L^T W||_F by column blocks (at 64 columns their temporaries set the stage's peak at
    # 935,289 points: +1.4 GB), Q Q^T L^T W into one buffer
    residual = 0.0
    in_range = touched_zeros((n, min(CHECK_COLUMNS, W.shape[1])))
    for start in range(0, W.shape[1], CHECK_COLUMNS):
        LtW = L.T @ W[:, start : start + CHECK_COLUMNS]
        out = in_range[:, : LtW.shape[1]]
        np.matmul(Q, Q.T @ LtW, out=out)
        LtW -= out
        residual += float(np.sum(LtW**2))
    residual = np.sqrt(residual)
    bound = line_sum_norm(L, 1) * np.sqrt(max(W.shape[1], 1))
    if not residual <= check_tol * bound:
        raise UnresolvedComplement(
            f"the complement of the reward features is not resolved (residual {residual / bound:.2g}): "
            "the shaping operator is too close to singular; use phase2 --projection truncated",
            basis=W,
        )
    return W
