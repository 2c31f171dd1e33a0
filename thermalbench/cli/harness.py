"""``thermalbench validate``, ``score`` and ``eval-traj``: the benchmark harness verbs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from thermalbench.errors import ConfigError
from thermalbench.harness.config import DEFAULT_CONFIG


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    v = sub.add_parser("validate", help="check a submission (folder or .zip) against a dataset",
                       description="Strict checks of a submission; see docs/submission-format.md.")
    v.add_argument("submission", help="submission folder or .zip (docs/submission-format.md)")
    v.add_argument("--dataset", required=True, help="the dataset folder it is for (holds dataset.json)")
    v.add_argument("--config", default=DEFAULT_CONFIG, help=f"benchmark config name or YAML file (default {DEFAULT_CONFIG})")
    v.set_defaults(run=run_validate)

    s = sub.add_parser("score", help="validate and score a submission; record it in a results database",
                       description="Score a submission with a frozen benchmark config (docs/metrics.md).")
    s.add_argument("submission", help="submission folder or .zip (docs/submission-format.md)")
    where = s.add_mutually_exclusive_group(required=True)
    where.add_argument("--dataset", help="the dataset folder it is for (holds dataset.json)")
    where.add_argument("--gt", help="the private ground truth of a release (thermalbench release --private): scores "
                                    "its held-out sequences as the whole dataset would")
    s.add_argument("--config", default=DEFAULT_CONFIG, help=f"benchmark config name or YAML file (default {DEFAULT_CONFIG})")
    s.add_argument("--db", help="results database (SQLite) to record the result in")
    s.add_argument("--no-track", dest="track", action="store_false",
                   help="leave each trajectory's aligned track (and with it the ground truth's positions) out of the "
                        "JSON and the database; the boards then draw no trajectory")
    s.add_argument("--json", dest="json_out", help="write the result JSON here")
    s.add_argument("--replace", action="store_true",
                   help="with --db: replace the row of an earlier score of the same submission, config and metric version "
                        "(otherwise that row is kept and nothing is added)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing file that is not this verb's own output, or write inside a dataset")
    s.set_defaults(run=run_score)

    e = sub.add_parser("eval-traj", help="ATE / RPE / KITTI t_rel of any two pose files (like evo_ape)",
                       description="Score an estimated trajectory against a ground truth outside a dataset.")
    e.add_argument("gt", help="ground-truth pose file")
    e.add_argument("est", help="estimated pose file")
    e.add_argument("--align", default="sim3", help="sim3 (default, monocular), se3 or none")
    e.add_argument("--format", dest="fmt", default="auto", choices=("auto", "tum", "kitti"),
                   help="both files' format: tum (8 columns, paired by stamp), kitti (12 or 13, paired by frame index) "
                        "or auto (each detected by its column count)")
    e.add_argument("--gt-format", choices=("auto", "tum", "kitti"), help="the ground truth's format (default: --format)")
    e.add_argument("--est-format", choices=("auto", "tum", "kitti"), help="the estimate's format (default: --format)")
    e.add_argument("--gt-times", help="KITTI ground truth: its times.txt (seconds per line), to pair by stamp")
    e.add_argument("--est-times", help="KITTI estimate: its times.txt, to pair by stamp")
    e.add_argument("--max-time-diff-ms", type=float, default=10.0, help="TUM pairing tolerance (default 10 ms)")
    e.add_argument("--json", dest="json_out", help="write the metrics JSON here")
    e.add_argument("--overwrite", action="store_true", help="replace an existing file that is not this verb's own output, or write inside a dataset")
    e.set_defaults(run=run_eval_traj)

    b = sub.add_parser("leaderboard", help="the paper's tables from a results database and the reported rows",
                       description="Trajectory, depth and loop tables (best in bold) as md, latex, csv or html.")
    b.add_argument("--db", help="results database (SQLite)")
    b.add_argument("--reported", default="leaderboard/reported" if Path("leaderboard/reported").is_dir() else None,
                   help="folder of reported-results YAML files (default: leaderboard/reported when present)")
    b.add_argument("--format", dest="fmt", default="md", help="md, latex, csv or html")
    b.add_argument("--config", help="only results of this benchmark config (an error when others are there)")
    b.add_argument("--out", required=True, help="the board file to write (refused inside a dataset or over another kind of file)")
    b.add_argument("--overwrite", action="store_true", help="replace an existing file that is not this verb's own output, or write inside a dataset")
    b.set_defaults(run=run_leaderboard)

    d = sub.add_parser("db", help="list or remove the submissions of a results database",
                       description="db list DB: one line per submission (id, method, version, config, metric version, "
                                   "dataset, scored at, sha256); db remove DB ID...: remove those submissions and their "
                                   "metrics.")
    d.add_argument("action", choices=("list", "remove"), help="list the submissions, or remove some")
    d.add_argument("db", help="the results database (SQLite)")
    d.add_argument("ids", nargs="*", type=int, help="remove: the submission ids (db list shows them)")
    d.set_defaults(run=run_db)

    pl = sub.add_parser("plot", help="trajectory overlays, loop PR curves, depth error by range",
                        description="traj GT EST... | pr SCORE.json... | depth-range SCORE.json... (PNG, PDF or SVG by --out's suffix)")
    pl.add_argument("kind", help="traj, pr or depth-range")
    pl.add_argument("inputs", nargs="+", help="traj: GT then EST files; pr / depth-range: score JSON files")
    pl.add_argument("--out", required=True, help="the figure to write: .png, .pdf or .svg")
    pl.add_argument("--align", default="sim3", help="traj: sim3, se3 or none")
    pl.add_argument("--format", dest="fmt", default="auto", choices=("auto", "tum", "kitti"),
                   help="traj: the pose files' format (auto: each detected by its column count)")
    pl.add_argument("--label", action="append", help="traj: the legend of each EST in order (repeat it; default: the "
                                                     "submission's method and version, or the file's folder and name)")
    pl.set_defaults(run=run_plot)


def run_validate(args: argparse.Namespace) -> int:
    from thermalbench.dataset import Dataset
    from thermalbench.harness.config import load_benchmark_config
    from thermalbench.harness.submission import open_submission, validate_submission

    cfg = load_benchmark_config(args.config)
    dataset = Dataset(args.dataset, verified=True)
    with open_submission(args.submission, cfg.submission) as root:
        sub = validate_submission(root, dataset, cfg.submission)
    if not args.quiet:
        print(f"{args.submission}: valid. {sub.summary()}")
    return 0


def run_score(args: argparse.Namespace) -> int:
    from thermalbench.harness.score import score_submission

    res = score_submission(args.submission, args.gt or args.dataset, args.config, db=args.db, json_out=args.json_out,
                           overwrite=args.overwrite, replace=args.replace, track=args.track)
    if not args.quiet:
        print(res.summary())
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from thermalbench.harness import plot

    if args.kind == "traj":
        if len(args.inputs) < 2:
            raise ConfigError("plot traj needs GT and at least one EST file")
        res = plot.plot_trajectory(args.inputs[0], args.inputs[1:], args.out, align=args.align, fmt=args.fmt,
                                   labels=args.label)
    elif args.kind == "pr":
        res = plot.plot_pr(args.inputs, args.out)
    elif args.kind == "depth-range":
        res = plot.plot_depth_by_range(args.inputs, args.out)
    else:
        raise ConfigError(f"plot kind must be traj, pr or depth-range, got {args.kind!r}")
    if not args.quiet:
        print(res.summary())
    return 0


def run_db(args: argparse.Namespace) -> int:
    from thermalbench.harness.db import remove, submissions
    from thermalbench.progress import plural

    if args.action == "list":
        if args.ids:
            raise ConfigError("db list takes no ids")
        rows = submissions(args.db)
        if rows and not args.quiet:
            print("id\tmethod\tversion\tconfig\tmetrics\tdataset\tscored at\tsha256", file=sys.stderr)
        for s in rows:
            r = s.report
            print(f"{s.id}\t{r.meta.method}\t{r.meta.version}\t{r.benchmark_config}\t{r.metric_version}\t{r.dataset}\t"
                  f"{r.scored_at}\t{r.sha256[:12]}")
        if not args.quiet:
            print(f"{plural(len(rows), 'submission')} in {args.db}", file=sys.stderr)
        return 0
    if not args.ids:
        raise ConfigError("db remove needs the ids of the submissions to remove (db list shows them)")
    gone = remove(args.db, list(dict.fromkeys(args.ids)))
    if not args.quiet:
        print(f"removed submission(s) {', '.join(map(str, gone))} from {args.db}")
    return 0


def run_leaderboard(args: argparse.Namespace) -> int:
    from thermalbench.harness.leaderboard import write_leaderboard
    res = write_leaderboard(args.out, args.fmt, db=args.db, reported=args.reported, config=args.config,
                            overwrite=args.overwrite)
    if not args.quiet:
        print(res.summary())
    return 0


def run_eval_traj(args: argparse.Namespace) -> int:
    from thermalbench.harness.score import eval_traj

    res = eval_traj(args.gt, args.est, align=args.align, fmt=args.fmt, max_time_diff_ms=args.max_time_diff_ms,
                    json_out=args.json_out, overwrite=args.overwrite, gt_format=args.gt_format,
                    est_format=args.est_format, gt_times=args.gt_times, est_times=args.est_times)
    if not args.quiet:
        print(res.summary())
    return 0
