"""Trajectory metrics: ATE after alignment, RPE, KITTI t_rel / r_rel, scale and completeness.

Definitions (docs/metrics.md; the frozen benchmark configs name their parameters):

- **association**: each ground-truth pose is paired with the estimate of the nearest stamp within
  ``max_time_diff_ns`` (one to one; KITTI files without times pair by frame index). Ground-truth poses
  without an estimate lower ``completeness`` = paired / ground-truth poses.
- **alignment** of the estimated positions onto the ground truth over the pairs: ``sim3`` (Umeyama with
  scale, the monocular default), ``se3`` (Umeyama without scale) or ``none``. The estimate's poses are
  then ``T' = [s R_a R, s R_a t + t_a]``; ``scale`` is ``s``.
- **ATE**: ``|t_gt - t'|`` per pair; RMSE, mean, median and max.
- **RPE** at a frame delta ``delta``: pairs ``i``, ``j`` whose ground-truth stamps are ``delta`` frames
  apart (``t_j - t_i <= (delta + 1/2)`` frame periods, the period being the median step of the ground
  truth's stamps), so a pair across a GNSS outage, a dropped frame or a frame without an estimate is
  dropped (``rpe_pairs`` kept, ``rpe_gap_pairs`` dropped) rather than counted as one step;
  ``E = inv(inv(G_i) G_j) inv(T'_i) T'_j``; translation ``|t_E|`` (m) and rotation angle of ``R_E`` (deg);
  RMSE and mean. At fixed distances ``d``:
  from every pair ``i``, ``j`` is the first pair whose ground-truth path length from ``i`` reaches ``d``.
- **KITTI t_rel / r_rel**: starts every ``kitti_step`` ground-truth frames; for each length in
  ``kitti_lengths_m`` the segment ends at the first ground-truth frame whose path length from the start
  exceeds the length; a segment counts when both ends have an estimate; ``E = inv(dP_est) dP_gt``;
  ``t_rel`` = mean of ``|t_E| / length`` (%), ``r_rel`` = mean of ``angle(R_E) / length`` (deg per 100 m).
  This reproduces kitti-odom-eval (``tests/test_metrics_trajectory.py`` checks its published numbers).

Rotation angles come from :func:`thermalbench.geometry.rotation_angle` (exact near 0), the one angle
used by every metric here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.config import from_mapping
from thermalbench.errors import ConfigError, ThermalBenchError
from thermalbench.geometry import Trajectory, invert, rotation_angle, umeyama

ALIGNMENTS = ("sim3", "se3", "none")


class MetricError(ThermalBenchError, ValueError):
    """Inputs a metric cannot be computed on (no overlap, too few poses)."""


class TooFewPosesError(MetricError):
    """Fewer than 3 estimated poses pair with a ground-truth stamp (``matched`` of them): nothing to align.
    The harness scores such a sequence as untracked (a run that never initialised), not as an error."""

    def __init__(self, matched: int, message: str) -> None:
        super().__init__(message)
        self.matched = matched


@dataclass(frozen=True)
class TrajectoryConfig:
    """Settings of the trajectory metrics (part of a frozen benchmark config)."""

    align: str = "sim3"
    max_time_diff_ns: int = 10_000_000  # 10 ms: half a frame at 10 Hz would pair neighbours
    rpe_delta: int = 1
    rpe_distances_m: tuple[float, ...] = (10.0, 50.0, 100.0)
    kitti_lengths_m: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
    kitti_step: int = 10

    def __post_init__(self) -> None:
        if self.align not in ALIGNMENTS:
            raise ConfigError(f"align must be one of {', '.join(ALIGNMENTS)}, got {self.align!r}")
        if self.rpe_delta < 1 or self.kitti_step < 1:
            raise ConfigError("rpe_delta and kitti_step must be >= 1")
        if self.max_time_diff_ns < 0:
            raise ConfigError("max_time_diff_ns must be >= 0")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrajectoryConfig:
        floats = lambda v: tuple(float(x) for x in v)  # noqa: E731
        return from_mapping(cls, d, "trajectory config", {"rpe_distances_m": floats, "kitti_lengths_m": floats})


@dataclass
class TrajectoryMetrics:
    """The numbers of one estimate against one ground truth (keys of ``score``'s JSON)."""

    ate_rmse_m: float
    ate_mean_m: float
    ate_median_m: float
    ate_max_m: float
    rpe_trans_m_rmse: float
    rpe_rot_deg_rmse: float
    rpe_trans_m_mean: float
    rpe_rot_deg_mean: float
    t_rel_pct: float | None  # None: the trajectory is shorter than the shortest KITTI segment
    r_rel_deg_per_100m: float | None
    scale: float
    completeness: float
    pairs: int
    align: str
    rpe_by_distance: dict[str, dict[str, float]] = field(default_factory=dict)
    kitti_segments: int = 0
    rpe_pairs: int = 0  # the frame-delta pairs RPE is computed on
    rpe_gap_pairs: int = 0  # pairs left out because a gap lies between them
    repeated_rows: int = 0  # exactly repeated rows of the estimate's file, kept once

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ------------------------------------------------------------------ pieces
def associate(gt_stamps: NDArray[np.int64], est_stamps: NDArray[np.int64], max_diff_ns: int
              ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """One-to-one pairs ``(gt index, est index)`` of nearest stamps within ``max_diff_ns``, in gt order.

    Each ground-truth stamp takes the nearest estimate; an estimate claimed by several keeps the
    closest (ties: the earlier ground-truth stamp)."""
    g = np.asarray(gt_stamps, np.int64)
    e = np.asarray(est_stamps, np.int64)
    if len(g) == 0 or len(e) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pos = np.searchsorted(e, g)
    left = np.clip(pos - 1, 0, len(e) - 1)
    right = np.clip(pos, 0, len(e) - 1)
    dl = np.abs(g - e[left])
    dr = np.abs(e[right] - g)
    best = np.where(dr < dl, right, left)
    d = np.minimum(dl, dr)
    ok = d <= max_diff_ns
    gi = np.flatnonzero(ok)
    ei = best[ok]
    dd = d[ok]
    if len(gi) == 0:
        return gi.astype(np.int64), ei.astype(np.int64)
    # one to one: for each estimate keep the closest ground-truth stamp
    order = np.lexsort((gi, dd, ei))
    first = np.concatenate([[True], np.diff(ei[order]) != 0])
    keep = np.sort(order[first])
    return gi[keep], ei[keep]


def align_poses(gt: NDArray[np.float64], est: NDArray[np.float64], mode: str
                ) -> tuple[NDArray[np.float64], float]:
    """Apply the ``mode`` alignment of the estimated positions onto the ground truth to the estimated
    poses ``(N, 4, 4)``; returns the aligned poses and the scale."""
    if mode == "none":
        return est.copy(), 1.0
    s, R, t = umeyama(est[:, :3, 3], gt[:, :3, 3], with_scale=(mode == "sim3"))
    out = est.copy()
    out[:, :3, :3] = R @ est[:, :3, :3]
    out[:, :3, 3] = s * est[:, :3, 3] @ R.T + t
    return out, s


def relative_errors(gt: NDArray[np.float64], est: NDArray[np.float64], i: NDArray[np.int64], j: NDArray[np.int64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Translation (m) and rotation (rad) of ``E = inv(inv(G_i) G_j) inv(T_i) T_j`` for index pairs."""
    dg = invert(gt[i]) @ gt[j]
    de = invert(est[i]) @ est[j]
    E = invert(dg) @ de
    return np.linalg.norm(E[:, :3, 3], axis=1), rotation_angle(E[:, :3, :3])


def delta_pairs(stamps_ns: NDArray[np.int64], period_ns: float, delta: int
                ) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Index pairs ``(i, j)`` of ``stamps_ns (N,)`` (increasing) with ``t_j`` within half a period of
    ``t_i + delta`` periods, and how many ``i`` had no such ``j`` although the stamps reach that far
    (a gap: an outage, a dropped frame, a frame without an estimate)."""
    t = np.asarray(stamps_ns, np.int64)
    if len(t) < 2 or period_ns <= 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), 0
    target = t + delta * period_ns
    j = np.clip(np.searchsorted(t, target), 1, len(t) - 1)
    j = np.where(np.abs(t[j - 1] - target) < np.abs(t[j] - target), j - 1, j)  # the nearest stamp
    ok = (np.abs(t[j] - target) <= 0.5 * period_ns) & (j > np.arange(len(t)))
    reachable = target <= t[-1] + 0.5 * period_ns
    i = np.flatnonzero(ok)
    return i.astype(np.int64), j[ok].astype(np.int64), int((reachable & ~ok).sum())


def frame_period_ns(stamps_ns: NDArray[np.int64]) -> float:
    """The median step of ``stamps_ns`` (the frame period of a ground truth with gaps)."""
    return float(np.median(np.diff(stamps_ns))) if len(stamps_ns) > 1 else 0.0


def path_length(positions: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cumulative path length ``(N,)`` along positions ``(N, 3)``, 0 at the first."""
    if len(positions) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))])


def kitti_relative(gt: NDArray[np.float64], est: NDArray[np.float64], present: NDArray[np.bool_],
                   lengths: tuple[float, ...], step: int) -> tuple[float | None, float | None, int]:
    """KITTI t_rel (%) and r_rel (deg / 100 m) and the number of segments.

    ``gt (N, 4, 4)`` every ground-truth frame; ``est (N, 4, 4)`` the (aligned) estimate at those
    frames, valid where ``present``. ``(None, None, 0)`` when no segment fits."""
    dist = path_length(gt[:, :3, 3])
    n = len(gt)
    firsts = np.arange(0, n, step)
    firsts = firsts[present[firsts]]
    f_parts, l_parts, k_parts = [], [], []
    for k, length in enumerate(lengths):  # every segment at once per length, then in (first, length) order
        last = np.searchsorted(dist, dist[firsts] + length, side="right")
        ok = last < n
        ok[ok] = present[last[ok]]
        f_parts.append(firsts[ok])
        l_parts.append(last[ok])
        k_parts.append(np.full(int(ok.sum()), k))
    f, last, kk = (np.concatenate(x) if x else np.zeros(0, np.int64) for x in (f_parts, l_parts, k_parts))
    if len(f) == 0:
        return None, None, 0
    order = np.lexsort((kk, f))
    f, last, seg = f[order], last[order], np.asarray(lengths, np.float64)[kk[order]]
    dg = invert(gt[f]) @ gt[last]
    de = invert(est[f]) @ est[last]
    E = invert(de) @ dg
    t_err = np.linalg.norm(E[:, :3, 3], axis=1) / seg
    r_err = rotation_angle(E[:, :3, :3]) / seg
    return 100.0 * float(np.mean(t_err)), float(np.degrees(np.mean(r_err))) * 100.0, len(t_err)


def _stats(x: NDArray[np.float64]) -> tuple[float, float]:
    if len(x) == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(x**2))), float(np.mean(x))


# ---------------------------------------------------------------- the metric
def _pair_and_align(gt: Trajectory, est: Trajectory, cfg: TrajectoryConfig
                    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], float]:
    """Ground-truth indices of the pairs, their ground-truth poses, the aligned estimates and the scale."""
    gi, ei = associate(gt.stamps_ns, est.stamps_ns, cfg.max_time_diff_ns)
    if len(gi) < 3:
        raise TooFewPosesError(len(gi), f"only {len(gi)} estimated poses within {cfg.max_time_diff_ns / 1e6:g} ms of a "
                          f"ground-truth stamp (of {len(est)} estimated, {len(gt)} ground truth); need 3")
    G = gt.poses[gi]
    try:
        A, scale = align_poses(G, est.poses[ei], cfg.align)
    except ConfigError as exc:
        raise MetricError(str(exc)) from exc
    return gi, G, A, scale


def aligned_track(gt: Trajectory, est: Trajectory, cfg: TrajectoryConfig | None = None, max_points: int = 400
                  ) -> dict[str, list[list[float]]]:
    """Paired ground-truth and aligned estimated positions ``{"gt": [[x, y, z]...], "est": ...}``,
    evenly thinned to at most ``max_points`` (for plots; the metrics use every pair)."""
    _, G, A, _ = _pair_and_align(gt, est, cfg or TrajectoryConfig())
    keep = np.unique(np.linspace(0, len(G) - 1, min(max_points, len(G))).round().astype(int))
    return {"gt": np.round(G[keep, :3, 3], 3).tolist(), "est": np.round(A[keep, :3, 3], 3).tolist()}


def evaluate_trajectory(gt: Trajectory, est: Trajectory, cfg: TrajectoryConfig | None = None) -> TrajectoryMetrics:
    """All trajectory metrics of ``est`` against ``gt`` (both ``T_world_frame``; stamps in ns).

    Raises:
        MetricError: fewer than 3 associated poses, degenerate estimated positions, or a non-finite result.
    """
    cfg = cfg or TrajectoryConfig()
    gi, G, A, scale = _pair_and_align(gt, est, cfg)
    ate = np.linalg.norm(G[:, :3, 3] - A[:, :3, 3], axis=1)
    i, j, gaps = delta_pairs(gt.stamps_ns[gi], frame_period_ns(gt.stamps_ns), cfg.rpe_delta)
    tr, rot = relative_errors(G, A, i, j)
    rot_deg = np.degrees(rot)
    tr_rmse, tr_mean = _stats(tr)
    rot_rmse, rot_mean = _stats(rot_deg)
    by_dist: dict[str, dict[str, float]] = {}
    dist = path_length(G[:, :3, 3])
    for d in cfg.rpe_distances_m:
        start = np.arange(len(G))
        end = np.searchsorted(dist, dist + d, side="left")
        ok = end < len(G)
        if not ok.any():
            continue
        t_d, r_d = relative_errors(G, A, start[ok], end[ok])
        by_dist[f"{d:g}"] = {"trans_m_rmse": _stats(t_d)[0], "rot_deg_rmse": _stats(np.degrees(r_d))[0],
                             "pairs": int(ok.sum())}
    full = np.broadcast_to(np.eye(4), (len(gt), 4, 4)).copy()
    full[gi] = A
    present = np.zeros(len(gt), bool)
    present[gi] = True
    t_rel, r_rel, segs = kitti_relative(gt.poses, full, present, cfg.kitti_lengths_m, cfg.kitti_step)
    must = {"ATE": ate, "scale": np.array([scale]), "RPE": np.concatenate([tr, rot_deg])}
    bad = [k for k, v in must.items() if not np.isfinite(v).all()]
    if bad:  # finite, bounded inputs cannot give these; a NaN in a table would hide every best value
        raise MetricError(f"non-finite {', '.join(bad)} (positions too large or degenerate?); nothing is recorded")
    return TrajectoryMetrics(
        ate_rmse_m=float(np.sqrt(np.mean(ate**2))), ate_mean_m=float(ate.mean()), ate_median_m=float(np.median(ate)),
        ate_max_m=float(ate.max()), rpe_trans_m_rmse=tr_rmse, rpe_rot_deg_rmse=rot_rmse, rpe_trans_m_mean=tr_mean,
        rpe_rot_deg_mean=rot_mean, t_rel_pct=t_rel, r_rel_deg_per_100m=r_rel, scale=scale,
        completeness=len(gi) / len(gt), pairs=len(gi), align=cfg.align, rpe_by_distance=by_dist,
        kitti_segments=segs, rpe_pairs=len(i), rpe_gap_pairs=gaps, repeated_rows=est.repeated_rows)


__all__ = ["ALIGNMENTS", "MetricError", "TrajectoryConfig", "TrajectoryMetrics", "align_poses", "aligned_track", "associate",
           "delta_pairs", "evaluate_trajectory", "frame_period_ns", "kitti_relative", "path_length", "relative_errors"]
