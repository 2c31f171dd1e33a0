"""Loop search over keyframe embeddings: exclusion, suspension and the calibrated threshold."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.slam.loopsearch import LoopDetector, LoopSearchConfig, calibrate_threshold, detect
from thermalbench.errors import ConfigError
from thermalbench.metrics.loops import LoopProtocol, detection_truth

LAP = 300


def _circle_sequence(seed: int, noise: float = 0.15):
    """Two laps of a 30 m circle; an embedding that depends on the place (angle) plus noise, as a
    trained LoopNet would give: revisits look alike, distant places do not."""
    rng = np.random.default_rng(seed)
    n = 2 * LAP
    a = 2 * np.pi * np.arange(n) / LAP
    pos = np.stack([30 * np.cos(a), 30 * np.sin(a), 0 * a], 1)
    frames = np.arange(0, n, 15)
    freq = np.arange(1, 9)
    place = np.concatenate([np.cos(np.outer(a[frames], freq)), np.sin(np.outer(a[frames], freq))], 1)
    emb = place + rng.normal(0, noise, place.shape)
    return frames, emb / np.linalg.norm(emb, axis=1, keepdims=True), pos


def test_detections_are_true_revisits_respecting_exclusion_and_suspension():
    frames, emb, pos = _circle_sequence(0)
    cfg = LoopSearchConfig(threshold=0.8)
    dets = detect(frames, emb, cfg)
    q = np.array([d.query for d in dets])
    m = np.array([d.match for d in dets])
    assert len(dets) >= 2  # lap 2 revisits lap 1
    assert detection_truth(q, m, pos, LoopProtocol()).all()
    assert (q - m >= 150).all() and (np.diff(q) >= 150).all()  # exclusion window, 150-frame suspension
    assert q.min() >= LAP - 15  # no loop before the circle closes


def test_calibrated_threshold_has_no_false_loop_and_transfers():
    train = [_circle_sequence(1), _circle_sequence(2)]
    cfg = LoopSearchConfig()
    t, found = calibrate_threshold(train, cfg)
    assert -1 < t < 1 and found >= 2
    frames, emb, pos = _circle_sequence(3)  # a held-out sequence
    dets = detect(frames, emb, LoopSearchConfig(threshold=t))
    ok = detection_truth(np.array([d.query for d in dets]), np.array([d.match for d in dets]), pos, LoopProtocol())
    # measured 2026-12-13: threshold 0.925, 4 true loops on the two calibration sequences, 2 of 2
    # detections true on the held-out one
    assert len(dets) >= 1 and ok.all()


def test_calibration_counts_an_unconfirmable_detection_as_false():
    frames, emb, pos = _circle_sequence(1)
    cfg = LoopSearchConfig()
    t_all, _ = calibrate_threshold([(frames, emb, pos)], cfg)
    first = detect(frames, emb, LoopSearchConfig(threshold=t_all))[0]
    gap = pos.copy()
    gap[first.query] = np.nan  # a GNSS outage at the first detection's query frame
    assert calibrate_threshold([(frames, emb, gap)], cfg)[0] > first.score  # it cannot be confirmed


def test_loop_search_errors():
    det = LoopDetector()
    det.add(15, np.ones(4))
    with pytest.raises(ConfigError, match="keyframes must come in frame order: 15 after 15"):
        det.add(15, np.ones(4))
    with pytest.raises(ConfigError, match="keyframe 30: the embedding is zero"):
        det.add(30, np.zeros(4))
    with pytest.raises(ConfigError, match=r"threshold is a cosine similarity in \[-1, 1\]"):
        LoopSearchConfig(threshold=2.0)


def test_the_calibrated_threshold_detects_no_false_loop_whatever_the_embeddings_dtype():
    """The detector at the returned threshold finds no false loop, for float32 embeddings too (their
    candidates were once computed in float32 and the detector's own float64 similarity missed them)."""
    for seed in range(20):
        rng = np.random.default_rng(seed)
        frames = np.arange(0, 1500, 15)
        emb = rng.standard_normal((len(frames), 8)).astype(np.float32)
        emb[60:] = emb[:40] + 0.3 * rng.standard_normal((40, 8)).astype(np.float32)  # revisits of the first 40
        pos = rng.uniform(0, 500, (1500, 3))
        for k in range(40):  # the true revisits lie at their places; the rest are far apart
            pos[frames[60 + k]] = pos[frames[k]]
        for e in (emb, emb.astype(np.float64)):
            t, _ = calibrate_threshold([(frames, e, pos)], LoopSearchConfig())
            dets = detect(frames, e, LoopSearchConfig(threshold=t))
            if dets:
                ok = detection_truth(np.array([d.query for d in dets]), np.array([d.match for d in dets]), pos,
                                     LoopProtocol())
                assert ok.all(), (seed, t)
        assert calibrate_threshold([(frames, emb, pos)], LoopSearchConfig()) == \
            calibrate_threshold([(frames, emb.astype(np.float64), pos)], LoopSearchConfig())
