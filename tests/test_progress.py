"""Progress lines: their wording, their interval, and that a process that is not the lead prints none."""

from __future__ import annotations

import logging

import pytest

from thermalbench.progress import LOGGER, Progress, format_duration, plural


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.mark.parametrize(("seconds", "text"), [(0, "0s"), (42.4, "42s"), (59.6, "1m00s"), (561, "9m21s"),
                                               (7500, "2h05m"), (float("nan"), "?"), (-1, "?")])
def test_durations_read_at_the_precision_a_wait_is_read_at(seconds, text):
    assert format_duration(seconds) == text


def test_counts_take_their_noun_in_the_right_number():
    assert plural(1, "event") == "1 event" and plural(3, "event") == "3 events" and plural(0, "loop") == "0 loops"
    assert plural(2, "day", "days") == "2 days"


def test_a_line_says_what_how_far_the_values_the_rate_and_the_time_left():
    clock = Clock()
    p = Progress("train darkslam", 1500, "step", clock=clock)
    p.update(1, loss=0.5)  # starts the count
    clock.t += 150
    assert p.line(300, loss=0.123456, photo=0.0987) == (
        "train darkslam: step 300/1500 (20%), loss 0.1235, photo 0.0987, 2 steps/s, 10m00s left")
    clock.t += 600
    assert p.line(1500).endswith("done in 12m30s")


def test_a_resumed_count_rates_only_the_work_done_here():
    clock = Clock()
    p = Progress("train darkslam", 200, "step", clock=clock)
    p.update(101)  # resumed at step 100
    clock.t += 50
    # 50 steps in 50 s here, not 150: the 100 before the resume were done by an earlier process
    assert p.line(150) == "train darkslam: step 150/200 (75%), 1 steps/s, 50s left"


def test_lines_come_once_per_interval_and_always_at_the_end(caplog):
    clock = Clock()
    p = Progress("run x on s", 10, "frame", interval_s=10.0, clock=clock)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        for k in range(1, 11):
            clock.t += 3.0
            p.update(k)
    lines = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert len(lines) == 3 == p.lines  # at 12 s, 24 s, and the last frame
    assert lines[-1].startswith("run x on s: frame 10/10 (100%)") and "done in 30s" in lines[-1]


def test_a_process_that_is_not_the_lead_prints_nothing(caplog):
    p = Progress("train darkslam", 2, enabled=False)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        p.update(1)
        p.update(2)
    assert p.lines == 0 and not [r for r in caplog.records if r.name == LOGGER]
