"""The stage functions of ``thermalbench reproduce``: ``fn(out, inputs, params) -> result`` (JSON), each writing
only into its empty folder ``out`` and reading the folders of the stages in ``inputs`` (by stage name).

The methods (``baselines``, torch) are imported inside the stages that train or run them.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any

from thermalbench.errors import ConfigError, DatasetError

log = logging.getLogger(__name__)
DS = "ds"  # a folder's dataset (ingest, dataset stages)
# after the blocks tour: seconds of driving straight on, and where the GNSS's degraded stretch and outage fall
# (in the run-out, so that the test trajectories keep every revisit's ground truth and the rig's imperfections)
RUNOUT_S = 8.0


def synth_drive(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """A synthetic drive (``params["synth"]``: SynthConfig keys; a ``blocks`` tour without ``duration_s`` lasts
    until its last revisit plus :data:`RUNOUT_S`)."""
    from thermalbench.synth import SynthConfig, synthesize
    from thermalbench.synth.render import World

    settings = dict(params["synth"])
    if settings.get("turns") == "blocks":
        probe = SynthConfig(**{**settings, "duration_s": 60.0 * settings.get("blocks", 1) * settings.get(
            "block_spacing_m", 40.0) / 30.0})
        end = World.route_only(probe).tour_end_s()
        duration = float(settings.get("duration_s") or math.ceil((end + RUNOUT_S) * 10) / 10)
        if duration < end + RUNOUT_S - 1e-6:
            raise ConfigError(f"a {duration:g} s drive ends before its last revisit is over ({end:.1f} s and "
                              f"{RUNOUT_S:g} s more)")
        settings |= {"duration_s": duration, "gnss_degraded_start": (end + 1.0) / duration,
                     "gnss_outage_start": (end + 5.0) / duration}
    result = synthesize(out / "src", SynthConfig(**settings), jobs=1)
    return {"duration_s": settings["duration_s"], "bytes": result.size_bytes, "revisits": result.revisits}


def ingest_drive(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """Ingest the synthetic drive into ``out/ds/SEQUENCE`` (depth ground truth where it has a LiDAR), label its loops
    and check the same-direction event count against ``expected_events`` (when given).

    Raises:
        DatasetError: another count of loop events than expected.
    """
    from thermalbench.groundtruth import label_sequence
    from thermalbench.ingest import IngestConfig, ingest

    (src,) = (p / "src" for p in inputs.values())
    name = params["sequence"]
    cfg = IngestConfig.from_dict({"gnss": {"fusion": params["fusion"]}}, "reproduce ingest")
    res = ingest([src / "recording.bag"], src / "calib.yaml", out / DS, name, cfg)
    labels = label_sequence(out / DS / name).summary()
    expected = params.get("expected_events")
    if expected is not None and labels["events_same"] != expected:
        raise DatasetError(f"{name}: {labels['events_same']} same-direction loop events labelled, the protocol "
                           f"asks for {expected}")
    return {"frames": res.frames, "loop_events": labels["events_same"],
            "loop_events_opposite": labels["events_opposite"]}


def assemble_dataset(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """One dataset of the ingested sequences (relative links to their folders) with ``params["split"]``."""
    from thermalbench.dataset import write_dataset_json

    root = out / DS
    root.mkdir()
    names = []
    for stage_dir in inputs.values():
        for seq in sorted(p for p in (stage_dir / DS).iterdir() if p.is_dir()):
            os.symlink(os.path.relpath(seq, root), root / seq.name)
            names.append(seq.name)
    write_dataset_json(root, names, params["split"], name=params["name"])
    return {"sequences": names, "split": params["split"]}


def link_dataset(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """An existing converted dataset (``params["root"]``) as the reproduction's dataset, read in place."""
    from thermalbench.dataset import Dataset

    ds = Dataset(params["root"])
    os.symlink(params["root"], out / DS)
    return {"sequences": list(ds.sequences), "split": {k: list(v) for k, v in ds.split.items()}}


def dataset_of(inputs: dict[str, Path]) -> Path:
    return inputs["dataset"] / DS


def train(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """Train ``params["method"]`` with its ``preset`` and the ``schedule`` overrides into ``out/run``."""
    from baselines import registry
    from baselines.method import TrainOptions, resolve
    from baselines.runner import train_method

    cls = registry.get(params["method"])
    schedule = dict(params["schedule"])
    max_steps = schedule.pop("max_steps", None)
    if cls.TrainConfig is None:
        raise ConfigError(f"{cls.name} is not trainable")
    cfg = resolve(cls.TrainConfig, cls.train_presets, params["preset"], schedule, f"train {cls.name}")
    device = "cuda" if _cuda() else "cpu"
    report = train_method(cls, dataset_of(inputs), out / "run", cfg, TrainOptions(max_steps=max_steps, device=device))
    return {"summary": report.summary(), "device": device}


def _cuda() -> bool:
    try:
        import torch

        return bool(torch.cuda.is_available())
    except ImportError:
        return False


def calibrate(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """LoopNet's threshold calibrated on ``params["sequences"]`` (never test ones)."""
    from baselines import registry
    from baselines.calibration import calibrate_loops
    from baselines.method import resolve

    cls = registry.get("loopnet")
    cfg = resolve(cls.Config, cls.presets, None, {"weights": str(inputs["train.loopnet"] / "run")}, "loopnet")
    cal = calibrate_loops(cls(cfg), dataset_of(inputs), params["sequences"])
    cal.write(out / "threshold.yaml")
    return {"threshold": cal.threshold, "true_loops": cal.true_loops, "sequences": cal.sequences}


def vocabulary(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """An ORB vocabulary of ``params["camera"]`` from the training split."""
    from thermalbench.vocabulary import VocabularyConfig, build_vocabulary

    res = build_vocabulary(dataset_of(inputs), out / "vocabulary.txt",
                           VocabularyConfig(camera=params["camera"], levels=4, frame_step=2))
    return {"summary": res.summary()}


def _resolve(value: Any, inputs: dict[str, Path]) -> Any:
    """An override's value with its ``@stage`` reference replaced (see thermalbench.reproduce.benchmark)."""
    if not (isinstance(value, str) and value.startswith("@")):
        return value
    ref = value[1:]
    if ref == "calibrate":
        import yaml

        return float(yaml.safe_load((inputs[ref] / "threshold.yaml").read_text())["threshold"])
    if ref.startswith("train."):
        return str(inputs[ref] / "run")
    if ref.startswith("vocabulary."):
        return str(inputs[ref] / "vocabulary.txt")
    raise ConfigError(f"unknown reference {value!r}")


def run(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """Run one method (``params``: method, preset, overrides, sequence, depth_every) into ``out/submission``."""
    import dataclasses

    from baselines import registry
    from baselines.method import resolve
    from baselines.runner import run_method

    cls = registry.get(params["method"])
    over = {k: _resolve(v, inputs) for k, v in params["overrides"].items()}
    keys = {f.name for f in dataclasses.fields(cls.Config)}
    if "depth_every" in keys:
        over["depth_every"] = params["depth_every"]
    if "device" in keys and _cuda():
        over["device"] = "cuda"
    cfg = resolve(cls.Config, cls.presets, params["preset"], over, cls.name)
    report = run_method(cls(cfg), dataset_of(inputs), out / "submission", sequences=[params["sequence"]],
                        preset=params["preset"])
    return {"summary": report.summary(), "fps": report.fps, "peak_rss_mb": report.peak_rss_mb,
            "measured": report.measured, "notes": report.notes}


def score(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """Score the run's submission against the dataset into ``out/score.json`` (the harness's score JSON)."""
    from thermalbench.harness.score import score_submission

    (run_dir,) = (p for k, p in inputs.items() if k.startswith("run."))
    res = score_submission(run_dir / "submission", dataset_of(inputs), json_out=out / "score.json")
    doc = res.result
    seq = params["sequence"]
    bulky = ("track", "pr_curve")  # in score.json; the stage's result (and summary.json) keeps the numbers
    return {task: {k: v for k, v in doc[task][seq].items() if k not in bulky}
            for task in ("trajectory", "depth", "loops") if seq in doc.get(task, {})}


def tables(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """The tables, the report and the results database of every score (thermalbench.reproduce.report)."""
    from thermalbench.reproduce.report import write_outputs

    return write_outputs(out, inputs, params)


__all__ = ["assemble_dataset", "calibrate", "ingest_drive", "link_dataset", "run", "score", "synth_drive", "tables",
           "train", "vocabulary"]
