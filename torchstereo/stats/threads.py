"""One intra-op CPU thread for the small operations of a streaming pass.

On a CPU with few cores that other processes share, an operator that PyTorch runs on two
threads waits until the second thread is scheduled: after an idle spell that thread sleeps,
and waking it while another process holds the core can cost milliseconds. A projection onto a
few channels or the rank update of a small scatter takes microseconds to a few milliseconds
on one thread, so for them the wake-up dominates. :func:`one_thread` runs a block on one
thread and restores the count afterwards; nested uses cost nothing.
"""

from __future__ import annotations

import contextlib
import importlib
import sys
import threading
from collections.abc import Callable, Iterator
from typing import TypeVar

import torch

__all__ = ["Beside", "import_beside", "one_thread", "threads_available"]

_STATE = threading.local()

T = TypeVar("T")


@contextlib.contextmanager
def one_thread(enabled: bool = True) -> Iterator[None]:
    """Within: ``torch.set_num_threads(1)`` when ``enabled``, the previous count restored on
    exit (also on an exception). Thread counts do not change any value computed on one
    thread; a reduction split between threads may differ from it by round-off."""
    threads = torch.get_num_threads()
    if not enabled or threads == 1:
        yield
        return
    torch.set_num_threads(1)
    _STATE.lowered_from = threads
    try:
        yield
    finally:
        _STATE.lowered_from = None
        torch.set_num_threads(threads)


def threads_available() -> int:
    """The intra-op threads this thread may use: PyTorch's count, or inside :func:`one_thread`
    the count it lowered (what a thread started beside the block may take the rest of)."""
    return getattr(_STATE, "lowered_from", None) or torch.get_num_threads()


class import_beside:  # noqa: N801 (used as a call: ``import_beside("scipy.optimize").join()``)
    """Import the module ``name`` on a second thread, started now, while the calling thread
    computes something that releases the interpreter (a factorisation on one core).

    :meth:`join` waits for it; call it before the module is used. Another thread may import
    at the same time (the import system locks each module, so a module both need is imported
    once, and the other waits for it). A module already imported starts no thread, and an
    import that fails there is left to the calling thread's own import, which raises where it
    is.
    """

    def __init__(self, name: str) -> None:
        self._thread: threading.Thread | None = None
        if name not in sys.modules:
            self._thread = threading.Thread(target=self._load, args=(name,), daemon=True)
            self._thread.start()

    @staticmethod
    def _load(name: str) -> None:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 (the caller's own import reports it)
            pass

    def join(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None


class Beside:
    """``function()`` computed on a second thread, started when it is made, while the calling
    thread computes something else on one core.

    It starts only when ``start`` holds and the caller runs on one thread that
    :func:`one_thread` lowered from two or more (a process limited to one thread,
    ``OMP_NUM_THREADS=1``, keeps to one); the second thread runs ``function`` on one thread as
    well, so that its value is the same bit for bit as when :meth:`result` computes it where it
    is needed, which it does when no thread started or ``function`` raised there (so that
    the error is raised here).
    """

    def __init__(self, function: Callable[[], T], *, start: bool = True) -> None:
        self._function = function
        self._value: T | None = None
        self._done = False
        self._thread: threading.Thread | None = None
        if start and torch.get_num_threads() == 1 and threads_available() > 1:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    @property
    def started(self) -> bool:
        """Whether a second thread is computing it (or did)."""
        return self._thread is not None

    def _run(self) -> None:
        with one_thread():  # (a new thread starts with torch's default count)
            try:
                self._value, self._done = self._function(), True
            except Exception:  # noqa: BLE001 (result() computes it again, and raises, here)
                pass

    def wait(self) -> None:
        """Wait for the second thread, if one started (nothing is computed here)."""
        if self._thread is not None:
            self._thread.join()

    def result(self) -> T:
        """The value of ``function()``."""
        self.wait()
        if not self._done:
            self._value, self._done = self._function(), True
        return self._value
