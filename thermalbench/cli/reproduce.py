"""``thermalbench reproduce``: the paper's experiment, from nothing to the tables (docs/reproduce.md)."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from thermalbench.reproduce.benchmark import BENCHMARKS, PRESETS

    p = sub.add_parser("reproduce", help="synthesise or take a dataset, train, run and score every method, write the tables",
                       description="Runs the stage graph of a benchmark (synthesise, ingest, label, train, calibrate, "
                                   "run, score, tables) into OUT; a rerun reuses every finished stage in OUT/stages.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--benchmark", required=True, metavar="|".join(BENCHMARKS) + "|DATASET",
                   help="the synthetic benchmark, or a converted dataset's folder (its split: train, val, test)")
    p.add_argument("--preset", required=True, choices=list(PRESETS),
                   help="; ".join(f"{k}: {v.description}" for k, v in PRESETS.items()))
    p.add_argument("--out", required=True, help="output folder (reused: a rerun continues there)")
    p.add_argument("--methods", default=None, help="comma-separated registered methods (default: all)")
    p.add_argument("--jobs", type=int, default=1, help="stages at once in local worker processes")
    p.add_argument("--threads", type=int, default=None, help="intra-op threads per stage (default: cores / jobs)")
    p.add_argument("--ray", default=None, metavar="auto|ADDRESS",
                   help="run the stages as tasks on this Ray cluster instead (pip install -e '.[ray]')")
    p.add_argument("--reported", default=None, help="folder of reported-results YAML (default: leaderboard/reported)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from thermalbench.reproduce import reproduce

    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods is not None else None

    def say(line: str) -> None:
        if not args.quiet:
            print(f"reproduce: {line}", file=sys.stderr, flush=True)

    result = reproduce(args.benchmark, args.preset, args.out, methods=methods, jobs=args.jobs, threads=args.threads,
                       ray_address=args.ray, reported=args.reported, progress=say)
    if not args.quiet:
        print(result.summary())
    return 0 if result.ok else 1
