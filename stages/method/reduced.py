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
- `lsqr_projection`: LSQR on x -> L P x, exact range too; slow to converge at large n (kept for
  the tests).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from stages.common.arrays import touched_zeros
from stages.common.errors import UserError
from stages.common.parallel import usable_cores
from stages.method.phase1 import constraint_spectra, numerical_rank, scaled_constraints
from stages.method.row_space import FactoredConstraints, row_space_by_blocks
from stages.method.select import TrajectoryHessians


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
    U, alphas, betas = [v / norm_v], [], []
    operator = spla.LinearOperator((n, n), matvec=apply, rmatvec=apply_t, dtype=float)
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


@dataclass(frozen=True)
class ChainComponents:
    """The strongly connected components of a Markov chain's graph (edges i -> j where P_ij != 0)."""

    labels: np.ndarray  # (n,) component of each state
    order: np.ndarray  # (n_comp,) the components, every edge from one to itself or a later one
    closed: np.ndarray  # (n_comp,) bool: no edge leaves the component (they come last in order)


def chain_components(P: sp.spmatrix) -> ChainComponents:
    """The components of P (n, n) in a topological order of their condensation, closed classes
    last (Kahn's algorithm over the components; O(nnz) plus one Python step per edge between
    components)."""
    P = sp.csr_matrix(P)
    n = P.shape[0]
    n_comp, labels = csgraph.connected_components(P, directed=True, connection="strong")
    rows = np.repeat(np.arange(n), np.diff(P.indptr))
    src, dst = labels[rows], labels[P.indices]
    cross = (src != dst) & (P.data != 0)
    edges = np.unique(src[cross].astype(np.int64) * n_comp + dst[cross])
    src, dst = edges // n_comp, edges % n_comp  # sorted by source
    closed = np.ones(n_comp, dtype=bool)
    closed[src] = False
    indegree = np.bincount(dst, minlength=n_comp).tolist()
    start = np.searchsorted(src, np.arange(n_comp + 1)).tolist()
    targets = dst.tolist()
    ready = [c for c in range(n_comp) if indegree[c] == 0 and not closed[c]]
    order: list[int] = []
    while ready:
        c = ready.pop()
        order.append(c)
        for t in targets[start[c] : start[c + 1]]:
            indegree[t] -= 1
            if indegree[t] == 0 and not closed[t]:
                ready.append(t)
    order.extend(np.flatnonzero(closed).tolist())  # sinks: nothing after them depends on them
    return ChainComponents(labels=labels, order=np.asarray(order, dtype=np.int64), closed=closed)


def closed_classes(P: sp.spmatrix) -> sp.csc_matrix:
    """(n, d) indicators of the closed classes of the Markov chain with transition matrix P:
    the strongly connected components of its graph that no edge leaves (O(nnz))."""
    return class_indicators(chain_components(P))


def class_indicators(components: ChainComponents) -> sp.csc_matrix:
    """(n, d) indicators of the closed components, in their order in `components.order`."""
    n = len(components.labels)
    closed = components.order[components.closed[components.order]]
    column = np.full(len(components.closed), -1)
    column[closed] = np.arange(len(closed))
    labels = components.labels
    member = np.flatnonzero(column[labels] >= 0)
    return sp.csc_matrix((np.ones(len(member)), (member, column[labels[member]])), shape=(n, len(closed)))


BLOCK_ALONE = 10_000  # states from which a component is factored on its own; smaller ones are merged


class BlockTriangularLU:
    """The sparse LU of the bordered K = [[L^T, E], [E^T, 0]] (m = n + d) by the chain's
    components. In their topological order (`chain_components`) L^T = I - P^T is block lower
    triangular (row j of L^T holds j's predecessors), and E and E^T touch only the closed
    classes, which come last. With K's rows and columns in that order (`perm`; the border stays
    last), K x = b is solved block by block, x_g = K_gg^-1 (b_g - K_g,<g x_<g) (x_g = 0 without a
    solve where that right-hand side is zero: the border's columns [0; I]), with one SuperLU
    factor per diagonal block: components of at least BLOCK_ALONE states alone, consecutive
    smaller ones merged, the closed classes with the border. The fill stays inside the blocks (a
    single LU orders K + K^T, where the edges between blocks become two-way: at 935,289 car
    points, whose two options' components hold 736,798 and 195,881 states, 59.2 million
    non-zeros against 65.9), and the blocks are factored on `threads` threads (default: the
    usable cores; SuperLU releases the GIL). Everything is in the permuted order: `matrix` is
    K[perm][:, perm] (CSR), and `solve` takes and returns (m, c) arrays in that order."""

    def __init__(self, K: sp.spmatrix, components: ChainComponents, *, threads: int | None = None) -> None:
        m = K.shape[0]
        n = len(components.labels)
        sizes = np.bincount(components.labels, minlength=len(components.closed))
        rank = np.empty(len(components.order), dtype=np.int64)
        rank[components.order] = np.arange(len(components.order))
        self.perm = np.concatenate([np.argsort(rank[components.labels], kind="stable"), np.arange(n, m)])
        bounds, end = [0], 0  # group boundaries in the permuted order
        for c in components.order[~components.closed[components.order]]:
            if sizes[c] >= BLOCK_ALONE and end > bounds[-1]:
                bounds.append(end)  # the small components before a large one: one group
            end += int(sizes[c])
            if sizes[c] >= BLOCK_ALONE or end - bounds[-1] >= BLOCK_ALONE:
                bounds.append(end)
        if bounds[-1] != m:
            bounds.append(m)  # the small components left, the closed classes and the border
        self.groups = list(zip(bounds[:-1], bounds[1:], strict=True))
        rows = sp.csr_matrix(K)[self.perm][:, self.perm]
        self.couplings = []  # (columns, K[g, columns]) of the earlier blocks each block depends on
        for first, last in self.groups:
            before = rows[first:last, :first]
            columns = np.unique(before.indices) if first else np.zeros(0, dtype=np.int64)
            self.couplings.append((columns, sp.csr_matrix(before[:, columns]) if len(columns) else None))
        diagonal = [sp.csc_matrix(rows[first:last, first:last]) for first, last in self.groups]
        self.matrix = rows  # CSR: the residuals' K x (16 columns at 935,289 points: 0.42 s, CSC 0.52 s)

        def factor(block: sp.csc_matrix) -> spla.SuperLU:
            # a symmetric minimum-degree ordering of block + block^T: half COLAMD's fill on car points
            return spla.splu(
                block, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1, options={"SymmetricMode": True}
            )

        largest_first = sorted(range(len(diagonal)), key=lambda g: -diagonal[g].shape[0])
        workers = max(min(len(diagonal), threads or usable_cores()), 1)
        with ThreadPoolExecutor(workers) as pool:
            factors = dict(
                zip(largest_first, pool.map(factor, [diagonal[g] for g in largest_first]), strict=True)
            )
        self.lus = [factors[g] for g in range(len(diagonal))]

    @property
    def nnz(self) -> int:
        """Non-zeros of the blocks' factors."""
        return sum(lu.L.nnz + lu.U.nnz for lu in self.lus)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x (m, c) Fortran with matrix x = b for b (m, c), by block forward substitution."""
        if len(self.lus) == 1:
            return np.asfortranarray(self.lus[0].solve(b))
        x = np.empty(b.shape, order="F")
        for (first, last), lu, (columns, coupling) in zip(self.groups, self.lus, self.couplings, strict=True):
            rhs = b[first:last]
            if coupling is not None:
                rhs = rhs - coupling @ x[columns]
            if not rhs.any():  # x_g = 0 exactly (the border's columns before the closed classes)
                x[first:last] = 0.0
                continue
            x[first:last] = lu.solve(rhs)  # SuperLU copies its right-hand side to Fortran order itself
        return x


CHECK_COLUMNS = 16  # columns of W per block of range_complement's a-posteriori check
REFINE_ABOVE = 4 * np.finfo(float).eps  # backward error of the solves beyond which they are refined
SOLVE_COLUMNS = 16  # right-hand sides per SuperLU solve call (at 935,289 car points 16 solve as fast
# as 32 — 26.5 and 28.8 s against 29.4 and 29.2 s for 121 columns, interleaved — with half the
# temporaries of each solving thread, which set phase 2's peak there)


def solve_by_chunks(lu: spla.SuperLU, rhs: np.ndarray, *, threads: int | None = None) -> np.ndarray:
    """lu.solve(rhs) for Fortran rhs (m, c), SOLVE_COLUMNS columns at a time: SuperLU's
    multiple-right-hand-side solve slows down with many columns (266 at 10^5 car points: 4.3 s at
    once, 2.1 s in chunks of 32). The chunks are fixed, so the result does not depend on anything
    but rhs (a column's rounding depends on the columns solved with it). The chunks are solved
    by `threads` threads (default: the usable cores; SuperLU's solve releases the GIL), each
    writing its own columns, so the result does not depend on the threads either."""
    out = np.empty(rhs.shape, order="F")

    def solve(cs: slice) -> None:
        out[:, cs] = lu.solve(rhs[:, cs])

    over_column_chunks(solve, rhs.shape[1], threads=threads)
    return out


def over_column_chunks(
    work: Callable[[slice], None], n_columns: int, *, threads: int | None, split_at: int | None = None
) -> None:
    """work(cs) for the column chunks cs of SOLVE_COLUMNS columns (the last one shorter; with
    `split_at`, the columns before it and from it on are chunked apart), on `threads` threads
    (default: the usable cores); each call is meant to write its own columns, so the result does
    not depend on the threads."""
    parts = [(0, n_columns)] if split_at is None else [(0, split_at), (split_at, n_columns)]
    chunks = [
        slice(start, min(start + SOLVE_COLUMNS, stop))
        for first, stop in parts
        for start in range(first, stop, SOLVE_COLUMNS)
    ]
    workers = min(len(chunks), threads or usable_cores())
    if workers <= 1:
        for cs in chunks:
            work(cs)
    else:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(work, chunks))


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
    posteriori, ||P L^T W||_F <= check_tol ||L||_1 sqrt(c), else a UserError names
    `--projection truncated`.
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
        raise UserError(
            f"the complement of the reward features is not resolved (residual {residual / bound:.2g}): "
            "the shaping operator is too close to singular; use phase2 --projection truncated"
        )
    return W


def complement_projection(W: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """v -> P_Psi v = v - W W^T v for W from `range_complement`."""
    return lambda v: v - W @ (W.T @ v)


def lsqr_projection(L: sp.spmatrix, Q: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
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
    `complement_projection` (the exact range, scalable) or `lsqr_projection`."""
    z = np.zeros(len(u_theta))
    for u in (u_theta, u_vartheta):
        pu = project(u) if np.any(u) else np.zeros_like(u)
        norm = np.linalg.norm(pu)
        if norm > 0:
            z += u / norm
    pz = project(z)
    return -pz / np.linalg.norm(pz)
