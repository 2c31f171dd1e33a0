"""GNSS fixes to ground-truth poses of the thermal camera.

1. Gate every fix: finite coordinates, ``status >= min_status``, horizontal std (from the
   covariance, when known) at most ``max_horizontal_std_m``.
2. WGS84 to a local ENU frame (pyproj) about the first valid fix, or a configured origin.
3. At each thermal stamp, fit a quadratic in time to the valid antenna positions within
   ``+-window_s`` (at least one fix on each side, none of the two neighbours further than
   ``max_gap_s``): its value is the antenna position. Heading and yaw rate come from a cubic fit
   over ``+-heading_window_s``, the climb from a line over ``+-pitch_window_s``; every window is
   symmetric about the stamp, shrunk to fit inside the run of valid fixes. No extrapolation: a
   stamp outside the valid fixes, inside a gap, or within ``edge_margin_s`` of a run's first or
   last fix gets no pose.
4. Orientation: derived from the velocity (yaw from the horizontal direction, pitch from the
   climb, roll 0) for the vehicle frame, then ``T_world_thermal = T_world_body @ T_body_thermal``;
   flagged ``orientation_derived``. The lever arm: ``p_body = p_antenna - R_world_body t_body_gnss``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.calib import Calib
from thermalbench.errors import ThermalBenchError
from thermalbench.geodesy import EnuOrigin, geodetic_to_enu
from thermalbench.geometry import Trajectory, interpolate_poses, invert, make_transform, quat_to_rot, rot_y, rot_z
from thermalbench.ingest.config import GnssConfig
from thermalbench.io.decode import Attitude, Fix
from thermalbench.layout import MISSING_INT


class GroundTruthError(ThermalBenchError):
    """The GNSS data cannot give any ground truth."""


@dataclass(frozen=True)
class GroundTruth:
    """Poses at the thermal stamps and their quality columns (one entry per thermal frame)."""

    poses: NDArray[np.float64]  # (N, 4, 4) T_world_thermal (identity where invalid)
    valid: NDArray[np.bool_]  # (N,)
    status: NDArray[np.int64]  # (N,) the worst status of the fixes used (MISSING where invalid)
    std_m: NDArray[np.float64]  # (N,) horizontal 1-sigma of the fit's fixes (NaN if unknown)
    derived: NDArray[np.bool_]  # (N,) orientation derived from the track
    origin: EnuOrigin
    fixes_total: int
    fixes_valid: int
    gated: dict[str, int]
    # the attitude topic's check against the track: topic, adopted, median yaw difference (deg), frames compared
    attitude: dict[str, Any] | None = None
    heading_std_deg: NDArray[np.float64] | None = None  # (N,) from the fused graph (None: GNSS only)
    method: str = "gnss"  # "gnss" (the track fits of this module) or "lidar-gnss" (thermalbench.ingest.fusion)
    # of the fixes used, those that reported no accuracy (NMEA without GST) and passed on their status alone
    fixes_unknown_accuracy: int = 0


def gate(fixes: list[Fix], cfg: GnssConfig) -> tuple[NDArray[np.bool_], dict[str, int]]:
    """Per-fix validity and the counts of each reason for rejection."""
    ok = np.ones(len(fixes), bool)
    reasons = {"non_finite": 0, "status": 0, "std": 0, "unknown_accuracy": 0}
    for i, f in enumerate(fixes):
        # "non_finite" counts the fixes off the Earth too: |lat| > 90, |lon| > 180, or a height (a NaN one reads as 0)
        # outside -10 km..100 km (1e300 overflowed the ENU conversion)
        if not (np.isfinite(f.lat) and np.isfinite(f.lon) and abs(f.lat) <= 90 and abs(f.lon) <= 180
                and (np.isnan(f.alt) or -1e4 <= f.alt <= 1e5)):
            ok[i] = False
            reasons["non_finite"] += 1
        elif f.status < cfg.min_status:
            ok[i] = False
            reasons["status"] += 1
        elif f.cov_type > 0 and np.isfinite(f.cov[0]) and np.sqrt(max(f.cov[0], f.cov[4])) > cfg.max_horizontal_std_m:
            ok[i] = False
            reasons["std"] += 1
        elif f.quality_only and f.status < cfg.nmea_min_status_without_accuracy:
            ok[i] = False
            reasons["unknown_accuracy"] += 1
    return ok, reasons


def _usable_fixes(fixes: list[Fix], cfg: GnssConfig, gnss_offset_ns: int
                  ) -> tuple[list[Fix], NDArray[np.int64], NDArray[np.bool_], dict[str, int]]:
    """The fixes that pass the gate, in time order without repeated epochs, their times (offset added),
    the gate's verdict per fix and its reasons.

    Raises:
        GroundTruthError: when no fix passes the gate.
    """
    ok, reasons = gate(fixes, cfg)
    if not ok.any():
        advice = []
        if reasons["std"]:
            stds = sorted(np.sqrt(max(f.cov[0], f.cov[4])) for f in fixes if f.cov_type > 0 and np.isfinite(f.cov[0]))
            med = stds[len(stds) // 2] if stds else float("nan")
            advice.append(f"{reasons['std']} fixes have a horizontal std above gnss.max_horizontal_std_m "
                          f"({cfg.max_horizontal_std_m:g} m; theirs: median {med:.2f} m): raise it in an ingest config "
                          "(thermalbench dump-config), knowing the ground truth is then that coarse")
        if reasons["status"]:
            advice.append(f"{reasons['status']} fixes have a status below gnss.min_status ({cfg.min_status}; -1 is no "
                          "fix): lower it only for a receiver that reports no status")
        if reasons["unknown_accuracy"]:
            advice.append(f"{reasons['unknown_accuracy']} NMEA fixes report no accuracy (no GST sentence) and a quality "
                          "below RTK fixed: gnss.nmea_min_status_without_accuracy 1 takes RTK float and DGPS, 0 plain "
                          "GPS, knowing their accuracy is then unknown")
        if reasons["non_finite"]:
            advice.append(f"{reasons['non_finite']} fixes are NaN or off the Earth (check the GNSS topic)")
        raise GroundTruthError(f"no usable GNSS fix among {len(fixes)} (rejected: "
                               + ", ".join(f"{k} {v}" for k, v in reasons.items()) + ")"
                               + (": " + "; ".join(advice) if advice else ""))
    good = [f for f, g in zip(fixes, ok) if g]
    t_fix = np.array([f.stamp_ns + gnss_offset_ns for f in good], np.int64)
    order = np.argsort(t_fix, kind="stable")
    good = [good[i] for i in order]
    t_fix = t_fix[order]
    keep = np.concatenate([[True], np.diff(t_fix) > 0])  # drop duplicate epochs
    return [f for f, k in zip(good, keep) if k], t_fix[keep], ok, reasons


def _attitude_at(attitudes: list[Attitude], gnss_offset_ns: int, stamps_ns: NDArray[np.int64], max_gap_s: float
                 ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The receiver's orientation slerped at ``stamps_ns`` (poses ``(N, 4, 4)``) and where it exists."""
    a_t = np.array([a.stamp_ns + gnss_offset_ns for a in attitudes], np.int64)
    order = np.argsort(a_t, kind="stable")
    a_t = a_t[order]
    keep_a = np.concatenate([[True], np.diff(a_t) > 0])
    R_a = quat_to_rot(np.array([attitudes[i].q_xyzw for i in order]))[keep_a]
    att_traj = Trajectory(a_t[keep_a], make_transform(R_a, np.zeros((len(R_a), 3))))
    return interpolate_poses(att_traj, np.asarray(stamps_ns, np.int64), int(max_gap_s * 1e9))


@dataclass
class _TrackFit:
    """Local polynomial fits of the ENU track ``enu (M, 3)`` at fix times ``tf (M,)`` (s from the first)."""

    tf: NDArray[np.float64]
    enu: NDArray[np.float64]
    cfg: GnssConfig
    t_body_gnss: NDArray[np.float64]

    def __post_init__(self) -> None:
        # runs of fixes without a gap longer than max_gap_s: first and last fix of each fix's run
        tf = self.tf
        breaks = np.concatenate([[0], np.flatnonzero(np.diff(tf) > self.cfg.max_gap_s) + 1, [len(tf)]])
        self.run_start = np.repeat(breaks[:-1], np.diff(breaks))
        self.run_end = np.repeat(breaks[1:] - 1, np.diff(breaks))

    def rooms(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """The room for a two-sided fit at each time ``t (N,)`` (s): NaN outside the fixes, in a gap or too near
        one."""
        tf, cfg = self.tf, self.cfg
        left = np.searchsorted(tf, t, side="right") - 1  # last valid fix at or before t
        right = np.searchsorted(tf, t, side="left")  # first valid fix at or after t
        # outside the fixes (no extrapolation) or inside a gap
        inside = (left >= 0) & (right < len(tf))
        left, right = np.where(inside, left, 0), np.where(inside, right, 0)
        inside &= tf[right] - tf[left] <= cfg.max_gap_s
        # symmetric windows inside the run of valid fixes around t keep the fits unbiased at t
        room = np.minimum(t - tf[self.run_start[left]], tf[self.run_end[right]] - t)
        return np.where(inside & (room >= cfg.edge_margin_s - 1e-9), room, np.nan)

    def headings(self, v: NDArray[np.float64], acc: NDArray[np.float64], vz: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Yaw and pitch ``(N,)`` of the body from the antenna's velocity ``v``, acceleration ``acc`` and climb
        ``vz`` (each ``(N, 3)`` or ``(N, 1)``), the lever arm's share removed."""
        speed_h = np.hypot(v[:, 0], v[:, 1])
        omega = (v[:, 0] * acc[:, 1] - v[:, 1] * acc[:, 0]) / speed_h**2
        yaw = np.arctan2(v[:, 1], v[:, 0])
        tx, ty = self.t_body_gnss[0], self.t_body_gnss[1]
        for _ in range(2):
            c, s = np.cos(yaw), np.sin(yaw)
            arm_x, arm_y = c * tx - s * ty, s * tx + c * ty  # rot_z(yaw) @ t_body_gnss, x and y
            yaw = np.arctan2(v[:, 1] - omega * arm_x, v[:, 0] + omega * arm_y)
        return yaw, -np.arctan2(vz[:, 0], speed_h)  # nose up = negative rotation about body y


def ground_truth(fixes: list[Fix], stamps_ns: NDArray[np.int64], calib: Calib, cfg: GnssConfig,
                 gnss_offset_ns: int, attitudes: list[Attitude] | None = None, attitude_topic: str = "attitude",
                 attitude_required: bool = False) -> GroundTruth:
    """Poses ``T_world_thermal`` at ``stamps_ns`` from ``fixes`` (header stamps; the offset is added).

    With ``attitudes`` (the receiver's vehicle-frame orientation in ENU, on the GNSS clock, from
    ``attitude_topic``) the orientation is interpolated from them (slerp, no extrapolation, no gap over
    ``max_gap_s``) instead of being derived from the track; frames without an attitude fall back to the
    derived one; heading-only attitudes (an NMEA heading) give the yaw, the track the pitch (roll 0). The
    attitudes are used only if their yaw agrees with the track's heading: the median
    difference over the frames moving at ``min_speed_mps`` or more within ``attitude_max_yaw_deg``. If it does
    not, the orientation is derived from the track (``GroundTruth.attitude`` says why) or, with
    ``attitude_required`` (a configured topic), it is an error.

    Raises:
        GroundTruthError: when no fix passes the gate; a required attitude that disagrees with the track.
    """
    gt = _ground_truth(fixes, stamps_ns, calib, cfg, gnss_offset_ns, attitudes)
    if not attitudes:
        return gt
    check = gt.attitude or {}
    diff, n = float(check.get("yaw_diff_deg", float("nan"))), int(check.get("frames_compared", 0))
    agrees = n > 0 and diff <= cfg.attitude_max_yaw_deg
    record = {"topic": attitude_topic, "adopted": agrees, "median_yaw_difference_deg": round(diff, 3) if n else None,
              "frames_compared": n, "bound_deg": cfg.attitude_max_yaw_deg}
    if agrees:
        return dataclasses.replace(gt, attitude=record)
    why = (f"attitude topic {attitude_topic}: its yaw differs from the GNSS track's heading by {diff:.1f} deg "
           f"(median over {n} moving frames; gnss.attitude_max_yaw_deg {cfg.attitude_max_yaw_deg:g})" if n else
           f"attitude topic {attitude_topic}: no moving frame to compare its yaw with the GNSS track's heading")
    if attitude_required:
        raise GroundTruthError(f"{why}; it is not the vehicle's heading in ENU: set topics.attitude: none, or "
                               f"raise gnss.attitude_max_yaw_deg")
    return dataclasses.replace(_ground_truth(fixes, stamps_ns, calib, cfg, gnss_offset_ns, None),
                               attitude=record | {"reason": f"{why}; the orientation is derived from the track"})


def _ground_truth(fixes: list[Fix], stamps_ns: NDArray[np.int64], calib: Calib, cfg: GnssConfig,
                  gnss_offset_ns: int, attitudes: list[Attitude] | None) -> GroundTruth:
    """:func:`ground_truth` without the attitude check; with attitudes, ``attitude`` holds the median yaw
    difference to the track (``yaw_diff_deg``) over the moving frames (``frames_compared``).

    Every frame's fits are solved at once (:func:`_poly_at`); only the held heading of a frame standing still
    depends on the frames before it, and that is a running maximum of the last moving frame's index."""
    n = len(stamps_ns)
    good, t_fix, ok, reasons = _usable_fixes(fixes, cfg, gnss_offset_ns)
    lla = np.array([[f.lat, f.lon, f.alt if np.isfinite(f.alt) else 0.0] for f in good])
    origin = EnuOrigin(*cfg.origin) if cfg.origin else EnuOrigin(*lla[0])
    enu = geodetic_to_enu(lla, origin)
    std = np.array([np.sqrt(max(f.cov[0], f.cov[4])) if f.cov_type > 0 and np.isfinite(f.cov[0]) else np.nan
                    for f in good])
    status = np.array([f.status for f in good], np.int64)
    att = _attitude_at(attitudes, gnss_offset_ns, stamps_ns, cfg.max_gap_s) if attitudes else None
    heading_only = bool(attitudes) and all(a.heading_only for a in attitudes or [])
    T_body_thermal = calib.T_body_thermal
    fit = _TrackFit((t_fix - t_fix[0]) / 1e9, enu, cfg, (T_body_thermal @ calib.T_thermal_gnss)[:3, 3])
    tf = fit.tf
    t_all = (np.asarray(stamps_ns, np.int64) - t_fix[0]) / 1e9
    room = fit.rooms(t_all)
    has_room = ~np.isnan(room)
    lo, hi = _windows(tf, t_all, np.minimum(cfg.window_s, room))
    fits = np.flatnonzero(has_room & (hi - lo >= 2))  # the frames with a two-sided position fit, in order
    t, room = t_all[fits], room[fits]
    lo, hi = lo[fits], hi[fits]
    p, _, _ = _poly_at(tf, enu, t, lo, hi, 2)
    _, v, acc = _poly_at(tf, enu, t, *_windows(tf, t, np.minimum(cfg.heading_window_s, room)), 3)
    _, vz, _ = _poly_at(tf, enu[:, 2:3], t, *_windows(tf, t, np.minimum(cfg.pitch_window_s, room)), 1)
    speed = np.hypot(v[:, 0], v[:, 1])
    moving = (speed >= cfg.min_speed_mps) & (speed > 0)  # a heading needs some motion, whatever the config says
    yaw_m, pitch_m = fit.headings(v[moving], acc[moving], vz[moving])
    # a frame standing still holds the heading of the last moving frame before it; none before: no pose
    last = np.maximum.accumulate(np.where(moving, np.cumsum(moving) - 1, -1))
    held = last >= 0
    fits, t, lo, hi, p, moving, last = fits[held], t[held], lo[held], hi[held], p[held], moving[held], last[held]
    yaw, pitch = yaw_m[last], pitch_m[last]
    R_wb = rot_z(yaw) @ rot_y(pitch)
    derived = np.zeros(n, bool)
    derived[fits] = True
    yaw_diffs = np.zeros(0)
    if att is not None:
        has_att = att[1][fits]
        R_att = att[0][fits[has_att], :3, :3]  # the receiver's attitude
        if heading_only:  # a dual-antenna heading: its yaw, the track's pitch
            R_att = rot_z(np.arctan2(R_att[:, 1, 0], R_att[:, 0, 0])) @ rot_y(pitch[has_att])
        # its body x axis against the track's heading, on the moving frames
        d = (np.arctan2(R_att[:, 1, 0], R_att[:, 0, 0]) - yaw[has_att])[moving[has_att]]
        yaw_diffs = np.abs(np.degrees(np.arctan2(np.sin(d), np.cos(d))))
        R_wb[has_att] = R_att
        derived[fits[has_att]] = False
    poses = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    poses[fits] = make_transform(R_wb, p - R_wb @ fit.t_body_gnss) @ T_body_thermal
    valid = np.zeros(n, bool)
    valid[fits] = True
    idx, inside = _gather(lo, hi)
    out_status = np.full(n, MISSING_INT, np.int64)
    big = np.iinfo(np.int64).max
    out_status[fits] = np.where(inside, status[idx], big).min(1, initial=big)  # the worst fix it rests on
    s = std[idx]
    finite = (inside & np.isfinite(s)).any(1)
    out_std = np.full(n, np.nan)
    out_std[fits] = np.where(finite, np.where(inside & ~np.isnan(s), s, -np.inf).max(1, initial=-np.inf), np.nan)
    check = None if att is None else {"yaw_diff_deg": float(np.median(yaw_diffs)) if len(yaw_diffs) else float("nan"),
                                      "frames_compared": len(yaw_diffs)}
    return GroundTruth(poses, valid, out_status, out_std, derived, origin, len(fixes), int(ok.sum()), reasons, check,
                       fixes_unknown_accuracy=sum(1 for f in good if f.quality_only))


def _windows(tf: NDArray[np.float64], t: NDArray[np.float64], half: NDArray[np.float64]
             ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The fixes within ``t +- half`` of each query time: ``tf[lo:hi]``, both ``(N,)``."""
    return np.searchsorted(tf, t - half), np.searchsorted(tf, t + half, "right")


def _gather(lo: NDArray[np.int64], hi: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """``(N, W)`` fix indices of each window ``lo:hi``, padded to the widest (``W``), and which are inside."""
    width = int((hi - lo).max()) if len(lo) else 0
    k = np.arange(width)
    inside = k < (hi - lo)[:, None]
    return np.where(inside, lo[:, None] + k, lo[:, None]), inside


_BLOCK = 4096  # frames per batch of fits: bounds the (frames, window, degree) arrays of a long, high-rate track


def _poly_at(tf: NDArray[np.float64], y: NDArray[np.float64], t: NDArray[np.float64], lo: NDArray[np.int64],
             hi: NDArray[np.int64], degree: int) -> tuple[NDArray[np.float64], ...]:
    """:func:`_poly` of ``y[lo:hi]`` against ``tf[lo:hi] - t`` at every query time ``t (N,)``, the fits solved in
    batches: value, first and second derivative, each ``(N, y.shape[1])``. A window of ``m`` fixes fits degree
    ``min(degree, m - 1)``, as :func:`_poly` does (an empty window gives zeros); a singular batch falls back to
    :func:`_poly` frame by frame."""
    n, k = len(t), y.shape[1]
    out = np.zeros((3, n, k))
    deg = np.minimum(degree, hi - lo - 1)
    for d in np.unique(deg[deg >= 0]):
        for block in np.array_split(np.flatnonzero(deg == d), max(1, -(-int((deg == d).sum()) // _BLOCK))):
            if len(block):
                out[:, block] = _poly_block(tf, y, t[block], lo[block], hi[block], int(d))
    return out[0], out[1], out[2]


def _poly_block(tf: NDArray[np.float64], y: NDArray[np.float64], t: NDArray[np.float64], lo: NDArray[np.int64],
                hi: NDArray[np.int64], deg: int) -> NDArray[np.float64]:
    """One batch of :func:`_poly_at` with the same degree: ``(3, N, K)``."""
    idx, inside = _gather(lo, hi)
    tt = np.where(inside, tf[idx] - t[:, None], 0.0)
    A = np.repeat(tt[..., None], deg + 1, -1)
    A[..., 0] = 1.0
    A = np.multiply.accumulate(A, axis=-1)  # as np.vander: 1, t, t*t, ...
    A *= inside[..., None]  # padding rows: all zero, so they add nothing to A'A or A'y
    At = A.transpose(0, 2, 1)
    try:
        coef = np.linalg.solve(At @ A, At @ np.where(inside[..., None], y[idx], 0.0))
    except np.linalg.LinAlgError:  # a degenerate window somewhere in the batch: fit each frame alone
        return np.stack([np.stack(_poly(tf[a:b] - ti, y[a:b], deg)) for ti, a, b in zip(t, lo, hi)], 1)
    zero = np.zeros((len(t), y.shape[1]))
    return np.stack([coef[:, 0], coef[:, 1] if deg >= 1 else zero, 2 * coef[:, 2] if deg >= 2 else zero])


def _poly(tt: NDArray[np.float64], y: NDArray[np.float64], degree: int) -> tuple[NDArray[np.float64], ...]:
    """Least-squares polynomial in ``tt`` (centred on the query time): value, first and second derivative at 0."""
    deg = min(degree, len(tt) - 1)
    A = np.vander(tt, deg + 1, increasing=True)
    try:  # normal equations: tt is centred and in seconds, so A'A is well conditioned; ~5x faster than lstsq
        coef = np.linalg.solve(A.T @ A, A.T @ y)
    except np.linalg.LinAlgError:
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    zero = np.zeros(y.shape[1])
    return coef[0], coef[1] if deg >= 1 else zero, 2 * coef[2] if deg >= 2 else zero


def antenna_positions(gt: GroundTruth, calib: Calib) -> NDArray[np.float64]:
    """``(N, 3)`` antenna positions implied by the poses (for checks against raw fixes)."""
    T_thermal_gnss = calib.T_thermal_gnss
    return (gt.poses @ T_thermal_gnss)[:, :3, 3]


__all__ = ["GroundTruth", "GroundTruthError", "antenna_positions", "gate", "ground_truth", "invert"]
