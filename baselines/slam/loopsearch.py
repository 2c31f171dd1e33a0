"""Loop detection from keyframe embeddings (LoopNet), and the threshold calibration that makes the
paper's "dynamic threshold adjustment" explicit and reproducible.

Detection (:class:`LoopDetector`): each keyframe (every ``keyframe_every`` frames) is compared by cosine
similarity with every earlier keyframe at least ``exclusion_frames`` before it; the best candidate is a
loop when its similarity reaches ``threshold`` and the last detection is at least ``suspension_frames``
frames back (the paper: 150).

Threshold (:func:`calibrate_threshold`): the paper raises or lowers the threshold per scenario until
false positives are minimised. Here that is a procedure on sequences with ground-truth positions: run
the detector at every candidate threshold (the distinct best-candidate similarities) and keep the lowest
one whose detections contain no false loop (:func:`thermalbench.metrics.loops.detection_truth`); that
threshold is then frozen for the test sequences. A detection whose query or match frame has no
ground-truth position (a GNSS outage) counts as false: it cannot be confirmed, and the criterion is no
false loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import ConfigError
from thermalbench.harness.config import DEFAULT_CONFIG, load_benchmark_config
from thermalbench.metrics.loops import LoopProtocol, detection_truth

_PROTOCOL = LoopProtocol()


@dataclass(frozen=True)
class LoopSearchConfig:
    """The search's settings; the defaults are the default loop protocol's (:meth:`from_protocol` takes
    a benchmark config's: keyframes, the exclusion window = the protocol's minimum separation, and the
    suspension after a detection)."""

    keyframe_every: int = _PROTOCOL.keyframe_every
    exclusion_frames: int = _PROTOCOL.min_separation_frames
    suspension_frames: int = _PROTOCOL.suspension_frames
    threshold: float = 0.9

    @classmethod
    def from_protocol(cls, protocol: LoopProtocol, threshold: float = 0.9) -> LoopSearchConfig:
        return cls(protocol.keyframe_every, protocol.min_separation_frames, protocol.suspension_frames, threshold)

    @classmethod
    def for_benchmark(cls, threshold: float = 0.9, config: str = DEFAULT_CONFIG) -> LoopSearchConfig:
        """The search of a method scored under the frozen benchmark config ``config`` (its loop protocol)."""
        return cls.from_protocol(load_benchmark_config(config).loops, threshold)

    def __post_init__(self) -> None:
        if self.keyframe_every < 1 or self.exclusion_frames < 0 or self.suspension_frames < 0:
            raise ConfigError("loop search: keyframe_every >= 1 and non-negative frame counts are required")
        if not -1.0 <= self.threshold <= 1.0:
            raise ConfigError(f"loop search: threshold is a cosine similarity in [-1, 1], got {self.threshold}")


@dataclass(frozen=True)
class Detection:
    query: int
    match: int
    score: float


class LoopDetector:
    """Streaming detector: :meth:`add` each keyframe's L2-normalised embedding in frame order."""

    def __init__(self, cfg: LoopSearchConfig | None = None) -> None:
        self.cfg = cfg or LoopSearchConfig()
        self.frames: list[int] = []
        self.embeddings: list[NDArray[np.float64]] = []
        self.last_detection: int | None = None

    def best_candidate(self, frame: int, emb: NDArray[np.float64]) -> tuple[int, float] | None:
        """The most similar earlier keyframe outside the exclusion window, or None."""
        if not self.frames:
            return None
        fr = np.asarray(self.frames)
        ok = frame - fr >= self.cfg.exclusion_frames
        if not ok.any():
            return None
        sims = np.asarray(self.embeddings)[ok] @ emb
        k = int(np.argmax(sims))
        return int(fr[ok][k]), float(sims[k])

    def add(self, frame: int, emb: NDArray[np.float64]) -> Detection | None:
        if self.frames and frame <= self.frames[-1]:
            raise ConfigError(f"keyframes must come in frame order: {frame} after {self.frames[-1]}")
        e = np.asarray(emb, np.float64)
        n = float(np.linalg.norm(e))
        if not np.isfinite(n) or n == 0:
            raise ConfigError(f"keyframe {frame}: the embedding is zero or not finite")
        e = e / n
        det = None
        cand = self.best_candidate(frame, e)
        suspended = self.last_detection is not None and frame - self.last_detection < self.cfg.suspension_frames
        if cand is not None and cand[1] >= self.cfg.threshold and not suspended:
            det = Detection(frame, cand[0], cand[1])
            self.last_detection = frame
        self.frames.append(frame)
        self.embeddings.append(e)
        return det


def detect(frames: NDArray[np.int64], embeddings: NDArray[np.float64], cfg: LoopSearchConfig) -> list[Detection]:
    """Run a :class:`LoopDetector` over keyframes ``frames (K,)`` with embeddings ``(K, D)``."""
    det = LoopDetector(cfg)
    return [d for f, e in zip(np.asarray(frames).tolist(), embeddings) if (d := det.add(int(f), e)) is not None]


def calibrate_threshold(sequences: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]],
                        cfg: LoopSearchConfig, truth: LoopProtocol | None = None) -> tuple[float, int]:
    """The lowest threshold at which no sequence yields a false loop, and the true loops found at it.

    Args:
        sequences: per calibration sequence ``(keyframe frames (K,), embeddings (K, D), positions (N, 3))``
            with ``positions`` the ground truth of every frame (NaN where none).
    """
    truth = truth or LoopProtocol(keyframe_every=cfg.keyframe_every, min_separation_frames=cfg.exclusion_frames)
    # in float64, as LoopDetector.add computes: a candidate normalised in float32 differs from the similarity
    # the detector computes in its last digits, and a detection exactly at its own candidate threshold then
    # went unseen (measured 2026-12-16 on the acceptance tool's calibration drive: 0.9850 was accepted although
    # the detector finds the unconfirmable 180 -> 15 at it; calibrated in float64: 0.9871)
    sequences = [(f, np.asarray(e, np.float64), p) for f, e, p in sequences]
    cands: set[float] = set()
    for frames, emb, _ in sequences:
        d = LoopDetector(LoopSearchConfig(cfg.keyframe_every, cfg.exclusion_frames, 0, -1.0))
        for f, e in zip(np.asarray(frames).tolist(), emb):
            c = d.best_candidate(int(f), np.asarray(e) / np.linalg.norm(e))
            if c is not None:
                cands.add(c[1])
            d.add(int(f), e)
    best: tuple[float, int] = (1.0, 0)
    for t in sorted(cands, reverse=True):
        at_t = LoopSearchConfig(cfg.keyframe_every, cfg.exclusion_frames, cfg.suspension_frames, min(1.0, t))
        found, false = 0, 0
        for frames, emb, pos in sequences:
            dets = detect(frames, emb, at_t)
            if dets:
                ok = detection_truth(np.array([x.query for x in dets]), np.array([x.match for x in dets]), pos, truth)
                found += int(ok.sum())
                false += int((~ok).sum())
        if false:
            break
        best = (float(t), found)
    return best
