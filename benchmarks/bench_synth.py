"""Benchmark: synthesise a drive at full resolution and report time, per-sensor cost and memory.

The floor, measured in the same run, writes the same number of messages of the same sizes
(constant images and clouds) with the same recorder: what a generator that rendered nothing
would cost. Usage::

    python benchmarks/bench_synth.py [--duration 60] [--format ros1] [--jobs 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from thermalbench.synth import SynthConfig, synthesize
from thermalbench.synth.config import FRAME_IDS, TOPIC_GNSS, TOPIC_LIDAR, TOPIC_RGB, TOPIC_THERMAL
from thermalbench.synth.recorder import MSGTYPE_CLOUD, MSGTYPE_FIX, MSGTYPE_IMAGE, Recorder, recording_path
from thermalbench.synth.sensors import RS16_COLUMNS, RS16_DTYPE, RS16_RINGS


def write_floor(out: Path, cfg: SynthConfig, counts: dict[str, int]) -> float:
    """Seconds to write ``counts`` messages per topic of the synthetic sizes, rendering nothing."""
    rec = Recorder(cfg.format, recording_path(out, cfg.format))
    for topic, msgtype in ((TOPIC_THERMAL, MSGTYPE_IMAGE), (TOPIC_RGB, MSGTYPE_IMAGE),
                           (TOPIC_LIDAR, MSGTYPE_CLOUD), (TOPIC_GNSS, MSGTYPE_FIX)):
        rec.add_topic(topic, msgtype)
    th = np.full((cfg.height, cfg.width), 8000, np.uint16)
    rgb = np.full((cfg.height, cfg.width, 3), 90, np.uint8)
    cloud = np.zeros((RS16_RINGS, RS16_COLUMNS), RS16_DTYPE)
    t0 = time.perf_counter()
    stamp = cfg.start_ns
    for topic, n in counts.items():
        for k in range(n):
            s = stamp + k * 1_000_000
            if topic == TOPIC_THERMAL:
                msg = rec.image(topic, s, FRAME_IDS["thermal"], th, "mono16")
            elif topic == TOPIC_RGB:
                msg = rec.image(topic, s, FRAME_IDS["rgb"], rgb, "rgb8")
            elif topic == TOPIC_LIDAR:
                msg = rec.cloud(topic, s, FRAME_IDS["lidar"], cloud)
            else:
                msg = rec.navsatfix(topic, s, FRAME_IDS["gnss"], 2, np.array([28.2, 113.0, 45.0]), np.full(3, 0.02))
            rec.write(topic, s, msg)
    rec.finish()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--format", default="ros1")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one, removed)")
    args = ap.parse_args()
    work = args.out or Path(tempfile.mkdtemp(prefix="bench_synth_"))
    cfg = SynthConfig(format=args.format, duration_s=args.duration, width=args.width, height=args.height)
    try:
        t0 = time.perf_counter()
        res = synthesize(work / "synth", cfg, overwrite=True, jobs=args.jobs)
        wall = time.perf_counter() - t0
        floor = write_floor(work / "floor", cfg, {t.topic: t.count for t in res.topics})
    finally:
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)
    rss_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rss_children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, jobs={args.jobs}")
    print(res.summary())
    print(f"synth {args.duration:.0f} s at {args.width}x{args.height} ({args.format}): {wall:.1f} s wall "
          f"({wall / args.duration:.2f} s per second of drive; target <= 120 s for 60 s)")
    print("per-sensor cost (s of work, summed over workers): "
          + ", ".join(f"{k} {v:.1f}" for k, v in res.sensor_seconds.items()))
    print(f"write floor (same messages, nothing rendered): {floor:.1f} s; synth / floor = {wall / floor:.1f}x")
    print(f"peak RSS: main {rss_self:.0f} MiB, largest worker {rss_children:.0f} MiB")


if __name__ == "__main__":
    main()
