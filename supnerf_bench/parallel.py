"""Order-preserving process pools: the same results whatever the worker count."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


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
        with ctx.Pool(processes=min(workers, len(items))) as pool:
            for result in pool.imap(fn, items, chunksize=1):
                yield result
                bar.update()
    finally:
        bar.close()
