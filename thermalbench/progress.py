"""Progress lines for long work (training, a method's run): one line per interval on the logger
``thermalbench.progress``, which the CLI prints to stderr unless ``--quiet``.

A line reads ``train darkslam: step 300/1500 (20%), loss 0.1234, photo 0.0987, 2.14 steps/s, 9m21s left``: what
runs, how far it is, the values the caller passes, the rate over the work done so far and the time left at that
rate. Lines go to a logger, not to a bar, so they read the same in a terminal, a log file and a batch job's output,
and a process that is not the lead one of a distributed run passes ``enabled=False`` and prints nothing.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

LOGGER = "thermalbench.progress"
log = logging.getLogger(LOGGER)


def format_duration(seconds: float) -> str:
    """``42s``, ``9m21s``, ``2h05m``: a duration at the precision a wait is read at."""
    if seconds != seconds or seconds < 0:  # NaN or negative: nothing sensible to say
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def plural(n: int, word: str, many: str | None = None) -> str:
    """``1 event``, ``3 events``: a count with its noun in the right number."""
    return f"{n} {word if n == 1 else (many or word + 's')}"


class Progress:
    """Progress of ``total`` units of ``what`` (``unit`` in the singular: ``step``, ``frame``).

    ``update(done, **values)`` logs a line when ``interval_s`` has passed since the last one, and always at
    ``done == total``; the values are printed as ``name value`` (floats with 4 significant digits).
    """

    def __init__(self, what: str, total: int, unit: str = "step", *, interval_s: float = 10.0,
                 enabled: bool = True, clock: Callable[[], float] = time.monotonic) -> None:
        self.what, self.total, self.unit = what, max(0, int(total)), unit
        self.interval_s, self.enabled, self._clock = interval_s, enabled, clock
        self._t0 = clock()
        self._done0: int | None = None  # the first count seen (a resumed training starts past 0)
        self._last = self._t0
        self.lines = 0

    def line(self, done: int, **values: float) -> str:
        """The line ``update`` logs for ``done`` units and ``values``."""
        elapsed = self._clock() - self._t0
        start = self._done0 if self._done0 is not None else 0
        rate = (done - start) / elapsed if elapsed > 0 and done > start else 0.0
        pct = f" ({100 * done / self.total:.0f}%)" if self.total else ""
        parts = [f"{self.what}: {self.unit} {done}/{self.total}{pct}"]
        parts += [f"{k.replace('_', ' ')} {v:.4g}" for k, v in values.items()]
        if rate > 0:
            parts.append(f"{rate:.3g} {self.unit}s/s")
        if done >= self.total:
            parts.append(f"done in {format_duration(elapsed)}")
        elif rate > 0:
            parts.append(f"{format_duration((self.total - done) / rate)} left")
        return ", ".join(parts)

    def update(self, done: int, **values: float) -> None:
        if self._done0 is None:
            self._done0 = max(0, done - 1)
        if not self.enabled:
            return
        now = self._clock()
        if done < self.total and now - self._last < self.interval_s:
            return
        self._last = now
        self.lines += 1
        log.info("%s", self.line(done, **values))


def attach_cli_handler(quiet: bool) -> None:
    """Print progress lines, bare, on stderr (the CLI calls this; a library user attaches their own)."""
    logger = logging.getLogger(LOGGER)
    logger.propagate = False
    for h in list(logger.handlers):
        if getattr(h, "_thermalbench_cli", False):
            logger.removeHandler(h)
    if quiet:
        logger.setLevel(logging.WARNING)
        return
    handler = logging.StreamHandler()
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._thermalbench_cli = True  # type: ignore[attr-defined]
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)


__all__ = ["LOGGER", "Progress", "attach_cli_handler", "format_duration", "plural"]
