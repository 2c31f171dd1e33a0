"""``thermalbench release``: the public dataset and the private ground truth of its held-out split."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("release", help="split a dataset into a public release and the private ground truth",
                       description="Write the public dataset (every sequence outside SPLIT complete; of each SPLIT "
                                   "sequence only the frames, calibration and a frames.csv without ground truth) and "
                                   "the private ground truth that scoring needs (thermalbench score --gt). "
                                   "See docs/server.md.")
    p.add_argument("dataset", help="the dataset folder (holds dataset.json); it must verify")
    p.add_argument("--public", required=True, help="the public dataset to write (a new folder)")
    p.add_argument("--private", required=True, help="the private ground truth to write (a new folder)")
    p.add_argument("--split", default="test", help="the split to hold out (default test)")
    p.add_argument("--allow", action="append", default=[], metavar="KIND",
                   help="give participants this of the held-out sequences too (a track that allows it): lidar")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from thermalbench.release import release

    res = release(args.dataset, args.public, args.private, split=args.split, allow=args.allow)
    if not args.quiet:
        print(res.summary())
    return 0
