"""``thermalbench synth``: write a synthetic drive of the rig (recording, calib, truth)."""

from __future__ import annotations

import argparse
import os

from thermalbench.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("synth", help="write a synthetic recording of the rig plus its truth",
                       description="Generate a synthetic drive: a real ROS1 bag, rosbag2 folder or MCAP file, "
                                   "calib.yaml, and truth/ (poses, depth, revisits, settings).")
    p.add_argument("out", help="output folder")
    p.add_argument("--format", default="ros1", help="ros1 (recording.bag), ros2 (recording/), mcap (recording.mcap)")
    p.add_argument("--duration", type=float, default=120.0, help="seconds of driving (default 120)")
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed gives the same bytes")
    p.add_argument("--time-of-day", default="day", help="day or night")
    p.add_argument("--width", type=int, default=640, help="image width (even)")
    p.add_argument("--height", type=int, default=480, help="image height (even)")
    p.add_argument("--block-spacing", type=float, default=None, metavar="M",
                   help="road grid spacing in metres, 30-200 (default: 30 m up to 60 s of driving, 60 m from 120 s)")
    p.add_argument("--turns", default="left", choices=("left", "both", "blocks"),
                   help="the tour: every corner a left turn (default), laps turning left and laps turning right, or "
                        "--blocks blocks in a row with one revisit each")
    p.add_argument("--blocks", type=int, default=1, help="blocks of the blocks tour, 1-20 (default 1)")
    # the names are thermalbench.synth.config.SCENES, which SynthConfig checks (importing it here would load the
    # renderer for every verb: 0.47 s to 1.36 s for thermalbench --version)
    p.add_argument("--scene", default="city",
                   help="the city's road grid (default), or one straight road where LiDAR odometry is weak "
                        "(docs/synthetic-data.md; an unknown name is refused with the list)")
    p.add_argument("--no-lidar", action="store_true", help="no LiDAR topic (a thermal + GNSS rig)")
    p.add_argument("--no-rgb", action="store_true", help="no RGB camera topic")
    p.add_argument("--gps-time", action="store_true", help="stamp GNSS messages in GPS time (18 s ahead of UTC)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="rendering worker processes")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier output in OUT")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from thermalbench.synth import SynthConfig, synthesize

    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    cfg = SynthConfig(format=args.format, duration_s=args.duration, seed=args.seed, time_of_day=args.time_of_day,
                      width=args.width, height=args.height, gps_time=args.gps_time,
                      block_spacing_m=args.block_spacing, turns=args.turns, blocks=args.blocks, scene=args.scene,
                      lidar=not args.no_lidar, rgb=not args.no_rgb)
    result = synthesize(args.out, cfg, overwrite=args.overwrite, progress=not args.quiet, jobs=args.jobs)
    if not args.quiet:
        print(result.summary())
    return 0
