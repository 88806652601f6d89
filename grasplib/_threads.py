"""Threads: a loop over independent items run in a few threads (results in item order), and BLAS kept to
one thread where grasplib runs its own."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

__all__ = ["in_threads", "one_blas_thread"]


@contextmanager
def one_blas_thread():
    """Limit the BLAS libraries loaded (numpy's and scipy's OpenBLAS, or MKL) to one thread inside the block.

    The query runs its own threads (poses, checks, hulls; ``params.workers``); BLAS's thread pools on top of
    them oversubscribe the cores and spin-wait between the many small products: a CLI query of the windex
    bottle against the 10k replica library used 3.3-3.5 user CPU-s with them and 2.85-2.94 without (wall
    2.54-2.61 -> 2.40-2.47 s), with the same answers on the 21 unseen YCB scans. As scikit-learn's KMeans does,
    the limit is process-wide while the block runs and restored after it (threadpoolctl).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def in_threads(fn, n: int, workers: int, name: str = "grasplib-worker") -> list:
    """``[fn(0), fn(1), ..., fn(n - 1)]``, computed in ``min(workers, n)`` threads when that is more than one.

    For items that are independent of each other (each call reads only structures built before and writes
    only its own result): the results are then those of the loop, in its order, whatever the thread count.
    The first error raised by a call is raised here.

    Parameters
    ----------
    fn : callable of one int (the item's index)
    n : number of items
    workers : threads at most (<= 1: the calling thread runs the loop)
    name : prefix of the threads' names (what a profiler shows)

    Returns
    -------
    list of n results, in item order
    """
    workers = min(int(workers), int(n))
    if workers <= 1:
        return [fn(i) for i in range(n)]
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name) as pool:
        return list(pool.map(fn, range(n)))
