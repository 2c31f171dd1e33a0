"""Depth metrics (Eigen et al.), per image then averaged over images.

For one image, with ``gt`` the ground truth and ``pred`` the prediction (metres; ``(H, W)``):

- valid pixels: ``min_depth < gt < max_depth`` (and, optionally, the prediction finite and > 0 before
  scaling; a pixel the method left empty is an error, not skipped: it is set to ``min_depth``);
- ``pred`` is resized to the ground truth's size in inverse depth (disparity, bilinear) when the sizes
  differ; ``scaling="median"`` (monocular methods) multiplies it by ``ratio = median(gt) / median(pred)``
  over the valid pixels; ``"none"`` (metric methods) leaves it; then it is clamped to
  ``[min_depth, max_depth]``;
- ``abs_rel = mean |p - g| / g``; ``sq_rel = mean (p - g)^2 / g`` (Eigen, as monodepth2 and SC-SfMLearner);
  ``sq_rel_kitti = mean (p - g)^2 / g^2`` (the KITTI depth devkit's variant, under its own name);
  ``rmse = sqrt(mean (p - g)^2)``; ``rmse_log = sqrt(mean (ln p - ln g)^2)``;
  ``a_k = mean(max(p / g, g / p) < 1.25^k)``;
- the same metrics restricted to ground-truth range bins (default 0-20, 20-40, 40-80 m).

A sequence's figure is the mean over its images of each per-image figure (images without a valid
pixel are skipped and counted); the median and standard deviation of the median-scaling ratios are
reported.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench.config import from_mapping
from thermalbench.errors import ConfigError
from thermalbench.metrics.trajectory import MetricError

DEPTH_KEYS = ("abs_rel", "sq_rel", "sq_rel_kitti", "rmse", "rmse_log", "a1", "a2", "a3")


@dataclass(frozen=True)
class DepthConfig:
    """Settings of the depth metrics (part of a frozen benchmark config)."""

    min_depth_m: float = 1e-3
    max_depth_m: float = 80.0
    scaling: str = "median"  # median | none
    range_bins_m: tuple[tuple[float, float], ...] = ((0.0, 20.0), (20.0, 40.0), (40.0, 80.0))

    def __post_init__(self) -> None:
        if self.scaling not in ("median", "none"):
            raise ConfigError(f"depth scaling must be median or none, got {self.scaling!r}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise ConfigError(f"depth range must satisfy 0 < min < max, got {self.min_depth_m}, {self.max_depth_m}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DepthConfig:
        return from_mapping(cls, d, "depth config",
                            {"range_bins_m": lambda v: tuple((float(a), float(b)) for a, b in v)})


def resize_depth(pred: NDArray[np.floating], shape: tuple[int, int]) -> NDArray[np.float64]:
    """``pred (h, w)`` to ``shape (H, W)`` by bilinear resizing of its inverse (0 stays invalid)."""
    p = np.asarray(pred, np.float64)
    if p.shape == shape:
        return p
    disp = np.where(p > 0, 1.0 / np.where(p > 0, p, 1.0), 0.0)
    disp = cv2.resize(disp, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return np.where(disp > 0, 1.0 / np.where(disp > 0, disp, 1.0), 0.0)


def image_errors(pred: NDArray[np.floating], gt: NDArray[np.floating], cfg: DepthConfig
                 ) -> tuple[dict[str, float], float, dict[str, dict[str, float]]] | None:
    """Metrics of one image: ``(errors, ratio, errors per range bin)``, or None without valid pixels.

    Raises:
        MetricError: ``pred`` is not 2-D.
    """
    from thermalbench.metrics import _depth_kernels as k

    g = np.ascontiguousarray(gt)
    if np.ndim(pred) != 2:
        raise MetricError(f"a depth prediction must be (H, W), got shape {np.shape(pred)}")
    p = np.ascontiguousarray(pred) if np.shape(pred) == g.shape else resize_depth(pred, g.shape)
    # one pass gathers the valid pixels (a sparse LiDAR map has about 6 % of them), one more sums every error
    # of the image and of its range bins (numba), without a temporary array per metric
    gv, pv = k.valid_pixels(g.ravel(), p.ravel(), cfg.min_depth_m, cfg.max_depth_m, cfg.min_depth_m)
    if gv.size == 0:
        return None
    ratio = float(np.median(gv) / np.median(pv)) if cfg.scaling == "median" else 1.0
    bins = np.asarray(cfg.range_bins_m, np.float64).reshape(-1, 2)
    sums = k.error_sums(pv, gv, ratio, cfg.min_depth_m, cfg.max_depth_m, bins)
    per_bin = {f"{lo:g}-{hi:g}": _from_sums(sums[1 + b]) for b, (lo, hi) in enumerate(cfg.range_bins_m)
               if sums[1 + b, 8] > 0}
    return _from_sums(sums[0]), ratio, per_bin


def _from_sums(s: NDArray[np.float64]) -> dict[str, float]:
    """The metrics of one row of :func:`~thermalbench.metrics._depth_kernels.error_sums`."""
    n = s[8]
    return {"abs_rel": float(s[0] / n), "sq_rel": float(s[1] / n), "sq_rel_kitti": float(s[2] / n),
            "rmse": float(np.sqrt(s[3] / n)), "rmse_log": float(np.sqrt(s[4] / n)), "a1": float(s[5] / n),
            "a2": float(s[6] / n), "a3": float(s[7] / n)}


@dataclass
class DepthMetrics:
    """A sequence's depth figures: the mean over images of each per-image figure."""

    abs_rel: float
    sq_rel: float
    sq_rel_kitti: float
    rmse: float
    rmse_log: float
    a1: float
    a2: float
    a3: float
    images: int
    images_without_valid_gt: int
    scale_ratio_median: float
    scale_ratio_std: float
    scaling: str
    by_range: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def evaluate_depth(pairs: Iterable[tuple[NDArray[np.floating], NDArray[np.floating]]], cfg: DepthConfig | None = None
                   ) -> DepthMetrics:
    """Mean per-image metrics over ``(prediction, ground truth)`` pairs (streamed: one image in memory).

    Raises:
        MetricError: no image has a valid ground-truth pixel, or a metric is not finite.
    """
    cfg = cfg or DepthConfig()
    sums = dict.fromkeys(DEPTH_KEYS, 0.0)
    bin_sums: dict[str, dict[str, float]] = {}
    bin_counts: dict[str, int] = {}
    ratios: list[float] = []
    empty = 0
    for pred, gt in pairs:
        r = image_errors(pred, gt, cfg)
        if r is None:
            empty += 1
            continue
        errs, ratio, bins = r
        for k in DEPTH_KEYS:
            sums[k] += errs[k]
        ratios.append(ratio)
        for name, be in bins.items():
            acc = bin_sums.setdefault(name, dict.fromkeys(DEPTH_KEYS, 0.0))
            for k in DEPTH_KEYS:
                acc[k] += be[k]
            bin_counts[name] = bin_counts.get(name, 0) + 1
    n = len(ratios)
    if n == 0:
        raise MetricError(f"no depth image with valid ground truth ({empty} images, all without a pixel in "
                          f"({cfg.min_depth_m:g}, {cfg.max_depth_m:g}) m)")
    bad = [k for k, v in sums.items() if not np.isfinite(v)]
    if bad:
        raise MetricError(f"non-finite depth metric(s) {', '.join(bad)}; nothing is recorded")
    by_range = {name: {k: v / bin_counts[name] for k, v in acc.items()} | {"images": bin_counts[name]}
                for name, acc in bin_sums.items()}
    return DepthMetrics(**{k: v / n for k, v in sums.items()}, images=n, images_without_valid_gt=empty,
                        scale_ratio_median=float(np.median(ratios)), scale_ratio_std=float(np.std(ratios)),
                        scaling=cfg.scaling, by_range=by_range)


__all__ = ["DEPTH_KEYS", "DepthConfig", "DepthMetrics", "evaluate_depth", "image_errors", "resize_depth"]
