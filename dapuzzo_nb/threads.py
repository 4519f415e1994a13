"""Threads for the numba kernels: every kernel releases the GIL (``nogil=True``), so chunks of work run in a
thread pool instead of numba's ``parallel=True`` (no parallel code to compile; the same serial kernel serves one
point or a million).

The number of threads is numba's (``NUMBA_NUM_THREADS``, or :func:`numba.set_num_threads`), so a Dask worker or a
user limits every step in one place.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numba


def thread_count() -> int:
    """Threads the kernels may use: numba's current thread count (>= 1)."""
    return max(1, int(numba.get_num_threads()))


def run_chunks(fn, n: int, *, min_chunk: int = 256, chunks_per_thread: int = 4) -> None:
    """Call ``fn(lo, hi)`` for consecutive row ranges covering 0..n, in a thread pool when it pays.

    Ranges have at least ``min_chunk`` rows; with several threads there are about ``chunks_per_thread`` ranges
    per thread (uneven work per row evens out)."""
    if n <= 0:
        return
    threads = thread_count()
    n_chunks = max(1, min(threads * chunks_per_thread, n // max(1, min_chunk)))
    if threads == 1 or n_chunks == 1:
        fn(0, n)
        return
    bounds = [round(k * n / n_chunks) for k in range(n_chunks + 1)]
    with ThreadPoolExecutor(max_workers=min(threads, n_chunks)) as pool:
        for f in [pool.submit(fn, lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]:
            f.result()


__all__ = ["thread_count", "run_chunks"]
