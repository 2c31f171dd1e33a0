"""``thermalbench loops``, ``depth-gt`` and ``gt-report``: loop labels, LiDAR depth ground truth and how far the
ground truth of a sequence can be trusted."""

from __future__ import annotations

import argparse
import os

from thermalbench.harness.config import DEFAULT_CONFIG
from thermalbench.progress import plural


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("loops", help="label keyframe loop closures of a sequence from its ground truth",
                       description="Write DATASET/SEQUENCE/loops.csv from poses.tum (see docs/ground-truth.md).")
    p.add_argument("sequence", help="DATASET/SEQUENCE folder")
    p.add_argument("--config", default=DEFAULT_CONFIG,
                   help=f"the benchmark config whose loop protocol labels the loops (default {DEFAULT_CONFIG})")
    p.add_argument("--keyframe-every", type=int, help="override the protocol's keyframe interval")
    p.add_argument("--radius", type=float, help="override the protocol's radius (metres)")
    p.add_argument("--min-separation", type=int, help="override the frames between query and match")
    p.add_argument("--heading-tol", type=float, help="override the heading tolerance (degrees)")
    p.set_defaults(run=run_loops)

    d = sub.add_parser("depth-gt", help="LiDAR depth ground truth of a sequence (deskew, accumulate, filter)",
                       description="Write depth_raw/, depth/ and depth_support/ of DATASET/SEQUENCE (docs/ground-truth.md).")
    d.add_argument("sequence", help="DATASET/SEQUENCE folder")
    d.add_argument("--sweeps", type=int, default=5, help="sweeps on each side of the frame (default 5: 11 in all)")
    d.add_argument("--camera", default="thermal", help="thermal or rgb")
    d.add_argument("--no-deskew", action="store_true", help="project each sweep as recorded, without motion compensation")
    d.add_argument("--no-occlusion-filter", action="store_true", help="keep LiDAR points hidden behind nearer ones in the camera")
    d.add_argument("--no-dynamic-filter", action="store_true", help="keep points that disagree between sweeps (moving objects)")
    d.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes, each on a contiguous range of frames (default: up to 2)")
    d.set_defaults(run=run_depth)

    r = sub.add_parser("gt-report", help="how far a sequence's ground truth can be trusted (pose sigma, depth density, "
                                         "errors against a synthetic truth)",
                       description="Pose sigma over time and depth density by range of DATASET/SEQUENCE; with --truth "
                                   "(a synthetic recording's truth/ folder) the pose and depth errors, by range bin and "
                                   "at occlusion edges (docs/ground-truth.md).")
    r.add_argument("sequence", help="DATASET/SEQUENCE folder")
    r.add_argument("--truth", help="what to compare against: a synthetic recording's truth/ folder (poses.tum, "
                                   "thermal_frames.csv, settings.json, depth/), or any pose file (TUM, or KITTI with "
                                   "--truth-times): an INS trajectory, a survey, another pipeline's poses")
    r.add_argument("--truth-format", default="auto", choices=("auto", "tum", "kitti"),
                   help="the pose file's format (auto: by its column count)")
    r.add_argument("--truth-times", help="a KITTI pose file's times.txt (else its poses pair by frame index)")
    r.add_argument("--truth-offset-ms", type=float, default=0.0,
                   help="added to the pose file's stamps: its clock minus the sequence's (default 0)")
    r.add_argument("--truth-origin", help="LAT,LON,HEIGHT: the pose file's ENU origin, which places it in the "
                                          "sequence's frame; without it the poses are SE(3)-aligned onto the sequence's")
    r.add_argument("--truth-depth", help="a folder of true depth maps, <frame:06d>.png (uint16, metres x 256)")
    r.add_argument("--out", help="write the HTML page here (figures inline)")
    r.add_argument("--json", dest="json_out", help="write the figures as JSON here")
    r.add_argument("--lidar", action="store_true",
                   help="also the LiDAR-vs-GNSS residuals: KISS-ICP odometry of the sweeps against the ground truth's "
                        "motion (about 0.1 s per sweep)")
    r.add_argument("--density-every", type=int, default=1, help="density from every n-th frame with depth (default 1)")
    r.set_defaults(run=run_gt_report)


def run_loops(args: argparse.Namespace) -> int:
    import dataclasses

    from thermalbench.groundtruth import label_sequence
    from thermalbench.harness.config import load_benchmark_config

    protocol = load_benchmark_config(args.config).loops
    given = {k: v for k, v in (("keyframe_every", args.keyframe_every), ("radius_m", args.radius),
                               ("min_separation_frames", args.min_separation), ("heading_tol_deg", args.heading_tol))
             if v is not None}
    labels = label_sequence(args.sequence, dataclasses.replace(protocol, **given))
    if not args.quiet:
        s = labels.summary()
        print(f"{args.sequence}: {plural(s['keyframes'], 'keyframe')}, {plural(s['pairs'], 'loop pair')}, "
              f"{plural(s['events'], 'loop event')} ({s['events_same']} same direction, {s['events_opposite']} "
              "opposite)")
    return 0


def run_depth(args: argparse.Namespace) -> int:
    from thermalbench.groundtruth.depth import DepthConfig, depth_sequence

    cfg = DepthConfig(sweeps_each_side=args.sweeps, camera=args.camera, deskew=not args.no_deskew,
                      occlusion_filter=not args.no_occlusion_filter, dynamic_filter=not args.no_dynamic_filter)
    res = depth_sequence(args.sequence, cfg, progress=not args.quiet, jobs=args.jobs)
    if not args.quiet:
        print(f"{args.sequence}: {res.summary()}")
    return 0


def run_gt_report(args: argparse.Namespace) -> int:
    import json
    import math

    from thermalbench.errors import ConfigError
    from thermalbench.fileio import atomic_write_text
    from thermalbench.groundtruth.report import GtReportConfig, gt_report, write_report_html

    origin = None
    if args.truth_origin:
        try:
            lat, lon, h = (float(v) for v in args.truth_origin.split(","))
        except ValueError:
            raise ConfigError(f"--truth-origin {args.truth_origin!r}: LAT,LON,HEIGHT (degrees, degrees, metres)") from None
        origin = (lat, lon, h)
    if not math.isfinite(args.truth_offset_ms) or abs(args.truth_offset_ms) > 86_400_000:
        raise ConfigError(f"--truth-offset-ms {args.truth_offset_ms!r}: milliseconds within a day")
    if (args.truth_times or args.truth_depth or args.truth_origin or args.truth_offset_ms) and not args.truth:
        raise ConfigError("--truth-times, --truth-offset-ms, --truth-origin and --truth-depth go with --truth POSES")
    rep = gt_report(args.sequence, args.truth, GtReportConfig(density_every=args.density_every), lidar=args.lidar,
                    progress=not args.quiet, truth_format=args.truth_format, truth_times=args.truth_times,
                    truth_offset_ns=int(round(args.truth_offset_ms * 1e6)), truth_origin=origin,
                    truth_depth=args.truth_depth)
    if args.out:
        write_report_html(rep, args.out)
    if args.json_out:
        atomic_write_text(args.json_out, json.dumps(rep.to_dict(), indent=2) + "\n")
    if not args.quiet:
        print(rep.summary())
    return 0
