"""The thread pool behind the kernels: chunks cover every row once, tasks keep their order, nested work runs
serially in the pool's own threads (no deadlock, no oversubscription), and errors reach the caller."""

import threading

import numba
import numpy as np
import pytest

from dapuzzo_nb.threads import run_chunks, run_tasks


@pytest.fixture
def two_threads():
    old = numba.get_num_threads()
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
    yield numba.get_num_threads()
    numba.set_num_threads(old)


def test_chunks_cover_every_row_once(two_threads):
    hits = np.zeros(10_001, int)
    lock = threading.Lock()

    def fn(lo, hi):
        with lock:
            hits[lo:hi] += 1

    run_chunks(fn, len(hits), min_chunk=100)
    assert (hits == 1).all()


def test_tasks_keep_order_and_nested_chunks_run_in_the_task_thread(two_threads):
    def task(i):
        def run():
            me = threading.get_ident()
            seen = set()
            run_chunks(lambda lo, hi: seen.add(threading.get_ident()), 100_000, min_chunk=10)
            inner = run_tasks([lambda: threading.get_ident()] * 3)
            return i, seen, set(inner), me

        return run

    out = run_tasks(task(i) for i in range(6))
    assert [o[0] for o in out] == list(range(6))
    for _, seen, inner, me in out:
        if two_threads > 1:
            assert seen == {me} and inner == {me}


def test_a_failing_task_raises_in_the_caller(two_threads):
    def bad():
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        run_tasks([lambda: 1, bad, lambda: 3])
