"""thermalbench.concurrency: prefetched and ordered_map keep the order, raise an error at its item, stop when closed."""

from __future__ import annotations

import multiprocessing
import threading

import pytest

from thermalbench.concurrency import ordered_map, prefetched


def _threads(prefix: str) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith(prefix)]


@pytest.mark.parametrize("ahead", [1, 2, 5])
def test_items_come_in_order_and_all_of_them(ahead):
    assert list(prefetched(range(50), ahead=ahead, name="t-order")) == list(range(50))
    assert list(prefetched([], ahead=ahead)) == []
    assert not _threads("t-order")


def test_an_error_while_producing_is_raised_at_its_item():
    def items():
        yield from range(3)
        raise OSError("frame 3: cannot read it")

    got = []
    with pytest.raises(OSError, match="frame 3: cannot read it"):
        for x in prefetched(items(), ahead=2):
            got.append(x)
    assert got == [0, 1, 2]


def test_closing_early_stops_the_thread_without_running_ahead():
    produced = []

    def items():
        for i in range(1000):
            produced.append(i)
            yield i

    it = prefetched(items(), ahead=3, name="t-close")
    assert [next(it) for _ in range(4)] == [0, 1, 2, 3]
    it.close()
    assert not _threads("t-close") and len(produced) <= 4 + 3


def test_the_next_item_is_produced_while_the_consumer_holds_this_one():
    produced_ahead = threading.Event()

    def items():
        yield 0
        produced_ahead.set()  # reached while the consumer has item 0 and has not asked for item 1
        yield 1

    it = prefetched(items(), ahead=2)
    assert next(it) == 0
    assert produced_ahead.wait(timeout=30)
    assert list(it) == [1]


def test_ahead_below_one_is_refused():
    with pytest.raises(ValueError, match="prefetched: ahead must be >= 1, got 0"):
        next(prefetched(range(3), ahead=0))


# ordered_map: module-level functions, as the worker processes need them to pickle
_SCALE = 1


def _set_scale(k: int) -> None:
    global _SCALE
    _SCALE = k


def _scaled(x: int) -> int:
    if x == 7:
        raise ArithmeticError("item 7: no")
    return x * _SCALE


@pytest.mark.parametrize("jobs", [1, 2])
def test_ordered_map_keeps_the_order_and_runs_the_initializer_in_each_worker(jobs):
    got = list(ordered_map(_scaled, range(7), jobs, ahead=3, initializer=_set_scale, initargs=(10,)))
    assert got == [0, 10, 20, 30, 40, 50, 60]
    _set_scale(1)


@pytest.mark.parametrize("jobs", [1, 2])
def test_ordered_map_raises_an_error_at_its_item_and_closes_early(jobs):
    got = []
    with pytest.raises(ArithmeticError, match="item 7: no"):
        for x in ordered_map(_scaled, range(20), jobs):
            got.append(x)
    assert got == list(range(7))
    it = ordered_map(_scaled, range(1000), jobs, ahead=2)
    assert [next(it), next(it)] == [0, 1]
    it.close()  # the pool shuts down; nothing is left running
    assert not [p for p in multiprocessing.active_children() if p.is_alive()]


def test_ordered_map_refuses_no_jobs():
    with pytest.raises(ValueError, match=r"ordered_map: jobs and ahead must be >= 1, got 0 and None"):
        next(ordered_map(_scaled, range(3), 0))
