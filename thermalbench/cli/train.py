"""``thermalbench train darkslam``: self-supervised training of the reference method (needs the ``learn``
extra: torch lives in ``baselines/``, imported only when this verb runs)."""

from __future__ import annotations

import argparse

from thermalbench.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    t = sub.add_parser("train", help="train a learned method on a dataset (darkslam)",
                       description="Self-supervised training; writes config.json, checkpoint.pt and log.csv into --out.")
    t.add_argument("method", help="darkslam")
    t.add_argument("--dataset", required=True)
    t.add_argument("--preset", default="cpu-small", help="paper or cpu-small")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--max-steps", type=int, default=None)
    t.add_argument("--config", help="YAML of TrainConfig keys overriding the preset")
    t.add_argument("--device", default="cpu", help="cpu or cuda")
    t.add_argument("--resume", action="store_true")
    t.set_defaults(run=run_train)


def run_train(args: argparse.Namespace) -> int:
    if args.method != "darkslam":
        raise ConfigError(f"unknown method {args.method!r}; trainable: darkslam")
    try:
        from baselines.darkslam.train import train_darkslam
    except ImportError as exc:
        raise ConfigError(f"training needs torch: pip install -e '.[learn]' ({exc})") from exc
    overrides = None
    if args.config:
        from pathlib import Path

        from thermalbench.fileio import read_yaml

        overrides = read_yaml(Path(args.config), ConfigError)
        if not isinstance(overrides, dict):
            raise ConfigError(f"{args.config}: must be a mapping of TrainConfig keys")
    res = train_darkslam(args.dataset, args.preset, args.out, max_steps=args.max_steps, overrides=overrides,
                         device=args.device, resume=args.resume)
    if not args.quiet:
        print(res.summary())
    return 0
