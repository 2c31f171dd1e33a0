"""DarkSLAM's frames: what PoseNet, DepthNet and LoopNet take of a dataset sequence, in training and in the
SLAM run alike (:class:`Triplets`), and the left-right mirroring of training samples with their intrinsics."""

from __future__ import annotations

import cv2
import numpy as np

from baselines.darkslam.config import TrainConfig
from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError


class Triplets:
    """Training samples of one sequence: a target frame and its source frames (``cfg.sources`` offsets),
    all usable (not frozen, duplicate or blank; no gap between them).

    :meth:`frame`: enhanced 8-bit thermal scaled to [0, 1], resized to ``height x width`` with the
    intrinsics scaled alike (``K``) and, with ``cfg.undistort``, undistorted to that pinhole camera
    (bilinear remap after the area resize); :meth:`image`: the same normalised by ``cfg.input_mean`` and
    ``cfg.input_std``, what PoseNet and DepthNet take. :meth:`depth_to_sensor` brings a depth map of the
    network's input back onto the sensor's pixels."""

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

    def __len__(self) -> int:
        return len(self.targets)

    def image(self, i: int) -> np.ndarray:
        """Frame ``i`` as PoseNet and DepthNet take it, ``(1, height, width)`` float32, normalised."""
        return self.normalise(self.frame(i))

    def normalise(self, frame: np.ndarray) -> np.ndarray:
        """A :meth:`frame` as the networks take it: ``(frame - input_mean) / input_std``, float32."""
        return ((frame - self.cfg.input_mean) / self.cfg.input_std).astype(np.float32)

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` in [0, 1], ``(1, height, width)`` float32 (LoopNet's input)."""
        img = np.asarray(cv2.resize(self.seq.thermal_enhanced(i), (self.cfg.width, self.cfg.height),
                                    interpolation=cv2.INTER_AREA))
        if self._undistort is not None:
            mx, my = self._undistort
            img = np.asarray(cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        return img.astype(np.float32)[None] / 255.0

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

    def sample(self, k: int) -> tuple[np.ndarray, list[np.ndarray]]:
        i = self.targets[k]
        return self.image(i), [self.image(i + o) for o in self.cfg.sources]


def mirror(sample: tuple[np.ndarray, list[np.ndarray]], flip: bool) -> tuple[np.ndarray, list[np.ndarray]]:
    """A training sample ``(target (1, H, W), [sources])`` mirrored left-right when ``flip``."""
    if not flip:
        return sample
    return np.ascontiguousarray(sample[0][..., ::-1]), [np.ascontiguousarray(x[..., ::-1]) for x in sample[1]]


def mirror_K(K: np.ndarray, width: int) -> np.ndarray:
    """The intrinsics of the left-right mirrored image: ``cx -> width - 1 - cx`` (pixel-centre convention)."""
    K = K.copy()
    K[0, 2] = width - 1 - K[0, 2]
    return K


__all__ = ["Triplets", "mirror", "mirror_K"]
