"""DarkSLAM's configs (no torch: ``thermalbench methods`` lists them without it): :class:`TrainConfig` of
PoseNet + DepthNet training with its presets (the paper's settings, ``cpu-small``, the paper's two ablation
rows and SC-SfM-Learner), :class:`LoopTrainConfig` of LoopNet training, and :class:`SlamConfig` of the SLAM
run."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from baselines.method import InputSpec, check_backend
from thermalbench.config import from_mapping
from thermalbench.errors import ConfigError


@dataclass(frozen=True)
class TrainConfig:
    # defaults = the cpu-small preset: 1500 steps in about 10 minutes on 2 idle cores (0.35-0.5 s/step)
    name: str = "cpu-small"
    height: int = 64
    width: int = 96
    batch: int = 4
    lr: float = 2e-4
    steps_per_epoch: int = 100
    epochs: int = 15
    sources: tuple[int, ...] = (1,)  # frame offsets of the source views
    eca: bool = True
    ska: bool = True
    # PoseNet's rotation output scale (SC-SfMLearner, and the paper preset: 0.01, as its translation's; with
    # 0.01 the yaw stayed 100x too small here: std 0.0001-0.0002 rad at steps 300-800 against the truth's
    # 0.0245; see docs/darkslam.md)
    rot_scale: float = 0.1
    # PoseNet's translation output scale (SC-SfMLearner, and the paper preset: 0.01). With 0.01 from random init
    # at 96x64 the disparity outran the translation and saturated its sigmoid within 30-40 steps (every pixel
    # at 10.01 or 0.01, no gradient back) for the networks without SKA: SC-SfMLearner, Shin et al. and
    # DarkSLAM without SKA, measured 2026-12-16; with 0.1 it stayed within its bounds (docs/darkslam.md)
    trans_scale: float = 0.1
    depth_encoder: str = "resnet18"
    dino_checkpoint: str | None = None  # a local torchvision-layout ResNet-50 state dict; never downloaded
    w_geo: float = 0.5
    # DepthNet scales the photometric and geometry losses are computed at (1: full resolution only, as
    # SC-SfMLearner's default --num-scales 1; SfMLearner: 4): at scale s the images are area-downsampled to that
    # disparity's size and K with them, and the pair losses are averaged over the scales
    loss_scales: int = 1
    w_smooth: float = 0.1
    val_every: int = 50
    val_frames: int = 8
    checkpoint_every: int = 50
    seed: int = 0
    sequences: tuple[str, ...] = ()  # () = the dataset's "train" split, or every sequence
    amp: bool = False  # mixed precision for the networks (bfloat16 on CPU, float16 + loss scaling on CUDA)
    # steps before the auto-mask applies: it flattens the loss on the wrong side of zero motion (measured on
    # turns: mirrored rotation 0.238, none 0.229, true 0.086 with it; 0.315 / 0.278 / 0.113 without), so a
    # network from random init that starts turning the wrong way gets almost no gradient back. None: never
    # (cpu-small since 2026-12-16: switched on at step 1000, it left DarkSLAM and DarkSLAM without SKA turning
    # the wrong way on the 120 s drive, turn sums about -35 and +72 deg for the truth's -90; DarkSLAM without it,
    # the same seed and drives, -93 to -95 deg and ATE 12.8 m against 47.8 m; DarkSLAM without SKA still turned
    # the wrong way without it: docs/darkslam.md)
    auto_mask_after: int | None = 0
    flip: bool = True  # mirror half the samples left-right (K's cx mirrored too): left and right turns alike
    # remove the lens distortion (calib.yaml) from the resized frames, so the pinhole warp of training holds
    # (the synthetic rig's k1 = -0.16 bends rays by ~2 px at 96 px width; measured 2026-12-14 with the former
    # preset, batch 2, at step 500: yaw correlation with ground truth 0.95 undistorted, 0.85 distorted)
    undistort: bool = True
    # the networks see, and the losses compare, (frame - input_mean) / input_std, frames in [0, 1]
    # (SC-SfMLearner's normalisation; measured on the acceptance drives at 300 steps: predicted depth spans
    # 7.8x between its 5th and 95th percentiles normalised, 1.4x on [0, 1] frames, the truth ~10x)
    input_mean: float = 0.45
    input_std: float = 0.225
    tensorboard: bool = True  # event files in RUN_DIR/tensorboard beside log.csv (needs the tensorboard package)
    # how PoseNet is asked for a pair's two directions: "time" (once, in time order; the other direction its
    # inverse: DarkSLAM here, see train.time_ordered_pose) or "both" (once per order, as SC-SfMLearner does)
    pose_order: str = "time"
    # what the networks take: the enhanced 8-bit frames, or the raw radiometric counts / raw_scale (Shin et al.)
    input: str = "enhanced"
    raw_scale: float = 16384.0  # 2^14: the raw counts' range
    # what the photometric loss compares: the network's input, or Shin et al.'s per-snippet loss image
    # (baselines.nn.thermal_image: min-max over the snippet, rearrangement in rearrange_bins, CLAHE)
    loss_image: str = "input"
    rearrange_bins: int = 30
    clahe_clip: float = 2.0
    clahe_tiles: int = 8
    # PoseNet's encoder: its own ResNet18 on the stacked pair, or DepthNet's encoder on each frame (Shin et al.)
    pose_encoder: str = "own"

    def __post_init__(self) -> None:
        for key, allowed in (("input", ("enhanced", "raw")), ("loss_image", ("input", "shin")),
                             ("pose_encoder", ("own", "shared"))):
            if getattr(self, key) not in allowed:
                raise ConfigError(f"train: {key} must be {' or '.join(allowed)}, got {getattr(self, key)!r}")
        if self.raw_scale <= 0 or self.rearrange_bins < 2 or self.clahe_clip <= 0 or self.clahe_tiles < 1:
            raise ConfigError("train: raw_scale > 0, rearrange_bins >= 2, clahe_clip > 0 and clahe_tiles >= 1 are required")
        if self.height % 32 or self.width % 32:
            raise ConfigError(f"train: height and width must be multiples of 32, got {self.height}x{self.width}")
        if self.batch < 1 or self.lr <= 0 or not self.sources or 0 in self.sources:
            raise ConfigError("train: batch >= 1, lr > 0 and non-zero source offsets are required")
        a = self.auto_mask_after
        if a is not None and (isinstance(a, bool) or not isinstance(a, int) or a < 0):
            raise ConfigError(f"train: auto_mask_after must be >= 0 or null (never), got {self.auto_mask_after}")
        if not 1 <= self.loss_scales <= 4:
            raise ConfigError(f"train: loss_scales must be 1 to 4 (DepthNet's disparity scales), got {self.loss_scales}")
        if not self.input_std > 0:
            raise ConfigError(f"train: input_std must be positive, got {self.input_std}")
        if self.pose_order not in ("time", "both"):
            raise ConfigError(f"train: pose_order must be time or both, got {self.pose_order!r}")
        if self.depth_encoder not in ("resnet50", "resnet18"):
            raise ConfigError(f"train: depth_encoder must be resnet50 or resnet18, got {self.depth_encoder!r}")

    @property
    def total_steps(self) -> int:
        return self.steps_per_epoch * self.epochs


PRESETS = {  # the first is the default
    # minutes on 2 CPU cores
    # no moving objects in the synthetic drives; no flips: their tours turn left only, and with mirrored samples
    # (right turns) PoseNet came out of 1500 steps blind to a turn's direction (the same yaw sign for a pair and
    # for its mirror image: 5 of 7 networks, tools/posenet_turns.py, some turning the wrong way); without them
    # DarkSLAM without SKA turned -77 to -79 deg of the truth's -90 at step 200, with them +25 to +30 (docs/darkslam.md)
    "cpu-small": TrainConfig(auto_mask_after=None, flip=False),
    # the paper's settings: 640x480, batch 4, Adam 2e-4, 1000 iterations x 100 epochs
    "paper": TrainConfig(name="paper", height=480, width=640, batch=4, lr=2e-4, steps_per_epoch=1000, epochs=100,
                         sources=(-1, 1), depth_encoder="resnet50", rot_scale=0.01, trans_scale=0.01, val_every=1000, val_frames=50,
                         checkpoint_every=1000),
}
# the paper's ablation rows: its settings with one attention module left out, at the paper's and the CPU scale
for _scale in ("paper", "cpu-small"):
    PRESETS[f"{_scale}-no-eca"] = dataclasses.replace(PRESETS[_scale], name=f"{_scale}-no-eca", eca=False)
    PRESETS[f"{_scale}-no-ska"] = dataclasses.replace(PRESETS[_scale], name=f"{_scale}-no-ska", ska=False)
# SC-SfM-Learner (SC-Depth V1) as its public code does it: PoseResNet18 without ECA, DispResNet without SKA,
# PoseNet asked in both orders, its loss weights (photo 1, smooth 0.1, geometry 0.5) and normalisation
# ((x - 0.45) / 0.225), as this trainer's; at the paper's scale its own schedule (Adam 1e-4, batch 4, 200 epochs
# x 1000 iterations) with ResNet50 depth on the 640x480 thermal frames; at the CPU scale cpu-small's schedule,
# ResNet18 depth and rotation scale, and PoseNet asked in time order only (deviations from the original:
# docs/baselines.md). Asked in both orders from random init (no ImageNet weights here), its cpu-small PoseNet came
# out blind to a pair's order: on the calibration drive's turning pairs the reverse order's yaw was 0.08 of the
# forward one's inverse after 1500 steps and 0.16 after 2100, and it turned -41 to -57 deg (1500 steps), -18 to
# -30 deg (2100) of the truth's -90 (tools/posenet_turns.py, 2026-12-17); in time order the same trainer without
# ECA or without SKA turned -88 to -99 deg
PRESETS["sc-sfmlearner"] = dataclasses.replace(PRESETS["paper"], name="sc-sfmlearner", eca=False, ska=False, lr=1e-4,
                                               epochs=200, pose_order="both")
PRESETS["sc-sfmlearner-cpu-small"] = dataclasses.replace(PRESETS["cpu-small"], name="sc-sfmlearner-cpu-small",
                                                         eca=False, ska=False)
# Shin et al. (RA-L 2022) on SC-SfMLearner's trainer: raw frames / 2^14 in, the loss on the per-snippet rearranged
# + CLAHE image, PoseNet on DepthNet's (ResNet18) encoder, references at -5 and +5 frames, smoothness 0.01,
# geometry 0.5, SSIM 0.85 (docs/baselines.md lists what is taken from the paper and what is assumed)
_SHIN = {"eca": False, "ska": False, "pose_order": "both", "input": "raw", "loss_image": "shin",
         "pose_encoder": "shared", "sources": (-5, 5), "w_smooth": 0.01, "w_geo": 0.5, "depth_encoder": "resnet18"}
PRESETS["shin2022"] = dataclasses.replace(PRESETS["sc-sfmlearner"], name="shin2022", **_SHIN)  # type: ignore[arg-type]
# cpu-small: PoseNet in time order (as sc-sfmlearner's cpu-small) and references at -1 and +1 frames. Measured on
# the acceptance tool's drives (tools/posenet_turns.py on its calibration drive, 2026-12-17): with Shin et al.'s
# -5 / +5 its PoseNet learned no rotation (turns +1 to +3 deg of the truth's -90 after 200 steps in time order; a
# constant yaw for every pair, whatever the order or mirroring, after 1500 steps in both orders); with -1 / +1 in
# time order it turned -81 to -87 deg after 200 steps
PRESETS["shin2022-cpu-small"] = dataclasses.replace(PRESETS["sc-sfmlearner-cpu-small"], name="shin2022-cpu-small",
                                                    **{**_SHIN, "pose_order": "time", "sources": (-1, 1)})  # type: ignore[arg-type]
# the rows of the paper's tables that a preset stands for (docs/methods.md)
PAPER_ROWS = {"paper": "DarkSLAM", "paper-no-eca": "DarkSLAM without ECA", "paper-no-ska": "DarkSLAM without SKA",
              "sc-sfmlearner": "SC-SfM-Learner", "shin2022": "Shin et al."}


def resolve_config(preset: str, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """A preset with ``overrides`` (YAML keys of :class:`TrainConfig`) applied.

    Raises:
        ConfigError: unknown preset (the known ones are listed) or key.
    """
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    base = dataclasses.asdict(PRESETS[preset])
    base.update(overrides or {})
    return from_mapping(TrainConfig, base, f"train preset {preset}",
                        {"sources": lambda v: tuple(int(x) for x in v), "sequences": lambda v: tuple(str(x) for x in v)})


def input_spec(cfg: TrainConfig) -> InputSpec:
    """What PoseNet and DepthNet trained with ``cfg`` take (recorded in the checkpoint)."""
    return InputSpec(cfg.width, cfg.height, 1, cfg.input_mean, cfg.input_std, cfg.undistort,
                     {"posenet": "resnet18" if cfg.pose_encoder == "own" else f"shared {cfg.depth_encoder}",
                      "eca": cfg.eca, "rot_scale": cfg.rot_scale, "trans_scale": cfg.trans_scale, "depthnet": cfg.depth_encoder, "ska": cfg.ska,
                      "input": cfg.input if cfg.input == "enhanced" else f"raw / {cfg.raw_scale:g}"})


@dataclass(frozen=True)
class LoopTrainConfig:
    name: str = "cpu-small"
    height: int = 64  # the resolution of DarkSLAM's cpu-small preset, at which the SLAM run feeds it
    width: int = 96
    batch: int = 8
    lr: float = 1e-4
    steps: int = 400
    margin: float = 1.0
    pos_radius_m: float = 5.0
    # nearer than the harness's loop radius (10 m) plus a margin: places 10-30 m apart count as false loops
    # (with 30 m LoopNet scored a 28 m pair of every test drive above its true revisits)
    neg_radius_m: float = 15.0
    min_separation_frames: int = 150
    seed: int = 0

    def __post_init__(self) -> None:
        if self.height % 32 or self.width % 32 or self.batch < 2 or self.steps < 1:
            raise ConfigError("train loopnet: height and width multiples of 32, batch >= 2, steps >= 1")


LOOP_PRESETS = {"cpu-small": LoopTrainConfig(),  # the first is the default
                "paper": LoopTrainConfig(name="paper", height=480, width=640, batch=32, lr=1e-4, steps=100_000)}


@dataclass(frozen=True)
class SlamConfig:
    """The SLAM run (``thermalbench run darkslam``): which weights, and what it writes."""

    weights: str | None = None  # a ``train darkslam`` run folder, or its checkpoint.pt
    loop_weights: str | None = None  # a ``train loopnet`` run folder, or its loopnet.pt
    loop_closure: bool = True
    threshold: float = 0.9  # LoopNet similarity threshold (``thermalbench calibrate-loops``, then frozen)
    depth_every: int = 1  # depth for every N-th frame (0: none)
    map: str | None = None  # write the TSDF map of the keyframes here (PLY)
    device: str = "cpu"
    # how the networks run (baselines.nn.engines): torch (eager), onnxruntime or openvino, at fp32, bf16 or int8;
    # the last two run the exported models in `models` (a `thermalbench export` folder of these weights)
    backend: str = "torch"
    precision: str = "fp32"
    models: str | None = None

    def __post_init__(self) -> None:
        if self.depth_every < 0:
            raise ConfigError(f"depth_every must be >= 0 (0: no depth), got {self.depth_every}")
        check_backend(self.backend, self.precision)
        if self.backend != "torch" and self.models is None:
            raise ConfigError(f"backend {self.backend} runs exported models: set models to a `thermalbench export` "
                              "folder of these weights")


SLAM_PRESETS = {"slam": SlamConfig(), "odometry": SlamConfig(loop_closure=False)}


