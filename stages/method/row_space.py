"""Phase 1's row space at large n (reduced path, SPEC section 8): a Householder QR that uses the
option blocks of the policy gradient condition.

Shapes: n points, k intra-option and k' termination parameters, r arrival rows.
- `A1 = X1^T = diag(mu) G` (n, k) sparse: row i is mu_i grad_theta log pi_{w_i}(a_i|s_i), so it
  touches only the parameters of option w_i. Its columns split into blocks (connected
  components of the bipartite row-column graph) whose row sets are disjoint: one block per
  option for linear policies.
- `A2 = X2^T = B^T diag(mu1) dbeta` (n, k') dense: no block structure.

M^T = [A1 / ||A1||, A2 / ||A2||] is reduced by orthogonal transformations only: a QR of each
block of A1 on its own rows (Q_c, R_c), Q_c^T applied to those rows of A2, and a QR of the rows of
A2 that no block's R_c occupies (Q_D, R_D). The m x m matrix S they leave,

    S = [[R_c / ||A1||, (Q_c^T A2)_top],  one row band per block c,
         [0,           R_D            ]],

has M's singular values, and the row space of M is Q_total U_S[:, :rank]. The same backward
stability as a Householder QR of the whole n x (k + k') matrix (every step is one), at
2 n k_c^2 + 4 n k_c k' + 2 n k'^2 flops instead of 2 n (k + k')^2 for blocks of k_c columns
(k_c = k / 2 with two options: 0.56 of the flops), and in n (k_c + k') numbers instead of
n (k + k').
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
from scipy.linalg import lapack

from stages.common.arrays import touched_zeros
from stages.method.derivatives import SparseRows
from stages.method.phase1 import singular_values_from_gram, termination_gradient_condition

CHUNK_ENTRIES = 4_000_000  # sparse entries or dense numbers handled at once in the loops below
COLUMNS_AT_ONCE = 128  # columns of A2 formed, transformed and copied at once
DENSE_GRAPH_MAX = 4096  # parameters up to which column_blocks links them in a dense k x k array


RANGE_GROUPS_MAX = 64  # distinct column ranges up to which A2 is formed range by range

# (dbeta (r, k'), mu1 (r,), B (r, n)); dbeta as a sparse matrix or as the SparseRows of
# `LinearSigmoid.grad_beta` (car on the hill: one contiguous range of columns per option)
X2Factors = tuple[sp.spmatrix | SparseRows, np.ndarray, sp.spmatrix]


@dataclass
class FactoredConstraints:
    """The Phase-1 constraints by their factors (phase1 module docstring): `a1` = X1^T =
    diag(mu) G (n, k) CSR, and `x2_factors()` -> (dbeta, mu1, B) with X2 = dbeta^T diag(mu1) B, or
    None without a termination condition. `row_space_by_blocks` drops `a1` once copied and only
    then calls `x2_factors`, so that the two sets of factors are never held together;
    `materialised()` forms [X1, X2] for the dense path and small n."""

    a1: sp.csr_matrix | None
    x2_factors: Callable[[], X2Factors] | None

    def materialised(self) -> list:
        """[X1 (k, n) CSR, X2 (k', n)] as `policy_gradient_condition` and
        `termination_gradient_condition` form them."""
        X1 = sp.csr_matrix(self.a1.T)
        if self.x2_factors is None:
            return [X1, sp.csr_matrix((0, X1.shape[1]))]
        dbeta, mu1, B = self.x2_factors()
        return [X1, termination_gradient_condition(as_sparse(dbeta), mu1, B)]


def as_sparse(dbeta: sp.spmatrix | SparseRows) -> sp.spmatrix:
    return dbeta.to_csr() if isinstance(dbeta, SparseRows) else dbeta


def column_ranges(dbeta: SparseRows) -> tuple[np.ndarray, np.ndarray] | None:
    """(starts (g,), group (r,)) when row i of dbeta holds the contiguous columns
    starts[group[i]] .. + m - 1 (dense features on one option's block) and there are at most
    RANGE_GROUPS_MAX distinct ranges; None otherwise (one-hot features: a range per column)."""
    idx = dbeta.idx
    if idx.shape[1] == 0 or not np.all(idx == idx[:, :1] + np.arange(idx.shape[1], dtype=idx.dtype)):
        return None
    starts, group = np.unique(idx[:, 0], return_inverse=True)
    return (starts, group.ravel()) if len(starts) <= RANGE_GROUPS_MAX else None


def scaled_rows(G: sp.csr_matrix, mu: np.ndarray) -> sp.csr_matrix:
    """diag(mu) G in place of G's values (CSR (n, k); G is consumed): X1^T without a copy."""
    G = sp.csr_matrix(G)
    counts = np.diff(G.indptr)
    if len(counts) and np.all(counts == counts[0]):
        G.data.reshape(len(counts), -1)[:] *= mu[:, None]
    else:
        G.data *= np.repeat(mu, counts)
    return G


def _nonzero_entries(A: sp.csr_matrix, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of the non-zero entries of rows start..stop of a CSR matrix, in row
    order (explicit zeros skipped, no copy of the matrix)."""
    seg = slice(A.indptr[start], A.indptr[stop])
    rows = np.repeat(np.arange(start, stop), np.diff(A.indptr[start : stop + 1]))
    values = A.data[seg]
    nz = values != 0
    return rows[nz], A.indices[seg][nz], values[nz]


def column_blocks(A1: sp.csr_matrix) -> tuple[np.ndarray, list[np.ndarray]]:
    """(row_block (n,), [cols_c]): the connected blocks of the sparse (n, k) matrix A1 (rows and
    columns linked by a non-zero entry). row_block[i] is the block of row i (-1: a row without
    non-zero entries); cols_c the sorted columns of block c with a non-zero entry."""
    n, k = A1.shape
    first = np.full(n, -1, dtype=np.int64)  # a non-zero column of each row (its first)
    dense = k <= DENSE_GRAPH_MAX  # the column graph as a k x k boolean array, else sparse
    graph = np.zeros((k, k), dtype=bool) if dense else sp.csr_matrix((k, k), dtype=np.int32)
    used = np.zeros(k, dtype=bool)
    step = max(CHUNK_ENTRIES // max(int(np.diff(A1.indptr).max(initial=1)), 1), 1)
    for start in range(0, n, step):  # edges first column -> every column of the row, by chunks
        stop = min(start + step, n)
        rows, cols, _ = _nonzero_entries(A1, start, stop)
        is_first = np.ones(len(rows), dtype=bool)
        is_first[1:] = rows[1:] != rows[:-1]
        first[rows[is_first]] = cols[is_first]
        used[cols] = True
        if dense:
            graph[first[rows], cols] = True
            continue
        edges = sp.csr_matrix((np.ones(len(cols), dtype=np.int32), (first[rows], cols)), shape=(k, k))
        graph = ((graph + edges) > 0).astype(np.int32)  # duplicates counted in int32, then 0/1
    has = first >= 0
    _, col_label = csgraph.connected_components(sp.csr_matrix(graph), directed=False)
    labels = np.unique(col_label[first[has]])
    block_of_label = np.full(col_label.max(initial=-1) + 1, -1)
    block_of_label[labels] = np.arange(len(labels))
    row_block = np.full(n, -1, dtype=np.int64)
    row_block[has] = block_of_label[col_label[first[has]]]
    col_block = np.where(used, block_of_label[col_label], -1)
    return row_block, [np.flatnonzero(col_block == c) for c in range(len(labels))]


def _geqrf(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Householder QR of a Fortran array in place: (reflectors and R, tau)."""
    lwork = int(lapack.dgeqrf(A, lwork=-1)[2][0])
    qr, tau, _, info = lapack.dgeqrf(A, lwork=max(lwork, 1), overwrite_a=1)
    if info != 0:
        raise RuntimeError(f"dgeqrf failed ({info})")
    return qr, tau


def _ormqr(qr: np.ndarray, tau: np.ndarray, C: np.ndarray, trans: str) -> np.ndarray:
    """Q C (trans "N") or Q^T C ("T") for the Householder factor of `_geqrf`, C Fortran (rows, c)."""
    if C.shape[1] == 0 or len(tau) == 0:
        return C
    reflectors = qr[:, : len(tau)]
    lwork = int(lapack.dormqr("L", trans, reflectors, tau, C, -1)[1][0])
    out, _, info = lapack.dormqr("L", trans, reflectors, tau, C, max(lwork, 1), overwrite_c=1)
    if info != 0:
        raise RuntimeError(f"dormqr failed ({info})")
    return out


@dataclass(frozen=True)
class _Block:
    rows: np.ndarray  # (n_c,) sorted points of the block; the first p of them are its "top" rows
    cols: np.ndarray  # (k_c,) its columns of A1
    qr: np.ndarray  # (n_c, k_c) Householder QR of A1[rows, cols]
    tau: np.ndarray  # (p,)
    top: int  # first row of its band in the top rows (S's row band)
    rest: int  # first row of its other rows in the D array

    @property
    def p(self) -> int:
        return len(self.tau)


def _block_rows(b: _Block, top: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(n_c, c) Fortran array of block b's rows in its own order: its band of `top` (the first p
    rows), then its rows of `rest` (arrays in the top / rest row order of `row_space_by_blocks`)."""
    n_c = len(b.rows)
    out = np.empty((n_c, top.shape[1]), order="F")
    out[: b.p] = top[b.top : b.top + b.p]
    out[b.p :] = rest[b.rest : b.rest + n_c - b.p]
    return out


def _compact_columns(A: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """A[:, keep] in A's own memory (Fortran order: the kept columns moved left, in order) as a
    Fortran-contiguous view of its first columns."""
    for new, old in enumerate(np.flatnonzero(keep)):
        if new != old:
            A[:, new] = A[:, old]
    return A[:, : int(keep.sum())]


def _stores_exactly(A1: sp.csr_matrix, rows: np.ndarray, cols: np.ndarray, step: int) -> bool:
    """Whether A1 stores m = len(cols) entries in every row (padded, as `SparseRows.to_csr`
    makes it) and those of `rows` are exactly at `cols`, in order."""
    n, m = A1.shape[0], len(cols)
    if m == 0 or A1.nnz != n * m or not np.array_equal(A1.indptr, np.arange(0, n * m + 1, m)):
        return False
    indices = A1.indices.reshape(n, m)
    return all(
        np.array_equal(indices[rows[i : i + step]], np.broadcast_to(cols, (len(rows[i : i + step]), m)))
        for i in range(0, len(rows), step)
    )


def _block_matrix(A1: sp.csr_matrix, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """A1[rows][:, cols] as a dense Fortran array, filled in row chunks (rows' entries all lie in
    cols); padded rows that store exactly `cols` are copied from A1's values as they are."""
    local = np.full(A1.shape[1], -1, dtype=np.int64)
    local[cols] = np.arange(len(cols))
    out = np.empty((len(rows), len(cols)), order="F")
    step = max(CHUNK_ENTRIES // max(len(cols), 1), 1)
    if _stores_exactly(A1, rows, cols, step):
        values = A1.data.reshape(A1.shape[0], len(cols))
        for start in range(0, len(rows), step):
            out[start : start + step] = values[rows[start : start + step]]
        return out
    for start in range(0, len(rows), step):
        sub = A1[rows[start : start + step]]
        r, c, v = _nonzero_entries(sub, 0, sub.shape[0])  # explicit zeros may lie outside cols
        part = sp.coo_matrix((v, (r, local[c])), shape=(sub.shape[0], len(cols)))
        out[start : start + sub.shape[0]] = part.toarray()
    return out


def _termination_columns(
    dbeta: sp.spmatrix | SparseRows,
    mu1: np.ndarray,
    B: sp.spmatrix,
    order_top: np.ndarray,
    order_rest: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(A2[order_top], A2[order_rest]) as Fortran arrays, A2 = B^T diag(mu1) dbeta (n, k'),
    column chunk by column chunk: for dbeta rows on few contiguous column ranges
    (`column_ranges`) each range is B^T restricted to its rows times their dense values, else
    column slices of dbeta as CSR (one scan of its entries per chunk)."""
    Bm = sp.diags(mu1) @ sp.csr_matrix(B)  # (r, n)
    k2 = dbeta.n_cols if isinstance(dbeta, SparseRows) else dbeta.shape[1]
    ranges = column_ranges(dbeta) if isinstance(dbeta, SparseRows) else None
    if ranges is None:
        W = sp.csr_matrix(as_sparse(dbeta))  # no CSC copy: sliced by columns below
        parts = [(np.arange(W.shape[0]), 0, W)]
    else:
        starts, group = ranges
        members = np.argsort(group, kind="stable")
        bounds = np.searchsorted(group[members], np.arange(len(starts) + 1))
        parts = [(members[bounds[g] : bounds[g + 1]], int(starts[g]), dbeta.vals) for g in range(len(starts))]
    del dbeta
    Bm_top, Bm_rest = Bm[:, order_top], Bm[:, order_rest]  # columns permuted once, rows picked below
    del Bm
    top2 = np.zeros((len(order_top), k2), order="F")
    rest2 = np.zeros((len(order_rest), k2), order="F")
    for rows, first, values in parts:
        whole = len(rows) == Bm_top.shape[0]
        bt_top = sp.csr_matrix((Bm_top if whole else Bm_top[rows]).T)
        bt_rest = sp.csr_matrix((Bm_rest if whole else Bm_rest[rows]).T)
        width = values.shape[1]
        for start in range(0, width, COLUMNS_AT_ONCE):
            stop = min(start + COLUMNS_AT_ONCE, width)
            if sp.issparse(values):
                chunk = values[:, start:stop].toarray()
            else:
                chunk = values[rows, start:stop]
            cs = slice(first + start, first + stop)
            top2[:, cs] += bt_top @ chunk
            rest2[:, cs] += bt_rest @ chunk
    return top2, rest2


def row_space_by_blocks(
    fc: FactoredConstraints, *, rank_of: Callable[[np.ndarray], int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(q (n, rank), sv, sv1, sv2): an orthonormal basis of the row space of
    M = [X1 / ||X1||_2 ; X2 / ||X2||_2], M's singular values (as many as M's non-zero rows) and
    those of X1 (exact, from the blocks' R factors) and X2 (from its Gram matrix,
    `singular_values_from_gram`); `rank_of(sv)` is the number of singular values kept.
    Empties `fc` as it goes (module docstring)."""
    A1 = fc.a1
    n = A1.shape[0]
    row_block, block_cols = column_blocks(A1)
    # the blocks: a QR of each on its own rows; the first p rows of each form its top band
    blocks: list[_Block] = []
    top = rest = 0
    for c, cols in enumerate(block_cols):
        rows = np.flatnonzero(row_block == c)
        qr, tau = _geqrf(_block_matrix(A1, rows, cols))
        blocks.append(_Block(rows, cols, qr, tau, top, rest))
        top += len(tau)
        rest += len(rows) - len(tau)
    fc.a1 = A1 = None
    uncovered = np.flatnonzero(row_block < 0)
    n_top, n_rest = top, rest + len(uncovered)
    r1 = [np.triu(b.qr[: b.p]) for b in blocks]
    sv1 = np.sort(np.concatenate([scipy.linalg.svd(R, compute_uv=False) for R in r1] + [np.zeros(0)]))[::-1]
    k_used = sum(len(b.cols) for b in blocks)
    sv1 = np.concatenate([sv1, np.zeros(k_used - len(sv1))])
    s1 = sv1[0] if len(sv1) else 0.0  # > 0 whenever a block exists: blocks hold non-zero entries only

    # A2 = X2^T = B^T diag(mu1) dbeta in the top/rest row order
    order_top = np.concatenate([b.rows[: b.p] for b in blocks] + [np.zeros(0, dtype=np.int64)])
    order_rest = np.concatenate([b.rows[b.p :] for b in blocks] + [uncovered])
    if fc.x2_factors is None:
        top2, rest2 = np.zeros((n_top, 0), order="F"), np.zeros((n_rest, 0), order="F")
    else:
        top2, rest2 = _termination_columns(*fc.x2_factors(), order_top, order_rest)
    fc.x2_factors = None
    gram = top2.T @ top2 + rest2.T @ rest2
    nonzero = np.diag(gram) > 0
    if not nonzero.all():  # parameters whose rows of X2 vanish (as phase 1's nonzero_rows drops)
        top2, rest2 = _compact_columns(top2, nonzero), _compact_columns(rest2, nonzero)
        gram = gram[np.ix_(nonzero, nonzero)]
    sv2 = singular_values_from_gram(gram) if gram.size else np.zeros(0)
    del gram
    m2 = top2.shape[1] if len(sv2) and sv2[0] > 0 else 0
    if m2:
        top2 /= sv2[0]
        rest2 /= sv2[0]
    top2, rest2 = top2[:, :m2], rest2[:, :m2]

    # Q_c^T on each block's rows of A2 (its top band and its other rows), column chunk by chunk
    for b in blocks:
        n_c = len(b.rows)
        for start in range(0, m2, COLUMNS_AT_ONCE):
            cs = slice(start, min(start + COLUMNS_AT_ONCE, m2))
            tmp = _ormqr(b.qr, b.tau, _block_rows(b, top2[:, cs], rest2[:, cs]), "T")
            top2[b.top : b.top + b.p, cs] = tmp[: b.p]
            rest2[b.rest : b.rest + n_c - b.p, cs] = tmp[b.p :]
    # the rows no block's R occupies: one QR
    if m2 and n_rest:
        qr_d, tau_d = _geqrf(np.asfortranarray(rest2))
    else:
        qr_d, tau_d = np.zeros((n_rest, 0), order="F"), np.zeros(0)
    del rest2
    p_d = len(tau_d)

    # S (n_top + p_d, k_used + m2) and its SVD
    S = np.zeros((n_top + p_d, k_used + m2))
    col = 0
    for b, R in zip(blocks, r1, strict=True):
        S[b.top : b.top + b.p, col : col + len(b.cols)] = R / s1
        col += len(b.cols)
    S[:n_top, k_used:] = top2
    S[n_top:, k_used:] = np.triu(qr_d[:p_d])
    del top2
    m = S.shape[1]  # a zero X1 has no blocks and no columns here: left out, as in the dense path
    if S.size:
        U, sv, _ = scipy.linalg.svd(S, full_matrices=False)
    else:
        U, sv = np.zeros((S.shape[0], 0)), np.zeros(0)
    sv = np.concatenate([sv, np.zeros(m - len(sv))])  # M's singular values: one per non-zero row
    rank = rank_of(sv)
    Y = U[:, :rank]

    # q = Q_total [Y]: Q_D on the rest rows, then each Q_c on its block's rows
    z_rest = touched_zeros((n_rest, rank), order="F")  # Q_D below writes all of it, in its threads
    z_rest[:p_d] = Y[n_top:]
    z_rest = _ormqr(qr_d, tau_d, z_rest, "N")
    del qr_d
    q = np.empty((n, rank))
    for b in blocks:
        q[b.rows] = _ormqr(b.qr, b.tau, _block_rows(b, Y, z_rest), "N")
    q[uncovered] = z_rest[n_rest - len(uncovered) :]
    return q, sv, sv1, sv2
