"""``thermalbench ingest``, ``topics``, ``verify`` and ``dump-config``."""

from __future__ import annotations

import argparse
import dataclasses


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("ingest", help="convert a drive's recordings into a dataset sequence",
                       description="Convert recordings (ROS1 bags, rosbag2 folders, MCAP, frame folders, GPX) "
                                   "into a dataset v1 sequence.")
    p.add_argument("recordings", nargs="*", help="recording files or folders of one drive")
    p.add_argument("--calib", help="calib.yaml of the rig")
    p.add_argument("--out", required=True, help="dataset folder (created; dataset.json is updated)")
    p.add_argument("--sequence", help="sequence name")
    p.add_argument("--plan", help="plan YAML: several drives into one dataset with its split")
    p.add_argument("--config", help="ingestion config YAML (see dump-config)")
    p.add_argument("--frame-timestamps", help="timestamps file for a frame folder")
    p.add_argument("--jobs", type=int, default=1, help="worker processes for decoding and PNG encoding")
    p.add_argument("--resume", action="store_true", help="continue an interrupted ingestion (a --plan always resumes "
                                                         "per drive)")
    p.add_argument("--no-depth", action="store_true", help="skip the LiDAR depth ground truth (thermalbench depth-gt)")
    p.add_argument("--only", metavar="SEQ", help="with --plan: ingest this drive alone, no dataset.json (one array task)")
    p.add_argument("--finish", action="store_true",
                   help="with --plan: write dataset.json from the drives ingested with --only")
    p.add_argument("--ray", metavar="auto|ADDRESS", help="with --plan: one Ray task per drive on this cluster")
    p.set_defaults(run=run_ingest)

    t = sub.add_parser("topics", help="list a recording's topics and the sensor ingest would read each as",
                       description="Every topic of a drive's recordings with its message type and count, and which "
                                   "of thermal, rgb, lidar, gnss and attitude ingest takes it for (with --config, "
                                   "as that config's topics say). Exit 2 when ingest could not choose.")
    t.add_argument("recordings", nargs="+", help="recording files or folders of one drive")
    t.add_argument("--config", help="ingestion config YAML whose topics: section to apply (see dump-config)")
    t.add_argument("--frame-timestamps", help="timestamps file for a frame folder")
    t.set_defaults(run=run_topics)

    v = sub.add_parser("verify", help="re-check a dataset's checksums and consistency")
    v.add_argument("dataset", help="the dataset folder (holds dataset.json)")
    v.set_defaults(run=run_verify)

    d = sub.add_parser("dump-config", help="write the default ingestion config, or a commented calibration template",
                       description="dump-config [ingest] [FILE]: the default ingestion config; dump-config calib [FILE]: "
                                   "a commented calib.yaml template of every key (fill in the thermal camera, the GNSS "
                                   "lever arm and the clock offsets).")
    d.add_argument("what", nargs="*", metavar="[ingest|calib] [FILE]",
                   help="what to write (default: ingest) and the file to write it to (default: stdout)")
    d.set_defaults(run=run_dump)


def run_ingest(args: argparse.Namespace) -> int:
    from thermalbench.errors import ConfigError
    from thermalbench.ingest import IngestConfig, ingest

    if args.plan:
        unused = [flag for flag, given in (("RECORDING", args.recordings), ("--sequence", args.sequence),
                                           ("--calib", args.calib), ("--config", args.config),
                                           ("--frame-timestamps", args.frame_timestamps), ("--no-depth", args.no_depth))
                  if given]
        if unused:
            raise ConfigError(f"--plan gives every drive's recordings, calib and config; {', '.join(unused)} "
                              "cannot go with it (put them in the plan)")
        from thermalbench.ingest.plan import ingest_plan

        plan = ingest_plan(args.plan, args.out, jobs=args.jobs, progress=not args.quiet,
                           only=args.only, finish=args.finish, ray_address=args.ray)
        if not args.quiet:
            print(plan.summary())
        return 0
    plan_only = [flag for flag, given in (("--only", args.only), ("--finish", args.finish), ("--ray", args.ray)) if given]
    if plan_only:
        raise ConfigError(f"{', '.join(plan_only)} go with --plan only")
    missing = [name for name, v in (("RECORDING", args.recordings), ("--calib", args.calib),
                                    ("--sequence", args.sequence)) if not v]
    if missing:
        raise ConfigError(f"ingest needs {', '.join(missing)} (or --plan)")
    cfg = IngestConfig.load(args.config)
    if args.no_depth:
        cfg = dataclasses.replace(cfg, depth_gt=False)
    res = ingest(args.recordings, args.calib, args.out, args.sequence, cfg,
                 jobs=args.jobs, resume=args.resume, progress=not args.quiet, frame_timestamps=args.frame_timestamps)
    if not args.quiet:
        print(res.summary())
    return 0


def run_topics(args: argparse.Namespace) -> int:
    from thermalbench.errors import RecordingError
    from thermalbench.ingest import IngestConfig
    from thermalbench.ingest.pipeline import inspect_topics

    res = inspect_topics(args.recordings, IngestConfig.load(args.config), args.frame_timestamps)
    print(res.listing())  # the problem, if any, is the error line on stderr
    if res.problem:
        raise RecordingError(f"ingest cannot choose: {res.problem}")
    return 0


def run_verify(args: argparse.Namespace) -> int:
    from thermalbench.verify import verify

    res = verify(args.dataset)
    print(res.summary())
    return 0 if res.ok else 2


def run_dump(args: argparse.Namespace) -> int:
    from pathlib import Path

    from thermalbench.calib import TEMPLATE
    from thermalbench.errors import ConfigError
    from thermalbench.fileio import atomic_write_text
    from thermalbench.ingest import IngestConfig

    what = list(args.what)
    kind = what.pop(0) if what and what[0] in ("ingest", "calib") else "ingest"
    if len(what) > 1:
        raise ConfigError(f"dump-config takes [ingest|calib] and one FILE, got {' '.join(args.what)}")
    out = what[0] if what else None
    if kind == "calib":
        if out is not None:
            atomic_write_text(Path(out), TEMPLATE)
        text = TEMPLATE
    else:
        text = IngestConfig().dump(out)
    if out is None:
        print(text, end="")
    return 0
