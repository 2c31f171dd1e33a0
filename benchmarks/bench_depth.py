"""Benchmark: depth-gt frames/s with 11-sweep accumulation, against the floor of reading the sweeps.

Usage: ``python benchmarks/bench_depth.py DATASET/SEQUENCE`` (e.g. the demo's
``demo/dataset/synth_day_01`` after ``make demo``). The floor, measured in the same run, reads every
frame's LiDAR file; the figures printed, with 1 and 2 worker processes, are the whole verb (deskew, projection of 11 sweeps, filters,
three PNGs per frame).
"""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

from _machine import Meter, describe

from thermalbench.dataset import Sequence
from thermalbench.groundtruth.depth import DepthConfig, depth_sequence


def main() -> None:
    root = Path(sys.argv[1])
    seq = Sequence(root)
    t0 = time.perf_counter()
    n = sum(seq.lidar(i) is not None for i in range(len(seq)))
    t_floor = time.perf_counter() - t0
    w, h = seq.calib.thermal.width, seq.calib.thermal.height
    print(f"machine: {describe()}; {len(seq)} frames at {w}x{h}, {n} sweeps")
    print(f"floor (read every sweep file): {t_floor:.2f} s")
    depth_sequence(root, DepthConfig(), jobs=1)  # compiles (or loads) the numba kernels: not timed
    for jobs in (1, 2):
        with Meter() as m:
            res = depth_sequence(root, DepthConfig(), jobs=jobs)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        k = res.frames_with_depth
        print(f"depth-gt --jobs {jobs} (11 sweeps): {k} frames with depth, {k / m.span.wall_s:.1f} frames/s "
              f"({m.span}; {1e3 * m.span.cpu_s / k:.1f} CPU ms per frame); peak RSS {rss:.0f} MiB (main process)")


if __name__ == "__main__":
    main()
