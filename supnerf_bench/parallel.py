"""Order-preserving process pools: the same results whatever the worker count."""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

from threadpoolctl import threadpool_limits
from tqdm import tqdm

_LIMITS: list = []

T = TypeVar("T")
R = TypeVar("R")


def tune_worker_process() -> None:
    """Settings for a process that crunches numpy arrays beside other such processes.

    One BLAS thread: the workers already fill the cores and the small matrix products
    of the ray caster gain nothing from threads, which would only contend. And glibc
    keeps freed large blocks instead of returning them to the kernel, which otherwise
    costs a page fault per page for every large temporary array.
    """
    if not _LIMITS:
        _LIMITS.append(threadpool_limits(limits=1))
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL("libc.so.6")
            libc.mallopt(-3, 1 << 30)  # M_MMAP_THRESHOLD
            libc.mallopt(-1, 1 << 30)  # M_TRIM_THRESHOLD
        except (OSError, AttributeError):  # not glibc: only speed depends on it
            pass


def map_in_order(
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int = 1,
    desc: str | None = None,
    progress: bool = True,
) -> Iterator[R]:
    """Yield ``fn(item)`` for each item, in input order, using ``workers`` processes.

    ``fn`` must be a module-level function (it is pickled). With ``workers <= 1``
    everything runs in this process, which keeps tracebacks simple.
    """
    items = list(items)
    bar = tqdm(total=len(items), desc=desc, disable=not progress, leave=False)
    try:
        if workers <= 1 or len(items) <= 1:
            for item in items:
                yield fn(item)
                bar.update()
            return
        ctx = mp.get_context("fork")
        with ctx.Pool(processes=min(workers, len(items)), initializer=tune_worker_process) as pool:
            for result in pool.imap(fn, items, chunksize=1):
                yield result
                bar.update()
    finally:
        bar.close()
