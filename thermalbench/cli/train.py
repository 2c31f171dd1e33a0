"""``thermalbench train darkslam`` and ``thermalbench run darkslam``: the reference method (needs the
``learn`` extra: torch lives in ``baselines/``, imported only when these verbs run)."""

from __future__ import annotations

import argparse

from thermalbench.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    t = sub.add_parser("train", help="train a learned method on a dataset (darkslam, loopnet)",
                       description="Self-supervised training; writes config.json, checkpoint.pt and log.csv into --out.")
    t.add_argument("method", help="darkslam (PoseNet + DepthNet) or loopnet")
    t.add_argument("--dataset", required=True)
    t.add_argument("--preset", default="cpu-small", help="paper or cpu-small")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--max-steps", type=int, default=None)
    t.add_argument("--config", help="YAML of TrainConfig keys overriding the preset")
    t.add_argument("--device", default="cpu", help="cpu or cuda")
    t.add_argument("--resume", action="store_true")
    t.set_defaults(run=run_train)

    r = sub.add_parser("run", help="run a method on a dataset sequence and write a submission (darkslam, constant-velocity)",
                       description="darkslam: PoseNet odometry, LoopNet loop closure, Sim(3) pose graph, depth, TSDF map; "
                                   "constant-velocity: the floor that uses no sensor data.")
    r.add_argument("method", help="darkslam or constant-velocity")
    r.add_argument("--dataset", required=True)
    r.add_argument("--sequence", required=True)
    r.add_argument("--weights", help="checkpoint.pt of thermalbench train darkslam (darkslam needs it)")
    r.add_argument("--loop-weights", help="LoopNet state dict")
    r.add_argument("--no-loop-closure", action="store_true", help="odometry only")
    r.add_argument("--threshold", type=float, default=0.9, help="loop similarity threshold (calibrated, frozen)")
    r.add_argument("--depth-every", type=int, default=1, help="write depth for every N-th frame (0: none)")
    r.add_argument("--map", help="write the TSDF map of the keyframes here (PLY)")
    r.add_argument("--out", required=True, help="submission folder")
    r.add_argument("--device", default="cpu")
    r.set_defaults(run=run_method)


def _registered(kind: str, name: str):  # type: ignore[no-untyped-def]
    from baselines import registry

    table = registry.TRAIN if kind == "train" else registry.RUN
    if name not in table:
        raise ConfigError(f"unknown method {name!r}; {'trainable' if kind == 'train' else 'runnable'}: {', '.join(table)}")
    try:
        return registry.resolve(table, name)
    except ImportError as exc:
        raise ConfigError(f"{kind} {name} needs torch and gtsam: pip install -e '.[learn]' ({exc})") from exc


def run_method(args: argparse.Namespace) -> int:
    run = _registered("run", args.method)
    if args.method != "darkslam":
        res = run(args.dataset, args.sequence, args.out)
        if not args.quiet:
            print(res.summary())
        return 0
    if not args.weights:
        raise ConfigError("run darkslam needs --weights (the checkpoint.pt of thermalbench train darkslam)")
    res = run(args.dataset, args.sequence, args.weights, args.out, loop_weights=args.loop_weights,
                       loop_closure=not args.no_loop_closure, threshold=args.threshold, depth_every=args.depth_every,
                       map_path=args.map, device=args.device)
    if not args.quiet:
        print(res.summary())
    return 0


def run_train(args: argparse.Namespace) -> int:
    train = _registered("train", args.method)
    overrides = None
    if args.config:
        from pathlib import Path

        from thermalbench.fileio import read_yaml

        overrides = read_yaml(Path(args.config), ConfigError)
        if not isinstance(overrides, dict):
            raise ConfigError(f"{args.config}: must be a mapping of TrainConfig keys")
    if args.method == "loopnet":
        r = train(args.dataset, args.preset, args.out, max_steps=args.max_steps, overrides=overrides, device=args.device)
        if not args.quiet:
            print(f"trained LoopNet {r['steps']} steps on {r['positives']} positive pairs -> {r['run_dir']}/loopnet.pt "
                  f"(contrastive loss {r['first_loss']:.4f} -> {r['last_loss']:.4f})")
        return 0
    res = train(args.dataset, args.preset, args.out, max_steps=args.max_steps, overrides=overrides,
                device=args.device, resume=args.resume)
    if not args.quiet:
        print(res.summary())
    return 0
