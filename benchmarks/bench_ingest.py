"""Benchmark: ingestion frames/s against a floor measured in the same run, and peak RSS.

Ingestion runs with the LiDAR-GNSS fusion (the default) at one and two jobs, and with ``gnss.fusion: gnss`` at two,
so the fusion's cost is the difference. The floor reads, decodes and PNG-encodes the same frames (thermal raw and an 8-bit copy stretched
per frame, which compresses like the enhanced frames; the matched RGB) and does nothing else. Each measurement runs in its own child process, so its peak
RSS is its own. Usage::

    python benchmarks/bench_ingest.py --frames 1000 [--width 640 --height 480] [--work DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from collections import deque
from pathlib import Path

import cv2
from _machine import Meter, describe

from thermalbench.io import open_recording
from thermalbench.io.decode import decode_cloud, decode_image


def floor(recording: Path) -> int:
    """Read and decode every thermal and RGB frame and LiDAR sweep; PNG-encode each thermal frame
    twice (16 bit, and 8 bit stretched to its own min-max) and one RGB frame per thermal frame (what
    ingestion keeps of the 30 Hz stream); serialise each sweep's points. Nothing is written."""
    n = rgb = 0
    with open_recording([recording]) as r:
        for m in r.messages(["/magnity/image_raw", "/camera/color/image_raw", "/rslidar_points"]):
            if m.topic == "/rslidar_points":
                decode_cloud(m).points.tobytes()
                continue
            _, img = decode_image(m)
            if img.ndim == 2:
                cv2.imencode(".png", img)
                cv2.imencode(".png", cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX, cv2.CV_8U))
                n += 1
            else:
                if rgb % 3 == 0:
                    cv2.imencode(".png", img)
                rgb += 1
    return n


def child(argv: list[str]) -> tuple[float, float, str]:
    """Run ``argv`` as a child process; wall seconds, its peak RSS (MiB), and its CPU time and steal."""
    with Meter() as m:
        proc = subprocess.Popen(argv)
        _, status, usage = os.wait4(proc.pid, 0)
    if status != 0:
        raise SystemExit(f"{argv} failed with status {status}")
    return m.span.wall_s, usage.ru_maxrss / 1024, f"{usage.ru_utime + usage.ru_stime:.1f} CPU s of the main process, steal {m.span.steal_pct:.0f} %"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--_floor", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._floor:
        floor(args._floor)
        return
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    py = sys.executable
    duration = args.frames / 10.0
    src = work / f"drive_{args.frames}_{args.width}"
    if not (src / "recording.bag").exists():
        subprocess.run([py, "-m", "thermalbench", "-q", "synth", str(src), "--duration", str(duration), "--width",
                        str(args.width), "--height", str(args.height), "--overwrite"], check=True)
    bag = src / "recording.bag"
    with open(bag, "rb") as f:  # into the page cache first, so no run pays for the disk alone
        deque(iter(lambda: f.read(1 << 24), b""), maxlen=0)
    t_floor, rss_floor, cpu_floor = child([py, __file__, "--_floor", str(bag)])
    gnss_only = work / "gnss_only.yaml"
    gnss_only.write_text("gnss:\n  fusion: gnss\n")
    rows = []
    for jobs, fusion in ((1, "lidar-gnss"), (2, "lidar-gnss"), (2, "gnss")):
        out = work / f"ds_j{jobs}"
        shutil.rmtree(out, ignore_errors=True)
        extra = ["--config", str(gnss_only)] if fusion == "gnss" else []
        t, rss, cpu = child([py, "-m", "thermalbench", "-q", "ingest", str(bag), "--calib", str(src / "calib.yaml"),
                             "--out", str(out), "--sequence", "s", "--jobs", str(jobs), "--no-depth", *extra])
        rows.append((jobs, fusion, t, rss, cpu))
        shutil.rmtree(out, ignore_errors=True)
    n = args.frames
    print(f"machine: {describe()}; {n} thermal frames at {args.width}x{args.height} "
          f"(+ RGB 30 Hz, LiDAR, GNSS), bag {bag.stat().st_size / 1e6:.0f} MB")
    print(f"floor (read + decode all; PNG-encode thermal and matched RGB; serialise sweeps): {t_floor:.1f} s, {n / t_floor:.1f} frames/s, "
          f"peak RSS {rss_floor:.0f} MiB ({cpu_floor})")
    for jobs, fusion, t, rss, cpu in rows:
        print(f"ingest --jobs {jobs}, gnss.fusion {fusion}: {t:.1f} s, {n / t:.1f} frames/s, {t_floor / t:.2f}x the "
              f"floor, peak RSS {rss:.0f} MiB (main process; {cpu})")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
