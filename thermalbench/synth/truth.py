"""Truth that real data never has: revisit events of the drive, computed from the true motion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

SAME_MAX_DEG = 45.0
OPPOSITE_MIN_DEG = 135.0
MIN_SEPARATION_FACTOR = 4.0  # an earlier pass must lie at least 4 r of path behind
MIN_EVENT_LENGTH_M = 15.0


@dataclass(frozen=True)
class RevisitEvent:
    """One revisit of a place: a contiguous stretch of the drive near an earlier pass."""

    event_id: int
    direction: str  # "same" or "opposite"
    query_start_ns: int
    query_end_ns: int
    match_start_ns: int
    match_end_ns: int
    min_distance_m: float
    length_m: float


def revisit_events(stamps_ns: NDArray[np.int64], positions: NDArray[np.float64], headings: NDArray[np.float64],
                   arc_length: NDArray[np.float64], radius_m: float) -> list[RevisitEvent]:
    """Find revisit events along a densely sampled true trajectory.

    A sample revisits when an earlier sample at least ``4 * radius_m`` of path behind lies
    within ``radius_m`` (2-D). Its direction is ``same`` when the heading differs by less than
    45 deg from the nearest such sample, ``opposite`` beyond 135 deg (perpendicular crossings
    are not revisits). Consecutive samples with the same direction form one event; events
    shorter than 15 m of path are dropped.
    """
    tree = cKDTree(positions[:, :2])
    labels = np.zeros(len(stamps_ns), np.int8)  # 0 none, 1 same, 2 opposite
    match = np.full(len(stamps_ns), -1)
    dist = np.full(len(stamps_ns), np.inf)
    neighbours = tree.query_ball_point(positions[:, :2], radius_m)
    for i, cand in enumerate(neighbours):
        cand = np.asarray([j for j in cand if arc_length[i] - arc_length[j] > MIN_SEPARATION_FACTOR * radius_m], int)
        if len(cand) == 0:
            continue
        d = np.linalg.norm(positions[cand, :2] - positions[i, :2], axis=1)
        best = np.flatnonzero(d <= d.min() + 0.5)
        j = int(cand[best[-1]])  # the most recent of the nearest passes
        dh = np.degrees(np.abs(np.angle(np.exp(1j * (headings[i] - headings[j])))))
        if dh < SAME_MAX_DEG:
            labels[i] = 1
        elif dh > OPPOSITE_MIN_DEG:
            labels[i] = 2
        match[i], dist[i] = j, float(d.min())
    events: list[RevisitEvent] = []
    i = 0
    n = len(labels)
    while i < n:
        if labels[i] == 0:
            i += 1
            continue
        k = i
        while k + 1 < n and labels[k + 1] == labels[i]:
            k += 1
        length = float(arc_length[k] - arc_length[i])
        if length >= MIN_EVENT_LENGTH_M:
            events.append(RevisitEvent(len(events), "same" if labels[i] == 1 else "opposite",
                                       int(stamps_ns[i]), int(stamps_ns[k]), int(stamps_ns[match[i]]),
                                       int(stamps_ns[match[k]]), float(dist[i:k + 1].min()), length))
        i = k + 1
    return events
