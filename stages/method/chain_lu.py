"""The sparse LU of the shaping operator L = I - Pi + diag(beta)(Pi - PiOmega) block by block along
the classes of its Markov chain, and solves with it by chunks of right-hand sides: what
`stages.method.complement.range_complement` factors and solves with (SPEC section 8)."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from stages.common.parallel import usable_cores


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
