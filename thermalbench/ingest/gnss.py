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


def gate(fixes: list[Fix], cfg: GnssConfig) -> tuple[NDArray[np.bool_], dict[str, int]]:
    """Per-fix validity and the counts of each reason for rejection."""
    ok = np.ones(len(fixes), bool)
    reasons = {"non_finite": 0, "status": 0, "std": 0}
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

    def window(self, t: float) -> float | None:
        """The room for a two-sided fit at ``t`` (s), or None outside the fixes, in a gap or too near one."""
        tf, cfg = self.tf, self.cfg
        left = int(np.searchsorted(tf, t, side="right")) - 1  # last valid fix at or before t
        right = int(np.searchsorted(tf, t, side="left"))  # first valid fix at or after t
        if left < 0 or right >= len(tf) or tf[right] - tf[left] > cfg.max_gap_s:
            return None  # outside the fixes (no extrapolation) or inside a gap
        # symmetric windows inside the run of valid fixes around t keep the fits unbiased at t
        room = float(min(t - tf[self.run_start[left]], tf[self.run_end[right]] - t))
        return None if room < cfg.edge_margin_s - 1e-9 else room

    def heading(self, v: NDArray[np.float64], acc: NDArray[np.float64], vz: NDArray[np.float64]) -> tuple[float, float]:
        """Yaw and pitch of the body from the antenna's velocity, its lever arm's share removed."""
        speed_h = float(np.hypot(v[0], v[1]))
        omega = float(v[0] * acc[1] - v[1] * acc[0]) / speed_h**2
        yaw = float(np.arctan2(v[1], v[0]))
        for _ in range(2):
            arm = rot_z(yaw) @ self.t_body_gnss
            vb = v[:2] - omega * np.array([-arm[1], arm[0]])
            yaw = float(np.arctan2(vb[1], vb[0]))
        return yaw, float(-np.arctan2(vz[0], speed_h))  # nose up = negative rotation about body y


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
    difference to the track (``yaw_diff_deg``) over the moving frames (``frames_compared``)."""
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
    poses = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    valid = np.zeros(n, bool)
    out_status = np.full(n, MISSING_INT, np.int64)
    out_std = np.full(n, np.nan)
    derived = np.zeros(n, bool)
    tf = fit.tf
    yaw_prev: float | None = None
    pitch_prev = 0.0
    yaw_diffs: list[float] = []
    for i, t in enumerate((np.asarray(stamps_ns, np.int64) - t_fix[0]) / 1e9):
        room = fit.window(t)
        if room is None:
            continue
        sel = _window(tf, t, min(cfg.window_s, room))
        if sel.stop - sel.start < 2:
            continue
        p, _, _ = _poly(tf[sel] - t, enu[sel], 2)
        hs = _window(tf, t, min(cfg.heading_window_s, room))
        _, v, acc = _poly(tf[hs] - t, enu[hs], 3)
        zs = _window(tf, t, min(cfg.pitch_window_s, room))
        _, vz, _ = _poly(tf[zs] - t, enu[zs, 2:3], 1)
        moving = float(np.hypot(v[0], v[1])) >= cfg.min_speed_mps
        if moving:
            yaw, pitch = fit.heading(v, acc, vz)
        elif yaw_prev is not None:
            yaw, pitch = yaw_prev, pitch_prev
        else:
            continue  # no heading yet: standing still at the start
        yaw_prev, pitch_prev = yaw, pitch
        R_wb = rot_z(yaw) @ rot_y(pitch)
        if att is not None and att[1][i]:
            R_wb = att[0][i, :3, :3]  # the receiver's attitude
            if heading_only:  # a dual-antenna heading: its yaw, the track's pitch
                R_wb = rot_z(float(np.arctan2(R_wb[1, 0], R_wb[0, 0]))) @ rot_y(pitch)
            if moving:  # its body x axis against the track's heading
                d = float(np.arctan2(R_wb[1, 0], R_wb[0, 0])) - yaw
                yaw_diffs.append(abs(float(np.degrees(np.arctan2(np.sin(d), np.cos(d))))))
        else:
            derived[i] = True
        poses[i] = make_transform(R_wb, p - R_wb @ fit.t_body_gnss) @ T_body_thermal
        valid[i] = True
        out_status[i] = int(status[sel].min())  # the worst fix the position rests on
        s = std[sel]
        out_std[i] = float(np.nanmax(s)) if np.isfinite(s).any() else np.nan
    check = None if att is None else {"yaw_diff_deg": float(np.median(yaw_diffs)) if yaw_diffs else float("nan"),
                                      "frames_compared": len(yaw_diffs)}
    return GroundTruth(poses, valid, out_status, out_std, derived, origin, len(fixes), int(ok.sum()), reasons, check)


def _window(tf: NDArray[np.float64], t: float, half: float) -> slice:
    return slice(int(np.searchsorted(tf, t - half)), int(np.searchsorted(tf, t + half, "right")))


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
