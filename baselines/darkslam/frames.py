"""DarkSLAM's frames: what PoseNet, DepthNet and LoopNet take of a dataset sequence, in training and in the
SLAM run alike (:class:`Triplets`), and the left-right mirroring of training samples with their intrinsics."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from baselines.darkslam.config import TrainConfig
from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError, DatasetError


class Triplets:
    """Training samples of one sequence: a target frame and its source frames (``cfg.sources`` offsets),
    all usable (not frozen, duplicate or blank; no gap between them).

    :meth:`frame`: enhanced 8-bit thermal scaled to [0, 1] (``cfg.input: raw``: the raw counts divided by
    ``cfg.raw_scale``), resized to ``height x width`` with the
    intrinsics scaled alike (``K``) and, with ``cfg.undistort``, undistorted to that pinhole camera
    (bilinear remap after the area resize); :meth:`image`: the same normalised by ``cfg.input_mean`` and
    ``cfg.input_std``, what PoseNet and DepthNet take. :meth:`depth_to_sensor` brings a depth map of the
    network's input back onto the sensor's pixels. With ``cfg.loss_image: shin`` a sample also carries the
    loss images of its snippet (:func:`baselines.nn.thermal_image.loss_images` of the resampled raw frames).

    Raises:
        DatasetError: raw frames needed (``input: raw`` or ``loss_image: shin``) and the sequence has none.
    """

    def __init__(self, seq: Sequence, cfg: TrainConfig) -> None:
        self.seq, self.cfg = seq, cfg
        f = seq.frames
        usable = ~(f["frozen"] | f["duplicate"] | f["blank"])
        gap = f["gap_before"]
        lo, hi = min(cfg.sources), max(cfg.sources)
        self.targets = [i for i in range(max(0, -lo), len(seq) - max(0, hi))
                        if all(usable[i + o] for o in (0, *cfg.sources)) and not gap[i + min(lo, 0) + 1: i + max(hi, 0) + 1].any()]
        self.sensor = seq.calib.thermal
        self.camera = self.sensor.scaled(cfg.width, cfg.height)  # the lens at the network's resolution
        self.K = self.camera.K.astype(np.float32)
        distorted = self.sensor.distortion_model != "none" and any(self.sensor.distortion)
        self._undistort = self.camera.undistort_map() if cfg.undistort and distorted else None
        self._to_sensor: tuple[np.ndarray, np.ndarray] | None = None
        self.needs_raw = cfg.input == "raw" or cfg.loss_image == "shin"
        if self.needs_raw and len(seq) and not seq.has("thermal/raw", self.targets[0] if self.targets else 0):
            raise DatasetError(f"sequence {seq.root}: no raw thermal frames (thermal/raw/); training or running "
                               f"with input {cfg.input} and loss image {cfg.loss_image} reads them")

    def __len__(self) -> int:
        return len(self.targets)

    def image(self, i: int) -> np.ndarray:
        """Frame ``i`` as PoseNet and DepthNet take it, ``(1, height, width)`` float32, normalised."""
        return self.normalise(self.frame(i))

    def normalise(self, frame: np.ndarray) -> np.ndarray:
        """A :meth:`frame` as the networks take it: ``(frame - input_mean) / input_std``, float32."""
        return ((frame - self.cfg.input_mean) / self.cfg.input_std).astype(np.float32)

    def _resampled(self, img: np.ndarray) -> np.ndarray:
        """A sensor image resized to the network's input (and undistorted with ``cfg.undistort``), its dtype kept."""
        out = np.asarray(cv2.resize(img, (self.cfg.width, self.cfg.height), interpolation=cv2.INTER_AREA))
        if self._undistort is not None:
            mx, my = self._undistort
            out = np.asarray(cv2.remap(out, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        return out

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` in [0, 1], ``(1, height, width)`` float32 (LoopNet's input)."""
        if self.cfg.input == "raw":
            raw = self._resampled(self.seq.thermal_raw(i)).astype(np.float32)
            return np.clip(raw / np.float32(self.cfg.raw_scale), 0.0, 1.0)[None]
        return self._resampled(self.seq.thermal_enhanced(i)).astype(np.float32)[None] / 255.0

    def loss_snippet(self, indices: list[int]) -> list[np.ndarray]:
        """Shin et al.'s loss images ``(1, height, width)`` of the frames ``indices`` taken as one snippet,
        normalised as the network input (:meth:`normalise`; their code normalises them alike, so the photometric
        terms weigh against the geometry and smoothness terms as there: unnormalised, the L1 term is 1 /
        ``input_std`` = 4.4x smaller)."""
        from baselines.nn.thermal_image import loss_images

        c = self.cfg
        raws = [self._resampled(self.seq.thermal_raw(i)).astype(np.float64) for i in indices]
        return [self.normalise(x[None]) for x in loss_images(raws, c.rearrange_bins, c.clahe_clip, c.clahe_tiles)]

    def depth_to_sensor(self, depth: np.ndarray) -> np.ndarray:
        """A map ``(height, width)`` over the network's input (undistorted with ``cfg.undistort``) resampled
        onto the sensor's pixels ``(H, W)`` (bilinear), as the dataset's depth ground truth is."""
        if depth.shape != (self.cfg.height, self.cfg.width):
            raise ConfigError(f"depth_to_sensor: expected a {self.cfg.height}x{self.cfg.width} map, got {depth.shape}")
        if self._undistort is None:
            return cv2.resize(depth, (self.sensor.width, self.sensor.height), interpolation=cv2.INTER_LINEAR)
        if self._to_sensor is None:
            self._to_sensor = self.sensor.to_pinhole_map(self.camera.pinhole)
        mx, my = self._to_sensor
        return np.asarray(cv2.remap(depth, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))

    def sample(self, k: int) -> Sample:
        """Training sample ``k``: the target and source network inputs, and their loss images when the loss
        compares other images than the inputs."""
        i = self.targets[k]
        idx = [i, *(i + o for o in self.cfg.sources)]
        imgs = [self.image(j) for j in idx]
        loss = self.loss_snippet(idx) if self.cfg.loss_image == "shin" else None
        return Sample(imgs[0], imgs[1:], None if loss is None else (loss[0], loss[1:]))


@dataclass(frozen=True)
class Sample:
    """A target ``(1, H, W)``, its sources, and (target, sources) loss images when they differ from the inputs."""

    target: np.ndarray
    sources: list[np.ndarray]
    loss: tuple[np.ndarray, list[np.ndarray]] | None = None


def mirror(sample: Sample, flip: bool) -> Sample:
    """A training sample mirrored left-right when ``flip`` (its loss images too)."""
    if not flip:
        return sample

    def m(x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(x[..., ::-1])

    loss = None if sample.loss is None else (m(sample.loss[0]), [m(x) for x in sample.loss[1]])
    return Sample(m(sample.target), [m(x) for x in sample.sources], loss)


def mirror_K(K: np.ndarray, width: int) -> np.ndarray:
    """The intrinsics of the left-right mirrored image: ``cx -> width - 1 - cx`` (pixel-centre convention)."""
    K = K.copy()
    K[0, 2] = width - 1 - K[0, 2]
    return K


__all__ = ["Sample", "Triplets", "mirror", "mirror_K"]
