"""Order-preserving process pools: the same results whatever the worker count."""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import pickle
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import TypeVar

from threadpoolctl import threadpool_limits
from tqdm import tqdm

_LIMITS: list = []

T = TypeVar("T")
R = TypeVar("R")


def tune_worker_process() -> None:
    """Settings for a process that crunches numpy arrays beside other such processes.

    One BLAS thread (and one torch thread): the workers already fill the cores and the small
    matrix products of the ray caster gain nothing from threads, which would only contend; and
    :func:`keep_freed_memory`. For the process's lifetime: a worker's own, never a caller's (there,
    :func:`single_threaded`).
    """
    if not _LIMITS:
        _LIMITS.append(threadpool_limits(limits=1))
        torch = sys.modules.get("torch")  # one intra-op thread too, where the work is torch's
        if torch is not None:
            torch.set_num_threads(1)
        end_with_parent()
    keep_freed_memory()


def end_with_parent(poll_seconds: float = 1.0) -> None:
    """End this worker when the process that started it dies (a ``kill -9`` of the command): else it would
    wait on its parent's pipes forever, holding its memory. Linux: the kernel's parent-death signal; every
    system: a daemon thread that exits once the parent pid changes (the orphan is adopted)."""
    import multiprocessing
    import os
    import threading
    import time

    # The pid of the process that started this one, as multiprocessing recorded it at the start (the
    # parent may already have died, while torch was being imported: getppid() would then be the reaper's).
    started_by = multiprocessing.parent_process()
    parent = started_by.pid if started_by is not None and started_by.pid else os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import signal

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll_seconds)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="end-with-parent", daemon=True).start()


def keep_freed_memory() -> None:
    """glibc keeps freed large blocks instead of returning them to the kernel (else every large
    temporary array costs a page fault per page). Only speed depends on it."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6")
            libc.mallopt(-3, 1 << 30)  # M_MMAP_THRESHOLD
            libc.mallopt(-1, 1 << 30)  # M_TRIM_THRESHOLD
        except (OSError, AttributeError):  # not glibc: only speed depends on it
            pass


@contextmanager
def single_threaded() -> Iterator[None]:
    """One BLAS and one torch thread inside the block, in this process (work that runs here as one of
    its own workers would), and the caller's thread counts back after it: a library call must not
    leave the caller's later torch work on one thread."""
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    with threadpool_limits(limits=1):
        if torch is not None:
            torch.set_num_threads(1)
        try:
            yield
        finally:
            if torch is not None and threads is not None:
                torch.set_num_threads(threads)


def tune_torch_worker_process() -> None:
    """:func:`tune_worker_process` for a worker that runs torch, started fresh (``spawn``): torch is
    imported here so that its one intra-op thread is set before any of its work."""
    import torch

    tune_worker_process()
    torch.set_num_threads(1)


class WorkerError(RuntimeError):
    """A worker process that failed in a way its exception cannot describe across the process boundary:
    it ended abruptly (killed, out of memory) or raised an exception that does not pickle."""


def _guarded(fn: Callable[[T], R], item: T) -> R:
    """``fn(item)`` in a worker; an exception that would not survive the trip back is replaced.

    The pool pickles a worker's exception and unpickles it in the parent; one that fails to
    unpickle there killed multiprocessing's result thread, and the parent waited forever. Here
    the round trip is tried in the worker, so the parent receives either the exception itself
    (the same type and message as with one worker) or a :class:`WorkerError` that names it.
    """
    try:
        return fn(item)
    except Exception as exc:
        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:
            raise WorkerError(f"{type(exc).__name__}: {exc}") from None
        raise


def map_in_order(
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int = 1,
    desc: str | None = None,
    progress: bool = True,
    start_method: str = "fork",
    initializer: Callable[[], None] = tune_worker_process,
) -> Iterator[R]:
    """Yield ``fn(item)`` for each item, in input order, using ``workers`` processes.

    ``start_method``: ``fork`` (the workers inherit what the parent loaded) or ``spawn`` (fresh
    interpreters), which torch work needs: a child forked after the parent ran a multi-threaded
    OpenMP region (libgomp) waits forever in its first parallel region. ``initializer`` runs once
    in each worker.

    ``fn`` must be a module-level function (it is pickled). With ``workers <= 1``
    everything runs in this process, which keeps tracebacks simple. A worker's exception is
    raised here as it was raised there (the first in input order), and the work not yet started
    is cancelled; a worker that dies raises :class:`WorkerError` instead of hanging the pool.
    """
    items = list(items)
    bar = tqdm(total=len(items), desc=desc, disable=not progress, leave=False)
    try:
        if workers <= 1 or len(items) <= 1:
            for item in items:
                yield fn(item)
                bar.update()
            return
        ctx = mp.get_context(start_method)
        pool = ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=ctx, initializer=initializer)
        try:
            futures = [pool.submit(_guarded, fn, item) for item in items]
            for future in futures:
                try:
                    result = future.result()
                except BrokenProcessPool:
                    raise WorkerError(
                        "a worker process ended abruptly (killed, or out of memory?); "
                        "rerun with --workers 1 to see where"
                    ) from None
                yield result
                bar.update()
        finally:
            # Work not yet started is cancelled (an error, or the caller stopped); the few items
            # already running finish before this returns, so nothing writes after the caller
            # has given up its output (and its lock).
            pool.shutdown(wait=True, cancel_futures=True)
    finally:
        bar.close()
