"""Keyframe loop-closure labels from ground-truth poses.

Keyframes are every ``keyframe_every`` frames (the DarkSLAM paper: 15). A pair (query, match) of
keyframes is a ground-truth loop when their positions are within ``radius_m`` (horizontal),
``match`` lies at least ``min_separation_frames`` before ``query`` (150), and their headings (the
camera's optical axis, projected on the ground) differ by at most ``heading_tol_deg`` (same
direction) or at least ``180 - heading_tol_deg`` (opposite direction, labelled separately: a forward
camera does not see the same view). Pairs are grouped into loop events: one event is one revisit
of a place, a run of query keyframes with matches of one direction, where runs separated by at most
``event_gap_keyframes`` keyframes are merged. Search is a KD-tree over keyframes, not all pairs.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.fileio import atomic_write_text
from thermalbench.layout import SequenceLayout
from thermalbench.metrics.loops import LoopProtocol

LOOP_FIELDS = ["query", "match", "query_stamp_ns", "match_stamp_ns", "distance_m", "heading_diff_deg",
               "event_id", "direction"]


@dataclass(frozen=True)
class LoopEvent:
    event_id: int
    direction: str
    query_first: int
    query_last: int
    pairs: int
    min_distance_m: float


@dataclass(frozen=True)
class LoopLabels:
    """Pairs ``(query, match, distance, heading difference, event id, direction)`` and their events."""

    pairs: list[dict[str, Any]]
    events: list[LoopEvent]
    keyframes: int
    config: LoopProtocol

    def summary(self) -> dict[str, Any]:
        return {"config": asdict(self.config), "keyframes": self.keyframes, "pairs": len(self.pairs),
                "events": len(self.events),
                "events_same": sum(e.direction == "same" for e in self.events),
                "events_opposite": sum(e.direction == "opposite" for e in self.events)}

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=LOOP_FIELDS, lineterminator="\n")
        w.writeheader()
        for p in self.pairs:
            w.writerow(p)
        return buf.getvalue()


def headings_of(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """Heading (rad, ENU) of each camera's optical axis (z) projected on the ground plane."""
    z = poses[:, :3, 2]
    return np.arctan2(z[:, 1], z[:, 0])


def label_loops(frame_index: NDArray[np.int64], stamps_ns: NDArray[np.int64], positions: NDArray[np.float64],
                headings: NDArray[np.float64], cfg: LoopProtocol | None = None) -> LoopLabels:
    """Label loops among frames that have a pose.

    Args:
        frame_index: ``(N,)`` frame numbers (keyframes are multiples of ``keyframe_every``).
        stamps_ns, positions ``(N, 3)``, headings ``(N,)``: the ground truth at those frames.
    """
    cfg = cfg or LoopProtocol()
    key = np.flatnonzero(np.asarray(frame_index) % cfg.keyframe_every == 0)
    fi = np.asarray(frame_index)[key]
    xy = np.asarray(positions)[key, :2]
    hd = np.asarray(headings)[key]
    pairs: list[dict[str, Any]] = []
    if len(key) > 1:
        from scipy.spatial import cKDTree  # here: scipy.spatial costs 0.3 s to import, and ingestion never needs it

        ij = cKDTree(xy).query_pairs(cfg.radius_m, output_type="ndarray")  # i < j
        m, q = ij[:, 0], ij[:, 1]
        sep = fi[q] - fi[m] >= cfg.min_separation_frames
        m, q = m[sep], q[sep]
        dh = np.degrees(np.abs(np.angle(np.exp(1j * (hd[q] - hd[m])))))
        same = dh <= cfg.heading_tol_deg
        opp = dh >= 180.0 - cfg.heading_tol_deg
        keep = same | opp
        m, q, dh, same = m[keep], q[keep], dh[keep], same[keep]
        dist = np.linalg.norm(xy[q] - xy[m], axis=1)
        order = np.lexsort((fi[m], fi[q]))
        pairs = [{"query": int(fi[q[k]]), "match": int(fi[m[k]]), "query_stamp_ns": int(stamps_ns[key[q[k]]]),
                  "match_stamp_ns": int(stamps_ns[key[m[k]]]), "distance_m": round(float(dist[k]), 4),
                  "heading_diff_deg": round(float(dh[k]), 3), "direction": "same" if same[k] else "opposite",
                  "_q": int(q[k])} for k in order]
    # events: runs of query keyframes per direction, merged across short interruptions
    runs: list[tuple[str, list[int]]] = []
    for direction in ("same", "opposite"):
        qs = sorted({p["_q"] for p in pairs if p["direction"] == direction})
        cur: list[int] = []
        for q in qs:
            if cur and q - cur[-1] > cfg.event_gap_keyframes + 1:
                runs.append((direction, cur))
                cur = []
            cur.append(q)
        if cur:
            runs.append((direction, cur))
    runs.sort(key=lambda r: r[1][0])
    event_of: dict[tuple[str, int], int] = {}
    for eid, (direction, run) in enumerate(runs):
        for q in range(run[0], run[-1] + 1):
            event_of[(direction, q)] = eid
    n_pairs = [0] * len(runs)
    min_d = [np.inf] * len(runs)
    for p in pairs:
        eid = event_of[(p["direction"], p.pop("_q"))]
        p["event_id"] = eid
        n_pairs[eid] += 1
        min_d[eid] = min(min_d[eid], p["distance_m"])
    events = [LoopEvent(eid, direction, int(fi[run[0]]), int(fi[run[-1]]), n_pairs[eid], float(min_d[eid]))
              for eid, (direction, run) in enumerate(runs)]
    pairs.sort(key=lambda p: (p["query"], p["match"]))
    return LoopLabels(pairs, events, len(key), cfg)


def label_sequence(seq_root: str | os.PathLike[str], cfg: LoopProtocol | None = None) -> LoopLabels:
    """``thermalbench loops``: label a dataset sequence and write its ``loops.csv`` (manifest updated)."""
    from thermalbench.dataset import Sequence, update_manifest

    seq = Sequence(Path(seq_root))
    valid = seq.frames["pose_valid"]
    traj = seq.poses()
    idx = np.flatnonzero(valid)
    labels = label_loops(idx, traj.stamps_ns, traj.positions, headings_of(traj.poses), cfg)
    atomic_write_text(seq.root / SequenceLayout.LOOPS, labels.to_csv())
    update_manifest(seq.root, [SequenceLayout.LOOPS], "loops", labels.summary())
    return labels
