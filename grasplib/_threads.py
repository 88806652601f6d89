"""A loop over independent items run in a few threads, results in item order."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

__all__ = ["in_threads"]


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
