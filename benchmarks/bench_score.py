"""Benchmark: trajectory scoring of 20,495 poses (the test split's size) against evo on the same files in
the same run (the values must be identical), and depth scoring against the floor of decoding the PNGs.

Usage: ``python benchmarks/bench_score.py [--poses 20495] [--depth-images 500] [--json OUT]``. The trajectory
is a synthetic drive (a 10 Hz car on a winding road) and an estimate with drift and noise; the depth pairs
are 640x480 sparse ground-truth PNGs and dense predictions, written to a temporary folder.

The two ratios: evo's time over thermalbench's for the same TUM files (reading them included; the bar is 10x), and
depth scoring's time over the floor's, decoding the same PNGs in one thread (the bar is 1.2x); scoring runs as the
harness runs it, the next PNGs decoding on a thread meanwhile (``thermalbench.concurrency.prefetched``), and also
decoding and scoring in turn, for comparison. The depth kernels are compiled
(or loaded from numba's cache) before the timing: a one-off cost per process, printed on its own.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from _machine import Meter, describe

from thermalbench.concurrency import prefetched
from thermalbench.geometry import make_transform, read_tum, rot_z, write_tum
from thermalbench.metrics.depth import DepthConfig, evaluate_depth
from thermalbench.metrics.trajectory import TrajectoryConfig, evaluate_trajectory


def drive(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.01, n))
    step = 1.2 + 0.3 * np.sin(np.arange(n) / 300)
    pos = np.cumsum(np.stack([step * np.cos(yaw), step * np.sin(yaw), rng.normal(0, 0.01, n)], 1), 0)
    gt = make_transform(rot_z(yaw), pos)
    drift_yaw = yaw + np.cumsum(rng.normal(0, 2e-4, n))
    est_pos = 0.37 * (pos + np.cumsum(rng.normal(0, 0.05, (n, 3)), 0))
    est = make_transform(rot_z(drift_yaw), est_pos)
    stamps = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    return stamps, gt, est


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=20495)
    ap.add_argument("--depth-images", type=int, default=500)
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    doc: dict = {"machine": describe(), "trajectory": {}, "depth": {}}
    from evo.core import metrics, sync
    from evo.tools import file_interface

    print(f"machine: {describe()}")
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        stamps, gt, est = drive(args.poses)
        write_tum(t / "gt.tum", stamps, gt)
        write_tum(t / "est.tum", stamps, est)
        for align in ("se3", "sim3"):
            with Meter() as ours:
                m = evaluate_trajectory(read_tum(t / "gt.tum"), read_tum(t / "est.tum"), TrajectoryConfig(align=align))
            with Meter() as theirs:
                ref = file_interface.read_tum_trajectory_file(str(t / "gt.tum"))
                e = file_interface.read_tum_trajectory_file(str(t / "est.tum"))
                ref, e = sync.associate_trajectories(ref, e, max_diff=0.01)
                e.align(ref, correct_scale=align == "sim3")
                ape = metrics.APE(metrics.PoseRelation.translation_part)
                ape.process_data((ref, e))
                rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames, all_pairs=False)
                rpe.process_data((ref, e))
                rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, 1, metrics.Unit.frames, all_pairs=False)
                rpe_r.process_data((ref, e))
            rmse = metrics.StatisticsType.rmse
            diffs = (abs(m.ate_rmse_m - ape.get_statistic(rmse)), abs(m.rpe_trans_m_rmse - rpe.get_statistic(rmse)),
                     abs(m.rpe_rot_deg_rmse - rpe_r.get_statistic(rmse)))
            doc["trajectory"][align] = {"poses": args.poses, "thermalbench_s": ours.span.wall_s, "evo_s": theirs.span.wall_s,
                                        "speed_ratio": theirs.span.wall_s / ours.span.wall_s,
                                        "max_abs_difference": max(diffs), "steal_pct": max(ours.span.steal_pct,
                                                                                          theirs.span.steal_pct)}
            print(f"trajectory {args.poses} poses, align {align}: thermalbench {ours.span} (ATE, RPE, KITTI t_rel, "
                  f"RPE at 3 distances) vs evo {theirs.span} (ATE and RPE only): {theirs.span.wall_s / ours.span.wall_s:.2f}x "
                  f"evo's speed; ATE {m.ate_rmse_m:.6f} m, largest difference from evo {max(diffs):.1e}")
        # depth: sparse ground truth PNGs and dense predictions at 640x480
        rng = np.random.default_rng(1)
        (t / "gt").mkdir()
        (t / "pred").mkdir()
        for i in range(args.depth_images):
            g = rng.uniform(2, 79, (480, 640))
            g[rng.random((480, 640)) < 0.94] = 0  # about 6 % valid, as the accumulated RS16 maps
            cv2.imwrite(str(t / "gt" / f"{i:06d}.png"), np.rint(g * 256).astype(np.uint16))
            p = np.where(g > 0, g * rng.uniform(0.8, 1.25, g.shape), rng.uniform(2, 79, g.shape)) * 0.5
            cv2.imwrite(str(t / "pred" / f"{i:06d}.png"), np.rint(p * 256).astype(np.uint16))
        names = [f"{i:06d}.png" for i in range(args.depth_images)]

        def decode(name):  # as the harness decodes a submitted PNG and the ground truth: float32 metres
            return (cv2.imread(str(t / "pred" / name), cv2.IMREAD_UNCHANGED).astype(np.float32) / np.float32(256),
                    cv2.imread(str(t / "gt" / name), cv2.IMREAD_UNCHANGED).astype(np.float32) / np.float32(256))

        t0 = time.perf_counter()
        evaluate_depth([decode(names[0])], DepthConfig())  # the kernels' compilation (numba's cache: loading)
        first = time.perf_counter() - t0
        with Meter() as floor:
            for name in names:
                decode(name)
        with Meter() as serial:  # decode and score one after the other, in one thread
            d_serial = evaluate_depth((decode(name) for name in names), DepthConfig())
        with Meter() as ours:  # as the harness scores a sequence: the next PNGs decode on a thread meanwhile
            d = evaluate_depth(prefetched((decode(name) for name in names), ahead=2), DepthConfig())
        if d.to_dict() != d_serial.to_dict():
            raise SystemExit("depth: the prefetched scoring differs from the serial one")
        ratio = ours.span.wall_s / floor.span.wall_s
        doc["depth"] = {"images": args.depth_images, "scoring_s": ours.span.wall_s, "floor_s": floor.span.wall_s,
                        "time_ratio_to_floor": ratio, "serial_s": serial.span.wall_s,
                        "serial_time_ratio_to_floor": serial.span.wall_s / floor.span.wall_s, "first_call_s": first,
                        "abs_rel": d.abs_rel,
                        "steal_pct": max(ours.span.steal_pct, floor.span.steal_pct, serial.span.steal_pct)}
        print(f"depth {args.depth_images} images 640x480: scoring {ours.span} vs the PNG-decode floor {floor.span}: "
              f"{ratio:.2f}x the floor's time ({args.depth_images / ours.span.wall_s:.0f} images/s; the kernels' first "
              f"call before it {first:.2f} s); decoding and scoring in one thread {serial.span}, "
              f"{serial.span.wall_s / floor.span.wall_s:.2f}x; AbsRel {d.abs_rel:.4f}")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
