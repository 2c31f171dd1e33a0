"""Thermal enhancement: 16-bit raw counts to 8-bit frames, consistent over a sequence.

``darkslam`` (the seed paper's preprocessing, parameters in :class:`EnhanceConfig`):

1. *stretch the brightness range*: ``x = (raw - lo) / (hi - lo)``, clipped to [0, 1], where ``lo``
   and ``hi`` are the ``low_percentile`` / ``high_percentile`` of the whole sequence's histogram
   (never per frame, so a hot object entering the view does not make the rest jump);
2. *a linear transform that limits brightness to bounds*: ``y = out_low + (out_high - out_low) x``;
3. *a Gaussian split*: the smoothed background ``B = G(background_sigma_px) * G(sigma_px) * y`` (one
   Gaussian of the combined sigma, computed at a quarter of the resolution), the detail ``D = y - B``
   enhanced: ``out = background_gain * B + detail_gain * D``, clipped to [0, 255].

``fixed``: the same steps with ``lo, hi`` = a fixed counts ``window`` for every sequence.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import ConfigError
from thermalbench.ingest.config import EnhanceConfig

_PENDING = 1 << 18  # subsampled pixels counted at once (512 KiB of uint16)


class Histogram:
    """A running 16-bit histogram of raw counts (subsampled 4x4), memory bounded: the subsampled pixels wait in a
    buffer of at most :data:`_PENDING` values and are counted together (one 65,536-bin ``bincount`` per frame
    cost more than the frame's pixels at 160x120)."""

    def __init__(self) -> None:
        self._counts = np.zeros(65536, np.int64)
        self._pending: list[NDArray[np.uint16]] = []
        self._pending_n = 0

    def add(self, raw: NDArray[np.uint16]) -> None:
        sub = raw[::4, ::4].ravel()  # a copy: the buffer must not keep the frame alive
        self._pending.append(sub)
        self._pending_n += len(sub)
        if self._pending_n >= _PENDING:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            self._counts += np.bincount(np.concatenate(self._pending), minlength=65536)
            self._pending, self._pending_n = [], 0

    @property
    def counts(self) -> NDArray[np.int64]:
        """``(65536,)`` the count of each raw value."""
        self._flush()
        return self._counts

    def percentile(self, p: float) -> int:
        total = int(self.counts.sum())
        if total == 0:
            raise ConfigError("no thermal frames to fit the enhancement to")
        c = np.cumsum(self.counts)
        return int(np.searchsorted(c, p / 100.0 * total))


@dataclass(frozen=True)
class Enhancer:
    """A fitted enhancement: apply it to any raw frame of the sequence."""

    cfg: EnhanceConfig
    lo: int
    hi: int

    @classmethod
    def fit(cls, cfg: EnhanceConfig, hist: Histogram | None) -> Enhancer:
        if cfg.method == "fixed":
            lo, hi = cfg.window  # type: ignore[misc]
        else:
            if hist is None:
                raise ConfigError("the darkslam enhancement needs the sequence histogram")
            lo, hi = hist.percentile(cfg.low_percentile), hist.percentile(cfg.high_percentile)
        if hi <= lo:
            hi = lo + 1
        return cls(cfg, int(lo), int(hi))

    @functools.cached_property
    def _lut(self) -> NDArray[np.float32]:
        """Steps 1-2 for every 16-bit count: ``out_low + (out_high - out_low) clip((raw - lo) / (hi - lo), 0, 1)``."""
        c = self.cfg
        x = np.clip((np.arange(65536, dtype=np.float64) - self.lo) / float(self.hi - self.lo), 0.0, 1.0)
        return (c.out_low + (c.out_high - c.out_low) * x).astype(np.float32)

    def __call__(self, raw: NDArray[np.uint16]) -> NDArray[np.uint8]:
        """``(H, W)`` uint16 to ``(H, W)`` uint8."""
        c = self.cfg
        y = np.take(self._lut, raw)
        # the smoothed background, G(sigma) then G(background_sigma) = G(sqrt(sigma^2 + background_sigma^2)),
        # computed at a quarter of the resolution (it holds no detail finer than sigma) and resized back
        sigma = float(np.hypot(c.sigma_px, c.background_sigma_px))
        h, w = y.shape
        f = 4 if sigma >= 4 and min(h, w) >= 32 else 1
        small = cv2.resize(y, (w // f, h // f), interpolation=cv2.INTER_AREA) if f > 1 else y
        background = cv2.GaussianBlur(small, (0, 0), sigma / f, borderType=cv2.BORDER_REFLECT)
        if f > 1:
            background = cv2.resize(background, (w, h), interpolation=cv2.INTER_LINEAR)
        # background_gain B + detail_gain (y - B), rounded and saturated to [0, 255]
        return np.asarray(cv2.addWeighted(y, c.detail_gain, background, c.background_gain - c.detail_gain, 0.0,
                                          dtype=cv2.CV_8U), dtype=np.uint8)

    def to_dict(self) -> dict[str, object]:
        return {"method": self.cfg.method, "lo_counts": self.lo, "hi_counts": self.hi}
