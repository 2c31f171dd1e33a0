"""Bring your own rig (issue 17): a calibration written from the template in one try, a ROS camera_info
imported, every problem of a calibration in one message, a thermal + GNSS rig without RGB or LiDAR ingested."""

from __future__ import annotations

import pytest
import yaml

from thermalbench.calib import TEMPLATE, Calib
from thermalbench.cli import main
from thermalbench.errors import CalibError

from .helpers import realdata, write_bag


def _fill_thermal(text: str, **cam: object) -> dict:
    d = yaml.safe_load(text)
    d["cameras"]["thermal"].update(cam or {"width": 64, "height": 48, "intrinsics": [41.0, 41.0, 31.5, 23.5]})
    return d


def test_the_template_with_only_the_thermal_block_filled_in_loads(tmp_path, capsys):
    assert main(["dump-config", "calib", str(tmp_path / "calib.yaml")]) == 0
    text = (tmp_path / "calib.yaml").read_text()
    assert text == TEMPLATE and "# rgb:" in text and "T_thermal_gnss" in text
    # as written, it names the three keys to fill in, all in one message
    with pytest.raises(CalibError, match=r"calib.yaml: missing key\(s\) cameras.thermal.width, cameras.thermal.height, "
                                         r"cameras.thermal.intrinsics"):
        Calib.load(tmp_path / "calib.yaml")
    (tmp_path / "calib.yaml").write_text(yaml.safe_dump(_fill_thermal(text)))
    c = Calib.load(tmp_path / "calib.yaml")
    assert c.thermal.width == 64 and c.rgb is None and c.T_thermal_lidar is None and c.T_thermal_rgb is None
    assert c.time_offsets_ns == {"thermal": 0, "rgb": 0, "lidar": 0, "gnss": 0}
    with pytest.raises(CalibError, match="needs the LiDAR, and the calibration has no extrinsics.T_thermal_lidar"):
        c.require_lidar("LiDAR depth ground truth")
    c.save(tmp_path / "round.yaml")
    assert Calib.load(tmp_path / "round.yaml").to_dict() == c.to_dict() and "rgb" not in c.to_dict()["cameras"]
    assert main(["dump-config", "calib"]) == 0 and capsys.readouterr().out == TEMPLATE


def test_every_problem_of_a_calibration_in_one_message(tmp_path):
    d = _fill_thermal(TEMPLATE, width="640", height=480, intrinsics=[1, 2, 3])
    d["version"] = 2
    d["time_offsets_ns"]["gnss"] = 1.5
    d["extrinsics"]["T_thermal_gnss"] = [[1, 0], [0, 1]]
    d["cameras"]["rgb"] = {"width": 640, "height": 480, "intrinsics": [1, 1, 1, 1]}
    d["colour"] = 1
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(CalibError) as e:
        Calib.load(tmp_path / "bad.yaml")
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'bad.yaml'}: 6 problems: ") and len(msg.splitlines()) == 1
    for part in ("unknown key(s) colour", "'version' must be 1", "'cameras.thermal' width and height must be integers",
                 "'extrinsics.T_thermal_gnss' must be 4x4", "missing key 'extrinsics.T_thermal_rgb' (cameras.rgb is given)",
                 "'time_offsets_ns.gnss' must be an integer", "dump-config calib writes a commented template"):
        assert part in msg, part


@pytest.mark.realdata
def test_a_ros_camera_info_yaml_is_imported(tmp_path):
    # the FLIR Boson640 calibration of the Caltech aerial RGB-T dataset (camera_calibration's format)
    import shutil

    shutil.copy(realdata("caltech_rgbt_gt/thermal.yaml"), tmp_path / "boson.yaml")
    d = yaml.safe_load(TEMPLATE)
    d["cameras"]["thermal"] = {"camera_info": "boson.yaml"}
    (tmp_path / "calib.yaml").write_text(yaml.safe_dump(d))
    cam = Calib.load(tmp_path / "calib.yaml").thermal
    assert (cam.width, cam.height) == (640, 512) and cam.distortion_model == "plumb_bob"
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (511.03573247, 508.22913692, 311.80346835, 261.56701122)
    assert cam.distortion == (-0.43339599, 0.18974767, -0.00146426, 0.00118333, 0.0)
    # inline, as the same mapping
    d["cameras"]["thermal"] = yaml.safe_load((tmp_path / "boson.yaml").read_text())
    (tmp_path / "inline.yaml").write_text(yaml.safe_dump(d))
    assert Calib.load(tmp_path / "inline.yaml").thermal == cam
    d["cameras"]["thermal"] = {"camera_info": "missing.yaml"}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(CalibError, match=r"'cameras.thermal.camera_info': .*missing.yaml: cannot read"):
        Calib.load(tmp_path / "m.yaml")


def test_a_thermal_and_gnss_rig_ingests_from_the_template(tmp_path):
    from thermalbench.dataset import Dataset
    from thermalbench.ingest import ingest
    from thermalbench.verify import verify


    (tmp_path / "calib.yaml").write_text(yaml.safe_dump(_fill_thermal(TEMPLATE)))
    r = ingest([write_bag(tmp_path / "d.bag", n=30)], tmp_path / "calib.yaml", tmp_path / "ds", "s")
    assert r.frames == 30 and r.gnss["valid_poses"] > 15 and verify(tmp_path / "ds").ok
    assert Dataset(tmp_path / "ds").sequence("s").calib.rgb is None


def test_topics_lists_every_topic_and_what_ingest_reads_it_as(tmp_path, capsys):

    bag = write_bag(tmp_path / "d.bag", n=5)
    assert main(["topics", str(bag)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["topic", "type", "count", "ingest", "reads", "it", "as"]
    assert out[1].split() == ["/fix", "sensor_msgs/msg/NavSatFix", "5", "gnss"]
    assert out[2].split() == ["/thermal", "sensor_msgs/msg/Image", "5", "thermal"]
    assert out[3] == "none for: rgb, lidar, attitude (ingest goes on without them)"
    # a config naming a topic the recording lacks: the listing, then the one-line error and exit 2
    (tmp_path / "topics.yaml").write_text("topics:\n  thermal: /magnity/image_raw\n")
    assert main(["topics", str(bag), "--config", str(tmp_path / "topics.yaml")]) == 2
    printed = capsys.readouterr()
    assert "/thermal" in printed.out
    assert printed.err.strip() == "thermalbench: error: ingest cannot choose: thermal topic /magnity/image_raw is not in " \
                                  "the recording"
    assert main(["topics", str(tmp_path / "missing.bag")]) == 2
    assert "missing.bag: no such file or folder" in capsys.readouterr().err


def test_the_gnss_gate_says_which_setting_to_change():
    import numpy as np

    from thermalbench.ingest.config import GnssConfig
    from thermalbench.ingest.gnss import GroundTruthError, _usable_fixes
    from thermalbench.io.decode import Fix

    cov = np.diag([1.0, 1.0, 4.0]).reshape(-1)  # 1 m horizontal std, as a consumer receiver's
    fixes = [Fix(k * 10**8, 0, 28.2, 113.0 + k * 1e-6, 40.0, cov, 2) for k in range(20)]
    with pytest.raises(GroundTruthError, match=r"20 fixes have a horizontal std above gnss.max_horizontal_std_m "
                                               r"\(0.25 m; theirs: median 1.00 m\): raise it in an ingest config"):
        _usable_fixes(fixes, GnssConfig(), 0)
    good, *_ = _usable_fixes(fixes, GnssConfig(max_horizontal_std_m=1.5), 0)
    assert len(good) == 20


@pytest.mark.realdata
def test_eval_traj_detects_each_format_and_pairs_kitti_with_tum_by_times(tmp_path, capsys):
    import json

    import numpy as np

    from thermalbench.geometry import read_kitti, write_tum

    root = realdata("kitti_odom_eval")
    gt, est = root / "gt" / "09.txt", root / "example_0" / "09.txt"
    # 12 columns against 13: both detected as KITTI, no --format needed (kitti-odom-eval's ATE, as with --format kitti)
    assert main(["eval-traj", str(gt), str(est), "--json", str(tmp_path / "a.json")]) == 0
    assert json.loads((tmp_path / "a.json").read_text())["ate_rmse_m"] == pytest.approx(8.3866, abs=1e-4)
    # the estimate as TUM, with stamps from a times file: mixed formats pair by stamp
    keys, poses = read_kitti(est)
    stamps = keys.astype(np.int64) * 100_000_000 + 1_000_000_000
    write_tum(tmp_path / "est.tum", stamps, poses)
    n = len(read_kitti(gt)[0])
    (tmp_path / "times.txt").write_text("".join(f"{(1_000_000_000 + k * 100_000_000) / 1e9:.1f}\n" for k in range(n)))
    assert main(["eval-traj", str(gt), str(tmp_path / "est.tum"), "--gt-times", str(tmp_path / "times.txt"),
                 "--json", str(tmp_path / "b.json")]) == 0
    assert json.loads((tmp_path / "b.json").read_text())["ate_rmse_m"] == pytest.approx(8.3866, abs=1e-4)
    capsys.readouterr()
    assert main(["eval-traj", str(gt), str(tmp_path / "est.tum")]) == 2
    assert "--gt-times times.txt" in capsys.readouterr().err
    (tmp_path / "odd.txt").write_text("1 2 3 4 5\n")
    assert main(["eval-traj", str(gt), str(tmp_path / "odd.txt")]) == 2
    assert "odd.txt:1: 5 columns: neither TUM (8" in capsys.readouterr().err


def test_plot_labels_and_gaps(tmp_path):
    import numpy as np

    from thermalbench.harness.plot import gaps_as_breaks, label_of

    (tmp_path / "sub" / "trajectories").mkdir(parents=True)
    (tmp_path / "sub" / "meta.yaml").write_text("method: DarkSLAM\nversion: '2'\n")
    assert label_of(tmp_path / "sub" / "trajectories" / "09.tum") == "DarkSLAM 2"
    assert label_of(tmp_path / "run1" / "09.txt") == "run1/09"
    stamps = np.array([0, 1, 2, 3, 10, 11, 12], np.int64) * 10**8
    xy = np.arange(14, dtype=float).reshape(7, 2)
    out = gaps_as_breaks(stamps, xy)
    assert out.shape == (8, 2) and np.isnan(out[4]).all() and (out[[0, 1, 2, 3, 5, 6, 7]] == xy).all()
