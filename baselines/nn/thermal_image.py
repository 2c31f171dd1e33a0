"""Shin et al. (RA-L 2022)'s loss image of a thermal snippet (numpy and OpenCV, no torch).

The networks take the raw radiometric frames; the photometric loss compares images made per snippet (the
target and its source frames together, so that one scene point keeps one value across the snippet):
group-wise min-max of the raw values (the window from the mean of the frames' minima to the mean of their
maxima), then the *rearrangement* (a histogram of the snippet's pixels in
``bins`` equal bins over [0, 1]; each bin's interval mapped linearly onto an interval as wide as the fraction
of pixels in it: a piecewise-linear histogram equalisation that spreads crowded temperatures and squeezes
empty ones), then CLAHE per frame (``clip`` 2.0 outdoors, ``tiles`` x ``tiles`` tiles). The training
frames (:meth:`baselines.darkslam.frames.Triplets.loss_snippet`) then normalise them as the network input,
``(x - 0.45) / 0.225``, as Shin et al.'s code does before the loss.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import ConfigError


def group_minmax(frames: Sequence[NDArray[np.floating]]) -> list[NDArray[np.float64]]:
    """The frames ``(H, W)`` scaled to [0, 1] by the snippet's common window: the mean of the frames' minima to
    the mean of their maxima (Shin et al.'s local window at trust ratio 1), values outside it clipped."""
    lo = float(np.mean([np.min(f) for f in frames]))
    hi = float(np.mean([np.max(f) for f in frames]))
    span = hi - lo if hi > lo else 1.0
    return [np.clip((np.asarray(f, np.float64) - lo) / span, 0.0, 1.0) for f in frames]


def rearrange(frames: Sequence[NDArray[np.floating]], bins: int = 30) -> list[NDArray[np.float64]]:
    """Frames in [0, 1] remapped by the snippet's histogram: value ``x`` in bin ``b = [e_b, e_b+1)`` goes to
    ``c_b + (x - e_b) * bins * p_b``, with ``p_b`` the fraction of the snippet's pixels in bin ``b`` and ``c_b``
    the fraction below it. Monotonic; [0, 1] onto [0, 1]."""
    if bins < 2:
        raise ConfigError(f"rearrangement needs at least 2 bins, got {bins}")
    allpix = np.concatenate([np.asarray(f, np.float64).ravel() for f in frames])
    if allpix.size == 0 or allpix.min() < 0 or allpix.max() > 1:
        raise ConfigError("rearrangement takes frames in [0, 1] (group_minmax first)")
    counts, edges = np.histogram(allpix, bins=bins, range=(0.0, 1.0))
    p = counts / allpix.size
    c = np.concatenate([[0.0], np.cumsum(p)])
    out = []
    for f in frames:
        x = np.asarray(f, np.float64)
        b = np.clip((x * bins).astype(np.int64), 0, bins - 1)
        out.append(c[b] + (x - edges[b]) * bins * p[b])
    return out


def clahe(frame: NDArray[np.floating], clip: float = 2.0, tiles: int = 8) -> NDArray[np.float32]:
    """OpenCV's CLAHE of a frame in [0, 1] (quantised to 8 bits), back in [0, 1] float32."""
    u8 = np.clip(np.rint(np.asarray(frame) * 255.0), 0, 255).astype(np.uint8)
    eq = cv2.createCLAHE(clipLimit=clip, tileGridSize=(tiles, tiles)).apply(u8)
    return (eq.astype(np.float32) / 255.0).astype(np.float32)


def loss_images(raw: Sequence[NDArray[np.floating]], bins: int = 30, clip: float = 2.0, tiles: int = 8
                ) -> list[NDArray[np.float32]]:
    """Shin et al.'s loss images of one snippet of raw frames ``(H, W)`` (any scale): min-max over the snippet,
    rearrangement, CLAHE."""
    return [clahe(f, clip, tiles) for f in rearrange(group_minmax(raw), bins)]


__all__ = ["clahe", "group_minmax", "loss_images", "rearrange"]
