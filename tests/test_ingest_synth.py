"""Ingestion of synthetic drives in each format, scored against the generator's truth."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from thermalbench.dataset import Dataset
from thermalbench.errors import DatasetError
from thermalbench.geometry import read_tum
from thermalbench.ingest import IngestConfig, ingest
from thermalbench.ingest.config import GnssConfig
from thermalbench.synth import SynthConfig, synthesize
from thermalbench.verify import verify

from .helpers import fast_ingest, fast_ingest_yaml


def _config_for(src, fusion: str | None = None):
    o = json.loads((src / "truth" / "settings.json").read_text())["enu_origin"]
    return IngestConfig(gnss=GnssConfig(origin=[o["lat_deg"], o["lon_deg"], o["height_m"]], fusion=fusion))


@pytest.fixture(scope="session", params=["ros1", "ros2", "mcap"])
def drive30(request, tmp_path_factory):
    """(folder, recording) of a 30 s drive at 64x48 in each format: every sensor and the rig's imperfections."""
    src = tmp_path_factory.mktemp(f"drive_{request.param}")
    res = synthesize(src, SynthConfig(format=request.param, duration_s=30.0, width=64, height=48, seed=11))
    return src, res.recording


@pytest.fixture(scope="session")
def ingested(drive30, tmp_path_factory):
    """``drive30`` ingested with the LiDAR-GNSS fusion (the default where a LiDAR is written): slow (SLOW_FIXTURES)."""
    src, recording = drive30
    out = tmp_path_factory.mktemp("ds_fused")
    r = ingest([recording], src / "calib.yaml", out, "seq", _config_for(src))
    return src, out, r


@pytest.fixture(scope="session")
def ingested_gnss(drive30, tmp_path_factory):
    """``drive30`` ingested with GNSS alone (``gnss.fusion: gnss``): everything but the fusion, in seconds."""
    src, recording = drive30
    out = tmp_path_factory.mktemp("ds_gnss")
    r = ingest([recording], src / "calib.yaml", out, "seq", _config_for(src, fusion="gnss"))
    return src, out, r


def _truth_frames(src):
    return list(csv.DictReader(open(src / "truth" / "thermal_frames.csv")))


@pytest.mark.slow  # one drive per format (45 s of fixtures)
def test_ground_truth_accuracy_and_stamps(ingested):
    src, out, r = ingested
    seq = Dataset(out).sequence("seq")
    truth = read_tum(src / "truth" / "poses.tum")
    est = seq.poses()
    assert len(est) > 0.6 * len(seq)
    j = np.searchsorted(truth.stamps_ns, est.stamps_ns)
    j = np.clip(j, 1, len(truth) - 1)
    j = np.where(np.abs(truth.stamps_ns[j - 1] - est.stamps_ns) < np.abs(truth.stamps_ns[j] - est.stamps_ns), j - 1, j)
    # thermal stamps (header + calibrated offset) within 1 ms of the true capture
    assert np.abs(truth.stamps_ns[j] - est.stamps_ns).max() < 1_000_000
    err = np.linalg.norm(est.positions - truth.positions[j], axis=1)
    rmse = float(np.sqrt(np.mean(err**2)))
    horizontal = float(np.sqrt(np.mean(np.sum((est.positions - truth.positions[j])[:, :2] ** 2, 1))))
    # measured 2026-12-13 on a 40 s drive: 3D 0.023 m, horizontal 0.016 m with the receiver's attitude
    assert rmse <= 0.03, (rmse, horizontal)
    assert horizontal <= 0.025, (rmse, horizontal)
    assert err.max() < 0.10
    R = np.einsum("nji,njk->nik", truth.poses[j, :3, :3], est.poses[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.median(ang) < 0.2


def test_every_dropped_duplicated_and_frozen_frame_is_flagged(ingested_gnss):
    src, out, r = ingested_gnss
    seq = Dataset(out).sequence("seq")
    truth = _truth_frames(src)
    published = [t for t in truth if t["published"] != "0"]
    assert len(seq) == len(published)
    by_stamp = {int(t["header_ns"]) - 12_300_000: t for t in published}
    st = seq.stamps_ns
    # rows follow the published frames one to one (stamps within the 0.5 ms jitter)
    caps = np.array([int(t["capture_ns"]) for t in published])
    assert np.abs(caps - st).max() < 1_000_000
    dropped_after = {k + 1 for k, t in enumerate(truth) if t["published"] == "0"}
    for row, t in enumerate(published):
        k = int(t["index"])
        assert seq.frames["duplicate"][row] == (t["published"] == "2"), row
        assert seq.frames["gap_before"][row] == (k in dropped_after), row
        prev_published = k > 0 and truth[k - 1]["published"] != "0"
        if t["frozen"] == "1" and prev_published:
            assert seq.frames["frozen"][row], row
        if t["frozen"] == "0":
            assert not seq.frames["frozen"][row], row
    assert len(by_stamp) == len(published)


@pytest.mark.slow  # the LiDAR-GNSS fusion of three drives; the fast twin below checks the masking with GNSS alone
def test_degraded_and_outage_stretches_are_masked_or_bridged_by_the_lidar(ingested):
    """The degraded fixes never make a pose; inside those stretches only the LiDAR-GNSS graph gives poses, while
    its position sigma stays under fusion.max_position_sigma_m, and they are right to a few sigma."""
    from thermalbench.ingest.config import FusionConfig

    src, out, r = ingested
    s = json.loads((src / "truth" / "settings.json").read_text())
    seq = Dataset(out).sequence("seq")
    assert seq.manifest.config["ingest"]["gnss"]["method"] == "lidar-gnss"
    t = (seq.stamps_ns - s["start_ns"]) / 1e9
    truth = read_tum(src / "truth" / "poses.tum")
    est = seq.poses()
    valid = seq.frames["pose_valid"]
    for lo, hi in (s["gnss_degraded_s"], s["gnss_outage_s"]):
        inside = (t >= lo + 0.3) & (t < hi - 0.3)
        assert inside.sum() > 5
        bridged = inside & valid
        assert not bridged.all()  # the sigma grows past the bound in the middle of each stretch
        assert (seq.frames["pos_std_m"][bridged] <= FusionConfig().max_position_sigma_m).all()
        P = est.positions[np.searchsorted(est.stamps_ns, seq.stamps_ns[bridged])]
        T = truth.positions[np.searchsorted(truth.stamps_ns, seq.stamps_ns[bridged] - 500_000)]
        assert not bridged.any() or np.linalg.norm(P - T, axis=1).max() < 0.25
    rtk = (t > 2) & (t < s["gnss_degraded_s"][0] - 1)
    assert valid[rtk].all()
    status = seq.frames["gnss_status"][valid]
    assert np.isin(status, [2, np.iinfo(np.int64).min]).all()  # RTK, or no usable fix near (bridged)
    assert not seq.frames["orientation_derived"][seq.frames["pose_valid"]].any()  # from the attitude topic


def test_degraded_and_outage_stretches_are_masked_with_gnss_alone(ingested_gnss):
    """The fast twin of the test above: without the fusion no frame inside a degraded or outage stretch has a pose,
    the RTK stretch before them has one everywhere, and the orientation comes from the attitude topic."""
    src, out, r = ingested_gnss
    s = json.loads((src / "truth" / "settings.json").read_text())
    seq = Dataset(out).sequence("seq")
    assert seq.manifest.config["ingest"]["gnss"]["method"] == "gnss"
    t = (seq.stamps_ns - s["start_ns"]) / 1e9
    valid = seq.frames["pose_valid"]
    for lo, hi in (s["gnss_degraded_s"], s["gnss_outage_s"]):
        inside = (t >= lo + 0.3) & (t < hi - 0.3)
        assert inside.sum() > 5 and not valid[inside].any()
    rtk = (t > 2) & (t < s["gnss_degraded_s"][0] - 1)
    assert valid[rtk].all()
    assert (seq.frames["gnss_status"][valid] == 2).all()
    assert not seq.frames["orientation_derived"][valid].any()


def test_association_and_files(ingested_gnss):
    src, out, r = ingested_gnss
    seq = Dataset(out).sequence("seq")
    rgb = seq.frames["rgb_stamp_ns"]
    has = rgb != np.iinfo(np.int64).min
    assert has.mean() > 0.98
    assert np.abs(rgb[has] - seq.stamps_ns[has]).max() <= 17_000_000  # half the 30 Hz period
    lid = seq.frames["lidar_stamp_ns"]
    has_l = lid != np.iinfo(np.int64).min
    assert has_l.mean() > 0.95 and np.abs(lid[has_l] - seq.stamps_ns[has_l]).max() <= 51_000_000
    i = int(np.flatnonzero(has & has_l)[0])
    assert seq.rgb(i).shape == (48, 64, 3) and seq.thermal_raw(i).dtype == np.uint16
    pts = seq.lidar(i)
    assert pts.shape[1] == 6 and np.isfinite(pts).all() and -1e-6 < pts[:, 5].min() and pts[:, 5].max() < 0.1  # float64 seconds: 0.2 us
    m = seq.manifest
    assert m.data["sources"][0]["sha256"] and m.enu_origin is not None
    assert m.config["ingest"]["topics"]["thermal"] == "/magnity/image_raw"
    assert verify(out).ok


@pytest.mark.slow  # a drive of its own (7 s)
def test_without_attitude_the_orientation_is_derived_from_the_track(tmp_path):
    """GNSS alone (gnss.fusion: gnss; tests/test_fusion.py has the LiDAR-GNSS graph without the attitude topic)."""
    import dataclasses

    src = tmp_path / "src"
    res = synthesize(src, SynthConfig(duration_s=16.0, width=64, height=48, seed=11, attitude=False))
    cfg = _config_for(src)
    cfg = dataclasses.replace(cfg, gnss=dataclasses.replace(cfg.gnss, fusion="gnss"))
    r = ingest([res.recording], src / "calib.yaml", tmp_path / "ds", "s", cfg)
    assert r.topics["attitude"] is None
    seq = Dataset(tmp_path / "ds").sequence("s")
    assert seq.frames["orientation_derived"][seq.frames["pose_valid"]].all()
    truth = read_tum(src / "truth" / "poses.tum")
    est = seq.poses()
    j = np.searchsorted(truth.stamps_ns, est.stamps_ns - 500_000)
    err = np.linalg.norm(est.positions - truth.positions[j], axis=1)
    # measured 2026-12-13 on a 40 s drive: 3D 0.031 m: the car's roll and pitch (+-0.4 deg) are not
    # observable from positions, and the camera sits 2.3 m from the antenna
    assert np.sqrt(np.mean(err**2)) < 0.045


def test_gps_time_offset_is_applied(tmp_path):
    src = tmp_path / "src"
    res = synthesize(src, SynthConfig(duration_s=8.0, width=64, height=48, gps_time=True))
    r = ingest([res.recording], src / "calib.yaml", tmp_path / "ds", "s", _config_for(src, "gnss"))
    assert r.gnss["valid_poses"] > 15  # 8 s: the degraded stretch and the outage mask the rest
    truth = read_tum(src / "truth" / "poses.tum")
    est = Dataset(tmp_path / "ds").sequence("s").poses()
    j = np.searchsorted(truth.stamps_ns, est.stamps_ns - 500_000)
    assert np.linalg.norm(est.positions - truth.positions[j], axis=1).max() < 0.15


def _tree_digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    src = tmp_path_factory.mktemp("resume_src")
    synthesize(src, SynthConfig(duration_s=12.0, width=160, height=120, seed=2))
    return src


@pytest.mark.parametrize("fusion", ["gnss", pytest.param("lidar-gnss", marks=pytest.mark.slow)])
def test_same_input_same_bytes_and_jobs_do_not_matter(drive, tmp_path, fusion):
    a = ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path / "a", "s", _config_for(drive, fusion))
    b = ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path / "b", "s", _config_for(drive, fusion), jobs=2)
    assert a.frames == b.frames
    assert _tree_digest(tmp_path / "a" / "s") == _tree_digest(tmp_path / "b" / "s")



@pytest.mark.parametrize("cores", [1, 4])
def test_frames_are_the_same_bytes_whichever_thread_encodes(drive, tmp_path, monkeypatch, cores):
    """With a second core (--jobs 1 on 2 or more) the I/O thread encodes frames beside the decoding thread;
    without, the decoding thread encodes every frame. The files are the same bytes either way."""
    import threading

    from thermalbench.ingest import pipeline

    main = threading.get_ident()
    encoded_on = []
    frame_files = pipeline._frame_files

    def spy(*a):
        encoded_on.append(threading.get_ident() == main)
        return frame_files(*a)

    cfg = dataclasses.replace(_config_for(drive, "gnss"), depth_gt=False)  # pass two is what is tested
    monkeypatch.setattr(pipeline, "_cores", lambda: cores)
    monkeypatch.setattr(pipeline, "_frame_files", spy)
    ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path / "a", "s", cfg)
    if cores == 1:
        assert all(encoded_on)
    else:
        assert not all(encoded_on)  # the I/O thread took some (the decoding thread may take others)
    monkeypatch.setattr(pipeline, "_cores", lambda: 1)
    monkeypatch.setattr(pipeline, "_frame_files", frame_files)
    ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path / "b", "s", cfg)
    assert _tree_digest(tmp_path / "a" / "s") == _tree_digest(tmp_path / "b" / "s")


def test_an_encoding_error_fails_the_ingest_whichever_thread_encodes(drive, tmp_path, monkeypatch):
    from thermalbench import dataset
    from thermalbench.ingest import pipeline

    png_bytes = dataset.png_bytes

    def failing(img, what):
        if what.startswith("thermal/raw/") and int(Path(what).stem) == 40:
            raise DatasetError(f"{what}: PNG encoding failed")
        return png_bytes(img, what)

    cfg = dataclasses.replace(_config_for(drive, "gnss"), depth_gt=False)
    monkeypatch.setattr(pipeline, "_cores", lambda: 2)
    monkeypatch.setattr(dataset, "png_bytes", failing)
    with pytest.raises(DatasetError, match=r"thermal/raw/0*40\.png: PNG encoding failed"):
        ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path / "ds", "s", cfg)
    assert not (tmp_path / "ds" / "s" / "manifest.json").exists()


def test_resume_after_kill_9(drive, tmp_path):
    out = tmp_path / "ds"
    fast = fast_ingest()
    cmd = [sys.executable, "-m", "thermalbench", "-q", "ingest", str(drive / "recording.bag"), "--calib",
           str(drive / "calib.yaml"), "--out", str(out), "--sequence", "s", "--config",
           str(fast_ingest_yaml(tmp_path / "fast.yaml"))]
    proc = subprocess.Popen(cmd)
    raw = out / "s" / "thermal" / "raw"
    deadline = time.time() + 120
    while time.time() < deadline and (not raw.exists() or len(list(raw.glob("*.png"))) < 30):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "s" / "manifest.json").exists()
    assert not verify_ok(out)
    done_before = len(list(raw.glob("*.png")))
    with pytest.raises(DatasetError, match="pass --resume"):
        ingest([drive / "recording.bag"], drive / "calib.yaml", out, "s", fast)
    r = ingest([drive / "recording.bag"], drive / "calib.yaml", out, "s", fast, resume=True)
    assert r.skipped >= done_before - 1 and r.written + r.skipped == r.frames
    assert verify(out).ok
    clean = ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path / "clean", "s", fast)
    assert clean.frames == r.frames
    assert _tree_digest(out / "s") == _tree_digest(tmp_path / "clean" / "s")


def test_resume_removes_the_temporary_files_a_killed_writer_left(drive, tmp_path):
    # what a SIGKILL between open() and os.replace() leaves: a final name missing, its .partial beside it
    fast = fast_ingest()
    ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path / "clean", "s", fast)
    out = tmp_path / "ds"
    shutil.copytree(tmp_path / "clean", out)
    seq = out / "s"
    (seq / "manifest.json").unlink()
    (seq / "thermal" / "raw" / "000005.png").unlink()
    leftover = seq / "thermal" / "raw" / ".000005.png.4242.partial"
    leftover.write_bytes(b"half a png")
    planted = tmp_path / "clean" / "s" / "thermal" / "raw" / leftover.name  # verify names one in a finished sequence
    shutil.copy(leftover, planted)
    assert any(f"{planted}: temporary file of an interrupted write" in p for p in verify(tmp_path / "clean").problems)
    planted.unlink()
    r = ingest([drive / "recording.bag"], drive / "calib.yaml", out, "s", fast, resume=True)
    assert r.written == 1 and not leftover.exists()
    assert _tree_digest(seq) == _tree_digest(tmp_path / "clean" / "s")


def verify_ok(out):
    try:
        return verify(out).ok
    except DatasetError:
        return False


def test_resume_refuses_changed_config(drive, tmp_path):
    ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path, "s", fast_ingest())
    changed = fast_ingest(write_lidar=False)
    with pytest.raises(DatasetError, match="cannot resume: the inputs, config"):
        ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path, "s", changed, resume=True)


def test_verify_names_what_is_wrong(drive, tmp_path):
    ingest([drive / "recording.bag"], drive / "calib.yaml", tmp_path, "s", fast_ingest())
    seq = tmp_path / "s"
    (seq / "thermal" / "raw" / "000003.png").write_bytes(b"corrupt")
    (seq / "rgb" / "000004.png").unlink()
    shutil.copy(seq / "frames.csv", seq / "extra.csv")
    res = verify(tmp_path)
    text = "\n".join(res.problems)
    assert "000003.png: checksum differs" in text
    assert "000004.png: listed in the manifest but missing" in text
    assert "extra.csv: not listed in the manifest" in text


@pytest.mark.slow  # the drives of the session fixture
def test_an_attitude_topic_is_used_only_when_its_yaw_agrees_with_the_track(ingested):
    from dataclasses import replace

    from thermalbench.ingest.config import TopicsConfig
    from thermalbench.ingest.gnss import GroundTruthError, ground_truth
    from thermalbench.ingest.pipeline import resolve_topics
    from thermalbench.io import open_recording
    from thermalbench.io.decode import decode_attitude, decode_fix

    src, out, r = ingested
    rec = r.gnss["attitude"]  # the receiver's dual-antenna attitude agrees with the track: used, and recorded
    assert rec["adopted"] and rec["topic"] == r.topics["attitude"] and rec["median_yaw_difference_deg"] < 2.0
    assert Dataset(out).sequence("seq").manifest.config["ingest"]["gnss"]["attitude"] == rec
    reader = open_recording(sorted(p for p in src.iterdir() if p.name.startswith("recording")))
    assert resolve_topics(reader, IngestConfig(topics=TopicsConfig(attitude="none")))["attitude"] is None
    seq = Dataset(out).sequence("seq")
    fixes = [decode_fix(m) for m in reader.messages([r.topics["gnss"]])]
    turn = np.array([0.0, 0.0, np.sin(np.radians(60)), np.cos(np.radians(60))])  # 120 deg of yaw (x, y, z, w)

    def turned(q):  # the quaternion product turn * q, a mounting the config did not say
        x1, y1, z1, w1 = turn
        x2, y2, z2, w2 = q
        return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                         w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])

    bad = [replace(a, q_xyzw=turned(a.q_xyzw)) for a in map(decode_attitude, reader.messages([r.topics["attitude"]]))]
    cfg, off = _config_for(src).gnss, seq.calib.time_offsets_ns["gnss"]
    gt = ground_truth(fixes, seq.stamps_ns, seq.calib, cfg, off, bad, attitude_topic="/imu")
    assert not gt.attitude["adopted"] and 115 < gt.attitude["median_yaw_difference_deg"] < 125
    assert gt.derived[gt.valid].all() and "the orientation is derived from the track" in gt.attitude["reason"]
    with pytest.raises(GroundTruthError, match=r"attitude topic /imu: its yaw differs from the GNSS track's heading by "
                                               r"1[12]\d\.\d deg .*set topics.attitude: none"):
        ground_truth(fixes, seq.stamps_ns, seq.calib, cfg, off, bad, attitude_topic="/imu", attitude_required=True)


@pytest.mark.slow  # an ingest per format of the session fixture's drives
@pytest.mark.parametrize("gst", [False, True])
def test_an_nmea_log_with_dual_antenna_heading_gives_the_navsatfix_ground_truth(ingested, tmp_path, gst, request):
    # the drive's NavSatFix and attitude rewritten as a receiver's log (GGA + RMC + HDT at the fix stamps; gst: and
    # GST with the NavSatFix's sigmas, so its degraded stretch, RTK float or plain GPS, is gated by them)
    if gst and request.node.callspec.params["drive30"] != "ros1":
        pytest.skip("the GST variant runs on the ros1 drive alone: the NMEA log and its decoding are the same for each "
                    "format (a fused ingest costs about 110 s)")
    import pynmea2

    from thermalbench.geometry import quat_to_rot
    from thermalbench.ingest.config import TopicsConfig
    from thermalbench.io import open_recording
    from thermalbench.io.decode import decode_attitude, decode_fix

    src, out, r = ingested
    reader = open_recording(sorted(p for p in src.iterdir() if p.name.startswith("recording")))
    fixes = [decode_fix(m) for m in reader.messages([r.topics["gnss"]])]
    att = [decode_attitude(m) for m in reader.messages([r.topics["attitude"]])]
    att_t = np.array([a.stamp_ns for a in att])

    def line(body):
        return f"${body}*{pynmea2.NMEASentence.checksum(body):02X}\n"

    def dm(deg, pos, neg, width):
        a = abs(deg)
        return f"{int(a):0{width}d}{(a - int(a)) * 60:010.7f},{pos if deg >= 0 else neg}"

    quality = {2: 4, 1: 5, 0: 1, -1: 0}  # NavSatFix status -> GGA quality
    text = []
    for f in fixes:
        t = np.datetime64(f.stamp_ns, "ns").astype("datetime64[us]").item()
        hms, ddmmyy = t.strftime("%H%M%S.%f")[:9], t.strftime("%d%m%y")
        if not (np.isfinite(f.lat) and np.isfinite(f.lon)):  # no fix: a receiver leaves the fields empty
            text.append(line(f"GNGGA,{hms},,,,,0,00,,,M,,M,,"))
            continue
        text.append(line(f"GNRMC,{hms},A,{dm(f.lat, 'N', 'S', 2)},{dm(f.lon, 'E', 'W', 3)},0.0,0.0,{ddmmyy},,,D"))
        text.append(line(f"GNGGA,{hms},{dm(f.lat, 'N', 'S', 2)},{dm(f.lon, 'E', 'W', 3)},{quality[f.status]},12,0.8,"
                         f"{f.alt:.4f},M,0.0,M,1.0,0000"))
        if gst and f.cov_type > 0:
            text.append(line(f"GNGST,{hms},1.0,,,,{np.sqrt(f.cov[4]):.3f},{np.sqrt(f.cov[0]):.3f},"
                             f"{np.sqrt(f.cov[8]):.3f}"))
        k = int(np.argmin(np.abs(att_t - f.stamp_ns)))
        if abs(att_t[k] - f.stamp_ns) < 50_000_000:  # the attitude of the same epoch, as a true heading
            R = quat_to_rot(att[k].q_xyzw[None])[0]
            text.append(line(f"GNHDT,{(90.0 - np.degrees(np.arctan2(R[1, 0], R[0, 0]))) % 360:.3f},T"))
    text.insert(len(text) // 2, line("GNHDT,123.000,T")[:-4] + "00\n")  # a bad checksum: counted and skipped
    log = tmp_path / "gnss.nmea"
    log.write_text("".join(text))
    cfg = _config_for(src)
    cfg = IngestConfig(gnss=cfg.gnss, topics=TopicsConfig(gnss="/nmea/fix", attitude="/nmea/heading"))
    bag = sorted(p for p in src.iterdir() if p.name.startswith("recording"))
    res = ingest([*bag, log], src / "calib.yaml", tmp_path / "ds", "s", cfg)
    assert res.gnss["attitude"]["adopted"] and res.gnss["attitude"]["topic"] == "/nmea/heading"
    # what the decoder skipped is in the manifest and the warnings, per topic
    rec = json.loads((tmp_path / "ds" / "s" / "manifest.json").read_text())["config"]["ingest"]["gnss"]["decoded"]
    assert rec["/nmea/fix"]["skipped"]["bad_checksum"] == 1 and rec["/nmea/fix"]["read"] == len(text)
    assert rec["/nmea/fix"]["kept"]["fixes"] == sum("GGA," in t and ",,,,,0," not in t for t in text)
    assert any(w.startswith("/nmea/fix: ") and "bad checksum 1" in w for w in res.warnings), res.warnings
    a, b = Dataset(out).sequence("seq"), Dataset(tmp_path / "ds").sequence("s")
    both = a.frames["pose_valid"] & b.frames["pose_valid"] & (b.frames["gnss_status"] == 2)
    assert both.sum() > 0.5 * len(a)
    truth = read_tum(src / "truth" / "poses.tum")
    errors = {}
    for name, seq in (("navsatfix", a), ("nmea", b)):  # against the true poses, on the same RTK frames
        est = seq.poses()
        P = est.poses[np.searchsorted(est.stamps_ns, seq.stamps_ns[both])]
        T = truth.poses[np.clip(np.searchsorted(truth.stamps_ns, seq.stamps_ns[both] - 500_000), 0, len(truth) - 1)]
        d_yaw = np.degrees(np.arctan2(P[:, 1, 0], P[:, 0, 0]) - np.arctan2(T[:, 1, 0], T[:, 0, 0]))
        errors[name] = (float(np.sqrt(np.mean(np.sum((P[:, :3, 3] - T[:, :3, 3]) ** 2, 1)))),
                        float(np.median(np.abs((d_yaw + 180) % 360 - 180))))
    # heading from HDT and pitch from the track (roll 0) against the full attitude: position RMSE within 2 cm of
    # the NavSatFix run's, the heading as good
    assert errors["nmea"][0] < errors["navsatfix"][0] + 0.02 and errors["nmea"][1] < errors["navsatfix"][1] + 0.05, errors
    # every valid frame of the NMEA run (not only the RTK ones): the fixes without an accuracy are gated by their
    # quality (RTK fixed only), those with GST by its sigmas as NavSatFix fixes by their covariance: at most 3 cm
    est = b.poses()
    T = truth.poses[np.clip(np.searchsorted(truth.stamps_ns, est.stamps_ns - 500_000), 0, len(truth) - 1)]
    rmse = float(np.sqrt(np.mean(np.sum((est.poses[:, :3, 3] - T[:, :3, 3]) ** 2, 1))))
    assert rmse <= 0.03, (rmse, res.gnss["gated"])
    assert res.gnss["gated"]["unknown_accuracy" if not gst else "std"] > 0
    assert any("passed on their quality alone" in w for w in res.warnings) == (not gst)
