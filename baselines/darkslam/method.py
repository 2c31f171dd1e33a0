"""DarkSLAM and its loop detector as :class:`~baselines.method.Method` s (torch is imported only when they
train or run).

- ``darkslam``: PoseNet odometry, DepthNet depth, LoopNet loop closure and the Sim(3) pose graph
  (:class:`~baselines.darkslam.run.SlamRunner`); trained by ``baselines.darkslam.train``. Its training
  presets hold the paper's settings, ``cpu-small``, the paper's two ablation rows and SC-SfM-Learner; its run
  presets ``slam`` (loop closure) and ``odometry``.
- ``loopnet``: LoopNet on its own: keyframe embeddings, the cosine search, ``loops/<seq>.csv``; trained by
  ``baselines.darkslam.train_loopnet``; its keyframe embeddings are what ``thermalbench calibrate-loops``
  calibrates the threshold on.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, cast

import numpy as np
from numpy.typing import NDArray

from baselines.darkslam.config import (
    LOOP_PRESETS,
    PAPER_ROWS,
    PRESETS,
    SLAM_PRESETS,
    LoopTrainConfig,
    SlamConfig,
    TrainConfig,
)
from baselines.method import ExportOptions, ExportReport, Method, Preset, TrainOptions, TrainReport
from thermalbench.dataset import Dataset, Sequence
from thermalbench.errors import ConfigError
from thermalbench.harness.writer import SubmissionSequence

if TYPE_CHECKING:
    from baselines.darkslam.run import SlamRunner

log = logging.getLogger(__name__)


def _torch_device(device: str) -> str:
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("device cuda requested, but torch sees no CUDA device")
    return device


def _hardware(device: str) -> str:
    import torch

    return f"{device} (torch {torch.__version__})"


def _train_preset(key: str, c: TrainConfig, paper_row: str | None) -> Preset:
    return Preset(c, paper_row, f"{key}: {c.width}x{c.height}, {c.total_steps} steps, depth {c.depth_encoder}, ECA "
                                f"{'on' if c.eca else 'off'}, SKA {'on' if c.ska else 'off'}, PoseNet order {c.pose_order}"
                                + (f", input {c.input}, loss image {c.loss_image}, PoseNet encoder {c.pose_encoder}"
                                   if (c.input, c.loss_image, c.pose_encoder) != ("enhanced", "input", "own") else ""))


class DarkSLAM(Method):
    name = "darkslam"
    display_name = "DarkSLAM"
    summary = "self-supervised PoseNet (ECA) + DepthNet (SKA) odometry and depth, LoopNet loop closure, Sim(3) pose graph"
    inputs = frozenset({"thermal"})
    tasks = frozenset({"trajectory", "depth", "loops"})
    Config = SlamConfig
    presets = {"slam": Preset(SLAM_PRESETS["slam"], "DarkSLAM", "loop closure on (needs loop_weights)"),
               "odometry": Preset(SLAM_PRESETS["odometry"], None,
                                  "PoseNet odometry and depth only: the PoseNet rows of the paper's Table 1")}
    TrainConfig = TrainConfig
    train_presets = {k: _train_preset(k, PRESETS[k], PAPER_ROWS.get(k)) for k in ("cpu-small", "paper")}
    resumable = True
    paper_loop_closure: ClassVar[bool] = True  # whether the paper's row of this method closes loops

    def run_display_name(self) -> str:
        """The paper's row name for the run it stands for; a run that differs in loop closure is its own row
        ("DarkSLAM (odometry only)", "DarkSLAM without ECA, with loop closure")."""
        loops = bool(self.config.loop_closure)
        if loops == self.paper_loop_closure:
            return self.display_name
        return f"{self.display_name}, with loop closure" if loops else f"{self.display_name} (odometry only)"

    def __init__(self, config: SlamConfig) -> None:
        super().__init__(config)
        self._runner: SlamRunner | None = None

    def prepare(self) -> None:
        from baselines.darkslam.run import SlamRunner

        _torch_device(self.config.device)
        self._runner = SlamRunner(self.config, self.name)

    def run(self, sequence: Sequence, writer: SubmissionSequence) -> None:
        if self._runner is None:
            self.prepare()
        cast("SlamRunner", self._runner).run(sequence, writer)

    def weight_files(self) -> list[Path]:
        return list(self._runner.files) if self._runner is not None else []

    def hardware(self) -> str:
        return self._runner.hardware() if self._runner is not None else _hardware(self.config.device)

    def input_resolution(self) -> str | None:
        return f"{self._runner.train_cfg.width}x{self._runner.train_cfg.height}" if self._runner is not None else None

    def precision(self) -> str:
        # what ran, after any fallback (bf16 on a CPU without it runs fp32)
        return self._runner.precision() if self._runner is not None else "float32"

    def describe(self) -> str:
        preset = self._runner.train_cfg.name if self._runner is not None else "?"
        backend = f"; {self.config.backend} {self.config.precision}" if self.config.backend != "torch" \
            or self.config.precision != "fp32" else ""
        return f"loop closure {'on' if self.config.loop_closure else 'off'}; preset {preset}{backend}"

    @classmethod
    def export(cls, weights: str, out: Path, options: ExportOptions) -> ExportReport:
        from baselines.darkslam.export import export_darkslam

        return export_darkslam(weights, out, loop_weights=options.loop_weights, dataset=options.dataset,
                               calibration_frames=options.calibration_frames, method=cls.name)

    def notes(self) -> list[str]:
        if self._runner is None:
            return []
        maps = [f"map {k}: {n} points" for k, n in self._runner.map_points.items()]
        loops = [f"{self._runner.loops_found} loop closures"] if self._runner.loops is not None else []
        return [*loops, *maps]

    @classmethod
    def train(cls, dataset: Dataset, run_dir: Path, config: Any, options: TrainOptions) -> TrainReport:
        from baselines.darkslam.train import train_darkslam

        return train_darkslam(dataset, config, run_dir, max_steps=options.max_steps,
                              device=_torch_device(options.device), resume=options.resume, method=cls.name)


def _ablation_presets(suffix: str, row: str) -> tuple[dict[str, Preset], dict[str, Preset]]:
    """Run and train presets of the paper's ablation ``row``: DarkSLAM's, with the ``-<suffix>`` configs."""
    run = {"odometry": Preset(SLAM_PRESETS["odometry"], row, "PoseNet odometry and depth"),
           "slam": Preset(SLAM_PRESETS["slam"], None, "with LoopNet loop closure (needs loop_weights)")}
    train = {k: _train_preset(k, PRESETS[f"{k}-{suffix}"], row if k == "paper" else None) for k in ("cpu-small", "paper")}
    return run, train


class DarkSLAMNoECA(DarkSLAM):
    """The paper's "Ours without ECA" row: DarkSLAM's trainer with ECA left out of PoseNet (a preset, no code)."""

    name = "darkslam-no-eca"
    display_name = "DarkSLAM without ECA"
    summary = "DarkSLAM with PoseNet's ECA attention left out (the paper's Table 1 ablation)"
    presets, train_presets = _ablation_presets("no-eca", display_name)
    paper_loop_closure = False


class DarkSLAMNoSKA(DarkSLAM):
    """The paper's "Ours without SKA" row: DarkSLAM's trainer with SKA left out of DepthNet (a preset, no code)."""

    name = "darkslam-no-ska"
    display_name = "DarkSLAM without SKA"
    summary = "DarkSLAM with DepthNet's Selective Kernel attention left out (the paper's Table 2 ablation)"
    presets, train_presets = _ablation_presets("no-ska", display_name)
    paper_loop_closure = False


class SCSfMLearner(DarkSLAM):
    """SC-SfM-Learner (SC-Depth V1): DarkSLAM's trainer without ECA and SKA, PoseNet asked in both orders, its
    schedule at the paper's scale (presets of one config); odometry and depth, no loop closure."""

    name = "sc-sfmlearner"
    display_name = "SC-SfM-Learner"
    summary = "SC-SfM-Learner (SC-Depth V1): ResNet18 PoseNet, DispResNet, both-direction pose, no loop closure"
    tasks = frozenset({"trajectory", "depth"})
    paper_loop_closure = False
    presets = {"odometry": Preset(SLAM_PRESETS["odometry"], "SC-SfM-Learner", "PoseNet odometry and depth")}
    train_presets = {"cpu-small": _train_preset("cpu-small", PRESETS["sc-sfmlearner-cpu-small"], None),
                     "paper": _train_preset("paper", PRESETS["sc-sfmlearner"], "SC-SfM-Learner")}


class Shin2022(DarkSLAM):
    """Shin et al., "Maximizing self-supervision from thermal image" (RA-L 2022), on SC-SfMLearner's trainer:
    raw 16-bit frames in, the photometric loss on per-snippet rearranged + CLAHE images, PoseNet on DepthNet's
    encoder, references at -5 and +5 frames (presets of one config); odometry and depth, no loop closure."""

    name = "shin2022"
    display_name = "Shin et al."
    summary = "Shin et al. 2022: raw thermal in, loss on the rearranged + CLAHE snippet, PoseNet on the depth encoder"
    tasks = frozenset({"trajectory", "depth"})
    paper_loop_closure = False
    presets = {"odometry": Preset(SLAM_PRESETS["odometry"], "Shin et al.", "PoseNet odometry and depth")}
    train_presets = {"cpu-small": _train_preset("cpu-small", PRESETS["shin2022-cpu-small"], None),
                     "paper": _train_preset("paper", PRESETS["shin2022"], "Shin et al.")}


@dataclass(frozen=True)
class LoopNetConfig:
    """LoopNet's loop search on its own (``thermalbench run loopnet``)."""

    weights: str | None = None  # a ``train loopnet`` run folder, or its loopnet.pt
    threshold: float = 0.9  # calibrated with ``thermalbench calibrate-loops``, then frozen
    device: str = "cpu"


class LoopNetMethod(Method):
    name = "loopnet"
    display_name = "DarkSLAM LoopNet"
    summary = "DarkSLAM's Siamese ResNet18 keyframe embedding and cosine loop search, without odometry"
    inputs = frozenset({"thermal"})
    tasks = frozenset({"loops"})
    Config = LoopNetConfig
    presets = {"default": Preset(LoopNetConfig(), None, "loop detections of keyframes every 15 frames")}
    TrainConfig = LoopTrainConfig
    train_presets = {k: Preset(c, "DarkSLAM" if k == "paper" else None, f"{c.width}x{c.height}, {c.steps} steps")
                     for k, c in LOOP_PRESETS.items()}

    def __init__(self, config: LoopNetConfig) -> None:
        super().__init__(config)
        self._net: Any = None
        self._size = (96, 64)
        self._file: Path | None = None

    def prepare(self) -> None:
        from baselines.darkslam.run import checkpoint_file, load_loopnet

        if self.config.weights is None:
            raise ConfigError("loopnet needs weights (--weights: a `thermalbench train loopnet` run folder)")
        self._file = checkpoint_file(self.config.weights, "loopnet.pt")
        self._net, spec = load_loopnet(self._file, _torch_device(self.config.device))
        if spec is None:
            log.warning("%s: a bare state dict (no input spec); feeding it %dx%d frames", self._file, *self._size)
        else:
            self._size = (spec.width, spec.height)

    def embed_keyframes(self, sequence: Sequence) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Keyframe indices ``(K,)`` (every 15th frame) and their LoopNet embeddings ``(K, D)``."""
        import torch

        from baselines.darkslam.frames import Triplets
        from baselines.slam.loopsearch import LoopSearchConfig

        if self._net is None:
            self.prepare()
        frames = Triplets(sequence, TrainConfig(width=self._size[0], height=self._size[1], sources=(1,)))
        keys = np.arange(0, len(sequence), LoopSearchConfig.for_benchmark().keyframe_every, dtype=np.int64)
        with torch.no_grad():
            emb = [self._net(torch.from_numpy(np.stack([frames.frame(int(k)) for k in keys[s:s + 32]]))
                             .to(self.config.device)).cpu().numpy() for s in range(0, len(keys), 32)]
        return keys, np.concatenate(emb).astype(np.float64) if emb else np.zeros((0, 1))

    def run(self, sequence: Sequence, writer: SubmissionSequence) -> None:
        from baselines.slam.loopsearch import LoopSearchConfig, detect

        keys, emb = self.embed_keyframes(sequence)
        dets = detect(keys, emb, LoopSearchConfig.for_benchmark(self.config.threshold))
        writer.loops([(d.query, d.match, d.score) for d in dets])

    def weight_files(self) -> list[Path]:
        return [self._file] if self._file is not None else []

    def input_resolution(self) -> str:
        return f"{self._size[0]}x{self._size[1]}"

    def precision(self) -> str:
        return "float32"

    def hardware(self) -> str:
        return _hardware(self.config.device)

    @classmethod
    def train(cls, dataset: Dataset, run_dir: Path, config: Any, options: TrainOptions) -> TrainReport:
        from baselines.darkslam.train_loopnet import train_loopnet

        return train_loopnet(dataset, config, run_dir, max_steps=options.max_steps,
                             device=_torch_device(options.device))


__all__ = ["DarkSLAM", "DarkSLAMNoECA", "DarkSLAMNoSKA", "LoopNetConfig", "LoopNetMethod", "SCSfMLearner"]
