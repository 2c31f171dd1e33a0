"""``thermalbench build-vocabulary``: an ORB vocabulary (DBoW2 text) from a dataset's training frames."""

from __future__ import annotations

import argparse

from thermalbench.vocabulary import CAMERAS


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("build-vocabulary", help="build an ORB vocabulary (DBoW2 text) from training frames",
                       description="Hierarchical k-majority clustering of the ORB descriptors of the chosen frames, "
                                   "written in DBoW2's text format (what ORB-SLAM3 loads as ORBvoc.txt).")
    p.add_argument("--dataset", required=True, help="the dataset folder")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--split", default="train", help="the sequences of this split (default: train)")
    which.add_argument("--sequence", action="append", default=[], help="a sequence instead of a split (repeatable)")
    p.add_argument("--out", required=True, help="the vocabulary file to write (voc.txt)")
    p.add_argument("--k", type=int, default=10, help="children per node (default 10)")
    p.add_argument("--levels", type=int, default=6, help="depth of the tree (default 6, as ORBvoc.txt)")
    p.add_argument("--camera", choices=CAMERAS, default="rgb", help="the frames to cluster (default rgb)")
    p.add_argument("--features", type=int, default=1000, help="ORB features per frame (default 1000)")
    p.add_argument("--frame-step", type=int, default=5, help="every N-th frame (default 5)")
    p.add_argument("--max-descriptors", type=int, default=300_000, help="a random subset beyond this many")
    p.add_argument("--seed", type=int, default=0, help="random seed of the k-means clustering")
    p.set_defaults(run=run_build_vocabulary)


def run_build_vocabulary(args: argparse.Namespace) -> int:
    from thermalbench.vocabulary import VocabularyConfig, build_vocabulary

    cfg = VocabularyConfig(k=args.k, levels=args.levels, features=args.features, frame_step=args.frame_step,
                           max_descriptors=args.max_descriptors, seed=args.seed, camera=args.camera)
    res = build_vocabulary(args.dataset, args.out, cfg, sequences=args.sequence, split=args.split)
    if not args.quiet:
        print(res.summary())
    return 0
