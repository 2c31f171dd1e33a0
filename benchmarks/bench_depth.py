"""Benchmark: depth-gt frames/s with 11-sweep accumulation, against the floor of reading the sweeps.

Usage: ``python benchmarks/bench_depth.py DATASET/SEQUENCE`` (e.g. the demo's
``demo/dataset/synth_day_01`` after ``make demo``). The floor, measured in the same run, reads every
frame's LiDAR file; the figure printed is the whole verb (deskew, projection of 11 sweeps, filters,
three PNGs per frame).
"""

from __future__ import annotations

import os
import platform
import resource
import sys
import time
from pathlib import Path

from thermalbench.dataset import Sequence
from thermalbench.groundtruth.depth import DepthConfig, depth_sequence


def main() -> None:
    root = Path(sys.argv[1])
    seq = Sequence(root)
    t0 = time.perf_counter()
    n = sum(seq.lidar(i) is not None for i in range(len(seq)))
    t_floor = time.perf_counter() - t0
    res = depth_sequence(root, DepthConfig())
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    w, h = seq.calib.thermal.width, seq.calib.thermal.height
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; {len(seq)} frames at {w}x{h}, {n} sweeps")
    print(f"floor (read every sweep file): {t_floor:.2f} s")
    print(f"depth-gt (11 sweeps): {res.elapsed_s:.1f} s for {res.frames_with_depth} frames with depth, "
          f"{res.frames_with_depth / res.elapsed_s:.1f} frames/s; peak RSS {rss:.0f} MiB")


if __name__ == "__main__":
    main()
