"""Seconds of each step of phase 2's complement (`stages.method.complement.range_complement`) on a reduced
phase-1 artifact (run by hand):

    python3 benchmarks/profile_complement.py --in phase1.h5 [--shaping paper]

The phase-1 file comes from `ocrirl phase1 --path reduced` (e.g. car demonstrations of 37,000
episodes for 935,289 points: benchmarks/bench_reduced.py builds them). Prints the time of the
shaping operator, the bordered matrix, the stage's LU by the chain's components
(`BlockTriangularLU`) and one sparse LU of the whole K, the solves over the latter on one thread
and on all usable cores (checked equal), the residual, the basis, the orthonormalisation and
the a-posteriori check, each with the process's peak resident memory so far. After the LUs it
follows range_complement's steps with whole arrays (the right-hand sides and the residual held
at once), as the stage did before 0.2.0.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import stages.method.phase1_stage as pipeline  # noqa: E402
import stages.method.reduced as rd  # noqa: E402
from schemas.artifact import read_artifact  # noqa: E402
from stages.method import chain_lu as clu
from stages.method import complement as cm


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--in", dest="source", required=True)
    parser.add_argument("--shaping", default="paper")
    args = parser.parse_args()
    times: dict[str, float] = {}
    peaks: dict[str, float] = {}

    def peak(step: str) -> None:  # the process's peak resident MiB so far, after each step
        peaks[step] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    start = time.perf_counter()
    g = read_artifact(args.source)["phase1"]
    L = sp.csr_matrix(pipeline.shaping_operator_of(g, args.shaping))
    Q = np.asarray(g["row_space"])
    times["read, shaping operator"] = time.perf_counter() - start
    peak("read, shaping operator")
    n, r = Q.shape
    start = time.perf_counter()
    P_eff = sp.eye(n, format="csr") - L
    P_eff.eliminate_zeros()
    components = clu.chain_components(P_eff)
    E = clu.class_indicators(components)
    d = E.shape[1]
    K = sp.bmat([[L.T, E], [E.T, None]], format="csc")
    times["components, bordered K"] = time.perf_counter() - start
    peak("components, bordered K")
    start = time.perf_counter()
    blocks = clu.BlockTriangularLU(K, components)
    times["LU by components (stage)"] = time.perf_counter() - start
    peak("LU by components (stage)")
    block_nnz, sizes = blocks.nnz, [last - first for first, last in blocks.groups]
    del blocks
    start = time.perf_counter()
    lu = spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1, options={"SymmetricMode": True})
    times["one sparse LU of K"] = time.perf_counter() - start
    peak("one sparse LU of K")
    rhs = np.zeros((n + d, r + d), order="F")
    rhs[:n, :r] = Q
    rhs[n + np.arange(d), r + np.arange(d)] = 1.0
    b_norm = np.abs(rhs).max(axis=0)
    start = time.perf_counter()
    sol = clu.solve_by_chunks(lu, rhs, threads=1)
    times["solves, one thread"] = time.perf_counter() - start
    peak("solves, one thread")
    start = time.perf_counter()
    again = clu.solve_by_chunks(lu, rhs)
    times[f"solves, {rd.usable_cores()} threads"] = time.perf_counter() - start
    peak(f"solves, {rd.usable_cores()} threads")
    assert np.array_equal(sol, again)
    del again
    start = time.perf_counter()
    cm.subtract_product(K, sol, rhs)
    error = cm.backward_error(float(spla.norm(K, np.inf)), sol, rhs, b_norm)
    times["residual"] = time.perf_counter() - start
    peak("residual")
    del rhs
    start = time.perf_counter()
    _, sv, Vt = np.linalg.svd(sol[n:, :r])
    C = Vt[int(np.sum(sv > 1e-12 * max(1.0, sv[0] if len(sv) else 0.0))) :].T
    basis = np.empty((n, C.shape[1] + d), order="F")
    np.matmul(sol[:n, :r], C, out=basis[:, : C.shape[1]])
    basis[:, C.shape[1] :] = sol[:n, r:]
    del sol
    times["basis"] = time.perf_counter() - start
    peak("basis")
    start = time.perf_counter()
    W = cm.orthonormal_columns(basis)
    times["orthonormal basis"] = time.perf_counter() - start
    peak("orthonormal basis")
    start = time.perf_counter()
    for first in range(0, W.shape[1], 64):
        LtW = L.T @ W[:, first : first + 64]
        LtW -= Q @ (Q.T @ LtW)
    times["a-posteriori check"] = time.perf_counter() - start
    peak("a-posteriori check")
    for step, seconds in times.items():
        print(f"{step:>28}: {seconds:6.1f} s, peak so far {peaks[step]:,.0f} MiB")
    print(
        f"n {n}, columns {r + d}, nnz(K) {K.nnz:,}, nnz(L + U) {lu.L.nnz + lu.U.nnz:,} in one LU, "
        f"{block_nnz:,} by components (blocks of {sizes} rows), backward error {error:.1e}"
    )


if __name__ == "__main__":
    main()
