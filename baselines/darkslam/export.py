"""``thermalbench export darkslam``: DarkSLAM's networks as ONNX models for the ONNX Runtime and OpenVINO
backends (``baselines.nn.engines``), with int8 versions calibrated on training frames.

A model folder holds:

- ``posenet.onnx`` (inputs ``tgt``, ``src``: the time-ordered pair ``(1, 1, H, W)``, normalised; output the
  ``(1, 6)`` pose vector), ``depthnet.onnx`` (input ``image``; output the full-resolution disparity
  ``(1, 1, H, W)`` only), ``loopnet.onnx`` when LoopNet weights are given (input ``image`` in [0, 1]; output
  the ``(1, 256)`` embedding);
- ``NAME.int8.onnx`` of each, with ``--dataset``: static QDQ quantisation calibrated on frames of the
  dataset's train split (never a test sequence), read as the SLAM run reads them (DepthNet: its encoder, the
  decoder stays fp32, :data:`INT8_SCOPE`);
- ``model.json``: the format, the input spec (:class:`~baselines.method.InputSpec`) of the checkpoint, the
  sha256 of each checkpoint exported, each network's inputs and files, the calibration frames, and the code
  versions. A run refuses a folder whose spec or checkpoint differs from the weights it is given.

The folder is written beside its final name and renamed into place when complete.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from baselines.darkslam.config import input_spec
from baselines.darkslam.frames import Triplets
from baselines.darkslam.models import DepthNet
from baselines.method import InputSpec
from thermalbench import __version__
from thermalbench.dataset import Dataset, train_sequences
from thermalbench.errors import ConfigError, OutputError
from thermalbench.fileio import atomic_write_json, read_json, sha256_cached

log = logging.getLogger(__name__)

FORMAT = "thermalbench-export/1"
MODEL_JSON = "model.json"
# network -> its ONNX input names
INPUTS = {"posenet": ("tgt", "src"), "depthnet": ("image",), "loopnet": ("image",)}
# the part of a network its int8 model quantises (the rest stays fp32): DepthNet's encoder only. Its decoder in
# int8 was no faster on 2 AVX2 cores (the Selective Kernel fusions 455 ms per 640x480 frame in int8, 426 ms in
# fp32: benchmarks/README.md) and moved the depth 7x further from fp32 (1.1 % against 0.17 %, quantize_int8)
INT8_SCOPE = {"depthnet": "/depth/encoder/"}


class FullDisparity(nn.Module):
    """DepthNet's full-resolution disparity only: ``(B, 1, H, W) -> (B, 1, H, W)`` (what a run writes)."""

    def __init__(self, depth: DepthNet) -> None:
        super().__init__()
        self.depth = depth

    def forward(self, image: Tensor) -> Tensor:
        return self.depth(image)[0]


@dataclass
class ExportResult:
    """What ``thermalbench export`` wrote."""

    out: Path
    networks: dict[str, list[str]] = field(default_factory=dict)  # network -> its files
    calibration_frames: int = 0
    seconds: float = 0.0
    spec: str = ""

    def summary(self) -> str:
        nets = "; ".join(f"{n}: {', '.join(f)}" for n, f in self.networks.items())
        cal = (f"int8 calibrated on {self.calibration_frames} training frames" if self.calibration_frames
               else "no int8 models (export with --dataset to calibrate them)")
        return f"exported to {self.out} in {self.seconds:.1f} s ({self.spec} input): {nets}; {cal}"


@dataclass(frozen=True)
class ExportedModels:
    """A model folder checked against the weights a run was given (:func:`open_export`)."""

    folder: Path
    meta: dict[str, Any]

    def has(self, network: str) -> bool:
        return network in self.meta["networks"]


def _calibration_indices(ds: Dataset, cfg: Any, frames: int) -> list[tuple[Triplets, int]]:
    """``frames`` (sequence, frame) pairs spread evenly over the train split's usable frames (each with a
    usable successor, so PoseNet gets a consecutive pair)."""
    pool: list[tuple[Triplets, int]] = []
    for name in train_sequences(ds):
        t = Triplets(ds.sequence(name), cfg)
        usable = set(t.targets)
        pool += [(t, i) for i in t.targets if i + 1 in usable]
    if not pool:
        raise ConfigError(f"{ds.root}: no usable frames in its train split to calibrate int8 on")
    pick = np.unique(np.linspace(0, len(pool) - 1, min(frames, len(pool))).round().astype(int))
    return [pool[k] for k in pick]


def _calibration(network: str, picks: list[tuple[Triplets, int]]) -> Iterator[dict[str, np.ndarray]]:
    for t, i in picks:
        if network == "posenet":
            yield {"tgt": t.image(i)[None], "src": t.image(i + 1)[None]}
        elif network == "depthnet":
            yield {"image": t.image(i)[None]}
        else:
            yield {"image": t.frame(i)[None]}


def export_darkslam(weights: str | Path, out: str | Path, *, loop_weights: str | Path | None = None,
                    dataset: str | Path | Dataset | None = None, calibration_frames: int = 32,
                    method: str = "darkslam") -> ExportResult:
    """Export a DarkSLAM training run (and a LoopNet run) to ``out``; see the module docstring.

    Raises:
        ConfigError: unreadable or mismatched weights, LoopNet trained on other frames, no calibration frames;
        OutputError: ``out`` exists and is not empty.
    """
    from baselines.darkslam.run import checkpoint_file, load_loopnet, load_networks
    from baselines.nn.engines import export_onnx, quantize_int8, require

    t0 = time.perf_counter()
    require("onnxruntime")  # its quantiser, and onnx with it (the onnx extra)
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OutputError(f"{out}: exists and is not an empty folder; an export is written into a new one")
    if calibration_frames < 1:
        raise ConfigError(f"calibration frames must be >= 1, got {calibration_frames}")
    ckpt = checkpoint_file(weights, "checkpoint.pt")
    pose, depth, cfg, _ = load_networks(ckpt, "cpu", method)
    spec = input_spec(cfg)
    nets: dict[str, nn.Module] = {"posenet": pose, "depthnet": FullDisparity(depth)}
    sources = {"checkpoint": {"file": str(ckpt), "sha256": sha256_cached(ckpt)}}
    if loop_weights is not None:
        lfile = checkpoint_file(loop_weights, "loopnet.pt")
        loop, lspec = load_loopnet(lfile, "cpu")
        if lspec is not None and ((lspec.width, lspec.height) != (spec.width, spec.height)):
            raise ConfigError(f"{lfile}: LoopNet was trained on {lspec.describe()} frames; DarkSLAM's are "
                              f"{spec.width}x{spec.height}")
        nets["loopnet"] = loop
        sources["loop_checkpoint"] = {"file": str(lfile), "sha256": sha256_cached(lfile)}
    picks: list[tuple[Triplets, int]] = []
    cal: dict[str, Any] | None = None
    if dataset is not None:
        ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
        picks = _calibration_indices(ds, cfg, calibration_frames)
        cal = {"dataset": str(ds.root), "frames": len(picks),
               "sequences": sorted({t.seq.root.name for t, _ in picks})}
    out.parent.mkdir(parents=True, exist_ok=True)
    result = ExportResult(out, calibration_frames=len(picks), spec=spec.describe())
    shape = (1, 1, cfg.height, cfg.width)
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.", dir=out.parent) as work:
        tmp = Path(work) / "model"
        tmp.mkdir()
        networks: dict[str, Any] = {}
        for name, net in nets.items():
            files = {"fp32": f"{name}.onnx"}
            export_onnx(net, [torch.zeros(shape) for _ in INPUTS[name]], INPUTS[name], tmp / files["fp32"])
            if picks:
                files["int8"] = f"{name}.int8.onnx"
                quantize_int8(tmp / files["fp32"], tmp / files["int8"], _calibration(name, picks), INT8_SCOPE.get(name))
            log.info("%s: %s", name, ", ".join(files.values()))
            networks[name] = {"inputs": list(INPUTS[name]), "shape": list(shape), "files": files}
            result.networks[name] = list(files.values())
        import onnx  # installed with onnxruntime's extra; the exporter needs it

        atomic_write_json(tmp / MODEL_JSON, {
            "format": FORMAT, "method": method, "input_spec": spec.to_dict(), **sources, "networks": networks,
            "calibration": cal, "versions": {"thermalbench": __version__, "torch": torch.__version__,
                                             "onnx": onnx.__version__}, "opset": 17})
        if out.exists():
            out.rmdir()
        shutil.move(str(tmp), str(out))
    result.seconds = time.perf_counter() - t0
    return result


def open_export(folder: str | Path, spec: InputSpec, checkpoint: Path, loop_checkpoint: Path | None) -> ExportedModels:
    """A model folder, checked against the weights of the run that will use it.

    Raises:
        ConfigError: no ``model.json`` or not this format; exported for another input spec than ``spec``;
            exported from another checkpoint than ``checkpoint`` (or LoopNet's); no LoopNet though the run
            closes loops with one.
    """
    folder = Path(folder)
    meta = read_json(folder / MODEL_JSON, ConfigError)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ConfigError(f"{folder / MODEL_JSON}: not a thermalbench export ({FORMAT}); `thermalbench export` "
                          "writes one")
    theirs = InputSpec.from_dict(meta.get("input_spec"), str(folder / MODEL_JSON))
    if theirs != spec:
        raise ConfigError(f"{folder}: exported for {theirs.describe()} input ({dict(theirs.architecture)}); the "
                          f"checkpoint takes {spec.describe()} ({dict(spec.architecture)}): export it again")
    for key, f in (("checkpoint", checkpoint), ("loop_checkpoint", loop_checkpoint)):
        if f is None:
            continue
        rec = meta.get(key)
        if not isinstance(rec, dict):
            raise ConfigError(f"{folder}: exported without {'LoopNet' if key == 'loop_checkpoint' else 'DarkSLAM'} "
                              f"weights; the run uses {f}: export with them")
        if rec.get("sha256") != sha256_cached(f):
            raise ConfigError(f"{folder}: exported from {rec.get('file')} (sha256 {str(rec.get('sha256'))[:12]}), "
                              f"not from {f}: export it again")
    return ExportedModels(folder, meta)


__all__ = ["FORMAT", "INT8_SCOPE", "ExportResult", "ExportedModels", "FullDisparity", "export_darkslam", "open_export"]
