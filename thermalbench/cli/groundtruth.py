"""``thermalbench loops``: keyframe loop-closure labels of a dataset sequence."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("loops", help="label keyframe loop closures of a sequence from its ground truth",
                       description="Write DATASET/SEQUENCE/loops.csv from poses.tum (see docs/ground-truth.md).")
    p.add_argument("sequence", help="DATASET/SEQUENCE folder")
    p.add_argument("--keyframe-every", type=int, default=15)
    p.add_argument("--radius", type=float, default=10.0, help="metres")
    p.add_argument("--min-separation", type=int, default=150, help="frames between query and match")
    p.add_argument("--heading-tol", type=float, default=45.0, help="degrees")
    p.set_defaults(run=run_loops)


def run_loops(args: argparse.Namespace) -> int:
    from thermalbench.groundtruth import LoopConfig, label_sequence

    cfg = LoopConfig(keyframe_every=args.keyframe_every, radius_m=args.radius,
                     min_separation_frames=args.min_separation, heading_tol_deg=args.heading_tol)
    labels = label_sequence(args.sequence, cfg)
    if not args.quiet:
        s = labels.summary()
        print(f"{args.sequence}: {s['keyframes']} keyframes, {s['pairs']} loop pairs, {s['events']} events "
              f"({s['events_same']} same direction, {s['events_opposite']} opposite)")
    return 0
