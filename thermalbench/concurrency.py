"""Overlapping I/O with computation: an iterator advanced by a background thread, a few items ahead."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
_END = object()


def prefetched(items: Iterable[T], ahead: int = 2, name: str = "prefetch") -> Iterator[T]:
    """``items`` in order, produced by one background thread up to ``ahead`` items before they are consumed.

    Worth it where producing an item releases the GIL (``cv2.imread``, file reads, numba ``nogil`` kernels) and
    consuming it is computation of its own: on two cores the two then overlap. An exception raised while
    producing an item is raised here, at that item; closing the iterator early stops the thread after the item
    it is producing.

    Raises:
        ValueError: ``ahead`` is below 1.
    """
    if ahead < 1:
        raise ValueError(f"prefetched: ahead must be >= 1, got {ahead}")
    it = iter(items)
    pool = ThreadPoolExecutor(1, thread_name_prefix=name)  # one thread: the nexts run one after another, in order
    pending: deque[Future[object]] = deque(pool.submit(next, it, _END) for _ in range(ahead))
    try:
        while True:
            item = pending.popleft().result()
            if item is _END:
                return
            pending.append(pool.submit(next, it, _END))
            yield item  # type: ignore[misc]
    finally:
        for f in pending:
            f.cancel()
        pool.shutdown(wait=True)
