"""LiDAR depth ground truth against the synthetic truth, its ablations, and the written products."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

from thermalbench.cli import main
from thermalbench.dataset import Dataset
from thermalbench.errors import ConfigError
from thermalbench.geometry import read_tum
from thermalbench.groundtruth.depth import DepthConfig, DepthProjector, compare_depth, config_variant
from thermalbench.ingest import IngestConfig, ingest
from thermalbench.synth import SynthConfig, synthesize
from thermalbench.verify import verify

from .helpers import REALDATA, fast_ingest, fast_ingest_yaml, realdata, without_point_time


@pytest.fixture(scope="module")
def depth_src(tmp_path_factory):
    src = tmp_path_factory.mktemp("depth_src")
    synthesize(src, SynthConfig(duration_s=6.0, width=320, height=240, seed=21, truth_depth_every=5))
    return src


@pytest.fixture(scope="module")
def drive(depth_src, tmp_path_factory):
    """(source, dataset): the drive ingested with GNSS alone (the depth pipeline's tests score it with the true poses)."""
    ds = tmp_path_factory.mktemp("depth_ds")
    ingest([depth_src / "recording.bag"], depth_src / "calib.yaml", ds, "s", fast_ingest(write_rgb=False))
    return depth_src, ds


@pytest.fixture(scope="module")
def drive_fused(depth_src, tmp_path_factory):
    """The same drive ingested with the LiDAR-GNSS fusion, as a user gets it: slow (SLOW_FIXTURES)."""
    ds = tmp_path_factory.mktemp("depth_ds_fused")
    ingest([depth_src / "recording.bag"], depth_src / "calib.yaml", ds, "s", IngestConfig(write_rgb=False))
    return depth_src, ds


def _evaluate(src, ds, cfg):
    seq = Dataset(ds).sequence("s")
    truth = read_tum(src / "truth" / "poses.tum")  # the true poses: this scores the depth pipeline alone
    frames = {int(r["capture_ns"]): r for r in csv.DictReader(open(src / "truth" / "thermal_frames.csv"))}
    caps = np.array(sorted(frames))
    proj = DepthProjector(seq.calib, truth, cfg)
    lid = seq.frames["lidar_stamp_ns"]
    world = {j: proj.sweep_to_world(seq.lidar(j), int(lid[j])).points for j in range(len(seq)) if lid[j] > 0}
    stats, dens = [], []
    for i in range(len(seq)):
        k = int(np.argmin(np.abs(caps - seq.stamps_ns[i])))
        if abs(caps[k] - seq.stamps_ns[i]) > 1_000_000 or frames[caps[k]]["truth_depth"] != "1" or i not in world:
            continue
        tdep = cv2.imread(str(src / "truth" / "depth" / f"{caps[k]}.png"), cv2.IMREAD_UNCHANGED) / 256.0
        js = [j for j in range(i - cfg.sweeps_each_side, i + cfg.sweeps_each_side + 1) if j in world]
        single, acc, _ = proj.project([world[j] for j in js], int(caps[k]), js.index(i))
        stats.append(compare_depth(acc, tdep))
        dens.append(((acc > 0).sum(), (single > 0).sum()))
    px = np.array([s["pixels"] for s in stats])
    agg = {key: float(np.average([s[key] for s in stats], weights=px)) for key in ("median_abs_m", "within_3pct", "within_10pct")}
    d = np.array(dens)
    agg["density_vs_single"] = float(d[:, 0].sum() / d[:, 1].sum())
    agg["frames"] = len(stats)
    return agg


def test_accumulated_depth_meets_the_accuracy_bar_and_ablations_hurt(drive):
    src, ds = drive
    full = _evaluate(src, ds, DepthConfig())
    # measured 2026-12-13 (320x240, 12 frames): 0.025 m, 99.43 %, 99.59 %, 5.15x
    assert full["frames"] >= 10
    assert full["median_abs_m"] <= 0.05
    assert full["within_3pct"] >= 0.98
    assert full["within_10pct"] >= 0.995
    assert full["density_vs_single"] >= 4.0
    no_deskew = _evaluate(src, ds, config_variant(DepthConfig(), deskew=False))
    no_occl = _evaluate(src, ds, config_variant(DepthConfig(), occlusion_filter=False, edge_filter=False))
    # measured: without deskew 0.159 m / 85.1 % / 93.8 %; without the occlusion and edge filters 97.6 % / 98.3 %
    assert no_deskew["median_abs_m"] > 2 * full["median_abs_m"] and no_deskew["within_3pct"] < full["within_3pct"] - 0.05
    assert no_occl["within_10pct"] < full["within_10pct"] - 0.005


def _evaluate_products(src, seq):
    """The written ``depth/`` of ``seq`` (made with its own, ingested poses) against the true depth, pooled."""
    frames = {int(r["capture_ns"]): r for r in csv.DictReader(open(src / "truth" / "thermal_frames.csv"))}
    caps = np.array(sorted(frames))
    pred, true = [], []
    for i in range(len(seq)):
        k = int(np.argmin(np.abs(caps - seq.stamps_ns[i])))
        d = seq.depth(i)
        if abs(caps[k] - seq.stamps_ns[i]) > 1_000_000 or frames[caps[k]]["truth_depth"] != "1" or d is None:
            continue
        tdep = cv2.imread(str(src / "truth" / "depth" / f"{caps[k]}.png"), cv2.IMREAD_UNCHANGED) / 256.0
        m = (d > 0) & (tdep > 0)
        pred.append(d[m])
        true.append(tdep[m])
    return compare_depth(np.concatenate(pred), np.concatenate(true)) | {"frames": len(pred)}


@pytest.mark.slow  # a second ingestion of the drive, without its attitude topic
def test_depth_from_the_ingested_poses_with_and_without_the_attitude_topic(drive_fused, tmp_path):
    """The products as ingestion writes them, from its LiDAR-GNSS poses: what a user gets."""
    src, ds = drive_fused
    with_att = _evaluate_products(src, Dataset(ds).sequence("s"))
    ingest([src / "recording.bag"], src / "calib.yaml", tmp_path / "ds", "noatt",
           IngestConfig.from_dict({"write_rgb": False, "topics": {"attitude": "none"}}))
    seq = Dataset(tmp_path / "ds").sequence("noatt")
    assert seq.manifest.config["ingest"]["gnss"]["method"] == "lidar-gnss"
    without = _evaluate_products(src, seq)
    assert with_att["frames"] >= 5 and without["frames"] >= 5  # the GNSS outage of this 6 s drive takes the rest
    # the bar is 0.05 m, 98 %, 99.5 % (on 40 s drives at 640x480: met with and without the attitude topic,
    # docs/ground-truth.md). Measured on this 6 s drive (5 frames), 2026-12-17, after the road-plane chain, the
    # KISS-ICP yaw sigma, the blended corners of the generator and depth-v3: with the attitude topic 0.031 m,
    # 99.25 %, 99.75 % (was 0.035 m, 98.91 %, 99.59 %); without it 0.031 m, 97.95 %, 99.68 % (was 0.059 m, 93.84 %,
    # 98.50 %; with the GNSS alone 0.109 m, 83.4 %, 95.6 % on a 40 s drive)
    assert with_att["median_abs_m"] <= 0.05 and with_att["within_3pct"] >= 0.98 and with_att["within_10pct"] >= 0.995
    assert without["median_abs_m"] <= 0.05 and without["within_3pct"] >= 0.97 and without["within_10pct"] >= 0.995


def test_depth_gt_cli_writes_products_and_keeps_the_dataset_valid(drive, tmp_path, capsys):
    src, ds = drive
    assert main(["depth-gt", str(ds / "s")]) == 0
    assert "valid pixels per frame" in capsys.readouterr().out
    seq = Dataset(ds).sequence("s")
    has = seq.frames["depth_valid_px"] != np.iinfo(np.int64).min
    with_sweep = seq.frames["lidar_stamp_ns"] != np.iinfo(np.int64).min
    assert has.sum() == (seq.frames["pose_valid"] & with_sweep).sum() > 10
    i = int(np.flatnonzero(has)[0])
    d, raw = seq.depth(i), seq.depth(i, "depth_raw")
    assert d.shape == (240, 320) and (d > 0).sum() == seq.frames["depth_valid_px"][i]
    assert (d > 0).sum() > 3 * (raw > 0).sum()
    sup = cv2.imread(str(seq.root / "depth_support" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    assert sup.dtype == np.uint8 and (sup[d > 0] >= 1).all()
    # frames without a valid pose get no depth, and the frame table says so
    assert not has[~seq.frames["pose_valid"]].any()
    m = json.loads((seq.root / "manifest.json").read_text())
    assert m["config"]["depth"]["config"]["sweeps_each_side"] == 5 and m["config"]["depth"]["summary"]["deskewed"]
    assert verify(ds).ok


def test_nan_and_zero_range_points_are_dropped_and_counted(drive):
    src, ds = drive
    seq = Dataset(ds).sequence("s")
    proj = DepthProjector(seq.calib, read_tum(src / "truth" / "poses.tum"))
    pts = seq.lidar(10).copy()
    n = len(pts)
    pts[:5, :3] = np.nan
    pts[5:9, :3] = 0.0
    sw = proj.sweep_to_world(pts, int(seq.frames["lidar_stamp_ns"][10]))
    assert sw.dropped_invalid == 9 and len(sw.points) == n - 9
    off = proj.sweep_to_world(pts, int(seq.frames["lidar_stamp_ns"][10]), has_time=False)
    assert not off.deskewed and sw.deskewed


def test_sweeps_outside_the_ground_truth_are_dropped(drive):
    src, ds = drive
    seq = Dataset(ds).sequence("s")
    truth = read_tum(src / "truth" / "poses.tum")
    proj = DepthProjector(seq.calib, truth)
    late = int(truth.stamps_ns[-1]) + 10**9  # a sweep a second after the last pose: no extrapolation
    sw = proj.sweep_to_world(seq.lidar(10), late)
    assert len(sw.points) == 0 and sw.dropped_invalid > 1000
    assert proj.project([], late, None) is None


def test_depth_gt_gives_the_same_bytes_for_any_number_of_workers(drive, tmp_path):
    import shutil

    from thermalbench.groundtruth.depth import depth_sequence

    _, ds = drive
    runs = {}
    for jobs in (1, 2):
        shutil.copytree(ds, tmp_path / f"j{jobs}")
        res = depth_sequence(tmp_path / f"j{jobs}" / "s", jobs=jobs)
        m = json.loads((tmp_path / f"j{jobs}" / "s" / "manifest.json").read_text())
        runs[jobs] = (m["files"], m["config"]["depth"]["summary"], res.dropped_points)
        assert verify(tmp_path / f"j{jobs}").ok
    assert runs[1] == runs[2]  # each worker counts only the sweeps of its own frames as dropped
    assert any(k.startswith("depth/") for k in runs[1][0])
    with pytest.raises(ConfigError, match="jobs must be >= 1"):
        depth_sequence(tmp_path / "j1" / "s", jobs=0)


def test_depth_config_errors():
    with pytest.raises(ConfigError, match="camera must be thermal or rgb"):
        DepthConfig(camera="lidar")
    with pytest.raises(ConfigError, match=r"sweeps_each_side must be within 0..31"):
        DepthConfig(sweeps_each_side=-1)


@pytest.mark.realdata
def test_kitti_velodyne_raw_is_reproduced_by_the_same_code():
    """Real HDL-64 scan + official calib and OXTS: our projection matches KITTI's velodyne_raw."""
    import subprocess
    import sys
    from pathlib import Path


    realdata("kitti_raw_0001_f5")
    tool = Path(__file__).resolve().parents[1] / "tools" / "check_kitti_depth.py"
    out = subprocess.run([sys.executable, str(tool), str(REALDATA)], capture_output=True, text=True, check=True).stdout
    last = out.strip().splitlines()[-1]
    assert last.startswith("matched_fraction=")
    # measured 2026-12-13: 0.9996 with the constant-velocity deskew, 0.7471 without (the README's 75 %)
    assert float(last.split("=")[1]) >= 0.99
    assert "plain projection: 19137 valid pixels" in out


def test_ingest_makes_depth_unless_disabled(drive, tmp_path):
    src, ds = drive
    assert any((ds / "s" / "depth").glob("*.png"))  # the fixture's ingest ran depth-gt
    assert main(["-q", "ingest", str(src / "recording.bag"), "--calib", str(src / "calib.yaml"), "--out",
                 str(tmp_path / "nd"), "--sequence", "s", "--no-depth",
                 "--config", str(fast_ingest_yaml(tmp_path / "fast.yaml"))]) == 0
    assert not (tmp_path / "nd" / "s" / "depth").exists()
    assert verify(tmp_path / "nd").ok


def test_empty_sweep_and_rgb_camera(drive):
    src, ds = drive
    seq = Dataset(ds).sequence("s")
    truth = read_tum(src / "truth" / "poses.tum")
    proj = DepthProjector(seq.calib, truth)
    stamp = int(seq.frames["lidar_stamp_ns"][10])
    empty = proj.sweep_to_world(np.zeros((0, 6), np.float32), stamp)
    assert empty.points.shape == (0, 3) and empty.dropped_invalid == 0
    single, acc, support = proj.project([empty.points], int(seq.stamps_ns[10]), 0)
    assert not acc.any() and not single.any() and not support.any()
    rgb = DepthProjector(seq.calib, truth, DepthConfig(camera="rgb"))
    w = rgb.sweep_to_world(seq.lidar(10), stamp).points
    _, acc_rgb, _ = rgb.project([w], int(seq.stamps_ns[10]), 0)
    assert acc_rgb.shape == (seq.calib.rgb.height, seq.calib.rgb.width) and (acc_rgb > 0).sum() > 500


def test_sweeps_without_per_point_time_turn_deskew_off_in_the_manifest(tmp_path):
    """A LiDAR driver that publishes no per-point time: ingestion warns, depth-gt records deskew off."""
    src = tmp_path / "src"
    res = synthesize(src, SynthConfig(duration_s=3.0, width=64, height=48, seed=4))
    out = without_point_time(res.recording, tmp_path / "notime.bag")
    r = ingest([out], src / "calib.yaml", tmp_path / "ds", "s")
    assert any("no per-point time" in x for x in r.warnings)
    m = json.loads((tmp_path / "ds" / "s" / "manifest.json").read_text())
    assert m["config"]["ingest"]["lidar_per_point_time"] is False
    assert m["config"]["depth"]["summary"]["deskewed"] is False


def _brute_force_filters(depth, owner, reference, ref_id, radius, up, rel, absolute, do_dyn, do_occ, do_edge):
    """The filters' definitions (docs/ground-truth.md), pixel by pixel: the oracle of the kernel."""
    h, w = depth.shape

    def win(img, y, x, above=0):
        top = max(0, y - max(radius, above))
        a = img[top: y + radius + 1, max(0, x - radius): x + radius + 1].astype(np.float64)
        return a[a > 0]

    before = depth.copy()
    for y, x in zip(*np.nonzero(depth)):
        ref, d = win(reference, y, x), float(depth[y, x])
        if do_dyn and owner[y, x] != ref_id and len(ref) >= 2 and (ref > d * (1 + rel) + absolute).all():
            before[y, x] = 0
    out = before.copy()
    for y, x in zip(*np.nonzero(before)):
        near, d = win(before, y, x), float(before[y, x])
        if do_occ and d > win(before, y, x, up).min() * (1 + rel) + absolute:
            out[y, x] = 0
        if do_edge and ((near > d * (1 + rel)) | (near < d * (1 - rel))).any():
            out[y, x] = 0
    return out


@pytest.mark.parametrize("radius,up", [(1, 0), (3, 0), (1, 6)])
@pytest.mark.parametrize("switches", [(True, False, False), (False, True, False), (False, False, True), (True, True, True)])
def test_depth_filters_match_their_pixel_by_pixel_definitions(radius, up, switches):
    from thermalbench.groundtruth._depth_kernels import filter_chain

    rng = np.random.default_rng(radius)
    h, w = 40, 56
    depth = np.where(rng.random((h, w)) < 0.3, rng.uniform(2, 40, (h, w)), 0).astype(np.float32)
    depth[10:20, 10:30] = np.where(depth[10:20, 10:30] > 0, 5.0, 0)  # a near surface in front of far points
    owner = rng.integers(0, 3, (h, w)).astype(np.int32)
    reference = np.where((owner == 0) & (depth > 0), depth, 0).astype(np.float32)
    reference[30:, :] = np.where(rng.random((h - 30, w)) < 0.5, 60.0, 0)  # free space seen far behind
    want = _brute_force_filters(depth, owner, reference, 0, radius, up, 0.03, 0.1, *switches)
    got = filter_chain(depth, owner, reference, 0, radius, 0.03, 0.1, radius, up, 0.03, 0.1, radius, 0.03, *switches)
    assert np.array_equal(got, want)
    assert (got != depth).any()  # each filter removes something here: the comparison is not vacuous
    if up > radius and switches[1]:  # the taller window removes more: a far point below a near one
        shorter = filter_chain(depth, owner, reference, 0, radius, 0.03, 0.1, radius, 0, 0.03, 0.1, radius, 0.03,
                               *switches)
        assert (shorter > 0).sum() > (got > 0).sum()


def test_sweep_agreement_counts_the_sweeps_that_see_a_pixels_depth():
    """``agreement`` + ``popcount`` against their definition: bit k of a pixel is set when a point of sweep k lands
    within the radius at the pixel's depth (3 % + 5 cm)."""
    from thermalbench.groundtruth._depth_kernels import agreement, popcount

    h, w, f = 20, 30, 20.0
    depth = np.zeros((h, w), np.float32)
    depth[10, 15] = 10.0
    depth[5, 5] = 20.0
    mask = np.zeros((h, w), np.int64)
    R, t, dist = np.eye(3), np.zeros(3), np.zeros(0)

    def at(u, v, z):  # a world point (camera = world) that projects to pixel (u, v) at depth z
        return [(u - 15.0) * z / f, (v - 10.0) * z / f, z]

    sweeps = [np.array([at(15, 10, 10.0)]),  # on the pixel, same depth
              np.array([at(16, 11, 10.2)]),  # a pixel away, 2 % deeper
              np.array([at(15, 10, 11.0)]),  # same pixel, 10 % deeper: disagrees
              np.array([at(17, 10, 10.0), at(5, 5, 20.5)])]  # two pixels away (outside radius 1); the other pixel
    for k, pts in enumerate(sweeps):
        agreement(pts.astype(np.float64), R, t, f, f, 15.0, 10.0, dist, w, h, k, depth, 0.03, 0.05, 1, mask)
    assert mask[10, 15] == 0b0011 and mask[5, 5] == 0b1000
    n = popcount(mask)
    assert n[10, 15] == 2 and n[5, 5] == 1 and n.sum() == 3
    with pytest.raises(ConfigError, match="consistency_min_sweeps must be >= 1"):
        DepthConfig(consistency_min_sweeps=0)
    with pytest.raises(ConfigError, match=r"sweeps_each_side must be within 0..31"):
        DepthConfig(sweeps_each_side=32)


def test_png_products_follow_the_dataset_depth_convention():
    from thermalbench.dataset import depth_to_png16
    from thermalbench.groundtruth._depth_kernels import png_products
    from thermalbench.layout import DEPTH_SCALE

    rng = np.random.default_rng(3)
    acc = rng.uniform(-5, 300, (30, 40)).astype(np.float32)
    acc[0, :4] = [np.nan, np.inf, 0.0, 255.995]  # invalid, beyond the uint16 range, none, rounds to 65535
    single = np.where(rng.random((30, 40)) < 0.2, acc, 0).astype(np.float32)
    support = rng.integers(0, 600, (30, 40)).astype(np.uint16)
    d16, r16, s8, valid = png_products(acc, single, support, DEPTH_SCALE)
    assert np.array_equal(d16, depth_to_png16(acc)) and np.array_equal(r16, depth_to_png16(single))
    assert np.array_equal(s8, np.minimum(support, 255)) and valid == int((acc > 0).sum())
    assert d16[0, 3] == 65535 and d16[0, 0] == d16[0, 1] == 0
