"""The benchmark suite's worker processes (app/suite.py) and numba's threads."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numba
import numpy as np


@numba.njit(parallel=True, cache=False)
def _parallel_sum(x: np.ndarray) -> float:
    total = 0.0
    for i in numba.prange(x.size):
        total += x[i]
    return total


def _compile_in_worker(_: int) -> tuple[int, float]:
    """A worker's set-up, a parallel kernel (numba's threads start), then a function
    compiled for the first time (as the pipeline's kernels are on a fresh checkout, with
    numba's cache empty, while a sequence is estimated)."""
    from app.suite import one_numba_thread

    one_numba_thread()
    first = _parallel_sum(np.ones(8))

    @numba.njit(cache=False)
    def fresh(x: np.ndarray) -> float:
        return float(x.sum() * 2.0)

    return numba.get_num_threads(), first + fresh(np.ones(4))


def test_worker_compiles_after_its_numba_threads_started() -> None:
    """A suite worker runs numba on one thread and can still compile once numba's threads
    run. Setting NUMBA_NUM_THREADS in the worker instead, after numba was imported, left
    numba on every core, and a compile after threads loaded from numba's cache had started
    failed: 'Cannot set NUMBA_NUM_THREADS to a different value once the threads have
    been launched' (`vfs evaluate-suite` at 547eb25 from a fresh copy)."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        threads, value = pool.submit(_compile_in_worker, 0).result()
    assert threads == 1
    assert value == 16.0
