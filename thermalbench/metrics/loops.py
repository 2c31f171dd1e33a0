"""Loop-closure metrics: the DarkSLAM paper's event count, pair precision / recall, and the PR curve.

Inputs: the method's detections ``(query frame, match frame, score)``, the ground-truth position of
every frame (NaN where it has none) and the ground-truth labels of the sequence (loops.csv: same-
and opposite-direction pairs of keyframes grouped into events).

- a detection is **true** when both frames have a ground-truth position, ``query - match >=
  min_separation_frames`` and their horizontal distance is at most ``radius_m``; otherwise it is a
  **false detection**;
- ``gt_events``: the same-direction loop events (a forward camera does not see the same view on an
  opposite pass; those are labelled but not counted); an event is **detected** when a true detection's
  query lies within ``event_window_frames`` of the event's query keyframes;
- ``precision`` = true / all detections; ``recall`` = the share of ground-truth query keyframes
  (same direction) with a true detection whose query is within ``keyframe_every // 2`` frames;
- the **PR curve** sweeps the score threshold from the highest score down (detections with score >=
  threshold); ``max_recall_at_100p`` is the highest recall at precision 1; ``auc`` is the average
  precision ``sum_k (R_k - R_{k-1}) P_k`` (step-wise area under the PR curve); ``max_f1``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.config import from_mapping
from thermalbench.errors import ConfigError


@dataclass(frozen=True)
class LoopProtocol:
    """Every setting that decides loop ground truth and loop scoring, in one place (the ``loops`` section of
    a frozen benchmark config): labelling (``thermalbench.groundtruth.loops``), scoring (here), and the
    loop search of the methods (``baselines.slam.loopsearch``) and the CLI's defaults all read it.

    - ``keyframe_every``: keyframes are every N-th frame (the paper: 15);
    - ``radius_m``: a revisit is within this horizontal distance (10 m);
    - ``min_separation_frames``: the match lies at least this many frames before the query (150);
    - ``heading_tol_deg``: same direction within it, opposite beyond ``180 - heading_tol_deg`` (45);
    - ``event_gap_keyframes``: runs of query keyframes this close are one loop event (2);
    - ``event_window_frames``: a detection within this many frames of an event's queries detects it (15);
    - ``suspension_frames``: a method's loop search pauses this long after a detection (the paper: 150).
    """

    name: str = "loops-v1"  # the labelling algorithm's version, recorded with loops.csv
    keyframe_every: int = 15
    radius_m: float = 10.0
    min_separation_frames: int = 150
    heading_tol_deg: float = 45.0
    event_gap_keyframes: int = 2
    event_window_frames: int = 15
    suspension_frames: int = 150

    def __post_init__(self) -> None:
        if self.keyframe_every < 1 or self.min_separation_frames < 0 or self.radius_m <= 0:
            raise ConfigError("loops: keyframe_every >= 1, min_separation_frames >= 0 and radius_m > 0 are required")
        if self.event_window_frames < 0 or self.event_gap_keyframes < 0 or self.suspension_frames < 0:
            raise ConfigError("loops: event_window_frames, event_gap_keyframes and suspension_frames must be >= 0")
        if not 0 < self.heading_tol_deg < 90:
            raise ConfigError(f"loops: heading_tol_deg must be in (0, 90), got {self.heading_tol_deg}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LoopProtocol:
        return from_mapping(cls, d, "loop protocol")

    def labelling(self) -> dict[str, Any]:
        """The settings that decide ``loops.csv`` (what a dataset's labels are checked against)."""
        return {k: getattr(self, k) for k in ("name", "keyframe_every", "radius_m", "min_separation_frames",
                                              "heading_tol_deg", "event_gap_keyframes")}


@dataclass
class LoopMetrics:
    gt_events: int
    detected_events: int
    false_detections: int
    detections: int
    precision: float
    recall: float
    max_recall_at_100p: float
    auc: float
    max_f1: float
    gt_queries: int
    pr_curve: dict[str, list[float]] = field(default_factory=dict)  # threshold, precision, recall

    def to_dict(self, curve: bool = False) -> dict[str, Any]:
        d = asdict(self)
        if not curve:
            d.pop("pr_curve")
        return d


def detection_truth(query: NDArray[np.int64], match: NDArray[np.int64], positions: NDArray[np.float64],
                    cfg: LoopProtocol) -> NDArray[np.bool_]:
    """Whether each detection is a true revisit (see the module docstring)."""
    q, m = np.asarray(query, np.int64), np.asarray(match, np.int64)
    d = np.linalg.norm(positions[q, :2] - positions[m, :2], axis=1)
    out: NDArray[np.bool_] = np.isfinite(d) & (d <= cfg.radius_m) & (q - m >= cfg.min_separation_frames)
    return out


def evaluate_loops(query: NDArray[np.int64], match: NDArray[np.int64], score: NDArray[np.float64],
                   positions: NDArray[np.float64], gt_pairs: list[dict[str, Any]], cfg: LoopProtocol | None = None
                   ) -> LoopMetrics:
    """Loop metrics of detections against a sequence's ground truth.

    Args:
        query, match, score: ``(K,)`` the detections (frame indices of the sequence).
        positions: ``(N, 3)`` ground-truth position per frame, NaN where there is none.
        gt_pairs: the sequence's loops.csv rows (``query``, ``match``, ``event_id``, ``direction``).
    """
    cfg = cfg or LoopProtocol()
    q = np.asarray(query, np.int64)
    s = np.asarray(score, np.float64)
    true = detection_truth(q, np.asarray(match, np.int64), positions, cfg) if len(q) else np.zeros(0, bool)
    same = [p for p in gt_pairs if p["direction"] == "same"]
    spans: dict[int, tuple[int, int]] = {}
    for p in same:
        e, qq = int(p["event_id"]), int(p["query"])
        lo, hi = spans.get(e, (qq, qq))
        spans[e] = (min(lo, qq), max(hi, qq))
    tq = q[true]
    detected = sum(bool(np.any((tq >= lo - cfg.event_window_frames) & (tq <= hi + cfg.event_window_frames)))
                   for lo, hi in spans.values())
    gt_q = np.array(sorted({int(p["query"]) for p in same}), np.int64)
    half = cfg.keyframe_every // 2
    # the best score of a true detection covering each ground-truth query (-inf: none)
    best = np.full(len(gt_q), -np.inf)
    for k in np.flatnonzero(true):
        cover = np.abs(gt_q - q[k]) <= half
        best[cover] = np.maximum(best[cover], s[k])
    order = np.argsort(-s, kind="stable")
    thresholds = np.unique(s)[::-1]
    tp_cum = np.cumsum(true[order])
    n_cum = np.arange(1, len(order) + 1)
    precision_at, recall_at = [], []
    for t in thresholds:
        n = int(np.searchsorted(-s[order], -t, side="right"))  # detections with score >= t
        precision_at.append(float(tp_cum[n - 1] / n_cum[n - 1]))
        recall_at.append(float(np.mean(best >= t)) if len(gt_q) else 0.0)
    P, R = np.array(precision_at), np.array(recall_at)
    auc = float(np.sum(np.diff(np.concatenate([[0.0], R])) * P)) if len(P) else 0.0
    f1 = np.where(P + R > 0, 2 * P * R / np.where(P + R > 0, P + R, 1), 0)
    return LoopMetrics(
        gt_events=len(spans), detected_events=int(detected), false_detections=int((~true).sum()), detections=len(q),
        precision=float(true.mean()) if len(q) else 0.0,
        recall=float(np.mean(best > -np.inf)) if len(gt_q) else 0.0,
        max_recall_at_100p=float(R[P == 1.0].max()) if np.any(P == 1.0) else 0.0, auc=auc,
        max_f1=float(f1.max()) if len(f1) else 0.0, gt_queries=len(gt_q),
        pr_curve={"threshold": thresholds.tolist(), "precision": P.tolist(), "recall": R.tolist()})


__all__ = ["LoopProtocol", "LoopMetrics", "detection_truth", "evaluate_loops"]
