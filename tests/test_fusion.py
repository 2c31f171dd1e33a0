"""The LiDAR-GNSS ground truth (thermalbench.ingest.fusion): its structure cues, its graph on a known trajectory,
and ingestion with it: the default where sweeps carry per-point time, each fallback named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from thermalbench.dataset import Dataset
from thermalbench.errors import ConfigError
from thermalbench.geodesy import EnuOrigin, enu_to_geodetic
from thermalbench.geometry import Trajectory, invert, make_transform, read_tum, rot_x, rot_y, rot_z, rotation_angle
from thermalbench.groundtruth.lidar_odometry import LidarOdometry
from thermalbench.ingest import IngestConfig, ingest
from thermalbench.ingest.config import FusionConfig, GnssConfig
from thermalbench.ingest.fusion import FusionError, fuse, structure
from thermalbench.ingest.gnss import _ground_truth
from thermalbench.io.decode import Fix
from thermalbench.synth import SynthConfig, synthesize
from thermalbench.synth.rig import Rig

from .helpers import swapped_sweeps, without_point_time


def _street(roll_deg: float, pitch_deg: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A sweep of a street in the LiDAR frame: road 1.9 m below, facades 8 m left and right and one 30 m ahead,
    seen by a LiDAR tilted by ``roll`` and ``pitch``; and the true up in the LiDAR frame."""
    x = rng.uniform(-30, 30, 6000)
    y = rng.uniform(-8, 8, 6000)
    road = np.c_[x, y, np.full_like(x, -1.9)]
    zs = rng.uniform(-1.9, 8, 3000)
    xs = rng.uniform(-30, 30, 3000)
    left = np.c_[xs, np.full_like(xs, 8.0), zs]
    right = np.c_[xs, np.full_like(xs, -8.0), zs]
    ys = rng.uniform(-8, 8, 2000)
    ahead = np.c_[np.full_like(ys, 30.0), ys, rng.uniform(-1.9, 8, 2000)]
    world = np.vstack([road, left, right, ahead])
    world += rng.normal(0, 0.01, world.shape)
    R = rot_y(np.radians(pitch_deg)) @ rot_x(np.radians(roll_deg))  # R_world_lidar
    pts = world @ R  # p_lidar = R^T p_world
    return np.c_[pts, np.zeros((len(pts), 3))].astype(np.float32), R.T @ np.array([0.0, 0.0, 1.0])


def test_structure_finds_the_vertical_of_a_tilted_street():
    rng = np.random.default_rng(0)
    pts, up = _street(0.6, -0.4, rng)
    obs = structure(pts, np.array([0.0, 0.0, 1.0]), FusionConfig())  # the level guess, 0.7 deg off
    assert obs.walls > 100 and obs.ground is not None
    # the walls' matrix vanishes at the true vertical and not at the level guess
    assert np.sqrt(up @ obs.wall @ up) < np.radians(0.1)
    level = np.array([0.0, 0.0, 1.0])
    assert np.sqrt(level @ obs.wall @ level) > np.radians(0.3)
    assert np.degrees(np.arccos(obs.ground @ up)) < 0.05


def test_the_road_plane_is_the_road_not_the_sidewalk_a_kerb_above_it():
    """A sidewalk 15 cm up on one side tilts a plane fitted through all the low points (measured: 0.82 deg); the
    road plane is the one through most of them (RANSAC; measured 0.004 deg off)."""
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-30, 30, 6000), rng.uniform(-5, 5, 6000)
    xs, ys = rng.uniform(-30, 30, 3000), rng.uniform(5, 8, 3000)
    world = np.vstack([np.c_[x, y, np.full_like(x, -1.9)], np.c_[xs, ys, np.full_like(xs, -1.75)]])
    world += rng.normal(0, 0.01, world.shape)
    R = rot_y(np.radians(-0.2)) @ rot_x(np.radians(0.3))
    pts = world @ R
    up = R.T @ np.array([0.0, 0.0, 1.0])
    obs = structure(np.c_[pts, np.zeros((len(pts), 3))].astype(np.float32), np.array([0.0, 0.0, 1.0]), FusionConfig())
    assert obs.ground is not None and np.degrees(np.arccos(min(obs.ground @ up, 1.0))) < 0.01
    c = pts - pts.mean(0)  # the plane through every low point, as before
    through_all = np.linalg.eigh(c.T @ c)[1][:, 0]
    assert np.degrees(np.arccos(abs(through_all @ up))) > 0.3


def _corridor(rng: np.random.Generator) -> np.ndarray:
    """A sweep of a corridor in the world frame: road 1.9 m below, flat walls 6 m left and right, nothing else."""
    x = rng.uniform(-40, 40, 6000)
    y = rng.uniform(-6, 6, 6000)
    road = np.c_[x, y, np.full_like(x, -1.9)]
    zs = rng.uniform(-1.9, 10, 4000)
    xs = rng.uniform(-40, 40, 4000)
    world = np.vstack([road, np.c_[xs, np.full_like(xs, 6.0), zs], np.c_[xs, np.full_like(xs, -6.0), zs]])
    world += rng.normal(0, 0.01, world.shape)
    return np.c_[world, np.zeros((len(world), 3))].astype(np.float32)


def test_a_corridor_leaves_its_axis_unseen_and_a_street_with_a_facade_ahead_does_not():
    from thermalbench.ingest.fusion import degenerate_directions

    rng = np.random.default_rng(4)
    up = np.array([0.0, 0.0, 1.0])
    R = rot_z(np.radians(30.0))  # the LiDAR yawed 30 deg from the corridor's axis
    pts = _corridor(rng)
    pts[:, :3] = pts[:, :3] @ R
    obs = structure(pts, up, FusionConfig())
    dirs = degenerate_directions(obs.planes, FusionConfig().lidar_degenerate_ratio)
    assert dirs.shape == (1, 3) and abs(dirs[0] @ (R.T @ np.array([1.0, 0.0, 0.0]))) > 0.999  # the axis, in the LiDAR frame
    assert degenerate_directions(obs.turns, FusionConfig().lidar_degenerate_ratio).shape == (0, 3)  # walls see turns
    street, _ = _street(0.0, 0.0, rng)
    ratio = FusionConfig().lidar_degenerate_ratio
    assert degenerate_directions(structure(street, up, FusionConfig()).planes, ratio).shape == (0, 3)
    assert degenerate_directions(None, ratio).shape == (0, 3) and degenerate_directions(np.zeros((3, 3)), ratio).shape == (0, 3)


def test_a_bare_road_leaves_the_horizontal_motion_and_the_turn_about_the_vertical_unseen():
    from thermalbench.ingest.fusion import degenerate_directions

    rng = np.random.default_rng(8)
    x, y = rng.uniform(-40, 40, 8000), rng.uniform(-40, 40, 8000)
    road = np.c_[x, y, np.full_like(x, -1.9)] + rng.normal(0, 0.01, (8000, 3))
    R = rot_z(np.radians(20.0)) @ rot_x(np.radians(0.5))  # the LiDAR turned and tilted a little
    pts = road @ R
    up = R.T @ np.array([0.0, 0.0, 1.0])
    obs = structure(np.c_[pts, np.zeros((len(pts), 3))].astype(np.float32), np.array([0.0, 0.0, 1.0]), FusionConfig())
    ratio = FusionConfig().lidar_degenerate_ratio
    moves = degenerate_directions(obs.planes, ratio)
    assert moves.shape == (2, 3) and np.abs(moves @ up).max() < 0.01  # both horizontal directions
    turns = degenerate_directions(obs.turns, ratio)
    assert turns.shape == (1, 3) and abs(turns[0] @ up) > 0.999  # the turn about the vertical


def test_an_increment_the_gnss_motion_does_not_allow_is_found_with_the_direction_it_is_wrong_in():
    from thermalbench.ingest.fusion import gnss_disagreements

    cfg = FusionConfig()
    n = 20
    yaw = np.radians(7.0) * np.sin(np.arange(n) / 3.0)  # weaving
    T_wl0 = make_transform(np.array([rot_z(a) for a in yaw]), np.c_[np.arange(n) * 1.2, np.zeros(n), np.zeros(n)])
    rel = [invert(T_wl0[k]) @ T_wl0[k + 1] for k in range(n - 1)]
    wrong = invert(T_wl0[5])[:3, :3] @ np.array([-1.2, 0.0, 0.0])  # sweep 5 to 6 saw no motion along the road
    rel[5] = rel[5].copy()
    rel[5][:3, 3] += wrong
    cov = np.diag([1e-6] * 3 + [cfg.lidar_along_sigma_m**2, cfg.lidar_cross_sigma_m**2, cfg.lidar_cross_sigma_m**2])
    have = np.ones(n, bool)
    found = gnss_disagreements(rel, T_wl0, np.full(n, 0.02), have, [cov] * (n - 1), cfg)
    # 1.2 m along a 0.3 m sigma: a slide (down-weighted along it), not a failure (dropped)
    assert [k for k, _, _ in found] == [5] and cfg.lidar_gnss_chi2 < found[0][2] < cfg.lidar_gnss_drop_chi2
    assert abs(found[0][1] @ wrong) / np.linalg.norm(wrong) > 0.999  # the direction, in the LiDAR frame
    rel[9] = rel[9].copy()
    rel[9][:3, 3] += [0.0, 5.0, 0.0]  # a registration that failed: 5 m sideways
    found = gnss_disagreements(rel, T_wl0, np.full(n, 0.02), have, [cov] * (n - 1), cfg)
    assert [k for k, _, _ in found] == [5, 9] and found[1][2] > cfg.lidar_gnss_drop_chi2
    have[6] = have[10] = False  # no GNSS pose at one end: nothing to compare with
    assert gnss_disagreements(rel, T_wl0, np.full(n, 0.02), have, [cov] * (n - 1), cfg) == []


def test_structure_of_an_empty_or_featureless_sweep_says_nothing():
    cfg = FusionConfig()
    none = structure(np.zeros((10, 6), np.float32), np.array([0.0, 0.0, 1.0]), cfg)
    assert none.walls == 0 and none.ground is None and not none.wall.any()
    blob = np.random.default_rng(1).normal(0, 5, (3000, 6)).astype(np.float32)  # no plane anywhere
    obs = structure(blob, np.array([0.0, 0.0, 1.0]), cfg)
    assert obs.walls == 0 and obs.ground is None


def _drive(n: int = 200, dt: float = 0.1):
    """A true LiDAR trajectory: 10 m/s along a gentle S curve, rolling and pitching by a few tenths of a degree."""
    t = np.arange(n) * dt
    yaw = 0.3 * np.sin(t / 4)
    x = np.cumsum(10 * dt * np.cos(yaw))
    y = np.cumsum(10 * dt * np.sin(yaw))
    roll = np.radians(0.4) * np.sin(2 * np.pi * 0.37 * t)
    pitch = np.radians(0.3) * np.sin(2 * np.pi * 0.29 * t)
    R = np.array([rot_z(a) @ rot_y(b) @ rot_x(c) for a, b, c in zip(yaw, pitch, roll)])
    return (t * 1e9).astype(np.int64) + 1_000_000_000, make_transform(R, np.c_[x, y, np.full(n, 1.9)])


@pytest.mark.slow  # the fused-ingest acceptance: KISS-ICP on a drive's every sweep (the unit tests above are its fast twins)
def test_the_graph_recovers_roll_pitch_and_heading_that_gnss_alone_cannot():
    rng = np.random.default_rng(2)
    calib = Rig.from_config(SynthConfig(width=64, height=48)).calib()
    T_lidar_body = invert(calib.T_body_thermal @ calib.T_thermal_lidar)
    stamps, T_wb = _drive()
    T_wl = T_wb @ invert(T_lidar_body)
    # KISS-ICP-like odometry: the true motion with 1 cm noise per step, and rotation noise as KISS-ICP's measured
    # on the synthetic drives (0.06 deg about the LiDAR's horizontal axes, 0.015 deg about its vertical)
    odo = [np.eye(4)]
    for k in range(len(stamps) - 1):
        d = invert(T_wl[k]) @ T_wl[k + 1]
        e = rng.normal(0, np.radians([0.06, 0.06, 0.015]))
        odo.append(odo[-1] @ d @ make_transform(rot_z(e[2]) @ rot_y(e[1]) @ rot_x(e[0]), rng.normal(0, 0.01, 3)))
    lo = LidarOdometry(stamps, np.array(odo), np.arange(len(stamps)), True)
    # fixes at 10 Hz, 40 ms after each sweep, 2 cm noise, with covariance
    origin = EnuOrigin(28.2, 113.0, 40.0)
    T_thermal_gnss = calib.T_thermal_gnss
    fixes = []
    for k in range(len(stamps) - 1):
        tf = stamps[k] + 40_000_000
        a = (T_wl[k] @ invert(calib.T_thermal_lidar) @ T_thermal_gnss)[:3, 3]
        b = (T_wl[k + 1] @ invert(calib.T_thermal_lidar) @ T_thermal_gnss)[:3, 3]
        p = 0.6 * a + 0.4 * b + rng.normal(0, [0.02, 0.02, 0.03])
        lat, lon, h = enu_to_geodetic(p[None], origin)[0]
        fixes.append(Fix(int(tf), 2, float(lat), float(lon), float(h), np.diag([4e-4, 4e-4, 9e-4]).ravel(), 2))
    gcfg = GnssConfig(origin=[origin.lat_deg, origin.lon_deg, origin.height_m])
    thermal = stamps[5:-5] + 30_000_000
    gnss_only = _ground_truth(fixes, thermal, calib, gcfg, 0, None)
    # the structure a sweep shows: its walls and road, without noise, from the true orientation
    level_guess = T_lidar_body[:3, :3] @ np.array([0.0, 0.0, 1.0])
    street, _ = _street(0.0, 0.0, rng)
    obs = [structure(_tilted(street, T_wl[k][:3, :3]), level_guess, FusionConfig()) for k in range(len(stamps))]
    res = fuse(lo, obs, fixes, thermal, calib, gcfg, FusionConfig(), 0, gnss_only)
    true_thermal = _interp(stamps, T_wl, thermal) @ invert(calib.T_thermal_lidar)
    ok = res.gt.valid & gnss_only.valid
    assert ok.sum() > 150
    err = np.degrees(rotation_angle(np.swapaxes(true_thermal[ok, :3, :3], 1, 2) @ res.gt.poses[ok, :3, :3]))
    err_gnss = np.degrees(rotation_angle(np.swapaxes(true_thermal[ok, :3, :3], 1, 2) @ gnss_only.poses[ok, :3, :3]))
    # the body's roll and pitch errors: what the facades and the road give (measured 0.017 and 0.020 deg)
    R_tb = invert(calib.T_body_thermal)[:3, :3]
    D = np.swapaxes(true_thermal[ok, :3, :3] @ R_tb, 1, 2) @ (res.gt.poses[ok, :3, :3] @ R_tb)
    assert np.degrees(np.median(np.abs(D[:, 2, 1]))) < 0.04 and np.degrees(np.median(np.abs(D[:, 2, 0]))) < 0.04
    assert np.median(err) < 0.1, np.median(err)  # measured 0.087 (0.089 with isotropic 0.03 deg odometry noise and sigma)
    assert np.median(err_gnss) > 0.2  # roll 0 and a noisy track heading
    pos = np.linalg.norm(res.gt.poses[ok, :3, 3] - true_thermal[ok, :3, 3], axis=1)
    assert np.sqrt(np.mean(pos**2)) < 0.02
    rec = res.record
    assert rec["method"] == "lidar-gnss" and rec["converged"]
    assert rec["factors"]["gnss"] == len(fixes) and rec["factors"]["wall"] == len(stamps)
    assert np.isfinite(res.gt.heading_std_deg[res.gt.valid]).all()
    assert (res.gt.std_m[res.gt.valid] < 0.05).all()


def _tilted(pts: np.ndarray, R_world_lidar: np.ndarray) -> np.ndarray:
    """A level street's points seen by a LiDAR with orientation ``R_world_lidar`` (its yaw leaves the street as is)."""
    out = pts.copy()
    out[:, :3] = pts[:, :3] @ R_world_lidar  # p_lidar = R^T p_world
    return out


def _interp(stamps, T, at):
    from thermalbench.geometry import Trajectory, interpolate_poses

    P, ok = interpolate_poses(Trajectory(stamps, T), at)
    assert ok.all()
    return P


@pytest.mark.slow  # two solves of a 200-sweep graph
def test_in_a_corridor_the_lidar_factors_say_nothing_along_it_and_the_heading_stays_the_gnss_or_better():
    """A drive weaving +-2 m down a corridor between flat walls, its registration seeing 40 % of the motion along the
    corridor (as KISS-ICP there): with the degeneracy-aware factors the heading is better than the GNSS track's; with
    the fixed sigmas (the degeneracy and GNSS-consistency tests off) it is worse than the fused heading and no better than the GNSS's."""
    rng = np.random.default_rng(3)
    calib = Rig.from_config(SynthConfig(width=64, height=48)).calib()
    T_lidar_body = invert(calib.T_body_thermal @ calib.T_thermal_lidar)
    n = 200
    t = np.arange(n) * 0.1
    x = 10 * t
    y = 2.0 * np.sin(2 * np.pi * x / 60)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    stamps = (t * 1e9).astype(np.int64) + 1_000_000_000
    T_wl = make_transform(np.array([rot_z(a) for a in yaw]), np.c_[x, y, np.full(n, 1.9)]) @ invert(T_lidar_body)
    odo = [np.eye(4)]
    for k in range(n - 1):
        d = invert(T_wl[k]) @ T_wl[k + 1]
        axis = T_wl[k][:3, :3].T @ np.array([1.0, 0.0, 0.0])  # the corridor's axis in sweep k's LiDAR frame
        d[:3, 3] += -0.6 * (d[:3, 3] @ axis) * axis + rng.normal(0, 0.01, 3)
        odo.append(odo[-1] @ d)
    lo = LidarOdometry(stamps, np.array(odo), np.arange(n), True)
    origin = EnuOrigin(28.2, 113.0, 40.0)
    fixes = []
    for k in range(n - 1):
        a = (T_wl[k] @ invert(calib.T_thermal_lidar) @ calib.T_thermal_gnss)[:3, 3]
        b = (T_wl[k + 1] @ invert(calib.T_thermal_lidar) @ calib.T_thermal_gnss)[:3, 3]
        lat, lon, h = enu_to_geodetic((0.6 * a + 0.4 * b + rng.normal(0, [0.02, 0.02, 0.03]))[None], origin)[0]
        fixes.append(Fix(int(stamps[k] + 40_000_000), 2, float(lat), float(lon), float(h),
                         np.diag([4e-4, 4e-4, 9e-4]).ravel(), 2))
    gcfg = GnssConfig(origin=[origin.lat_deg, origin.lon_deg, origin.height_m])
    thermal = stamps[5:-5] + 30_000_000
    gnss_only = _ground_truth(fixes, thermal, calib, gcfg, 0, None)
    level = T_lidar_body[:3, :3] @ np.array([0.0, 0.0, 1.0])
    walls = _corridor(rng)
    obs = [structure(_tilted(walls, T_wl[k][:3, :3]), level, FusionConfig()) for k in range(n)]
    true_thermal = _interp(stamps, T_wl, thermal) @ invert(calib.T_thermal_lidar)

    def heading_error(gt) -> float:
        ok = gt.valid & gnss_only.valid
        R = np.swapaxes(true_thermal[ok, :3, :3], 1, 2) @ gt.poses[ok, :3, :3]
        return float(np.median(np.degrees(rotation_angle(R))))

    aware = fuse(lo, obs, fixes, thermal, calib, gcfg, FusionConfig(), 0, gnss_only)
    fixed = fuse(lo, obs, fixes, thermal, calib, gcfg, FusionConfig(lidar_degenerate_ratio=1e-12, lidar_gnss_chi2=1e12), 0,
                 gnss_only)
    assert aware.record["lidar_between_degenerate"] == n - 1 and fixed.record["lidar_between_degenerate"] == 0
    e_aware, e_fixed, e_gnss = heading_error(aware.gt), heading_error(fixed.gt), heading_error(gnss_only)
    # measured 2026-12-22: 0.076 deg aware, 0.354 fixed, 0.094 GNSS alone (with 300 sweeps: 0.062, 0.106, 0.102)
    assert e_aware < 0.9 * e_gnss and e_aware < 0.8 * e_fixed, (e_aware, e_fixed, e_gnss)


def _checked(n_frames: int = 60, n_sweeps: int = 60):
    """A fused result and its GNSS-only twin over a straight drive east, the frames and sweeps at the same stamps
    10 Hz apart, every factor within its bounds: change one part and call self_check."""
    from thermalbench.ingest.fusion import FusionResult
    from thermalbench.ingest.gnss import GroundTruth

    stamps = 1_000_000_000 + np.arange(n_frames, dtype=np.int64) * 100_000_000
    cam = rot_z(-np.pi / 2) @ rot_x(-np.pi / 2)  # the camera's z (forward) east, y down
    poses = make_transform(np.broadcast_to(cam, (n_frames, 3, 3)), np.c_[np.arange(n_frames) * 1.0, np.zeros((n_frames, 2))])

    def gt(p: np.ndarray, method: str) -> GroundTruth:
        return GroundTruth(p, np.ones(n_frames, bool), np.full(n_frames, 2), np.full(n_frames, 0.02),
                           np.full(n_frames, method == "gnss"), EnuOrigin(28.2, 113.0, 40.0), n_frames, n_frames, {},
                           method=method)

    res = FusionResult(gt(poses.copy(), "lidar-gnss"), {}, Trajectory(stamps[:n_sweeps], poses[:n_sweeps]),
                       np.full(n_sweeps - 1, 1.0),
                       {"wall": (np.arange(n_sweeps), np.full(n_sweeps, 1.0), 3),
                        "ground": (np.arange(n_sweeps), np.full(n_sweeps, 0.5), 3)}, np.zeros(n_sweeps - 1, bool),
                       np.full(n_frames, 0.2))  # the fused heading 0.2 deg off the GNSS-only one everywhere
    return res, gt(poses.copy(), "gnss"), stamps


def test_the_self_check_names_each_family_that_fails_and_falls_back_over_its_stretch_alone():
    from thermalbench.ingest.fusion import self_check

    cfg = FusionConfig(check_margin_s=0.2, check_join_s=0.5)
    res, gnss_only, stamps = _checked()
    out, stretches = self_check(res, gnss_only, stamps, cfg)
    assert stretches == [] and out is res.gt  # all within the bounds: the fused truth as it is
    # a facade that disagrees at sweep 10, an increment 30-31 the GNSS test flagged, the fused heading turned 3 deg over
    # frames 45-52; and 3 failures of the road planes within 0.4 s, fewer than check_min_pairs: a glitch, no stretch
    res.family_chi2["wall"][1][6:14] = 40.0
    res.gnss_flagged[30] = True
    res.family_chi2["ground"][1][20:23] = 100.0
    res.heading_vs_gnss[45:53] = 3.0
    res.heading_vs_gnss[55] = -4.0  # one frame alone: the running median over 1 s does not follow it
    res.gt.poses[:, 1, 3] += 0.001  # 1 mm off the GNSS-only truth everywhere: the fallback is seen
    out, stretches = self_check(res, gnss_only, stamps, cfg)
    said = {st.family: st for st in stretches}
    assert set(said) == {"wall", "lidar_between", "heading"}, stretches
    assert (said["wall"].first_frame, said["wall"].last_frame) == (4, 15)  # sweeps 6-13 and 0.2 s either side
    assert (said["lidar_between"].first_frame, said["lidar_between"].last_frame) == (28, 33)
    assert said["heading"].first_frame <= 46 and 51 <= said["heading"].last_frame <= 54
    assert said["heading"].max_chi2 == pytest.approx(3.0, abs=0.01)
    assert said["wall"].describe() == ("frames 4-15: 8 sweeps' facades disagree with the solved vertical "
                                       "(chi-square up to 40, 3 dof)")
    assert said["heading"].describe().endswith("frames' fused heading departs from the GNSS track's (by up to 3.0 deg)")
    back = np.zeros(len(stamps), bool)
    for st in stretches:
        back[st.first_frame:st.last_frame + 1] = True
    assert np.allclose(out.poses[back], gnss_only.poses[back]) and np.allclose(out.poses[~back], res.gt.poses[~back])


# ------------------------------------------------------------------ ingestion
@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A 12 s drive without the attitude topic (the rig's likely case), with its truth."""
    src = tmp_path_factory.mktemp("fusion_src")
    res = synthesize(src, SynthConfig(duration_s=12.0, width=64, height=48, seed=7, attitude=False))
    return src, res.recording


def _cfg(src, **sections) -> IngestConfig:
    o = json.loads((src / "truth" / "settings.json").read_text())["enu_origin"]
    data = {"gnss": {"origin": [o["lat_deg"], o["lon_deg"], o["height_m"]]}, "depth_gt": False}
    for key, value in sections.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
    return IngestConfig.from_dict(data)


def _orientation_errors(src, seq) -> np.ndarray:
    truth = read_tum(src / "truth" / "poses.tum")
    est = seq.poses()
    j = np.clip(np.searchsorted(truth.stamps_ns, est.stamps_ns), 1, len(truth) - 1)
    j = np.where(np.abs(truth.stamps_ns[j - 1] - est.stamps_ns) < np.abs(truth.stamps_ns[j] - est.stamps_ns), j - 1, j)
    return np.degrees(rotation_angle(np.swapaxes(truth.poses[j, :3, :3], 1, 2) @ est.poses[:, :3, :3]))


@pytest.mark.slow  # two ingestions of a 12 s drive, the fused one registering every sweep twice
def test_ingestion_fuses_lidar_and_gnss_by_default(drive, tmp_path):
    src, rec = drive
    r = ingest([rec], src / "calib.yaml", tmp_path / "ds", "fused", _cfg(src))
    ingest([rec], src / "calib.yaml", tmp_path / "ds", "gnss", _cfg(src, gnss={"fusion": "gnss"}))
    ds = Dataset(tmp_path / "ds")
    fused, gnss = ds.sequence("fused"), ds.sequence("gnss")
    info = fused.manifest.config["ingest"]["gnss"]
    assert r.gnss["method"] == info["method"] == "lidar-gnss"
    f = info["fusion"]
    assert f["converged"] and f["passes"] == 2 and f["factors"]["wall"] > 50 and f["factors"]["gnss"] > 50
    assert gnss.manifest.config["ingest"]["gnss"]["method"] == "gnss"
    assert gnss.manifest.config["ingest"]["gnss"]["fusion"] is None
    valid = fused.frames["pose_valid"]
    assert np.isfinite(fused.frames["heading_std_deg"][valid]).all()
    assert (fused.frames["pos_std_m"][valid] <= FusionConfig().max_position_sigma_m).all()
    assert not fused.frames["orientation_derived"][valid].any()
    assert np.isnan(gnss.frames["heading_std_deg"]).all() and gnss.frames["orientation_derived"][gnss.frames["pose_valid"]].all()
    assert f["self_check"]["stretches"] == [] and f["self_check"]["fallback_frames"] == 0, f["self_check"]
    # the LiDAR bridges part of the GNSS outage; roll and pitch come from the facades and the road
    assert valid.sum() > gnss.frames["pose_valid"].sum()
    e_fused, e_gnss = np.median(_orientation_errors(src, fused)), np.median(_orientation_errors(src, gnss))
    assert e_fused < 0.2 and e_gnss > 2 * e_fused, (e_fused, e_gnss)


@pytest.mark.slow  # three ingestions of a 12 s drive
def test_odometry_corrupted_over_a_stretch_is_caught_and_the_gnss_truth_used_there(drive, tmp_path):
    """Sweeps 2.5-4.5 s replaced by those 5 s later: the default ingest warns, and over the stretch its truth is the
    GNSS-only one exactly; gnss.fusion lidar-gnss asked for fails in one line instead."""
    src, rec = drive
    bad = swapped_sweeps(rec, tmp_path / "swapped.bag", 2.5, 4.5, 5.0)
    r = ingest([bad], src / "calib.yaml", tmp_path / "ds", "fused", _cfg(src))
    ingest([bad], src / "calib.yaml", tmp_path / "ds", "gnss", _cfg(src, gnss={"fusion": "gnss"}))
    assert r.gnss["method"] == "lidar-gnss"
    check = r.gnss["fusion"]["self_check"]
    assert check["stretches"] and check["lidar_outliers"] >= 2, check
    said = [w for w in r.warnings if w.startswith("gnss.fusion self-check: frames ")]
    assert len(said) == len(check["stretches"]) and all("the GNSS-only truth is used there" in w for w in said)
    ds = Dataset(tmp_path / "ds")
    fused, gnss = ds.sequence("fused"), ds.sequence("gnss")
    t0 = fused.stamps_ns[0]
    for st in check["stretches"]:
        k = np.arange(st["first_frame"], st["last_frame"] + 1)
        assert np.array_equal(fused.frames["pose_valid"][k], gnss.frames["pose_valid"][k])
        v = k[fused.frames["pose_valid"][k]]
        P, Q = fused.poses(), gnss.poses()
        a = P.poses[np.searchsorted(P.stamps_ns, fused.stamps_ns[v])]
        b = Q.poses[np.searchsorted(Q.stamps_ns, gnss.stamps_ns[v])]
        assert np.allclose(a, b, atol=1e-6)
    covered = {i for st in check["stretches"] for i in range(st["first_frame"], st["last_frame"] + 1)}
    inside = [i for i in range(len(fused)) if 2.5e9 <= fused.stamps_ns[i] - t0 <= 4.5e9]
    assert set(inside) <= covered, (inside[0], inside[-1], check["stretches"])
    with pytest.raises(FusionError, match=r"gnss.fusion self-check: frames \d+-\d+: \d+ LiDAR increments disagree .*"
                                          r"lidar-gnss was asked for, so nothing is written"):
        ingest([bad], src / "calib.yaml", tmp_path / "ds2", "s", _cfg(src, gnss={"fusion": "lidar-gnss"}))


@pytest.mark.slow
def test_a_graph_that_does_not_converge_is_named_and_the_gnss_kept(drive, tmp_path):
    src, rec = drive
    r = ingest([rec], src / "calib.yaml", tmp_path / "ds", "s", _cfg(src, fusion={"max_iterations": 1, "passes": 1}))
    assert r.gnss["method"] == "gnss"
    assert any("did not converge in 1 iterations (fusion.max_iterations)" in w for w in r.warnings)
    with pytest.raises(FusionError, match=r"did not converge in 1 iterations \(fusion.max_iterations\)"):
        ingest([rec], src / "calib.yaml", tmp_path / "ds2", "s",
               _cfg(src, gnss={"fusion": "lidar-gnss"}, fusion={"max_iterations": 1, "passes": 1}))


@pytest.mark.slow
def test_sweeps_without_per_point_time_fall_back_to_the_gnss(drive, tmp_path):
    src, rec = drive
    out = without_point_time(rec, tmp_path / "notime.bag", until_s=4.0)  # 4 s are enough
    r = ingest([out], src / "calib.yaml", tmp_path / "ds", "s", _cfg(src))
    assert r.gnss["method"] == "gnss"
    assert any("has no per-point time, so the sweeps cannot be deskewed: the ground truth is from the GNSS alone" in w
               for w in r.warnings)


def test_fusion_config_errors(drive, tmp_path):
    with pytest.raises(ConfigError, match="gnss.fusion must be gnss or lidar-gnss"):
        IngestConfig.from_dict({"gnss": {"fusion": "kalman"}})
    with pytest.raises(ConfigError, match=r"fusion.lidar_rot_sigma_deg must be a positive number, got 0"):
        IngestConfig.from_dict({"fusion": {"lidar_rot_sigma_deg": 0}})
    with pytest.raises(ConfigError, match="each min_range_m must be below its max_range_m"):
        IngestConfig.from_dict({"fusion": {"structure_min_range_m": 50}})
    with pytest.raises(ConfigError, match="unknown keys fusion.sigma"):
        IngestConfig.from_dict({"fusion": {"sigma": 1}})
    src, rec = drive
    with pytest.raises(ConfigError, match="lidar-gnss needs a LiDAR topic matched to two or more frames"):
        ingest([rec], src / "calib.yaml", tmp_path / "ds", "s", _cfg(src, gnss={"fusion": "lidar-gnss"},
                                                                     write_lidar=False))
    assert not (tmp_path / "ds" / "s").exists()  # refused before anything is written
    assert "fusion:" in IngestConfig().dump() and yaml.safe_load(IngestConfig().dump())["gnss"]["fusion"] is None


def test_a_lidar_that_does_not_overlap_the_gnss_is_an_error():
    calib = Rig.from_config(SynthConfig(width=64, height=48)).calib()
    stamps, T_wb = _drive(20)
    T_wl = T_wb @ calib.T_body_thermal @ calib.T_thermal_lidar
    lo = LidarOdometry(stamps, np.array([invert(T_wl[0]) @ T for T in T_wl]), np.arange(20), True)
    origin = EnuOrigin(28.2, 113.0, 40.0)
    fixes = []
    for k in range(20):  # an hour after the sweeps
        lat, lon, h = enu_to_geodetic(T_wl[k][:3, 3][None], origin)[0]
        fixes.append(Fix(int(stamps[k] + 3600e9), 2, float(lat), float(lon), float(h), np.zeros(9), 0))
    gcfg = GnssConfig(origin=[origin.lat_deg, origin.lon_deg, origin.height_m])
    gnss_only = _ground_truth(fixes, stamps, calib, gcfg, 0, None)
    with pytest.raises(FusionError, match=r"the LiDAR sweeps \(.* ns\) do not overlap the 20 usable GNSS fixes"):
        fuse(lo, None, fixes, stamps, calib, gcfg, FusionConfig(), 0, gnss_only)


def test_frames_csv_without_the_heading_sigma_column_still_reads(tmp_path):
    from thermalbench.dataset import FrameTable

    n = 3
    cols = {"index": np.arange(n), "thermal_stamp_ns": np.arange(n) * 100 + 1}
    text = FrameTable.from_records({"index": i, "thermal_stamp_ns": int(cols["thermal_stamp_ns"][i]), "frozen": False,
                                    "duplicate": False, "gap_before": False, "pose_valid": True, "blank": False,
                                    "orientation_derived": True} for i in range(n)).to_csv()
    rows = [line.split(",") for line in text.splitlines()]
    k = rows[0].index("heading_std_deg")
    (tmp_path / "frames.csv").write_text("\n".join(",".join(r[:k] + r[k + 1:]) for r in rows) + "\n")
    t = FrameTable.read(tmp_path / "frames.csv")
    assert np.isnan(t["heading_std_deg"]).all() and len(t) == n
