"""thermalbench gt-report: pose sigma and depth density of a sequence, its errors against a synthetic truth,
occlusion edges on a known map, and the error branches."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from thermalbench.cli import main
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.groundtruth.report import GtReportConfig, gt_report, occlusion_edges, write_report_html
from thermalbench.ingest import ingest
from thermalbench.synth import SynthConfig, synthesize

from .helpers import fast_ingest


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    src = tmp_path_factory.mktemp("gtr_src")
    synthesize(src, SynthConfig(duration_s=5.0, width=160, height=120, seed=7, truth_depth_every=5))
    ds = tmp_path_factory.mktemp("gtr_ds")
    # the default origin (the first valid fix) is not the generator's: the report moves the truth into it
    ingest([src / "recording.bag"], src / "calib.yaml", ds, "s", fast_ingest(write_rgb=False))
    return src, ds


def test_occlusion_edges_mark_both_sides_of_a_jump_and_nothing_on_a_slope():
    d = np.full((5, 8), 10.0)
    d[:, 4:] = 20.0  # a step from 10 to 20 m between columns 3 and 4
    e = occlusion_edges(d, rel=0.10, dilate_px=0)
    assert e[:, 3].all() and e[:, 4].all() and not e[:, [0, 1, 2, 5, 6, 7]].any()
    assert occlusion_edges(d, dilate_px=1)[:, 2:6].all()
    slope = np.tile(10.0 + 0.5 * np.arange(8), (5, 1))  # 5 % per pixel at most: no edge
    assert not occlusion_edges(slope, rel=0.10, dilate_px=0).any()
    holes = d.copy()
    holes[:, 3] = 0  # an invalid pixel is no neighbour
    assert not occlusion_edges(holes, dilate_px=0)[:, [2, 4]].any()


def test_the_report_scores_the_ingested_ground_truth_against_the_truth(drive, tmp_path):
    src, ds = drive
    rep = gt_report(ds / "s", src / "truth")
    p, t = rep.poses, rep.truth
    assert rep.frames > 40 and 0 < p["valid"] <= rep.frames
    assert p["sigma_median_m"] > 0 and p["sigma_p95_m"] >= p["sigma_median_m"]
    dens = rep.density["depth"]
    assert list(dens) == ["0-10", "10-20", "20-40", "40-80", "80-150"] and 0 < sum(dens.values()) <= 1
    # accumulated sweeps hold more pixels than one sweep
    assert sum(dens.values()) > sum(rep.density["depth_raw"].values())
    # RTK-grade GNSS: centimetres (without moving the truth into the sequence's ENU frame this is tens of metres)
    assert t["pose"]["frames"] == p["valid"] and t["pose"]["position_rmse_m"] < 0.1
    assert t["pose"]["orientation_median_deg"] < 1.0
    d = t["depth"]
    assert d["frames"] >= 2 and d["all"]["pixels"] == d["edges"]["pixels"] + d["away_from_edges"]["pixels"]
    # the range bins cover [0, 150) m of true depth: a return that lands on a truth pixel beyond 150 m (the far edge of
    # the scene) is in "all" and in no bin. Was an equality until 2026-12-22, when the fixture's poses became GNSS-alone
    # ones (fast_ingest) and one pixel of 15,971 fell there.
    binned = sum(b["pixels"] for b in d["by_range"].values())
    assert 0 <= d["all"]["pixels"] - binned <= 0.001 * d["all"]["pixels"]
    assert d["all"]["within_10pct"] > 0.9 and d["all"]["median_abs_m"] < 0.2
    assert d["edges"]["within_3pct"] < d["away_from_edges"]["within_3pct"]  # edges are where depth GT goes wrong
    out = write_report_html(rep, tmp_path / "r.html")
    page = out.read_text()
    assert page.count("data:image/png;base64,") == 4 and "pose vs truth" in page
    js = tmp_path / "r.json"
    assert main(["-q", "gt-report", str(ds / "s"), "--truth", str(src / "truth"), "--json", str(js),
                 "--out", str(tmp_path / "cli.html")]) == 0
    back = json.loads(js.read_text())
    assert back["truth"]["pose"]["frames"] == t["pose"]["frames"] and (tmp_path / "cli.html").is_file()
    # the LiDAR-vs-GNSS residuals: KISS-ICP's motion per sweep pair against the ground truth's
    li = gt_report(ds / "s", lidar=True).lidar
    assert li is not None and li["deskewed"] and li["sweeps"] > 40 and 5 < li["pairs"] < li["sweeps"]  # pairs with poses
    assert 0 < li["trans_median_m"] < 0.2 and 0 < li["rot_median_deg"] < 1.0, li
    alone = gt_report(ds / "s")  # without truth: sigma and density only
    assert alone.truth is None and alone.density == rep.density
    assert "pose vs truth" not in alone.summary() and "depth density" in alone.summary()


def test_bad_input_is_a_one_line_error_naming_the_folder(drive, tmp_path, capsys):
    src, ds = drive
    with pytest.raises(DatasetError, match=r"not a converted sequence \(no manifest.json\)"):
        gt_report(tmp_path)
    with pytest.raises(DatasetError, match=r"not a truth folder \(no poses.tum\)"):
        gt_report(ds / "s", tmp_path)
    other = tmp_path / "other"
    shutil.copytree(src / "truth", other)
    rows = (other / "thermal_frames.csv").read_text().splitlines()
    shifted = [rows[0]] + [",".join([r.split(",")[0], str(int(r.split(",")[1]) + 50_000_000), *r.split(",")[2:]]) for r in rows[1:]]
    (other / "thermal_frames.csv").write_text("\n".join(shifted) + "\n")
    with pytest.raises(DatasetError, match=r"no true capture time within 2 ms of a frame .*not this sequence's truth"):
        gt_report(ds / "s", other)
    shutil.copy(src / "truth" / "thermal_frames.csv", other / "thermal_frames.csv")
    (other / "settings.json").write_text("{}")
    with pytest.raises(DatasetError, match=r"settings.json: no enu_origin"):
        gt_report(ds / "s", other)
    (other / "thermal_frames.csv").write_text("a,b\n1,2\n")
    with pytest.raises(DatasetError, match=r"thermal_frames.csv: not a truth frame table"):
        gt_report(ds / "s", other)
    bare = tmp_path / "bare"
    shutil.copytree(ds, bare)
    shutil.rmtree(bare / "s" / "lidar")
    with pytest.raises(DatasetError, match=r"s: 0 LiDAR sweeps; odometry needs two or more"):
        gt_report(bare / "s", lidar=True)
    with pytest.raises(ConfigError, match=r"range bins must be \[low, high\)"):
        GtReportConfig(range_bins_m=((10.0, 5.0),))
    with pytest.raises(ConfigError, match=r"density_every >= 1"):
        GtReportConfig(density_every=0)
    assert main(["gt-report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not a converted sequence" in err and err.count("\n") == 1


def test_any_pose_file_is_a_reference_placed_by_its_origin_or_aligned(drive, tmp_path, capsys):
    """The truth folder's poses.tum alone, as a user's INS trajectory would be: placed by its ENU origin the figures
    are the folder's; without the origin it is SE(3)-aligned; a KITTI file by frame index; true depth by frame."""
    from thermalbench.groundtruth.report import synthetic_reference

    src, ds = drive
    folder = gt_report(ds / "s", src / "truth").truth
    o = json.loads((src / "truth" / "settings.json").read_text())["enu_origin"]
    origin = (o["lat_deg"], o["lon_deg"], o["height_m"])
    placed = gt_report(ds / "s", src / "truth" / "poses.tum", truth_origin=origin).truth
    assert placed["frame"] == "enu origin" and placed["pose"]["frames"] == folder["pose"]["frames"]
    # interpolated at the frames' stamps instead of taken at the matched capture times: the same to a millimetre
    assert abs(placed["pose"]["position_rmse_m"] - folder["pose"]["position_rmse_m"]) < 0.001
    assert abs(placed["pose"]["orientation_median_deg"] - folder["pose"]["orientation_median_deg"]) < 0.01
    assert placed["depth"]["frames"] == 0  # no true depth given
    aligned = gt_report(ds / "s", src / "truth" / "poses.tum").truth
    assert aligned["frame"] == "se3 aligned" and aligned["pose"]["position_rmse_m"] <= folder["pose"]["position_rmse_m"]
    # KITTI rows keyed by frame index, and the true depth maps named by frame
    from thermalbench.dataset import Dataset

    seq = Dataset(ds).sequence("s")
    ref = synthetic_reference(seq, src / "truth", GtReportConfig())
    idx = np.flatnonzero(ref.ok)
    kitti = tmp_path / "ref.txt"
    kitti.write_text("".join(f"{i} " + " ".join(f"{v:.9f}" for v in ref.poses[i][:3].reshape(-1)) + "\n"
                             for i in idx))  # 13 columns: the frame index, then the 3x4 pose
    (tmp_path / "depth").mkdir()
    for frame, path in ref.depth.items():
        shutil.copy(path, tmp_path / "depth" / f"{frame:06d}.png")
    by_index = gt_report(ds / "s", kitti, truth_depth=tmp_path / "depth").truth
    assert by_index["pose"]["frames"] == folder["pose"]["frames"] and by_index["depth"] == folder["depth"]
    # the CLI, and its errors
    assert main(["-q", "gt-report", str(ds / "s"), "--truth", str(src / "truth" / "poses.tum"), "--truth-origin",
                 ",".join(map(str, origin)), "--json", str(tmp_path / "r.json")]) == 0
    assert json.loads((tmp_path / "r.json").read_text())["truth"]["pose"] == placed["pose"]
    for extra, needle in ((["--truth-offset-ms", "3600000"], "no frame of"),
                          (["--truth-origin", "1,2"], "--truth-origin '1,2': LAT,LON,HEIGHT"),
                          (["--truth-offset-ms", "nan"], "--truth-offset-ms nan: milliseconds within a day")):
        assert main(["-q", "gt-report", str(ds / "s"), "--truth", str(src / "truth" / "poses.tum"), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
    assert main(["-q", "gt-report", str(ds / "s"), "--truth-depth", str(tmp_path / "depth")]) == 2
    assert "go with --truth POSES" in capsys.readouterr().err
    with pytest.raises(DatasetError, match=r"nowhere: no such truth folder or pose file"):
        gt_report(ds / "s", tmp_path / "nowhere")
