"""The shapes every stage passes around, and small array helpers they share.

`Arrays`: a stage group's datasets by flat key ("points/mu"); `Progress`: how a long computation
reports (fraction done, what is done); sparse matrices stored as three flat datasets
(`csr_arrays`, `csr_from`); `touched_zeros`, arrays that multi-threaded BLAS calls then fill.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

Arrays = dict[str, np.ndarray]


Progress = Callable[..., None]  # progress(fraction done, what is done, e.g. '3/10 runs')


def no_progress(_: float, __: str = "") -> None:
    return None


def csr_arrays(prefix: str, M: sp.spmatrix) -> Arrays:
    M = sp.csr_matrix(M)
    return {
        f"{prefix}/data": M.data.astype(float),
        f"{prefix}/indices": M.indices.astype(np.int64),
        f"{prefix}/indptr": M.indptr.astype(np.int64),
    }


def csr_from(arrays: Arrays, prefix: str, n: int) -> sp.csr_matrix:
    return sp.csr_matrix(
        (arrays[f"{prefix}/data"], arrays[f"{prefix}/indices"], arrays[f"{prefix}/indptr"]), shape=(n, n)
    )


def touched_zeros(shape: int | tuple[int, ...], *, order: str = "C") -> np.ndarray:
    """A float64 array of zeros whose pages this thread has written. `np.zeros` returns memory
    the kernel maps only on first write; when that write is a multi-threaded BLAS or LAPACK call,
    its threads fault the pages in concurrently, which is slow on some machines (at 935,289 car
    points the ormqr that forms phase 1's row space into such an array took 4.3 s, and 1.1 s
    once the array was written here first). Arrays a BLAS call fills, and buffers it reuses
    (`np.matmul(..., out=)`), are made this way."""
    out = np.empty(shape, order=order)
    out.fill(0.0)
    return out
