"""What the benchmarks print about the machine: cores, and the CPU time and hypervisor steal of a run.

On a shared virtual machine another guest can take a large share of the cores ("steal"); the wall
time of a run then says little on its own, so each figure comes with the CPU seconds the run used
and the steal measured over it (from ``/proc/stat``).
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass


def describe() -> str:
    """``x86_64, 2 cores, AMD EPYC (family 23 model 49)``: the CPU's model too, where /proc/cpuinfo gives it. A
    virtual machine's host can change between runs, and so can what its cores do per cycle: ``bench_darkslam.py``'s
    int8 encoders ran 1.7-1.9x as fast on the development VM's host of 2026-12-17 as on that of 2026-12-18, at the
    same fp32 speed and with the same flags (benchmarks/README.md)."""
    base = f"{platform.machine()}, {os.cpu_count()} cores"
    info: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break  # the first CPU's block is enough
                k, _, v = line.partition(":")
                info.setdefault(k.strip(), v.strip())
    except OSError:
        return base
    name = info.get("model name")
    if not name:
        return base
    if "cpu family" in info and "model" in info:
        name += f" (family {info['cpu family']} model {info['model']})"
    return f"{base}, {name}"


def _steal() -> tuple[int, int]:
    """(steal, total) jiffies over all CPUs; (0, 0) where /proc/stat is absent."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


@dataclass
class Span:
    wall_s: float
    cpu_s: float  # user + system of this process and its reaped children
    steal_pct: float  # share of all CPUs' time taken by the hypervisor during the span

    def __str__(self) -> str:
        return f"{self.wall_s:.1f} s wall, {self.cpu_s:.1f} CPU s, steal {self.steal_pct:.0f} %"


class Meter:
    """``with Meter() as m: ...`` then ``m.span``."""

    def __enter__(self) -> Meter:
        self._t, self._c, self._s = time.perf_counter(), _cpu(), _steal()
        return self

    def __exit__(self, *exc: object) -> None:
        s1 = _steal()
        total = s1[1] - self._s[1]
        self.span = Span(time.perf_counter() - self._t, _cpu() - self._c,
                         100.0 * (s1[0] - self._s[0]) / total if total > 0 else 0.0)


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system
