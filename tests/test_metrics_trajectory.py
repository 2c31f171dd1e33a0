"""Trajectory metrics: conformance with published outputs (kitti-odom-eval, evo), evo on the same
inputs, golden values on constructed trajectories, and the error branches."""

from __future__ import annotations

import numpy as np
import pytest

from thermalbench.errors import ConfigError
from thermalbench.geometry import Trajectory, make_transform, read_kitti, rot_z
from thermalbench.metrics.trajectory import (
    MetricError,
    TrajectoryConfig,
    associate,
    evaluate_trajectory,
)

from .helpers import realdata


def _kitti(path):
    keys, poses = read_kitti(path)
    return Trajectory(keys, poses)


BY_INDEX = {"max_time_diff_ns": 0}  # KITTI files: stamps are frame indices, pairs by equal index


@pytest.mark.realdata
@pytest.mark.parametrize("seq,ate,t_rel,r_rel,rpe_m", [
    # published by kitti-odom-eval's README for example_0 with --align 7dof (../shared/realdata/README.md)
    ("09", 8.38661922878607, 2.884112511407129, 0.24905618674615418, 0.34341307706920193),
    ("10", 6.630158107185018, 3.297839536933298, 0.3045899519453301, 0.04735256371856307),
])
def test_kitti_odom_eval_published_numbers(seq, ate, t_rel, r_rel, rpe_m):
    root = realdata("kitti_odom_eval")
    m = evaluate_trajectory(_kitti(root / "gt" / f"{seq}.txt"), _kitti(root / "example_0" / f"{seq}.txt"),
                            TrajectoryConfig(align="sim3", **BY_INDEX))
    assert m.ate_rmse_m == pytest.approx(ate, abs=1e-4)
    assert abs(m.t_rel_pct - t_rel) < 0.01 and abs(m.r_rel_deg_per_100m - r_rel) < 0.01
    assert m.rpe_trans_m_mean == pytest.approx(rpe_m, abs=1e-5)  # kitti-odom-eval's RPE is a mean
    assert m.completeness < 1 and m.kitti_segments > 100  # the example skips its first frames


@pytest.mark.realdata
def test_evo_published_ape_of_kitti00_orb():
    root = realdata("evo_kitti00")
    m = evaluate_trajectory(_kitti(root / "KITTI_00_gt.txt"), _kitti(root / "KITTI_00_ORB.txt"),
                            TrajectoryConfig(align="se3", **BY_INDEX))
    assert m.ate_rmse_m == pytest.approx(1.3034497, abs=1e-6)  # evo's stored result (evo 1.38.1 reproduces it)
    assert m.scale == 1.0 and m.completeness == 1.0


@pytest.mark.realdata
@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_ate_and_rpe_equal_evo_on_the_same_inputs(align):
    evo = pytest.importorskip("evo", reason="evo (dev extra) is the cross-check oracle")
    from evo.core import metrics
    from evo.tools import file_interface

    del evo
    root = realdata("evo_kitti00")
    ref = file_interface.read_kitti_poses_file(str(root / "KITTI_00_gt.txt"))
    est = file_interface.read_kitti_poses_file(str(root / "KITTI_00_ORB.txt"))
    est.align(ref, correct_scale=align == "sim3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames, all_pairs=False)
    rpe_t.process_data((ref, est))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, 1, metrics.Unit.frames, all_pairs=False)
    rpe_r.process_data((ref, est))
    m = evaluate_trajectory(_kitti(root / "KITTI_00_gt.txt"), _kitti(root / "KITTI_00_ORB.txt"),
                            TrajectoryConfig(align=align, **BY_INDEX))
    rmse, mean, median, mx = (ape.get_statistic(getattr(metrics.StatisticsType, k)) for k in ("rmse", "mean", "median", "max"))
    assert (m.ate_rmse_m, m.ate_mean_m, m.ate_median_m, m.ate_max_m) == pytest.approx((rmse, mean, median, mx), abs=1e-6)
    assert m.rpe_trans_m_rmse == pytest.approx(rpe_t.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
    assert m.rpe_rot_deg_rmse == pytest.approx(rpe_r.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)


def _circle(n=400, radius=50.0, period_s=0.1):
    """A ground-truth drive on a circle, facing along it; stamps every 0.1 s."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pos = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], 1)
    poses = make_transform(rot_z(a + np.pi / 2), pos)
    return Trajectory((np.arange(n) * period_s * 1e9).astype(np.int64), poses)


def test_golden_values_of_a_scaled_rotated_copy_and_an_offset_copy():
    gt = _circle()
    # the estimate = the ground truth at half scale, rotated 30 deg and shifted: Sim(3) undoes it exactly
    S = make_transform(rot_z(np.radians(30.0)), [5.0, -3.0, 1.0])
    est_poses = gt.poses.copy()
    est_poses[:, :3, 3] *= 0.5
    est = Trajectory(gt.stamps_ns, S @ est_poses)
    m = evaluate_trajectory(gt, est, TrajectoryConfig(align="sim3"))
    assert m.ate_rmse_m < 1e-9 and m.rpe_trans_m_rmse < 1e-9 and m.rpe_rot_deg_rmse < 1e-6
    assert m.scale == pytest.approx(2.0)  # estimate -> ground truth
    # SE(3) cannot undo the scale: each position is off by half its distance from the centroid (the
    # circle's centre), 25 m; RPE: each 1-frame step (2 pi 50 / 400 = 0.785 m) is half as long
    m = evaluate_trajectory(gt, est, TrajectoryConfig(align="se3"))
    assert m.ate_rmse_m == pytest.approx(25.0, rel=1e-9)
    assert m.rpe_trans_m_rmse == pytest.approx(0.5 * 2 * np.pi * 50 / 400 * np.sqrt(1), rel=1e-3)
    # KITTI t_rel on a straight 999 m drive: a half-scale estimate misses half of every segment, and no
    # rotation error; segments start every 10 frames, 8 lengths, those that end inside the drive
    line = Trajectory(gt.stamps_ns[:1] + np.arange(1000) * 100_000_000,
                      make_transform(np.eye(3)[None].repeat(1000, 0), np.stack([np.arange(1000.0), np.zeros(1000), np.zeros(1000)], 1)))
    half = line.poses.copy()
    half[:, :3, 3] *= 0.5
    m = evaluate_trajectory(line, Trajectory(line.stamps_ns, half), TrajectoryConfig(align="none"))
    # a segment of nominal length L ends at the first frame beyond L: L + 1 m at 1 m spacing
    segs = [(L + 1) / 2 / L for L in range(100, 900, 100) for _ in range(0, 999 - L, 10)]
    assert m.kitti_segments == len(segs)
    assert m.t_rel_pct == pytest.approx(100 * np.mean(segs), rel=1e-9) and m.r_rel_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    # no alignment on an unchanged copy shifted 1 m along x: ATE exactly 1 m, RPE 0
    shifted = gt.poses.copy()
    shifted[:, 0, 3] += 1.0
    m = evaluate_trajectory(gt, Trajectory(gt.stamps_ns, shifted), TrajectoryConfig(align="none"))
    assert m.ate_rmse_m == pytest.approx(1.0) and m.ate_max_m == pytest.approx(1.0) and m.rpe_trans_m_rmse < 1e-9


def test_association_is_one_to_one_and_within_tolerance():
    gt = np.array([0, 100, 200, 300], np.int64)
    est = np.array([4, 6, 196, 420], np.int64)
    gi, ei = associate(gt, est, 10)
    assert gi.tolist() == [0, 2] and ei.tolist() == [0, 2]  # 6 is nearer to 0 than 100, but 4 is nearer still
    gi, ei = associate(gt, est, 0)
    assert len(gi) == 0


def test_completeness_and_missing_frames():
    gt = _circle()
    keep = np.ones(len(gt), bool)
    keep[100:200] = False
    est = Trajectory(gt.stamps_ns[keep], gt.poses[keep])
    m = evaluate_trajectory(gt, est)
    assert m.completeness == pytest.approx(0.75) and m.pairs == 300 and m.ate_rmse_m < 1e-9


def test_metric_errors():
    gt = _circle(10)
    with pytest.raises(MetricError, match="only 2 estimated poses within 10 ms"):
        evaluate_trajectory(gt, Trajectory(gt.stamps_ns[:2], gt.poses[:2]))
    frozen = np.broadcast_to(np.eye(4), (10, 4, 4)).copy()
    with pytest.raises(MetricError, match="all estimated positions are the same"):
        evaluate_trajectory(gt, Trajectory(gt.stamps_ns, frozen))
    with pytest.raises(ConfigError, match="align must be one of sim3, se3, none"):
        TrajectoryConfig(align="7dof")
    with pytest.raises(ConfigError, match="unknown keys bogus"):
        TrajectoryConfig.from_dict({"bogus": 1})


def test_rpe_pairs_frames_a_delta_apart_and_drops_pairs_across_gaps():
    """A ground truth with an outage (frames 100-149 have no pose) and an estimate that turns 20 deg
    during it: 1.0.0 paired 99 with 150 as one step and counted the whole turn as an RPE error."""
    gt = _circle()
    est = gt.poses.copy()
    turn = make_transform(rot_z(np.radians(20.0)), [0.0, 0.0, 0.0])
    est[150:] = est[150:] @ turn  # the estimate's frames agree in relative motion, except across the outage
    keep = np.ones(len(gt), bool)
    keep[100:150] = False
    gap_gt = Trajectory(gt.stamps_ns[keep], gt.poses[keep])
    m = evaluate_trajectory(gap_gt, Trajectory(gt.stamps_ns, est), TrajectoryConfig(align="none"))
    assert m.rpe_gap_pairs == 1 and m.rpe_pairs == keep.sum() - 2  # 349 neighbours, one across the gap
    assert m.rpe_rot_deg_rmse < 1e-6  # every kept pair agrees
    # an estimate that misses frames: pairs only where both neighbours are there
    sparse = Trajectory(gt.stamps_ns[::2], gt.poses[::2])
    m = evaluate_trajectory(gt, sparse, TrajectoryConfig(align="none"))
    assert m.rpe_pairs == 0 and m.rpe_gap_pairs == len(sparse) - 1
    m = evaluate_trajectory(gt, sparse, TrajectoryConfig(align="none", rpe_delta=2))
    assert m.rpe_pairs == len(sparse) - 1 and m.rpe_gap_pairs == 0
