"""The synthetic recordings read back with independent readers, with the rig's layout and rates."""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from thermalbench.synth import SynthConfig, synthesize
from thermalbench.synth.config import TOPIC_ATTITUDE, TOPIC_GNSS, TOPIC_LIDAR, TOPIC_RGB, TOPIC_THERMAL

from .helpers import SMALL

TYPES = {
    TOPIC_THERMAL: "sensor_msgs/msg/Image",
    TOPIC_RGB: "sensor_msgs/msg/Image",
    TOPIC_LIDAR: "sensor_msgs/msg/PointCloud2",
    TOPIC_GNSS: "sensor_msgs/msg/NavSatFix",
    TOPIC_ATTITUDE: "sensor_msgs/msg/Imu",
}


def _read_all(path: Path) -> dict[str, list]:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, list] = {t: [] for t in TYPES}
    with AnyReader([path], default_typestore=ts) as reader:
        for conn, t_rec, raw in reader.messages():
            out[conn.topic].append((t_rec, reader.deserialize(raw, conn.msgtype)))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types == TYPES
    return out


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_readback_counts_rates_layout(small_drives, fmt):
    res = small_drives[fmt]
    assert res.recording.name == {"ros1": "recording.bag", "ros2": "recording", "mcap": "recording.mcap"}[fmt]
    msgs = _read_all(res.recording)
    counts = {t.topic: t.count for t in res.topics}
    assert {t: len(m) for t, m in msgs.items()} == counts
    frames = list(csv.DictReader(open(res.out_dir / "truth" / "thermal_frames.csv")))
    assert counts[TOPIC_THERMAL] == sum(int(r["published"]) for r in frames)

    # rates from header stamps, per sensor
    def rate(topic):
        st = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs[topic]])
        st = np.unique(st)
        return 1e9 / np.median(np.diff(st))

    assert rate(TOPIC_THERMAL) == pytest.approx(10.0, rel=0.01)
    assert rate(TOPIC_RGB) == pytest.approx(30.0, rel=0.02)
    assert rate(TOPIC_LIDAR) == pytest.approx(10.0, rel=0.01)
    assert rate(TOPIC_GNSS) == pytest.approx(10.0, rel=0.01)

    img = msgs[TOPIC_THERMAL][0][1]
    assert (img.encoding, img.height, img.width, img.step, img.is_bigendian) == ("mono16", 120, 160, 320, 0)
    raw = np.frombuffer(img.data, "<u2")
    assert 4000 < raw.mean() < 12000 and raw.std() > 20  # low contrast raw counts, not saturated
    col = msgs[TOPIC_RGB][0][1]
    assert (col.encoding, col.height, col.width, col.step) == ("rgb8", 120, 160, 480)

    cloud = msgs[TOPIC_LIDAR][0][1]
    layout = [(f.name, f.offset, f.datatype, f.count) for f in cloud.fields]
    assert layout == [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("intensity", 12, 7, 1),
                      ("ring", 16, 4, 1), ("timestamp", 24, 8, 1)]
    assert (cloud.height, cloud.width, cloud.point_step, cloud.row_step) == (16, 1800, 32, 32 * 1800)
    pts = np.frombuffer(cloud.data, np.dtype({"names": ["x", "y", "z", "ring", "timestamp"],
                                              "formats": ["<f4", "<f4", "<f4", "<u2", "<f8"],
                                              "offsets": [0, 4, 8, 16, 24], "itemsize": 32}))
    ok = np.isfinite(pts["x"])
    assert 0.3 < ok.mean() < 0.99  # returns plus real no-returns (sky) and dropouts
    el = np.degrees(np.arctan2(pts["z"][ok], np.hypot(pts["x"][ok], pts["y"][ok])))
    assert el.min() == pytest.approx(-15, abs=0.5) and el.max() == pytest.approx(15, abs=0.5)
    assert set(np.unique(pts["ring"])) == set(range(16))
    stamp = cloud.header.stamp.sec + cloud.header.stamp.nanosec * 1e-9
    span = pts["timestamp"].max() - pts["timestamp"].min()
    assert span == pytest.approx(0.1 * 1799 / 1800, abs=1e-4)  # per-point times over one rotation
    assert pts["timestamp"].min() == pytest.approx(stamp, abs=1e-6)

    statuses = {m.status.status for _, m in msgs[TOPIC_GNSS]}
    assert statuses == {-1, 0, 2}  # RTK, degraded, and no-fix during the outage
    cov = {m.position_covariance_type for _, m in msgs[TOPIC_GNSS]}
    assert cov == {0, 2}
    att = msgs[TOPIC_ATTITUDE][0][1]
    assert att.orientation_covariance[0] > 0 and att.angular_velocity_covariance[0] == -1  # orientation only
    q = np.array([att.orientation.x, att.orientation.y, att.orientation.z, att.orientation.w])
    assert abs(np.linalg.norm(q) - 1) < 1e-9


def test_bare_mcap_reads_with_mcap_library(small_drives):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    res = small_drives["mcap"]
    n = {}
    with open(res.recording, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            n[channel.topic] = n.get(channel.topic, 0) + 1
            if channel.topic == TOPIC_THERMAL:
                assert msg.encoding == "mono16"
    assert n == {t.topic: t.count for t in res.topics}


def test_header_stamps_follow_the_clock_model(small_drives):
    """Header = true capture + the calibrated delay (+ 0.1 ms jitter); bag time comes later."""
    res = small_drives["ros1"]
    frames = list(csv.DictReader(open(res.out_dir / "truth" / "thermal_frames.csv")))
    pub = [r for r in frames if r["published"] != "0"]
    delay = np.array([int(r["header_ns"]) - int(r["capture_ns"]) for r in pub]) / 1e6
    assert np.abs(delay - 12.3).max() < 0.6
    msgs = _read_all(res.recording)
    for t_rec, m in msgs[TOPIC_THERMAL]:
        assert t_rec > m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def test_gps_time_option_puts_gnss_stamps_18s_ahead(tmp_path):
    res = synthesize(tmp_path, SynthConfig(format="ros1", duration_s=1.0, width=64, height=48, gps_time=True))
    msgs = _read_all(res.recording)
    first = msgs[TOPIC_GNSS][0][1].header.stamp
    assert first.sec * 10**9 + first.nanosec - SynthConfig().start_ns == 18_000_000_000
    assert "gnss: -18000000000" in (tmp_path / "calib.yaml").read_text()


def test_ffc_freezes_repeat_the_image_and_are_recorded(small_drives):
    res = small_drives["ros1"]
    frames = list(csv.DictReader(open(res.out_dir / "truth" / "thermal_frames.csv")))
    frozen = [int(r["index"]) for r in frames if r["frozen"] == "1"]
    assert 1 <= len(frozen) <= 3 * len(res.settings["ffc_events"])
    by_header = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: bytes(m.data)
                 for _, m in _read_all(res.recording)[TOPIC_THERMAL]}
    data = [by_header.get(int(r["header_ns"])) if r["header_ns"] else None for r in frames]
    for k in frozen:
        prev = next(data[j] for j in range(k - 1, -1, -1) if data[j] is not None)
        if data[k] is not None:
            assert data[k] == prev
    live = [k for k in range(1, len(frames)) if k not in frozen and data[k] and data[k - 1]]
    assert all(data[k] != data[k - 1] for k in live)  # temporal noise: live frames always differ


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_same_seed_same_bytes_any_jobs(tmp_path, small_drives, fmt):
    first = small_drives[fmt]
    again = synthesize(tmp_path, SynthConfig(format=fmt, **SMALL), jobs=2 if fmt == "ros1" else 1)
    assert _digest(again.recording) == _digest(first.recording)
    for rel in ("calib.yaml", "truth"):
        assert _digest(tmp_path / rel) == _digest(first.out_dir / rel)
    other = synthesize(tmp_path / "other", SynthConfig(format=fmt, **{**SMALL, "seed": 4}))
    assert _digest(other.recording) != _digest(first.recording)
