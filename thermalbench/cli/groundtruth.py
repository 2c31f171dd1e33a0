"""``thermalbench loops``: keyframe loop-closure labels of a dataset sequence."""

from __future__ import annotations

import argparse
import os

from thermalbench.harness.config import DEFAULT_CONFIG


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
    d.add_argument("--no-deskew", action="store_true")
    d.add_argument("--no-occlusion-filter", action="store_true")
    d.add_argument("--no-dynamic-filter", action="store_true")
    d.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes, each on a contiguous range of frames (default: up to 2)")
    d.set_defaults(run=run_depth)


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
        print(f"{args.sequence}: {s['keyframes']} keyframes, {s['pairs']} loop pairs, {s['events']} events "
              f"({s['events_same']} same direction, {s['events_opposite']} opposite)")
    return 0


def run_depth(args: argparse.Namespace) -> int:
    from thermalbench.groundtruth.depth import DepthConfig, depth_sequence

    cfg = DepthConfig(sweeps_each_side=args.sweeps, camera=args.camera, deskew=not args.no_deskew,
                      occlusion_filter=not args.no_occlusion_filter, dynamic_filter=not args.no_dynamic_filter)
    res = depth_sequence(args.sequence, cfg, progress=not args.quiet, jobs=args.jobs)
    if not args.quiet:
        print(f"{args.sequence}: {res.summary()}")
    return 0
