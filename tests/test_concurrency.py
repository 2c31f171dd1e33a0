"""thermalbench.concurrency.prefetched: order, errors at their item, early close, and the overlap it exists for."""

from __future__ import annotations

import threading

import pytest

from thermalbench.concurrency import prefetched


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
