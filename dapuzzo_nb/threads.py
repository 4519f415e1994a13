"""Threads for the numba kernels: every kernel releases the GIL (``nogil=True``), so chunks of work run in a
thread pool instead of numba's ``parallel=True`` (no parallel code to compile; the same serial kernel serves one
point or a million).

The number of threads is numba's (``NUMBA_NUM_THREADS``, or :func:`numba.set_num_threads`), so a Dask worker or a
user limits every step in one place. One pool per thread count lives for the process (no thread start per call);
work submitted from inside a pool thread runs serially in that thread (nested calls never wait on the pool they
run in, and never oversubscribe the cores).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numba

_local = threading.local()
_pools: dict[int, ThreadPoolExecutor] = {}
_pools_lock = threading.Lock()


def _after_fork_in_child() -> None:
    # a fork (the resident process of cli.resident) keeps only the forking thread: the pools' threads are gone
    global _pools_lock
    _pools.clear()
    _pools_lock = threading.Lock()


os.register_at_fork(after_in_child=_after_fork_in_child)


def thread_count() -> int:
    """Threads the kernels may use: numba's current thread count (>= 1)."""
    return max(1, int(numba.get_num_threads()))


def _mark_serial() -> None:
    _local.serial = True


def _in_pool() -> bool:
    return getattr(_local, "serial", False)


def _pool(threads: int) -> ThreadPoolExecutor:
    with _pools_lock:
        pool = _pools.get(threads)
        if pool is None:
            pool = _pools[threads] = ThreadPoolExecutor(
                max_workers=threads, thread_name_prefix="dapuzzo", initializer=_mark_serial
            )
        return pool


def run_chunks(fn, n: int, *, min_chunk: int = 256, chunks_per_thread: int = 4) -> None:
    """Call ``fn(lo, hi)`` for consecutive row ranges covering 0..n, in the thread pool when it pays.

    Ranges have at least ``min_chunk`` rows; with several threads there are about ``chunks_per_thread`` ranges
    per thread (uneven work per row evens out)."""
    if n <= 0:
        return
    threads = thread_count()
    n_chunks = max(1, min(threads * chunks_per_thread, n // max(1, min_chunk)))
    if threads == 1 or n_chunks == 1 or _in_pool():
        fn(0, n)
        return
    bounds = [round(k * n / n_chunks) for k in range(n_chunks + 1)]
    pool = _pool(threads)
    for f in [pool.submit(fn, lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]:
        f.result()


def run_tasks(tasks) -> list:
    """Run the zero-argument callables ``tasks`` in the thread pool and return their results in order; kernels
    they call run serially inside them (the tasks are the parallel grain). Serial with one thread or when called
    from a pool thread."""
    tasks = list(tasks)
    threads = thread_count()
    if threads == 1 or len(tasks) <= 1 or _in_pool():
        return [t() for t in tasks]
    pool = _pool(threads)
    return [f.result() for f in [pool.submit(t) for t in tasks]]


__all__ = ["thread_count", "run_chunks", "run_tasks"]
