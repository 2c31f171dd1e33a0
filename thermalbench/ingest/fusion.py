"""LiDAR-aided ground truth: KISS-ICP odometry and GNSS fixes in one gtsam factor graph.

The variables are the LiDAR's poses ``T_world_lidar`` at the sweeps KISS-ICP registered (each at its sweep's last
point, where KISS-ICP deskews to). The factors:

- **LiDAR between-factors** from consecutive KISS-ICP poses: rotation ``lidar_yaw_sigma_deg`` about the vehicle's up
  axis and ``lidar_rot_sigma_deg`` about the others (a 16-beam LiDAR sees the turn far better than the tilt); translation
  ``lidar_cross_sigma_m`` across, ``lidar_up_sigma_m`` up and ``lidar_along_sigma_m`` along the vehicle's forward
  axis (on a street lined with facades ICP barely sees the along-track motion); Huber kernel. Each is widened where
  the registration cannot see (:func:`degenerate_directions` of the sweeps' planes and their moments: a corridor's
  axis, a bare road's horizontal motion and turn, where the track then gives the heading) and where the GNSS-only
  motion contradicts it (:func:`gnss_disagreements`).
- **GNSS position factors** at each gated fix's time: the antenna (lever arm ``T_thermal_gnss`` in the LiDAR frame)
  interpolated linearly between the two poses around the fix; the fix's covariance (or
  ``gnss_default_sigma_m``); Huber kernel against multipath.
- **A smoothness prior**: the third difference of the LiDAR's position over four evenly spaced sweeps is
  ``smooth_jerk_mps3 * dt^3`` at 1 sigma (a vehicle's jerk is small; Huber kernel for the turns' onsets).
- **Structure factors** per sweep (``structure``), which make roll and pitch observable without an IMU: facades are
  vertical (the normals of the sweep's vertical planes are horizontal in the world; ``wall_sigma_deg``); and the
  sweep's road plane (RANSAC, so the sidewalks a kerb above it do not tilt it) is the road's, a latent slope per
  sweep (``R g = n(slope)``, ``road_plane_sigma_deg``) that bends slowly along the way (``road_bend_deg_per_m``)
  and contains the direction of travel (the GNSS track's 3D direction; ``ground_sigma_deg``), with a weak prior
  of no crossfall (``crossfall_sigma_deg``). The chain averages the per-sweep planes, so neighbouring sweeps agree
  on the tilt far better than any one track direction says.
- **The attitude topic**, when it was adopted: a rotation prior per sweep with the messages' roll, pitch and yaw
  sigmas (their median; ``attitude_sigma_deg`` for an axis without one); heading-only attitudes give only a yaw
  prior.
- Pass 2 and later fit the structure again on the sweeps deskewed to their end, where the pose is.
- **A weak prior** on the orientation derived from the track (``prior_sigma_deg``) keeps the problem well posed
  where nothing else constrains a rotation (a straight road without facades).

Levenberg-Marquardt solves it; gtsam's marginals give each pose's covariance, from which come the horizontal
position sigma and the heading sigma of every frame. Thermal poses are the solved poses interpolated (SE(3)) at the
thermal stamps times ``T_lidar_thermal``. A frame is valid where both neighbouring sweeps are at most
``max_gap_s`` apart and their position sigma is at most ``max_position_sigma_m`` (so a GNSS outage bridged by
the LiDAR keeps its poses while they stay certain) and the heading sigma at most ``max_heading_sigma_deg``.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.calib import Calib
from thermalbench.errors import ThermalBenchError
from thermalbench.geometry import Trajectory, interpolate_poses, invert
from thermalbench.groundtruth.lidar_odometry import LidarOdometry
from thermalbench.ingest.config import FusionConfig, GnssConfig
from thermalbench.ingest.gnss import GroundTruth, _ground_truth, _usable_fixes
from thermalbench.io.decode import Attitude, Fix
from thermalbench.layout import MISSING_INT

log = logging.getLogger(__name__)


class FusionError(ThermalBenchError):
    """The LiDAR and GNSS cannot be fused into a trajectory."""


# the factor families whose residuals the self-check tests per factor besides the LiDAR's between-factors: what a
# sweep's structure says (a GNSS outlier is the GNSS-only truth's too; the smoothness prior is bent at every turn)
CHECKED_FAMILIES = ("wall", "ground")


@dataclass(frozen=True)
class StructureObs:
    """What one sweep says of the vertical, in the LiDAR frame: ``wall (3, 3)`` the mean ``n n^T`` of its vertical
    planes' normals less its smallest eigenvalue (zero if none), and ``ground (3,)`` its road plane's upward normal
    (None if none).

    ``u^T wall u`` is then the mean squared tilt of the walls from the vertical ``u`` above that of the best vertical
    (the normals' noise alone gives about 1 deg RMS): zero at the best fit, with the walls' information about it
    in ``wall``'s eigenvectors (facades on both sides of a street say nothing of the pitch).
    """

    wall: NDArray[np.float64]
    walls: int
    ground: NDArray[np.float64] | None
    # the mean n n^T of every planar voxel's normal (LiDAR frame): a point-to-plane registration's information about
    # the translation, per unit of residual; an eigenvalue near zero is a direction the sweep cannot see motion along
    # (a corridor's axis between flat walls). None: not measured
    planes: NDArray[np.float64] | None = None
    # the mean (p x n)(p x n)^T over the planar voxels (p their centre), over the mean |p|^2: the same information
    # about the rotation; near zero about an axis the sweep cannot see a turn about (the vertical, over a bare road)
    turns: NDArray[np.float64] | None = None


def structure(points: NDArray[np.float32], up: NDArray[np.float64], cfg: FusionConfig) -> StructureObs:
    """Vertical planes and the road plane of one sweep ``points (N, >=3)`` (LiDAR frame), classified with an
    approximate ``up (3,)`` (unit, LiDAR frame; within a few degrees is enough).

    The points between ``structure_min_range_m`` and ``structure_max_range_m`` are averaged in
    ``structure_voxel_m`` voxels; each voxel's normal is the smallest principal axis of its 10 nearest
    voxels, kept where they are planar. Normals within 10 deg of horizontal are walls; normals within 10 deg of
    vertical, more than ``ground_below_m`` below the LiDAR, are the road: the plane through most of them
    (:func:`_road_plane`).
    """
    from scipy.spatial import cKDTree

    xyz = np.asarray(points[:, :3], np.float64)
    r = np.linalg.norm(xyz, axis=1)
    xyz = xyz[np.isfinite(r) & (r >= cfg.structure_min_range_m) & (r <= cfg.structure_max_range_m)]
    empty = StructureObs(np.zeros((3, 3)), 0, None, np.zeros((3, 3)), np.zeros((3, 3)))
    if len(xyz) < 50:
        return empty
    key = np.floor(xyz / cfg.structure_voxel_m).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    if float(np.prod(span, dtype=np.float64)) < 2.0**62:  # one int64 per voxel, ordered as the rows (x, y, z)
        code = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]  # sort: the voxels of the row-wise unique
        _, inv, cnt = np.unique(code, return_inverse=True, return_counts=True)  # below, in their order, 8x faster
    else:
        _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        inv = inv.ravel()
    vox = np.zeros((len(cnt), 3))
    np.add.at(vox, inv, xyz)
    vox /= cnt[:, None]
    k = 10
    if len(vox) <= k:
        return empty
    _, nn = cKDTree(vox).query(vox, k)
    nb = vox[nn] - vox[nn].mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", nb, nb) / k
    lam, vec = np.linalg.eigh(cov)  # ascending
    # planar: thin across and spread in two directions (a ring of points on the road is a line: its normal is any)
    planar = (lam[:, 0] < 0.05 * lam[:, 1]) & (lam[:, 1] > 0.1 * lam[:, 2])
    n = vec[:, :, 0]
    cos_up = n @ up
    wall = planar & (np.abs(cos_up) < np.sin(np.radians(10.0)))
    ground_sel = planar & (np.abs(cos_up) > np.cos(np.radians(10.0))) & (vox @ up < -cfg.ground_below_m)
    # the walls' information less its floor (the smallest eigenvalue, or lidar_degenerate_ratio of the largest:
    # facades along one street only leave two axes unseen, and neither may tilt the vertical)
    M = np.einsum("mi,mj->ij", n[wall], n[wall]) / max(int(wall.sum()), 1)
    lam_w, vec_w = np.linalg.eigh(M)
    floor = max(float(lam_w[0]), cfg.lidar_degenerate_ratio * float(lam_w[-1]))
    W = (vec_w * np.maximum(lam_w - floor, 0.0)) @ vec_w.T
    g = _road_plane(vox[ground_sel], up, cfg.ground_inlier_m) if ground_sel.sum() >= 20 else None
    nw = int(wall.sum())
    P = np.einsum("mi,mj->ij", n[planar], n[planar]) / max(int(planar.sum()), 1)
    m = np.cross(vox[planar], n[planar])
    T = np.einsum("mi,mj->ij", m, m) / max(float(np.einsum("mi,mi->", vox[planar], vox[planar])), 1e-9)
    return StructureObs(W, nw, g, P, T) if nw >= 10 else StructureObs(np.zeros((3, 3)), 0, g, P, T)


def degenerate_directions(planes: NDArray[np.float64] | None, ratio: float) -> NDArray[np.float64]:
    """The unit directions ``(K, 3)`` along which a sweep's planes (:attr:`StructureObs.planes`, or the axes about
    which :attr:`StructureObs.turns`) hold less than ``ratio`` of their largest information: where its registration
    cannot see the motion (K = 0 where it can, or where nothing was measured)."""
    if planes is None or not np.isfinite(planes).all():
        return np.zeros((0, 3))
    lam, vec = np.linalg.eigh(planes)
    if lam[-1] <= 0:
        return np.zeros((0, 3))
    return np.asarray(vec[:, lam < ratio * lam[-1]].T, np.float64)


def gnss_disagreements(rel: list[NDArray[np.float64]], T_wl0: NDArray[np.float64], std_m: NDArray[np.float64],
                       have: NDArray[np.bool_], covs: list[NDArray[np.float64]], cfg: FusionConfig
                       ) -> list[tuple[int, NDArray[np.float64], float]]:
    """The LiDAR increments ``rel[k]`` (``T_lidar_k_lidar_k+1``) that the GNSS-only poses ``T_wl0 (N, 4, 4)`` (horizontal
    sigma ``std_m (N,)``, where ``have``) disagree with: the horizontal translation in the world (rotated by the GNSS
    pose's orientation) against the GNSS displacement, whitened by the factor's translation covariance ``covs[k]``
    plus both positions' variance; above ``cfg.lidar_gnss_chi2`` (2 dof). Returns ``(k, unit direction of the
    disagreement in the LiDAR frame, chi-square)`` for each."""
    out = []
    for k in np.flatnonzero(have[:-1] & have[1:]):
        R = T_wl0[k, :3, :3]
        r = (R @ rel[k][:3, 3] - (T_wl0[k + 1, :3, 3] - T_wl0[k, :3, 3]))[:2]
        var_g = float(np.nan_to_num(std_m[k], nan=cfg.gnss_default_sigma_m) ** 2
                      + np.nan_to_num(std_m[k + 1], nan=cfg.gnss_default_sigma_m) ** 2)
        C = (R @ covs[k][3:, 3:] @ R.T)[:2, :2] + var_g * np.eye(2)
        chi2 = float(r @ np.linalg.solve(C, r))
        if chi2 > cfg.lidar_gnss_chi2:
            d = R.T @ np.array([r[0], r[1], 0.0])
            out.append((int(k), d / np.linalg.norm(d), chi2))
    return out


def _road_plane(pts: NDArray[np.float64], up: NDArray[np.float64], inlier_m: float,
                iterations: int = 200) -> NDArray[np.float64] | None:
    """The upward normal of the plane through most of ``pts (M, 3)`` (RANSAC on triples within 10 deg of ``up``,
    then least squares on the points within ``inlier_m``), or None.

    A plane through all of them would tilt towards the sidewalks: they lie a kerb's height above the road and
    more of them on one side (measured on synthetic drives, sweeps deskewed with the true poses: 0.056 deg median
    error against 0.009 deg for this fit). Seeded, so a sweep always gives the same plane.
    """
    rng = np.random.default_rng(0)
    tri = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    nrm = np.cross(b - a, c - a)
    length = np.linalg.norm(nrm, axis=1)
    ok = length > 1e-6
    nrm[ok] /= length[ok, None]
    ok &= np.abs(nrm @ up) > np.cos(np.radians(10.0))
    if not ok.any():
        return None
    nrm, a = nrm[ok], a[ok]
    counts = (np.abs(np.einsum("kj,mj->km", nrm, pts) - np.einsum("kj,kj->k", nrm, a)[:, None]) < inlier_m).sum(1)
    n, o = nrm[int(np.argmax(counts))], a[int(np.argmax(counts))]
    for _ in range(3):
        inl = pts[np.abs((pts - o) @ n) < inlier_m]
        if len(inl) < 20:
            return None
        o = inl.mean(0)
        c0 = inl - o
        n = np.linalg.eigh(c0.T @ c0)[1][:, 0]
    return np.asarray(n if n @ up > 0 else -n, np.float64)


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _sqrtm_psd(M: NDArray[np.float64]) -> NDArray[np.float64]:
    lam, vec = np.linalg.eigh(M)
    return np.asarray((vec * np.sqrt(np.clip(lam, 0.0, None))) @ vec.T)


@dataclass(frozen=True)
class FusionResult:
    """The fused ground truth at the thermal stamps and what the graph did (``record`` goes into the manifest)."""

    gt: GroundTruth
    record: dict[str, Any]
    lidar: Trajectory  # the solved T_world_lidar at the sweeps' stamps
    # (n - 1,) each LiDAR between-factor's whitened squared residual at the solution (chi-square with 6 dof where
    # the LiDAR's sigmas hold; NaN where no factor links the two sweeps)
    between_chi2: NDArray[np.float64] | None = None
    # the walls' and road planes' factors (CHECKED_FAMILIES): family -> (each factor's sweep, its whitened squared
    # residual without the robust kernel, the factor's dimension)
    family_chi2: dict[str, tuple[NDArray[np.int64], NDArray[np.float64], int]] = dataclasses.field(default_factory=dict)
    # (n - 1,) the increments the GNSS consistency test flagged (down-weighted or dropped: gnss_disagreements)
    gnss_flagged: NDArray[np.bool_] | None = None
    # (N,) at the thermal stamps: the fused heading less the GNSS-only truth's, degrees (the vehicle's forward axes,
    # signed); NaN where either has no pose or the GNSS-only one is not moving
    heading_vs_gnss: NDArray[np.float64] | None = None


def fuse(odo: LidarOdometry, sweep_structure: list[StructureObs] | None, fixes: list[Fix],
         stamps_ns: NDArray[np.int64], calib: Calib, gnss_cfg: GnssConfig, cfg: FusionConfig, gnss_offset_ns: int,
         gnss_gt: GroundTruth, attitudes: list[Attitude] | None = None,
         previous: Trajectory | None = None) -> FusionResult:
    """Solve the graph of the module docstring and give ``T_world_thermal`` at ``stamps_ns``.

    Args:
        odo: KISS-ICP poses of the sweeps (stamps with the LiDAR offset applied).
        sweep_structure: :func:`structure` of each sweep of ``odo`` (None: no structure factors).
        fixes: the GNSS fixes (header stamps; ``gnss_offset_ns`` is added).
        stamps_ns: the thermal stamps.
        gnss_gt: the GNSS-only ground truth (its ENU origin is kept, its attitude check is reported).
        attitudes: the adopted attitude topic's messages, or None.
        previous: an earlier pass's ``T_world_lidar``: the direction of travel comes from its positions (over
            +-0.5 s) rather than from the GNSS track, so that a stretch the GNSS does not cover has one too.

    Raises:
        FusionError: no sweep lies within the GNSS fixes; the graph cannot be solved.
    """
    import gtsam

    T_thermal_lidar = calib.require_lidar("LiDAR-GNSS fusion")
    T_lidar_thermal = invert(T_thermal_lidar)
    T_body_lidar = calib.T_body_thermal @ T_thermal_lidar
    arm = (T_lidar_thermal @ calib.T_thermal_gnss)[:3, 3]  # antenna in the LiDAR frame
    fwd = T_body_lidar[:3, :3].T[:, 0]  # the vehicle's forward axis in the LiDAR frame
    n = len(odo.stamps_ns)
    good, t_fix, _, _ = _usable_fixes(fixes, gnss_cfg, gnss_offset_ns)
    t_node = odo.stamps_ns
    inside = (t_fix >= t_node[0]) & (t_fix <= t_node[-1])
    if not inside.any():
        raise FusionError(f"the LiDAR sweeps ({t_node[0]} .. {t_node[-1]} ns) do not overlap the {len(t_fix)} usable "
                          f"GNSS fixes ({t_fix[0]} .. {t_fix[-1]} ns): check the time offsets in calib.yaml")
    # the GNSS-only poses at the sweep stamps: the initial values, the weak orientation prior, the direction of travel
    at_nodes = _ground_truth(fixes, t_node, calib, gnss_cfg, gnss_offset_ns, None)
    T_wl0 = at_nodes.poses @ T_thermal_lidar
    init = np.empty((n, 4, 4))
    have = at_nodes.valid.copy()
    if not have.any():
        raise FusionError("no sweep has a GNSS pose to start from (every sweep lies in a gap of the fixes)")
    rel = [invert(odo.poses[k]) @ odo.poses[k + 1] for k in range(n - 1)]
    first = int(np.flatnonzero(have)[0])
    init[first] = T_wl0[first]
    for k in range(first + 1, n):
        init[k] = T_wl0[k] if have[k] else init[k - 1] @ rel[k - 1]
    for k in range(first - 1, -1, -1):
        init[k] = init[k + 1] @ invert(rel[k])
    # direction of travel (world): the body's x axis of the GNSS poses (its climb fitted over +-pitch_window_s);
    # elsewhere the chord of the previous pass's solution over the same window, else the chained initial values
    R_wb = (init @ invert(T_body_lidar))[:, :3, :3]
    travel = R_wb[:, :, 0]
    if previous is not None:
        chord = _travel_direction(previous, t_node, invert(T_body_lidar), travel, int(gnss_cfg.pitch_window_s * 1e9))
        travel = np.where(have[:, None], travel, chord)

    X = gtsam.symbol_shorthand.X
    graph = gtsam.NonlinearFactorGraph()
    kinds: list[str] = []
    at_sweep: list[int] = []  # the sweep each factor belongs to (its first), for the self-check's stretches

    def add(kind: str, factor: Any, k: int = -1) -> None:
        graph.add(factor)
        kinds.append(kind)
        at_sweep.append(k)

    values = gtsam.Values()
    for k in range(n):
        values.insert(X(k), gtsam.Pose3(init[k]))
    # LiDAR between-factors
    rs, ys = np.radians(cfg.lidar_rot_sigma_deg), np.radians(cfg.lidar_yaw_sigma_deg)
    cs, al = cfg.lidar_cross_sigma_m, cfg.lidar_along_sigma_m
    up = T_body_lidar[:3, :3].T[:, 2]  # the vehicle's up in the LiDAR frame
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.eye(3) * rs**2 + (ys**2 - rs**2) * np.outer(up, up)
    cov[3:, 3:] = (np.eye(3) * cs**2 + (al**2 - cs**2) * np.outer(fwd, fwd)
                   + (cfg.lidar_up_sigma_m**2 - cs**2) * np.outer(up, up))
    lidar_huber = gtsam.noiseModel.mEstimator.Huber.Create(cfg.lidar_huber_k)
    between_noise = gtsam.noiseModel.Robust.Create(lidar_huber, gtsam.noiseModel.Gaussian.Covariance(cov))
    # degeneracy: along a direction that both sweeps' planes leave unseen (lidar_degenerate_ratio of their largest
    # information), the registration's translation says nothing: lidar_degenerate_sigma_m is added there
    covs = [cov] * max(n - 1, 0)
    degenerate = 0
    rot_degenerate = 0
    blind_yaw = np.zeros(n, bool)  # sweeps of a pair that cannot see a turn about the vertical
    for k in range(n - 1):
        if sweep_structure is not None:
            pair = sweep_structure[k], sweep_structure[k + 1]
            c = cov
            for attr, block, sigma in (("planes", slice(3, 6), cfg.lidar_degenerate_sigma_m),
                                       ("turns", slice(0, 3), np.radians(cfg.lidar_degenerate_rot_sigma_deg))):
                a, b = (getattr(o, attr) for o in pair)
                dirs = degenerate_directions(None if a is None or b is None else (a + b) / 2, cfg.lidar_degenerate_ratio)
                if len(dirs):
                    c = c.copy() if c is cov else c
                    c[block, block] += sigma**2 * dirs.T @ dirs
                    degenerate += attr == "planes"
                    rot_degenerate += attr == "turns"
                    if attr == "turns" and np.any(np.abs(dirs @ up) > 0.9):
                        blind_yaw[k:k + 2] = True
            covs[k] = c
    # consistency with the GNSS: an increment whose horizontal translation the GNSS-only motion between the same two
    # sweeps does not allow (chi-square, 2 dof, above lidar_gnss_chi2) saw no motion, or a wrong one, along the
    # disagreement: lidar_degenerate_sigma_m is added there too (its rotation is kept); above lidar_gnss_drop_chi2 the
    # registration failed: the factor says nothing (every sigma grown). The self-check counts both as failed
    inconsistent = 0
    dropped = np.zeros(max(n - 1, 0), bool)
    flagged = np.zeros(max(n - 1, 0), bool)
    for k, r_lidar, chi2 in gnss_disagreements(rel, T_wl0, at_nodes.std_m, have, covs, cfg):
        c = covs[k].copy()
        if chi2 > cfg.lidar_gnss_drop_chi2:
            c += np.diag([np.radians(cfg.lidar_degenerate_rot_sigma_deg) ** 2] * 3 + [cfg.lidar_degenerate_sigma_m**2] * 3)
            dropped[k] = True
        else:
            c[3:, 3:] += cfg.lidar_degenerate_sigma_m**2 * np.outer(r_lidar, r_lidar)
            inconsistent += 1
        flagged[k] = True
        covs[k] = c
    for k in range(n - 1):
        noise = between_noise if covs[k] is cov else gtsam.noiseModel.Robust.Create(
            lidar_huber, gtsam.noiseModel.Gaussian.Covariance(covs[k]))
        add("lidar_between", gtsam.BetweenFactorPose3(X(k), X(k + 1), gtsam.Pose3(rel[k]), noise), k)
    # GNSS position factors: the antenna interpolated between the two poses around the fix
    huber = gtsam.noiseModel.mEstimator.Huber.Create(cfg.gnss_huber_k)
    enu = _fixes_enu(good, gnss_gt)  # one conversion for every fix, not one per factor
    for f, t, z in zip(good, t_fix, enu):
        if not (t_node[0] <= t <= t_node[-1]):
            continue
        hi = int(np.searchsorted(t_node, t, side="left"))
        lo = max(hi - 1, 0) if t_node[hi] != t else hi
        if t_node[hi] - t_node[lo] > gnss_cfg.max_gap_s * 1e9:
            continue
        w = 0.0 if hi == lo else float((t - t_node[lo]) / (t_node[hi] - t_node[lo]))
        sig = _fix_sigma(f, cfg)
        add("gnss", _gnss_factor(gtsam, X(lo), X(hi), w, z, arm, gtsam.noiseModel.Robust.Create(
            huber, gtsam.noiseModel.Diagonal.Sigmas(sig))), lo)
    # smoothness: the LiDAR's third difference of position over four near-evenly spaced sweeps (jerk)
    if cfg.smooth_jerk_mps3 > 0:
        smooth_huber = gtsam.noiseModel.mEstimator.Huber.Create(cfg.smooth_huber_k)
        dt = np.diff(t_node) / 1e9
        for k in range(n - 3):
            h = dt[k:k + 3]
            if h.max() > 1.2 * h.min():
                continue  # a missing sweep: the difference would not be the jerk's
            jerk_sigma = cfg.smooth_jerk_mps3 * float(h.mean()) ** 3
            add("smoothness", _jerk_factor(gtsam, [X(k), X(k + 1), X(k + 2), X(k + 3)], gtsam.noiseModel.Robust.Create(
                smooth_huber, gtsam.noiseModel.Isotropic.Sigma(3, jerk_sigma))), k)
    # structure factors: the walls per sweep; the road plane as a slowly bending latent slope L(k) per sweep that
    # each sweep's plane observes and that contains the direction of travel
    if sweep_structure is not None:
        L = gtsam.symbol_shorthand.L
        with_ground = [k for k, obs in enumerate(sweep_structure) if obs.ground is not None]
        if with_ground:
            lo_k, hi_k = with_ground[0], with_ground[-1]
            for k in range(lo_k, hi_k + 1):
                values.insert(L(k), np.zeros(2))
            step = np.linalg.norm(np.diff(init[lo_k:hi_k + 1, :3, 3], axis=0), axis=1)
            for k in range(lo_k, hi_k):
                bend = max(float(step[k - lo_k] * np.radians(cfg.road_bend_deg_per_m)), 1e-6)
                add("road_bend", gtsam.BetweenFactorPoint2(L(k), L(k + 1), np.zeros(2),
                                                           gtsam.noiseModel.Isotropic.Sigma(2, bend)))
            for k in range(lo_k, hi_k + 1):
                add("road_travel", _road_travel_factor(gtsam, L(k), travel[k], np.radians(cfg.ground_sigma_deg),
                                                       np.radians(cfg.crossfall_sigma_deg)))
        for k, obs in enumerate(sweep_structure):
            if obs.walls:
                add("wall", _wall_factor(gtsam, X(k), _sqrtm_psd(obs.wall), np.radians(cfg.wall_sigma_deg)), k)
            if obs.ground is not None:
                add("ground", _ground_factor(gtsam, X(k), L(k), obs.ground, np.radians(cfg.road_plane_sigma_deg)), k)
    # attitude topic and the weak prior on the derived orientation
    if attitudes:
        from thermalbench.ingest.gnss import _attitude_at

        att, ok = _attitude_at(attitudes, gnss_offset_ns, t_node, gnss_cfg.max_gap_s)
        heading_only = all(a.heading_only for a in attitudes)
        sig_rpy = _attitude_sigmas(attitudes, np.radians(cfg.attitude_sigma_deg))
        R_bl = T_body_lidar[:3, :3]
        att_noise = gtsam.noiseModel.Gaussian.Covariance(R_bl.T @ np.diag(sig_rpy**2) @ R_bl)  # in the LiDAR frame
        for j in np.flatnonzero(ok):
            R_wl = att[j, :3, :3] @ R_bl
            if heading_only:
                add("attitude", _yaw_factor(gtsam, X(int(j)), R_wl, float(sig_rpy[2])))
            else:
                add("attitude", gtsam.PoseRotationPrior3D(X(int(j)), gtsam.Rot3(R_wl), att_noise))
    prior = gtsam.noiseModel.Isotropic.Sigma(3, np.radians(cfg.prior_sigma_deg))
    for j in np.flatnonzero(have):
        add("orientation_prior", gtsam.PoseRotationPrior3D(X(int(j)), gtsam.Rot3(T_wl0[j][:3, :3]), prior))
    # where the LiDAR cannot see a turn about the vertical, the heading is the track's (track_heading_sigma_deg)
    for j in np.flatnonzero(have & blind_yaw):
        add("track_heading", _yaw_factor(gtsam, X(int(j)), T_wl0[j][:3, :3], np.radians(cfg.track_heading_sigma_deg)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    params.setRelativeErrorTol(1e-6)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    try:
        result = opt.optimize()
    except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException and the like
        raise FusionError(f"the LiDAR-GNSS graph could not be solved: {exc}") from exc
    iterations = int(opt.iterations())
    converged = iterations < cfg.max_iterations
    error0, error1 = float(graph.error(values)), float(graph.error(result))
    if not np.isfinite(error1):
        raise FusionError("the LiDAR-GNSS graph gave a non-finite error")
    by_kind: dict[str, float] = {}
    for i, kind in enumerate(kinds):
        by_kind[kind] = by_kind.get(kind, 0.0) + float(graph.at(i).error(result))
    # each checked factor's residual at the solution, whitened by its noise model without the robust kernel: a
    # chi-square of the factor's dof where its sigmas hold (a between-factor's is Logmap(measured^-1 solved))
    family_chi2: dict[str, tuple[NDArray[np.int64], NDArray[np.float64], int]] = {}
    for family in ("lidar_between", *CHECKED_FAMILIES):
        idx = [i for i, kind in enumerate(kinds) if kind == family]
        if idx:
            chi = []
            for i in idx:
                factor: Any = graph.at(i)  # a noise-model factor, which gtsam's stubs do not say
                w = factor.noiseModel().unweightedWhiten(factor.unwhitenedError(result))
                chi.append(float(w @ w))
            family_chi2[family] = (np.array([at_sweep[i] for i in idx], np.int64), np.array(chi), int(graph.at(idx[0]).dim()))
    between_chi2 = np.full(max(n - 1, 0), np.nan)
    if "lidar_between" in family_chi2:
        pairs, pair_chi2, _ = family_chi2.pop("lidar_between")
        between_chi2[pairs] = pair_chi2
    marg = gtsam.Marginals(graph, result)
    T_wl = np.array([result.atPose3(X(k)).matrix() for k in range(n)])
    pos_sig = np.empty(n)
    head_sig = np.empty(n)
    for k in range(n):
        C = marg.marginalCovariance(X(k))
        R = T_wl[k, :3, :3]
        Cp = R @ C[3:, 3:] @ R.T
        pos_sig[k] = float(np.sqrt(np.linalg.eigvalsh(Cp[:2, :2]).max()))
        head_sig[k] = float(np.sqrt(max(np.array([0.0, 0.0, 1.0]) @ R @ C[:3, :3] @ R.T @ np.array([0.0, 0.0, 1.0]),
                                        0.0)))
    out = _at_stamps(T_wl, t_node, pos_sig, np.degrees(head_sig), stamps_ns, T_lidar_thermal, gnss_cfg, cfg,
                     good, t_fix, gnss_gt)
    # the solved heading against the track's, where moving: a wrong extrinsic or a bad source shows here
    moving = gnss_gt.valid & out.valid & ~np.all(gnss_gt.poses == np.eye(4), axis=(1, 2))
    heading_vs_gnss = np.full(len(stamps_ns), np.nan)
    heading_vs_gnss[moving] = _yaw_difference(out.poses[moving], gnss_gt.poses[moving], calib)
    yaw_diff = np.abs(heading_vs_gnss[moving])
    record: dict[str, Any] = {
        "method": "lidar-gnss", "sweeps": n, "deskewed": odo.deskewed,
        "factors": {k: kinds.count(k) for k in sorted(set(kinds))}, "lidar_between_degenerate": degenerate,
        "lidar_between_turn_degenerate": rot_degenerate,
        "lidar_between_gnss_inconsistent": inconsistent, "lidar_between_gnss_dropped": int(dropped.sum()),
        "iterations": iterations, "converged": converged, "error_initial": round(error0, 3),
        "error_final": round(error1, 3), "error_final_by_factor": {k: round(v, 3) for k, v in sorted(by_kind.items())},
        "position_sigma_m": {"median": _r(np.median(pos_sig)), "max": _r(pos_sig.max())},
        "heading_sigma_deg": {"median": _r(np.degrees(np.median(head_sig))), "max": _r(np.degrees(head_sig.max()))},
        "heading_vs_track_deg": {"median": _r(np.median(yaw_diff)) if len(yaw_diff) else None,
                                 "frames": int(len(yaw_diff))},
        "valid_poses": int(out.valid.sum()), "valid_poses_gnss_only": int(gnss_gt.valid.sum()),
    }
    return FusionResult(out, record, Trajectory(t_node, T_wl), between_chi2, family_chi2, flagged, heading_vs_gnss)


# what a failed factor of each family says, for the self-check's one line per stretch
_FAILED = {"lidar_between": "LiDAR increments disagree with the solved motion",
           "wall": "sweeps' facades disagree with the solved vertical",
           "ground": "sweeps' road planes disagree with the solved road",
           "heading": "frames' fused heading departs from the GNSS track's"}


@dataclass(frozen=True)
class Stretch:
    """A stretch of the drive where the self-check failed: the first and last thermal frame that fall back to the
    GNSS-only truth, what failed (``family``: a factor family of the graph, or ``heading``), how many of its factors
    (or frames), and the largest chi-square among them (for ``heading``: the largest departure, degrees)."""

    first_frame: int
    last_frame: int
    pairs: int
    max_chi2: float
    family: str = "lidar_between"
    dof: int = 6

    def describe(self) -> str:
        worst = (f"by up to {self.max_chi2:.1f} deg" if self.family == "heading"
                 else f"chi-square up to {self.max_chi2:.0f}, {self.dof} dof")
        return f"frames {self.first_frame}-{self.last_frame}: {self.pairs} {_FAILED[self.family]} ({worst})"


def _groups(t: NDArray[np.int64], join_ns: float) -> list[list[int]]:
    """Indices into the sorted times ``t`` grouped where each is within ``join_ns`` of the previous."""
    groups: list[list[int]] = []
    for i in range(len(t)):
        if groups and t[i] - t[groups[-1][-1]] <= join_ns:
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


def self_check(res: FusionResult, gnss_gt: GroundTruth, stamps_ns: NDArray[np.int64], cfg: FusionConfig
               ) -> tuple[GroundTruth, list[Stretch]]:
    """The solved graph checked against itself and the track. It fails where

    - a LiDAR between-factor's whitened residual is above its bound (:func:`family_bound`: the odometry said a motion
      the GNSS and the rest of the graph do not allow, a corrupted registration), or the GNSS consistency test
      flagged it (:func:`gnss_disagreements`: down-weighting it keeps it out of the solve, and the stretch around it
      out of the truth);
    - a sweep's wall or road-plane factor (:data:`CHECKED_FAMILIES`) is above its bound (the structure fitted is not
      the solved vertical or road);
    - the fused heading, as a running median over ``cfg.check_heading_window_s``, departs from the GNSS-only track's by
      more than ``cfg.check_heading_deg``.

    Failures of one kind within ``cfg.check_join_s`` of each other make a stretch where there are at least
    ``cfg.check_min_pairs`` of them (fewer are a glitch that the robust kernels discount), or one of them is a pair the
    GNSS test flagged: its frames, and ``cfg.check_margin_s`` either side, take the GNSS-only truth
    (its poses, validity, status and sigma), so the fused truth is nowhere built on what failed the check. Returns the
    ground truth with those frames replaced and the stretches (none: ``res.gt`` unchanged)."""

    t = res.lidar.stamps_ns
    stamps = np.asarray(stamps_ns, np.int64)
    join, margin = cfg.check_join_s * 1e9, int(cfg.check_margin_s * 1e9)
    # (family, start and end time of each failure, its figure, dof, whether it makes a stretch on its own)
    failures: list[tuple[str, NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], int, NDArray[np.bool_]]] = []
    chi2 = res.between_chi2
    if chi2 is not None and len(chi2):
        flagged = res.gnss_flagged if res.gnss_flagged is not None else np.zeros(len(chi2), bool)
        k = np.flatnonzero(between_failures(res, cfg))
        failures.append(("lidar_between", t[k], t[k + 1], np.where(np.isfinite(chi2[k]), chi2[k], 0.0), 6, flagged[k]))
    for family, (sweep, chi, dim) in res.family_chi2.items():
        k = np.flatnonzero(chi > family_bound(cfg, len(chi), dim))
        failures.append((family, t[sweep[k]], t[sweep[k]], chi[k], dim, np.zeros(len(k), bool)))
    dev = _heading_departure(res.heading_vs_gnss, stamps, cfg)
    k = np.flatnonzero(np.abs(dev) > cfg.check_heading_deg)
    failures.append(("heading", stamps[k], stamps[k], np.abs(dev[k]), 0, np.zeros(len(k), bool)))
    back = np.zeros(len(stamps), bool)
    stretches = []
    for family, t0, t1, fig, dof, alone in failures:
        for g in _groups(t0, join):
            if len(g) < cfg.check_min_pairs and not alone[g].any():
                continue
            inside = (stamps >= t0[g[0]] - margin) & (stamps <= t1[g[-1]] + margin)
            if not inside.any():
                continue
            idx = np.flatnonzero(inside)
            back |= inside
            stretches.append(Stretch(int(idx[0]), int(idx[-1]), len(g), float(fig[g].max()), family, dof))
    if not stretches:
        return res.gt, []
    f = res.gt
    out = dataclasses.replace(
        f, poses=np.where(back[:, None, None], gnss_gt.poses, f.poses), valid=np.where(back, gnss_gt.valid, f.valid),
        status=np.where(back, gnss_gt.status, f.status), std_m=np.where(back, gnss_gt.std_m, f.std_m),
        derived=np.where(back, gnss_gt.derived, f.derived),
        heading_std_deg=None if f.heading_std_deg is None else np.where(back, np.nan, f.heading_std_deg))
    return out, sorted(stretches, key=lambda st: st.first_frame)


def family_bound(cfg: FusionConfig, factors: int, dof: int) -> float:
    """The self-check's bound on one factor's whitened squared residual in a family of ``factors`` factors of ``dof``
    degrees of freedom: the chi-square quantile at ``cfg.check_p / factors`` (Bonferroni)."""
    from scipy.stats import chi2 as chi2_dist

    return float(chi2_dist.isf(cfg.check_p / max(factors, 1), dof))


def family_summary(res: FusionResult, cfg: FusionConfig) -> dict[str, dict[str, Any]]:
    """Per checked family (the LiDAR's between-factors and :data:`CHECKED_FAMILIES`): how many factors, their mean
    whitened squared residual per degree of freedom (1 where the sigmas are right, less where they are conservative)
    and how many are above the self-check's bound."""

    out: dict[str, dict[str, Any]] = {}
    if res.between_chi2 is not None and np.isfinite(res.between_chi2).any():
        c = res.between_chi2[np.isfinite(res.between_chi2)]
        out["lidar_between"] = {"factors": int(len(c)), "chi2_per_dof": _r(float(c.mean()) / 6),
                                "bound": _r(family_bound(cfg, len(c), 6)),
                                "above_bound": int(np.sum(c > family_bound(cfg, len(c), 6)))}
    for family, (_, chi, dim) in res.family_chi2.items():
        out[family] = {"factors": int(len(chi)), "chi2_per_dof": _r(float(chi.mean()) / dim),
                       "bound": _r(family_bound(cfg, len(chi), dim)),
                       "above_bound": int(np.sum(chi > family_bound(cfg, len(chi), dim)))}
    return out


def between_failures(res: FusionResult, cfg: FusionConfig) -> NDArray[np.bool_]:
    """``(n - 1,)`` the LiDAR increments that fail the self-check: whitened residual above the family's bound
    (:func:`family_bound`), or flagged by the GNSS consistency test."""
    chi2 = res.between_chi2 if res.between_chi2 is not None else np.zeros(0)
    bad = np.nan_to_num(chi2, nan=0.0) > family_bound(cfg, int(np.isfinite(chi2).sum()), 6)
    if res.gnss_flagged is not None and len(res.gnss_flagged) == len(bad):
        bad |= res.gnss_flagged
    return np.asarray(bad, bool)


def _heading_departure(heading_vs_gnss: NDArray[np.float64] | None, stamps: NDArray[np.int64], cfg: FusionConfig
                       ) -> NDArray[np.float64]:
    """``(N,)`` the running median (over ``cfg.check_heading_window_s``) of :attr:`FusionResult.heading_vs_gnss` (the
    fused heading less the GNSS-only truth's: the track's, or the attitude topic's), degrees, where it is known (0
    elsewhere)."""
    out = np.zeros(len(stamps))
    if heading_vs_gnss is None:
        return out
    both = np.isfinite(heading_vs_gnss)
    if not both.any():
        return out
    d = heading_vs_gnss[both]
    ts = stamps[both]
    half = cfg.check_heading_window_s * 0.5e9
    lo, hi = np.searchsorted(ts, ts - half, "left"), np.searchsorted(ts, ts + half, "right")
    out[both] = [float(np.median(d[i:j])) for i, j in zip(lo, hi)]
    return out


def _attitude_sigmas(attitudes: list[Attitude], fallback_rad: float) -> NDArray[np.float64]:
    """The attitude topic's 1-sigma roll, pitch and yaw (rad): the median of its messages' covariances, each axis
    without one ``fallback_rad``."""
    std = np.array([a.std_rad for a in attitudes], np.float64).reshape(-1, 3)
    out = np.full(3, fallback_rad)
    for axis in range(3):
        col = std[:, axis]
        col = col[np.isfinite(col) & (col > 0)]
        if len(col):
            out[axis] = float(np.median(col))
    return out


def _travel_direction(traj: Trajectory, at: NDArray[np.int64], T_lidar_body: NDArray[np.float64],
                      fallback: NDArray[np.float64], half_ns: int) -> NDArray[np.float64]:
    """Unit direction of motion of the body's origin at ``at``: the chord of ``traj`` over ``+-half_ns`` (the
    ``fallback`` row where the trajectory does not cover it, or the vehicle barely moves)."""
    a, ok_a = interpolate_poses(traj, at - half_ns)
    b, ok_b = interpolate_poses(traj, at + half_ns)
    d = (b @ T_lidar_body)[:, :3, 3] - (a @ T_lidar_body)[:, :3, 3]
    norm = np.linalg.norm(d, axis=1)
    use = ok_a & ok_b & (norm > 0.2)
    out = fallback.copy()
    out[use] = d[use] / norm[use, None]
    return np.asarray(out, np.float64)


def _r(x: float) -> float:
    return round(float(x), 4)


def _fixes_enu(fixes: list[Fix], gnss_gt: GroundTruth) -> NDArray[np.float64]:
    """``(M, 3)`` ENU positions of ``fixes`` about the GNSS ground truth's origin (a missing altitude is 0)."""
    from thermalbench.geodesy import geodetic_to_enu

    lla = np.array([[f.lat, f.lon, f.alt if np.isfinite(f.alt) else 0.0] for f in fixes], np.float64).reshape(-1, 3)
    return np.asarray(geodetic_to_enu(lla, gnss_gt.origin), np.float64)


def _fix_sigma(f: Fix, cfg: FusionConfig) -> NDArray[np.float64]:
    if f.cov_type > 0 and np.all(np.isfinite([f.cov[0], f.cov[4], f.cov[8]])) and min(f.cov[0], f.cov[4], f.cov[8]) > 0:
        return np.sqrt(np.array([f.cov[0], f.cov[4], f.cov[8]], np.float64))
    s = cfg.gnss_default_sigma_m
    return np.array([s, s, 1.5 * s])


def _gnss_factor(gtsam: Any, k0: int, k1: int, w: float, z: NDArray[np.float64], arm: NDArray[np.float64],
                 noise: Any) -> Any:
    """The antenna position ``(1 - w) (R0 a + t0) + w (R1 a + t1)`` against the fix ``z`` (ENU)."""
    keys = [k0] if k0 == k1 else [k0, k1]
    weights = [1.0] if k0 == k1 else [1.0 - w, w]
    skew_a = _skew(arm)

    def error(this: Any, v: Any, H: Any) -> NDArray[np.float64]:
        e = -z.copy()
        for j, (key, wt) in enumerate(zip(this.keys(), weights)):
            P = v.atPose3(key)
            R = P.rotation().matrix()
            e = e + wt * (R @ arm + P.translation())
            if H is not None:
                H[j] = wt * np.hstack([-R @ skew_a, R])
        return np.asarray(e)

    return gtsam.CustomFactor(noise, keys, error)


def _jerk_factor(gtsam: Any, keys: list[int], noise: Any) -> Any:
    """``t3 - 3 t2 + 3 t1 - t0`` of four poses' translations (the third difference)."""
    coef = (-1.0, 3.0, -3.0, 1.0)

    def error(this: Any, v: Any, H: Any) -> NDArray[np.float64]:
        e = np.zeros(3)
        for j, (key, c) in enumerate(zip(this.keys(), coef)):
            P = v.atPose3(key)
            e = e + c * P.translation()
            if H is not None:
                H[j] = np.hstack([np.zeros((3, 3)), c * P.rotation().matrix()])
        return e

    return gtsam.CustomFactor(noise, keys, error)


def _wall_factor(gtsam: Any, key: int, S: NDArray[np.float64], sigma: float) -> Any:
    """Facades are vertical: ``S R^T z`` (``S`` the square root of the mean ``n n^T`` of the sweep's wall normals)."""
    z = np.array([0.0, 0.0, 1.0])

    def error(this: Any, v: Any, H: Any) -> NDArray[np.float64]:
        R = v.atPose3(this.keys()[0]).rotation().matrix()
        u = R.T @ z
        if H is not None:
            H[0] = np.hstack([S @ _skew(u), np.zeros((3, 3))])
        return np.asarray(S @ u)

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, sigma), [key], error)


def _slope_normal(slope: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The upward unit normal ``(3,)`` of a plane ``z = -a x - b y`` with ``slope = (a, b)``, and its ``(3, 2)``
    derivative."""
    v = np.array([-slope[0], -slope[1], 1.0])
    s = float(np.linalg.norm(v))
    n = v / s
    dv = np.array([[-1.0, 0.0], [0.0, -1.0], [0.0, 0.0]])
    return n, (np.eye(3) - np.outer(n, n)) / s @ dv


def _ground_factor(gtsam: Any, key: int, slope_key: int, g: NDArray[np.float64], sigma: float) -> Any:
    """The sweep's road plane ``g`` (LiDAR frame) is the road's: ``R g - n(slope)``."""
    skew_g = _skew(g)

    def error(this: Any, v: Any, H: Any) -> NDArray[np.float64]:
        R = v.atPose3(this.keys()[0]).rotation().matrix()
        n, dn = _slope_normal(np.asarray(v.atPoint2(this.keys()[1]), np.float64))
        if H is not None:
            H[0] = np.hstack([-R @ skew_g, np.zeros((3, 3))])
            H[1] = -dn
        return np.asarray(R @ g - n)

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, sigma), [key, slope_key], error)


def _road_travel_factor(gtsam: Any, slope_key: int, travel: NDArray[np.float64], sigma: float,
                        crossfall_sigma: float) -> Any:
    """The road plane contains the direction of travel: ``n . d``; and, weakly, no crossfall: ``n . l``."""
    d = travel / np.linalg.norm(travel)
    lat = np.cross(np.array([0.0, 0.0, 1.0]), d)
    lat /= max(float(np.linalg.norm(lat)), 1e-9)
    D = np.vstack([d, lat])

    def error(this: Any, v: Any, H: Any) -> NDArray[np.float64]:
        n, dn = _slope_normal(np.asarray(v.atPoint2(this.keys()[0]), np.float64))
        if H is not None:
            H[0] = D @ dn
        return np.asarray(D @ n)

    return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma, crossfall_sigma])), [slope_key], error)


def _yaw_factor(gtsam: Any, key: int, R_meas: NDArray[np.float64], sigma: float) -> Any:
    """A heading-only attitude: the angle between the measured and solved forward axes, in the horizontal plane."""
    h = R_meas[:2, 0] / max(float(np.linalg.norm(R_meas[:2, 0])), 1e-9)
    yaw_m = float(np.arctan2(h[1], h[0]))

    def error(this: Any, v: Any, H: Any) -> NDArray[np.float64]:
        R = v.atPose3(this.keys()[0]).rotation().matrix()
        x = R[:, 0]
        yaw = float(np.arctan2(x[1], x[0]))
        d = float(np.arctan2(np.sin(yaw - yaw_m), np.cos(yaw - yaw_m)))
        if H is not None:
            # d yaw / d omega for R' = R Exp(omega): dx = -R skew(e_x) omega
            dx = -R @ _skew(np.array([1.0, 0.0, 0.0]))
            s = x[0] ** 2 + x[1] ** 2
            J = (x[0] * dx[1] - x[1] * dx[0]) / max(s, 1e-12)
            H[0] = np.hstack([J[None, :], np.zeros((1, 3))])
        return np.array([d])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, sigma), [key], error)


def _at_stamps(T_wl: NDArray[np.float64], t_node: NDArray[np.int64], pos_sig: NDArray[np.float64],
               head_sig_deg: NDArray[np.float64], stamps_ns: NDArray[np.int64], T_lidar_thermal: NDArray[np.float64],
               gnss_cfg: GnssConfig, cfg: FusionConfig, good: list[Fix], t_fix: NDArray[np.int64],
               gnss_gt: GroundTruth) -> GroundTruth:
    stamps = np.asarray(stamps_ns, np.int64)
    T, ok = interpolate_poses(Trajectory(t_node, T_wl), stamps, int(cfg.max_gap_s * 1e9))
    hi = np.clip(np.searchsorted(t_node, stamps, side="left"), 0, len(t_node) - 1)
    lo = np.clip(hi - 1, 0, len(t_node) - 1)
    ps = np.maximum(pos_sig[lo], pos_sig[hi])
    hs = np.maximum(head_sig_deg[lo], head_sig_deg[hi])
    valid = ok & (ps <= cfg.max_position_sigma_m) & (hs <= cfg.max_heading_sigma_deg)
    N = len(stamps)
    poses = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    poses[valid] = T[valid] @ T_lidar_thermal
    status = np.full(N, MISSING_INT, np.int64)
    fs = np.array([f.status for f in good], np.int64)
    half = int(gnss_cfg.window_s * 1e9)
    a = np.searchsorted(t_fix, stamps - half)
    b = np.searchsorted(t_fix, stamps + half, side="right")
    for i in np.flatnonzero(valid):
        if b[i] > a[i]:
            status[i] = int(fs[a[i]:b[i]].min())  # the worst fix near the frame
    std = np.where(valid, ps, np.nan)
    head = np.where(valid, hs, np.nan)
    return dataclasses.replace(gnss_gt, poses=poses, valid=valid, status=status, std_m=std, derived=np.zeros(N, bool),
                               heading_std_deg=head, method="lidar-gnss")


def _yaw_difference(P: NDArray[np.float64], Q: NDArray[np.float64], calib: Calib) -> NDArray[np.float64]:
    """Heading differences (deg, signed, P less Q) of the body x axes of two sets of ``T_world_thermal``."""
    if len(P) == 0:
        return np.zeros(0)
    T_thermal_body = invert(calib.T_body_thermal)
    a = (P @ T_thermal_body)[:, :3, 0]
    b = (Q @ T_thermal_body)[:, :3, 0]
    d = np.arctan2(a[:, 1], a[:, 0]) - np.arctan2(b[:, 1], b[:, 0])
    return np.asarray(np.degrees(np.arctan2(np.sin(d), np.cos(d))))


__all__ = ["CHECKED_FAMILIES", "FusionError", "FusionResult", "Stretch", "StructureObs", "between_failures",
           "degenerate_directions", "family_bound", "family_summary", "fuse", "gnss_disagreements", "self_check",
           "structure"]
