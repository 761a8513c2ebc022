"""Matrix products for the per-frame path that stay on the calling thread.

OpenBLAS spreads a product over its threads once m*n*k passes about 262144 (and gemv
above m*n = 9216). The per-frame products here are 0.5-2 Mflop, where threading gains
nothing; on a loaded 2-core machine (the simulator, CI, other processes) the threads
then wait for cores and one 0.1 ms product took 32 ms. Splitting the rows into blocks
below the threshold keeps every block single-threaded, whatever the environment's
OMP/OPENBLAS_NUM_THREADS, for a few microseconds of loop overhead.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
_SINGLE_THREAD_FLOPS = 200_000  # below OpenBLAS's GEMM threading threshold (262144)


def rows_matmul(a: F32, b: F32) -> F32:
    """a (N, k) @ b (k, n) in row blocks small enough for BLAS to stay single-threaded."""
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    n_out = b.shape[1]
    if n_out == 1:  # a matrix-vector product would take gemv's far lower threshold
        return rows_matmul(a, np.concatenate([b, b], axis=1))[:, :1]
    rows = max(1, _SINGLE_THREAD_FLOPS // max(1, a.shape[1] * n_out))
    if len(a) <= rows:
        return a @ b
    out = np.empty((len(a), n_out), dtype=np.float32)
    for i in range(0, len(a), rows):
        np.matmul(a[i: i + rows], b, out=out[i: i + rows])
    return out


def inner_matmul(a: F32, b: F32) -> F32:
    """a.T @ b for a (N, m), b (N, n) with long N (e.g. pooling over grid cells), summed
    over row blocks small enough for BLAS to stay single-threaded."""
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    rows = max(1, _SINGLE_THREAD_FLOPS // max(1, a.shape[1] * b.shape[1]))
    if len(a) <= rows:
        return a.T @ b
    out = np.zeros((a.shape[1], b.shape[1]), dtype=np.float32)
    for i in range(0, len(a), rows):
        out += a[i: i + rows].T @ b[i: i + rows]
    return out
