"""``thermalbench methods``, ``train``, ``run``, ``export`` and ``calibrate-loops``: generic verbs over the registered
methods (``baselines.registry``; no method is named here). A method's settings come from a preset
(``--preset``), a YAML file of its config keys (``--config``) and ``--set KEY=VALUE`` (in that order);
``--weights`` and ``--device`` set the config keys of those names, so a method whose config has no such
key refuses them, naming its keys."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import yaml

from thermalbench.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    m = sub.add_parser("methods", help="list the registered methods: inputs, tasks, presets, the paper rows",
                       description="Every registered method: what it reads and writes, whether it trains, its presets.")
    m.add_argument("--json", action="store_true", help="one JSON document instead of the table")
    m.set_defaults(run=run_methods)

    t = sub.add_parser("train", help="train a method on a dataset's train split (thermalbench methods lists them)",
                       description="Writes config.json, checkpoints and logs into --out.")
    t.add_argument("method", help="a registered method (thermalbench methods lists them)")
    t.add_argument("--dataset", required=True, help="the dataset to train on (its train split)")
    t.add_argument("--out", required=True, help="run folder")
    _settings(t)
    t.add_argument("--max-steps", type=int, default=None, help="stop after N steps (the config keeps its schedule)")
    t.add_argument("--device", default="cpu", help="cpu or cuda")
    t.add_argument("--resume", action="store_true", help="continue the run in --out (methods that can)")
    t.set_defaults(run=run_train)

    r = sub.add_parser("run", help="run a method on dataset sequences and write one submission",
                       description="Runs the method on --sequence (repeatable) or every sequence of --split.")
    r.add_argument("method", help="a registered method (thermalbench methods lists them)")
    r.add_argument("--dataset", required=True, help="the dataset whose sequences it runs on")
    which = r.add_mutually_exclusive_group(required=True)
    which.add_argument("--sequence", action="append", default=[], help="a sequence (repeatable)")
    which.add_argument("--split", help="every sequence of this split (e.g. test)")
    r.add_argument("--out", required=True, help="submission folder (absent or empty)")
    r.add_argument("--weights", help="the run folder (or checkpoint) of `thermalbench train METHOD`")
    r.add_argument("--device", help="cpu or cuda (methods with a device key)")
    _settings(r)
    r.set_defaults(run=run_run)

    e = sub.add_parser("export", help="export a trained method's networks as ONNX models (the onnxruntime and openvino "
                                      "backends run them)",
                       description="Writes NAME.onnx per network, NAME.int8.onnx calibrated on --dataset's train split, "
                                   "and model.json (the input spec, the checkpoints' sha256) into --out; a run takes "
                                   "the folder as its models key with backend onnxruntime or openvino.")
    e.add_argument("method", help="an exportable method (darkslam and its ablations)")
    e.add_argument("--weights", required=True, help="the run folder (or checkpoint) of `thermalbench train METHOD`")
    e.add_argument("--loop-weights", help="a `thermalbench train loopnet` run folder: LoopNet is exported too")
    e.add_argument("--dataset", help="calibrate int8 models on frames of this dataset's train split")
    e.add_argument("--calibration-frames", type=int, default=32, help="frames int8 is calibrated on (default: 32)")
    e.add_argument("--out", required=True, help="the model folder (absent or empty)")
    e.set_defaults(run=run_export)

    c = sub.add_parser("calibrate-loops", help="calibrate a loop detector's threshold on sequences with ground truth",
                       description="The lowest similarity threshold with no false loop on the given (non-test) "
                                   "sequences; --out writes it as a config file that `run --config` takes.")
    c.add_argument("method", help="a registered loop detector (thermalbench methods lists them)")
    c.add_argument("--dataset", required=True, help="the dataset holding the calibration sequences")
    c.add_argument("--sequence", action="append", required=True, help="a calibration sequence (repeatable)")
    c.add_argument("--weights", help="the run folder (or checkpoint) of the loop detector")
    c.add_argument("--device", help="cpu or cuda")
    c.add_argument("--out", help="write {threshold: T} here (YAML)")
    _settings(c)
    c.set_defaults(run=run_calibrate)


def _settings(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", help="a named config of the method (default: its first)")
    p.add_argument("--config", help="YAML of config keys overriding the preset")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="one config key (YAML value)")


def _overrides(args: argparse.Namespace, keys: dict[str, str]) -> dict[str, Any]:
    """--config, then --set, then the options in ``keys`` (option -> config key) that were given."""
    from thermalbench.fileio import read_yaml

    out: dict[str, Any] = {}
    if args.config:
        data = read_yaml(Path(args.config), ConfigError)
        if not isinstance(data, dict):
            raise ConfigError(f"{args.config}: must be a mapping of config keys")
        out.update(data)
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: the value is not YAML: {exc}") from exc
    for option, key in keys.items():
        value = getattr(args, option.lstrip("-").replace("-", "_"))
        if value is not None:
            out[key] = value
    return out


def _method(args: argparse.Namespace, options: tuple[str, ...]) -> Any:
    """The registered method class and its run config resolved from the arguments.

    Raises:
        ConfigError: unknown method, an option the method does not take, bad settings.
    """
    from baselines import registry
    from baselines.method import resolve

    cls = registry.get(args.method)
    keys = [f.name for f in dataclasses.fields(cls.Config)]
    for option in options:
        key = option.lstrip("-")
        if getattr(args, key) is not None and key not in keys:
            raise ConfigError(f"{cls.name} takes no {option}; its options: --preset {'|'.join(cls.presets)}, "
                              f"--config/--set keys {', '.join(keys) or '(none)'}")
    config = resolve(cls.Config, cls.presets, args.preset, _overrides(args, {o: o.lstrip("-") for o in options}),
                     cls.name)
    return cls, config


def run_methods(args: argparse.Namespace) -> int:
    from baselines import registry
    from baselines.method import describe_method

    rows = [describe_method(registry.get(n)) for n in registry.names()]
    if args.json:
        print(json.dumps({"methods": rows}, indent=2))
        return 0
    for r in rows:
        train = "trainable" + (" (resumable)" if r["resumable"] else "") if r["trainable"] else "not trainable"
        print(f"{r['name']}: {r['summary']}")
        print(f"  inputs {', '.join(r['inputs']) or 'none'}; tasks {', '.join(r['tasks'])}; {train}")
        for kind in ("run", "train"):
            for p in r[f"{kind}_presets"]:
                row = f" [paper row: {p['paper_row']}]" if p["paper_row"] else ""
                print(f"  {kind} preset {p['name']}: {p['description']}{row}")
    return 0


def _lead_process() -> bool:
    """False in torchrun's processes other than rank 0 (they train too, but only rank 0 reports)."""
    try:
        return int(os.environ.get("RANK", "0")) == 0
    except ValueError:
        return True


def run_train(args: argparse.Namespace) -> int:
    from baselines import registry
    from baselines.method import TrainOptions, resolve
    from baselines.runner import train_method

    cls = registry.get(args.method)
    if cls.TrainConfig is None:
        raise ConfigError(f"{cls.name} is not trainable; trainable: "
                          f"{', '.join(n for n in registry.names() if registry.get(n).trainable())}")
    config = resolve(cls.TrainConfig, cls.train_presets, args.preset, _overrides(args, {}), f"train {cls.name}")
    report = train_method(cls, args.dataset, args.out, config,
                          TrainOptions(max_steps=args.max_steps, device=args.device, resume=args.resume))
    if not args.quiet and _lead_process():
        print(report.summary())
    return 0


def run_run(args: argparse.Namespace) -> int:
    from baselines.runner import run_method

    cls, config = _method(args, ("--weights", "--device"))
    report = run_method(cls(config), args.dataset, args.out, sequences=args.sequence, split=args.split,
                        preset=args.preset)
    if not args.quiet:
        print(report.summary())
    return 0


def run_export(args: argparse.Namespace) -> int:
    from baselines import registry
    from baselines.method import ExportOptions
    from baselines.runner import export_method

    report = export_method(registry.get(args.method), args.weights, args.out,
                           ExportOptions(args.loop_weights, args.dataset, args.calibration_frames))
    if not args.quiet:
        print(report.summary())
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    from baselines.calibration import calibrate_loops

    cls, config = _method(args, ("--weights", "--device"))
    result = calibrate_loops(cls(config), args.dataset, args.sequence)
    if args.out:
        result.write(Path(args.out))
    if not args.quiet:
        print(result.summary())
    return 0
