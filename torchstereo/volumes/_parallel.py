"""Data parallelism over the volumes of a batch on CPU threads.

While a background samples a batch (:func:`volume_threads`), PyTorch's intra-op parallelism is
switched off (``torch.set_num_threads(1)``, restored afterwards) and :func:`parallel_chunks`
splits the volumes between that many Python threads instead, each running single-threaded
operators on its own contiguous range. Many small multi-threaded operators would meet at an
OpenMP barrier after every call, and OpenMP threads left spinning between calls compete with
the work; both are slow, and very slow when another process holds one of the cores. PyTorch
releases the GIL inside its operators, and every volume has its own generator, so the split
does not change any volume.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import torch

__all__ = ["parallel_chunks", "volume_threads"]

_LOCK = threading.Lock()
_STATE = threading.local()
_POOL: dict[str, object] = {"pool": None, "workers": 0, "pid": None}


def _pool(workers: int) -> ThreadPoolExecutor:
    """A persistent thread pool (threads start once; a forked child builds its own)."""
    if _POOL["pool"] is None or _POOL["workers"] != workers or _POOL["pid"] != os.getpid():
        _POOL.update(pool=ThreadPoolExecutor(max_workers=workers), workers=workers, pid=os.getpid())
    return _POOL["pool"]


@contextlib.contextmanager
def volume_threads() -> Iterator[int]:
    """Within: intra-op threads 1, and :func:`parallel_chunks` uses the previous thread count."""
    workers = getattr(_STATE, "workers", None)
    if workers is not None:  # nested
        yield workers
        return
    with _LOCK:
        workers = torch.get_num_threads()
        torch.set_num_threads(1)
        _STATE.workers = workers
        try:
            yield workers
        finally:
            _STATE.workers = None
            torch.set_num_threads(workers)


def parallel_chunks(fn: Callable[[int, int], object], n: int, *, min_per_worker: int = 4) -> list:
    """``[fn(lo, hi) for each contiguous chunk of range(n)]``, one chunk per worker thread.

    Inside :func:`volume_threads` the workers are the thread count it saved (at most
    ``n // min_per_worker``); outside, or with one worker, ``fn(0, n)`` runs in the caller.
    """
    threads = getattr(_STATE, "workers", None) or 1
    workers = max(1, min(threads, n // max(1, min_per_worker)))
    if workers == 1:
        return [fn(0, n)]
    bounds = [(n * w // workers, n * (w + 1) // workers) for w in range(workers)]

    def task(lo: int, hi: int):
        # OpenMP thread counts are per thread: 1 here too, or MKL/OpenMP would start a team.
        torch.set_num_threads(1)
        # a stage that splits its own work inside this one (volume_threads, parallel_chunks)
        # runs it here, in this worker, instead of waiting for the lock the caller holds
        _STATE.workers = 1
        return fn(lo, hi)

    futures = [_pool(threads).submit(task, lo, hi) for lo, hi in bounds]
    return [future.result() for future in futures]
