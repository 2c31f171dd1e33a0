"""Benchmark: ingestion frames/s against a floor measured in the same run, and peak RSS.

The runs (``--runs``, default ``1:gnss,2:gnss,2:lidar-gnss``) are ``JOBS:FUSION`` pairs: ``gnss`` measures the frame
pipeline (pass one, the GNSS ground truth, pass two), ``lidar-gnss`` (the ingestion default) adds the LiDAR-GNSS
fusion, whose cost is the difference. The floor reads, decodes and PNG-encodes the same frames in one process
(thermal raw and an 8-bit copy stretched per frame, which compresses like the enhanced frames; the matched RGB;
each sweep decoded and serialised) and does nothing else. Each measurement runs in its own child process, so its
peak RSS is its own; CPU seconds include the worker processes. ``--repeat`` rounds (default 3) each run the floor
and then every run; the figures are the medians, the ratio the median of each round's ratio (printed too). Usage::

    python benchmarks/bench_ingest.py --frames 1000 [--width 640 --height 480] [--runs 1:gnss,2:gnss] [--work DIR]
        [--repeat N] [--json OUT]
"""

from __future__ import annotations

import argparse
import compileall
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

import cv2
import numpy as np
from _machine import Meter, describe

from thermalbench.io import open_recording
from thermalbench.io.decode import decode_cloud, decode_image


def floor(recording: Path, took: dict[str, float] | None = None, parts: dict[str, float] | None = None) -> int:
    """Read and decode every thermal and RGB frame and LiDAR sweep; PNG-encode each thermal frame
    twice (16 bit, and 8 bit stretched to its own min-max) and one RGB frame per thermal frame (what
    ingestion keeps of the 30 Hz stream); serialise each sweep's points. Nothing is written. ``took``: the wall
    seconds of opening the recording and of the loop go there; ``parts``: the loop's wall seconds by part (read,
    decode_cloud, decode_image, png_encode with the 8-bit stretch, other), timed around each call."""
    n = rgb = 0
    clock = time.perf_counter
    t = clock()
    spent = dict.fromkeys(("read", "decode_cloud", "decode_image", "png_encode"), 0.0)
    timed = parts is not None
    with open_recording([recording]) as r:
        opened = clock()
        messages = r.messages(["/magnity/image_raw", "/camera/color/image_raw", "/rslidar_points"])
        while True:
            t0 = clock() if timed else 0.0
            m = next(messages, None)
            if m is None:
                break
            t1 = clock() if timed else 0.0
            if m.topic == "/rslidar_points":
                points = decode_cloud(m).points
                if timed:
                    spent["read"] += t1 - t0
                    spent["decode_cloud"] += clock() - t1
                points.tobytes()
                continue
            _, img = decode_image(m)
            t2 = clock() if timed else 0.0
            if img.ndim == 2:
                cv2.imencode(".png", img)
                cv2.imencode(".png", cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX, cv2.CV_8U))
                n += 1
            else:
                if rgb % 3 == 0:
                    cv2.imencode(".png", img)
                rgb += 1
            if timed:
                spent["read"] += t1 - t0
                spent["decode_image"] += t2 - t1
                spent["png_encode"] += clock() - t2
    loop = clock() - opened
    if took is not None:
        took |= {"open": round(opened - t, 3), "loop": round(loop, 3)}
    if parts is not None:
        parts |= {k: round(v, 3) for k, v in spent.items()} | {"other": round(loop - sum(spent.values()), 3)}
    return n


def stages(bag: Path, calib: Path, out: Path, jobs: int, config: Path) -> None:
    """One ingestion in this process (a child of the benchmark): print its stages' wall seconds as JSON, the imports
    (the interpreter's start to the library loaded) first."""
    from thermalbench.ingest import IngestConfig, ingest

    imported = _process_age_s()
    res = ingest([bag], calib, out, "s", dataclasses.replace(IngestConfig.load(config), depth_gt=False), jobs=jobs)
    took = {"imports": round(imported, 2)} | {k: round(v, 3) for k, v in res.stages.items()}
    print(json.dumps({"jobs": jobs, "stages_s": took, "total_s": round(_process_age_s(), 2)}))


def _process_age_s() -> float:
    """Seconds since this process started (Linux: /proc, to the clock tick)."""
    start_ticks = int(Path("/proc/self/stat").read_text().rpartition(")")[2].split()[19])
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")


def child(argv: list[str]) -> dict[str, float]:
    """Run ``argv`` as a child process: wall seconds, its peak RSS (MiB; the main process, not its workers), the CPU
    seconds of it and its workers, and the steal over the run (%)."""
    with Meter() as m:
        proc = subprocess.Popen(argv)
        _, status, usage = os.wait4(proc.pid, 0)
    if status != 0:
        raise SystemExit(f"{argv} failed with status {status}")
    return {"wall_s": round(m.span.wall_s, 3), "peak_rss_mib": round(usage.ru_maxrss / 1024, 1),
            "cpu_s": round(m.span.cpu_s, 2), "steal_pct": round(m.span.steal_pct, 1)}


def _median(samples: list[dict[str, float]]) -> dict[str, float]:
    """Each figure's median over the rounds."""
    return {k: round(float(np.median([s[k] for s in samples])), 3) for k in samples[0]}


def parse_runs(text: str) -> list[tuple[int, str]]:
    runs = []
    for item in text.split(","):
        jobs, _, fusion = item.partition(":")
        if not jobs.isdigit() or int(jobs) < 1 or fusion not in ("gnss", "lidar-gnss"):
            raise SystemExit(f"--runs: {item!r} is not JOBS:gnss or JOBS:lidar-gnss")
        runs.append((int(jobs), fusion))
    return runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--runs", default="1:gnss,2:gnss,2:lidar-gnss", help="JOBS:FUSION pairs, comma-separated")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--repeat", type=int, default=3, help="rounds of the floor and every run; medians are reported")
    ap.add_argument("--stages", action="store_true",
                    help="then the floor and one ingestion per --runs job count (gnss.fusion: gnss), each timed per stage")
    ap.add_argument("--_floor", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--_stages", nargs=5, help=argparse.SUPPRESS)
    ap.add_argument("--_floor_stages", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._floor:
        floor(args._floor)
        return
    if args._floor_stages:
        imported = _process_age_s()
        took = {"imports": round(imported, 2)}
        parts: dict[str, float] = {}
        floor(args._floor_stages, took, parts)
        print(json.dumps({"stages_s": took, "loop_parts_s": parts, "total_s": round(_process_age_s(), 2)}))
        return
    if args._stages:
        b, c, o, j, g = args._stages
        stages(Path(b), Path(c), Path(o), int(j), Path(g))
        return
    runs = parse_runs(args.runs)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    py = sys.executable
    duration = args.frames / 10.0
    src = work / f"drive_{args.frames}_{args.width}"
    if not (src / "recording.bag").exists():
        subprocess.run([py, "-m", "thermalbench", "-q", "synth", str(src), "--duration", str(duration), "--width",
                        str(args.width), "--height", str(args.height), "--overwrite"], check=True)
    bag = src / "recording.bag"
    # the package's bytecode first, as an installed package has it: where PYTHONDONTWRITEBYTECODE is set (as on the
    # development VM) every run would otherwise compile the modules it imports, ingestion more of them than the floor
    import thermalbench

    compileall.compile_dir(str(Path(thermalbench.__file__).parent), quiet=1)
    with open(bag, "rb") as f:  # into the page cache first, so no run pays for the disk alone
        deque(iter(lambda: f.read(1 << 24), b""), maxlen=0)
    gnss_only = work / "gnss_only.yaml"
    gnss_only.write_text("gnss:\n  fusion: gnss\n")
    n = args.frames

    def ingest_run(jobs: int, fusion: str) -> dict[str, float]:
        out = work / f"ds_j{jobs}"
        shutil.rmtree(out, ignore_errors=True)
        extra = ["--config", str(gnss_only)] if fusion == "gnss" else []
        r = child([py, "-m", "thermalbench", "-q", "ingest", str(bag), "--calib", str(src / "calib.yaml"),
                   "--out", str(out), "--sequence", "s", "--jobs", str(jobs), "--no-depth", *extra])
        shutil.rmtree(out, ignore_errors=True)
        return r

    # --repeat rounds, each the floor then every run, so a slow spell of the host falls on all of them alike
    floors: list[dict[str, float]] = []
    samples: list[list[dict[str, float]]] = [[] for _ in runs]
    for _ in range(args.repeat):
        floors.append(child([py, __file__, "--_floor", str(bag)]))
        for k, (jobs, fusion) in enumerate(runs):
            samples[k].append(ingest_run(jobs, fusion))
    fl = _median(floors)
    print(f"machine: {describe()}; {n} thermal frames at {args.width}x{args.height} "
          f"(+ RGB 30 Hz, LiDAR, GNSS), bag {bag.stat().st_size / 1e6:.0f} MB; the median of {args.repeat} rounds")
    print(f"floor (read + decode all; PNG-encode thermal and matched RGB; serialise sweeps): {fl['wall_s']:.2f} s, "
          f"{n / fl['wall_s']:.1f} frames/s, {fl['cpu_s']:.1f} CPU s, peak RSS {fl['peak_rss_mib']:.0f} MiB, "
          f"steal {fl['steal_pct']:.0f} %")
    rows = []
    for (jobs, fusion), got in zip(runs, samples):
        r = _median(got)
        ratios = [f["wall_s"] / g["wall_s"] for f, g in zip(floors, got)]
        # the ratio is the median of each round's own ratio (the floor and the run a minute apart), not the ratio of
        # the medians: a drift of the host between rounds then cancels
        r |= {"jobs": jobs, "fusion": fusion, "frames_per_s": round(n / r["wall_s"], 2),
              "vs_floor": round(float(np.median(ratios)), 3), "vs_floor_per_round": [round(v, 3) for v in ratios],
              "wall_s_per_round": [g["wall_s"] for g in got]}
        rows.append(r)
        print(f"ingest --jobs {jobs}, gnss.fusion {fusion}: {r['wall_s']:.2f} s, {r['frames_per_s']:.1f} frames/s, "
              f"{r['vs_floor']:.2f}x the floor (rounds: {', '.join(f'{v:.2f}' for v in r['vs_floor_per_round'])}), "
              f"{r['cpu_s']:.1f} CPU s, peak RSS {r['peak_rss_mib']:.0f} MiB (main process), steal "
              f"{r['steal_pct']:.0f} %")
    stage_rows = []
    if args.stages:
        got = subprocess.run([py, __file__, "--_floor_stages", str(bag)], check=True, capture_output=True,
                             text=True).stdout
        row = json.loads(got.strip().splitlines()[-1]) | {"jobs": 0}
        stage_rows.append(row)
        print("stages, the floor (s): " + ", ".join(f"{k} {v:.2f}" for k, v in row["stages_s"].items())
              + f"; in all {row['total_s']:.2f}")
        print("  the floor's loop by part (s): " + ", ".join(f"{k} {v:.2f}" for k, v in row["loop_parts_s"].items()))
        for jobs in sorted({j for j, _ in runs}):
            out = work / f"ds_stages_j{jobs}"
            shutil.rmtree(out, ignore_errors=True)
            got = subprocess.run([py, __file__, "--_stages", str(bag), str(src / "calib.yaml"), str(out), str(jobs),
                                  str(gnss_only)], check=True, capture_output=True, text=True).stdout
            shutil.rmtree(out, ignore_errors=True)
            row = json.loads(got.strip().splitlines()[-1])
            stage_rows.append(row)
            print(f"stages, --jobs {jobs} (s): " + ", ".join(f"{k} {v:.2f}" for k, v in row["stages_s"].items())
                  + f"; in all {row['total_s']:.2f}")
    if args.json:
        doc = {"machine": describe(), "frames": n, "width": args.width, "height": args.height,
               "bag_bytes": bag.stat().st_size, "repeat": args.repeat,
               "floor": fl | {"frames_per_s": round(n / fl["wall_s"], 2), "wall_s_per_round": [f["wall_s"] for f in floors]},
               "runs": rows, "stages": stage_rows}
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
