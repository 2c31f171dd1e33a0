"""Overlapping work: an iterator advanced by a background thread a few items ahead (:func:`prefetched`), and a
function mapped over items in worker processes with the results in order (:func:`ordered_map`)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Generator, Iterable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from itertools import islice
from typing import Any, TypeVar

T = TypeVar("T")
A = TypeVar("A")
R = TypeVar("R")
_END = object()


def prefetched(items: Iterable[T], ahead: int = 2, name: str = "prefetch") -> Generator[T, None, None]:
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


def ordered_map(fn: Callable[[A], R], items: Iterable[A], jobs: int, ahead: int | None = None,
                initializer: Callable[..., object] | None = None, initargs: tuple[Any, ...] = ()) -> Generator[R, None, None]:
    """``fn`` over ``items`` in ``jobs`` worker processes, the results in the items' order, at most ``ahead``
    (default ``4 * jobs``) in flight, so memory stays bounded; with ``jobs`` 1 in this process, one by one.

    ``fn`` must pickle (a module-level function, or a ``functools.partial`` of one): it is sent with every item,
    so large shared inputs go to ``initializer(*initargs)``, which runs once in each worker (and once here when
    ``jobs`` is 1). An exception raised by ``fn`` is raised here at its item; closing the iterator early cancels
    what has not started.

    Raises:
        ValueError: ``jobs`` or ``ahead`` below 1.
    """
    if jobs < 1 or (ahead is not None and ahead < 1):
        raise ValueError(f"ordered_map: jobs and ahead must be >= 1, got {jobs} and {ahead}")
    if jobs == 1:
        if initializer is not None:
            initializer(*initargs)
        yield from map(fn, items)
        return
    it = iter(items)
    with ProcessPoolExecutor(jobs, initializer=initializer, initargs=initargs) as pool:
        pending: deque[Future[R]] = deque(pool.submit(fn, x) for x in islice(it, ahead or 4 * jobs))
        try:
            while pending:
                result = pending.popleft().result()
                pending.extend(pool.submit(fn, x) for x in islice(it, 1))
                yield result
        finally:
            for f in pending:
                f.cancel()
