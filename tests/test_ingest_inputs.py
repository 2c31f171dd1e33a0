"""Readers, decoders, enhancement and ingestion of real third-party data and of bad input."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer

from thermalbench.cli import main
from thermalbench.dataset import Dataset
from thermalbench.errors import CalibError, RecordingError
from thermalbench.ingest import IngestConfig, ingest
from thermalbench.ingest.config import EnhanceConfig, GnssConfig
from thermalbench.ingest.enhance import Enhancer, Histogram
from thermalbench.ingest.gnss import GroundTruthError
from thermalbench.io import open_recording
from thermalbench.io.decode import decode_cloud, decode_fix, decode_image
from thermalbench.synth import SynthConfig, synthesize
from thermalbench.synth.rig import Rig
from thermalbench.verify import verify

from .helpers import (
    TS,
    H,
    T,
    W,
    cloud_msg,
    fix_msg,
    header_msg,
    image_msg,
    raw_message,
    realdata,
    two_drive_plan,
    write_bag,
    write_calib,
)


# --------------------------------------------------------------- decoders
@pytest.mark.parametrize("encoding, bigendian, pad", [("mono16", 0, 0), ("16UC1", 1, 0), ("mono16", 0, 6)])
def test_decode_16bit_endianness_and_stride(encoding, bigendian, pad):
    img = np.arange(W * H, dtype=np.uint16).reshape(H, W) * 7
    stamp, out = decode_image(raw_message("sensor_msgs/msg/Image", image_msg(123, img, encoding, bigendian, pad)))
    assert stamp == 123 and out.dtype == np.uint16
    np.testing.assert_array_equal(out, img)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "bgra8", "mono8"])
def test_decode_8bit_encodings(encoding):
    rgb = np.random.default_rng(1).integers(0, 255, (H, W, 3), dtype=np.uint8)
    if encoding == "rgb8":
        src = rgb
    elif encoding == "bgr8":
        src = rgb[..., ::-1]
    elif encoding == "bgra8":
        src = np.concatenate([rgb[..., ::-1], np.full((H, W, 1), 255, np.uint8)], 2)
    else:
        src = rgb[..., 0]
    _, out = decode_image(raw_message("sensor_msgs/msg/Image", image_msg(0, np.ascontiguousarray(src), encoding)))
    np.testing.assert_array_equal(out, rgb if encoding != "mono8" else rgb[..., 0])


def test_decode_compressed_png16_and_jpeg():
    import cv2

    img16 = np.random.default_rng(2).integers(6000, 9000, (H, W)).astype(np.uint16)
    ok, png = cv2.imencode(".png", img16)
    msg = T["sensor_msgs/msg/CompressedImage"](header=header_msg(5), format="png", data=np.frombuffer(png.tobytes(), np.uint8))
    _, out = decode_image(raw_message("sensor_msgs/msg/CompressedImage", msg))
    np.testing.assert_array_equal(out, img16)
    ok, jpg = cv2.imencode(".jpg", np.full((H, W, 3), (10, 200, 30), np.uint8))  # BGR
    msg = T["sensor_msgs/msg/CompressedImage"](header=header_msg(5), format="jpeg", data=np.frombuffer(jpg.tobytes(), np.uint8))
    _, out = decode_image(raw_message("sensor_msgs/msg/CompressedImage", msg))
    assert abs(int(out[0, 0, 0]) - 30) < 4 and abs(int(out[0, 0, 2]) - 10) < 4  # RGB order


def test_decode_errors_name_topic():
    bad = image_msg(0, np.zeros((H, W), np.uint16), "mono16")
    bad.encoding = "32FC1"
    with pytest.raises(RecordingError, match=r"/t: unsupported image encoding '32FC1'"):
        decode_image(raw_message("sensor_msgs/msg/Image", bad))
    short = image_msg(0, np.zeros((H, W), np.uint16), "mono16")
    short.data = short.data[:100]
    with pytest.raises(RecordingError, match=r"/t: image 64x48 mono16 needs 128 bytes per row"):
        decode_image(raw_message("sensor_msgs/msg/Image", short))


def _imu(q, cov):
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    return T["sensor_msgs/msg/Imu"](header=header_msg(5 * 10**9 + 7), orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3]),
                                    orientation_covariance=np.asarray(cov, np.float64),
                                    angular_velocity=V3(x=0.0, y=0.0, z=0.0), angular_velocity_covariance=np.zeros(9),
                                    linear_acceleration=V3(x=0.0, y=0.0, z=0.0),
                                    linear_acceleration_covariance=np.zeros(9))


def test_decode_imu_attitude_and_its_errors():
    from thermalbench.io.decode import decode_attitude

    imu = "sensor_msgs/msg/Imu"
    att = decode_attitude(raw_message(imu, _imu((0.0, 0.0, 0.6, 0.8 * 2), np.diag([1e-4, 4e-4, -1.0]).reshape(9))))
    assert att.stamp_ns == 5 * 10**9 + 7 and not att.heading_only
    np.testing.assert_allclose(att.q_xyzw, np.array([0.0, 0.0, 0.6, 1.6]) / np.hypot(0.6, 1.6), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(att.std_rad, [0.01, 0.02, 0.0])  # a negative variance is clipped to 0
    unknown = decode_attitude(raw_message(imu, _imu((0.0, 0.0, 0.0, 1.0), [np.nan] + [0.0] * 8)))
    assert np.isnan(unknown.std_rad).all() and unknown.q_xyzw.tolist() == [0.0, 0.0, 0.0, 1.0]
    for q in ((np.nan, 0.0, 0.0, 1.0), (np.inf, 0.0, 0.0, 1.0), (0.0, 0.1, 0.0, 0.2)):
        with pytest.raises(RecordingError, match=r"/t: invalid orientation quaternion \["):
            decode_attitude(raw_message(imu, _imu(q, np.zeros(9))))
    with pytest.raises(RecordingError, match=r"/t: the Imu messages carry no orientation \(covariance\[0\] = -1\)"):
        decode_attitude(raw_message(imu, _imu((0.0, 0.0, 0.0, 1.0), [-1.0] + [0.0] * 8)))
    with pytest.raises(RecordingError, match=r"/t: sensor_msgs/msg/NavSatFix is not sensor_msgs/Imu"):
        decode_attitude(raw_message("sensor_msgs/msg/NavSatFix", fix_msg(0, 28.0, 113.0)))




@pytest.mark.parametrize("layout, bigendian", [
    ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4"), ("ring", 16, "u2"), ("timestamp", 24, "f8")], False),
    ([("x", 0, "f8"), ("y", 8, "f8"), ("z", 16, "f8"), ("t", 24, "u4")], True),  # Ouster-like, relative ns
    ([("z", 0, "f4"), ("x", 4, "f4"), ("y", 8, "f4")], False),  # no time, reordered fields
])
def test_decode_pointcloud_layouts(layout, bigendian):
    n = 50
    rng = np.random.default_rng(3)
    pts = {"x": rng.normal(size=n), "y": rng.normal(size=n), "z": rng.normal(size=n),
           "intensity": rng.uniform(0, 100, n), "ring": rng.integers(0, 16, n)}
    rel = np.linspace(0, 0.099, n)
    pts["timestamp"] = 1e9 + rel  # absolute seconds (header is 1e18 ns = 1e9 s)
    pts["t"] = (rel * 1e9).astype(np.uint32)
    pts["x"][3] = np.nan
    step = max(o for _, o, _ in layout) + 8
    cl = decode_cloud(raw_message("sensor_msgs/msg/PointCloud2", cloud_msg(pts, layout, step, bigendian)))
    assert cl.dropped_nan == 1 and len(cl.points) == n - 1
    keep = np.isfinite(pts["x"])
    np.testing.assert_allclose(cl.points[:, 0], pts["x"][keep], rtol=1e-6)
    names = [f[0] for f in layout]
    if "timestamp" in names or "t" in names:
        assert cl.has_time
        np.testing.assert_allclose(cl.points[:, 5], rel[keep], atol=1e-6)
    else:
        assert not cl.has_time and (cl.points[:, 5] == 0).all()


# ------------------------------------------------------------ enhancement
def test_the_histogram_counts_every_subsampled_pixel_across_its_batches():
    from thermalbench.ingest.enhance import _PENDING

    rng = np.random.default_rng(5)
    frames = [rng.integers(0, 65536, (480, 640)).astype(np.uint16) for _ in range(30)]  # 19,200 counted per frame
    hist = Histogram()
    for i, f in enumerate(frames):
        hist.add(f)
        if i == 3:  # read mid-way, before the buffer's first batch: what was added so far
            assert hist.counts.sum() == 4 * 120 * 160
    assert 30 * 120 * 160 > 2 * _PENDING  # several batches
    want = sum(np.bincount(f[::4, ::4].ravel(), minlength=65536) for f in frames)
    np.testing.assert_array_equal(hist.counts, want)
    once, frame = Histogram(), frames[0].copy()
    once.add(frame)
    frame[:] = 0  # still in the buffer: it holds a copy, not a view of the frame
    np.testing.assert_array_equal(once.counts, np.bincount(frames[0][::4, ::4].ravel(), minlength=65536))


def test_enhancement_is_consistent_when_a_hot_object_enters():
    rng = np.random.default_rng(4)
    base = (7500 + 300 * np.sin(np.linspace(0, 6, W))[None, :] + rng.normal(0, 20, (H, W))).astype(np.uint16)
    hot = base.copy()
    hot[5:15, 5:15] = 20000
    hist = Histogram()
    for f in [base] * 50 + [hot]:  # the sequence: the hot object is in one frame of 51
        hist.add(f)
    enh = Enhancer.fit(EnhanceConfig(), hist)
    a, b = enh(base), enh(hot)
    far = np.ones((H, W), bool)
    far[0:40, 0:40] = False  # beyond 3 sigma of the Gaussians around the hot patch
    assert np.abs(a.astype(int) - b.astype(int))[far].max() <= 1
    # a per-frame min-max stretch would have darkened everything else
    per_frame = [((f - f.min()) / (f.max() - f.min()) * 255).astype(np.uint8) for f in (base, hot)]
    assert np.abs(per_frame[0].astype(int) - per_frame[1].astype(int))[far].mean() > 20
    assert a.dtype == np.uint8 and a.std() > 10


def test_fixed_window_enhancement_and_config_errors():
    enh = Enhancer.fit(EnhanceConfig(method="fixed", window=[7000, 9000], detail_gain=1.0, sigma_px=2.0,
                                     background_sigma_px=0.0), None)
    flat = np.full((H, W), 8000, np.uint16)
    assert int(enh(flat)[0, 0]) == round(16 + (239 - 16) * 0.5)
    from thermalbench.errors import ConfigError

    with pytest.raises(ConfigError, match="enhance.window must be"):
        IngestConfig(enhance=EnhanceConfig(method="fixed"))
    with pytest.raises(ConfigError, match="unknown keys gnss.radius"):
        IngestConfig.from_dict({"gnss": {"radius": 3}})


def test_dump_config_round_trips(tmp_path, capsys):
    assert main(["dump-config", str(tmp_path / "c.yaml")]) == 0
    assert IngestConfig.load(tmp_path / "c.yaml") == IngestConfig()
    assert main(["dump-config"]) == 0
    assert "max_horizontal_std_m" in capsys.readouterr().out


# -------------------------------------------------------------- real data
@pytest.mark.realdata
def test_real_flir_16bit_tiff_folder_through_enhancement(tmp_path):
    folder = realdata("flir_adas_16bit")
    files = sorted(folder.glob("*.tiff"))
    stamps = tmp_path / "timestamps.txt"
    stamps.write_text("".join(f"{f.name} {1_600_000_000_000_000_000 + k * 100_000_000}\n" for k, f in enumerate(files)))
    reader = open_recording([folder], frame_timestamps=stamps)
    msgs = list(reader.messages(["/thermal/frames"]))
    assert len(msgs) == 36
    hist = Histogram()
    frames = [decode_image(m)[1] for m in msgs]
    assert frames[0].dtype == np.uint16 and frames[0].shape == (512, 640)
    assert 5000 < np.median(frames[0]) < 9000  # FLIR Tau2 digital numbers
    for f in frames:
        hist.add(f)
    enh = Enhancer.fit(EnhanceConfig(), hist)
    out = enh(frames[0])
    # enhancement stretches the narrow 16-bit range over the 8-bit range (141 levels between the 1st and
    # 99th percentile on this frame, measured) where plain bit-shifting leaves a handful of levels
    def spread(img):
        return np.percentile(img, 99) - np.percentile(img, 1)

    assert spread(out) > 100 and spread(out) > 10 * spread(frames[0] >> 8)
    import cv2

    fast = cv2.FastFeatureDetector_create(threshold=20)
    for f in frames[::10]:
        naive = ((f.astype(float) - f.min()) / np.ptp(f) * 255).astype(np.uint8)  # per-frame min-max
        # measured: 1150 / 2027 / 867 / 1043 FAST corners against 142 / 45 / 9 / 104
        assert len(fast.detect(enh(f))) > 4 * len(fast.detect(naive))


@pytest.mark.realdata
def test_real_ros1_navsatfix_track_to_enu():
    bag = realdata("husky_navsat_ros1/test1.bag")
    reader = open_recording([bag])
    fixes = [decode_fix(m) for m in reader.messages(["/fix"])]
    assert len(fixes) == 989 and {f.status for f in fixes} == {1}
    from thermalbench.geodesy import EnuOrigin, geodetic_to_enu

    lla = np.array([[f.lat, f.lon, f.alt] for f in fixes])
    enu = geodetic_to_enu(lla, EnuOrigin(*lla[0]))
    path = np.linalg.norm(np.diff(enu[:, :2], axis=0), axis=1).sum()
    assert path == pytest.approx(396, rel=0.05)  # the README's 396 m path
    assert np.linalg.norm(enu[-1, :2] - enu[0, :2]) == pytest.approx(13, abs=3)
    # interpolating the real track at camera-like stamps (10 Hz) with the ingestion code
    from thermalbench.ingest.gnss import ground_truth

    calib = Rig.from_config(SynthConfig()).calib()
    t0, t1 = fixes[0].stamp_ns, fixes[-1].stamp_ns
    stamps = np.arange(t0, t1, 100_000_000, dtype=np.int64)
    # a consumer receiver (covariance of metres): the RTK gate must be opened for it
    cfg = GnssConfig(max_gap_s=1.5, window_s=1.0, heading_window_s=2.0, max_horizontal_std_m=2.0)  # it reports 0.8 m
    gt = ground_truth(fixes, stamps, calib, cfg, 0)
    assert gt.valid.mean() > 0.8 and gt.origin.lat_deg == pytest.approx(fixes[0].lat)


def test_the_batched_track_fits_equal_each_frames_own_fit():
    from thermalbench.ingest.gnss import _poly, _poly_at

    rng = np.random.default_rng(3)
    tf = np.cumsum(rng.uniform(0.05, 0.15, 400))  # an irregular 10 Hz track
    y = np.stack([np.sin(tf), np.cos(0.3 * tf), 0.01 * tf**2], 1) + rng.normal(0, 0.01, (400, 3))
    t = rng.uniform(tf[5], tf[-5], 300)
    half = rng.choice([0.06, 0.2, 0.5, 2.0], 300)  # windows of 0 or 1 fix up to about 40
    lo, hi = np.searchsorted(tf, t - half), np.searchsorted(tf, t + half, "right")
    for degree in (1, 2, 3):
        got = _poly_at(tf, y, t, lo, hi, degree)
        for i in range(len(t)):
            if hi[i] == lo[i]:  # no fix: zeros (a frame without a fit gets no pose)
                assert all(not g[i].any() for g in got)
                continue
            want = _poly(tf[lo[i]:hi[i]] - t[i], y[lo[i]:hi[i]], degree)
            for g, w in zip(got, want):
                np.testing.assert_allclose(g[i], w, rtol=1e-9, atol=1e-12)


def test_a_degenerate_window_in_a_batch_falls_back_to_least_squares():
    from thermalbench.ingest.gnss import _poly, _poly_at

    tf = np.array([0.0, 1e-200, 1.0, 2.0, 3.0])  # the first window's A'A is exactly singular ((1e-200)^2 = 0)
    y = np.array([[0.0], [0.0], [1.0], [2.0], [3.0]])
    t = np.array([0.0, 2.0])
    lo, hi = np.array([0, 2]), np.array([2, 5])
    value, slope, _ = _poly_at(tf, y, t, lo, hi, 1)
    assert np.isfinite(value).all() and np.isfinite(slope).all()
    assert value[1, 0] == pytest.approx(2.0) and slope[1, 0] == pytest.approx(1.0)
    assert value[0, 0] == pytest.approx(_poly(tf[:2], y[:2], 1)[0][0], abs=1e-12)


@pytest.mark.realdata
def test_real_rosbag2_and_mcap_from_other_tools():
    folder = realdata("ros2_tf_example")
    r = open_recording([folder])
    assert {t.name: t.count for t in r.topics()} == {"/tf": 517, "/tf_static": 1}
    n = sum(1 for _ in r.messages(["/tf"]))
    assert n == 517
    m = open_recording([folder / "nav2_turtlebot.mcap"])
    counts = {t.name: (t.msgtype, t.count) for t in m.topics()}
    assert counts["/odom"][0] == "nav_msgs/msg/Odometry" and counts["/odom"][1] > 1000
    first = next(iter(m.messages(["/odom"])))
    assert first.msg.header.frame_id


@pytest.mark.realdata
def test_real_gpx_track_as_gnss_and_bogus_1901_times(tmp_path):
    gpx = realdata("gpx_car_loop/around-visnjan-with-car.gpx")
    r = open_recording([gpx])
    fixes = [decode_fix(m) for m in r.messages(["/gpx"])]
    assert len(fixes) == 104
    assert (fixes[-1].stamp_ns - fixes[0].stamp_ns) / 1e9 == pytest.approx(514, abs=1)
    with pytest.raises(RecordingError, match=r"Mojstrovka.gpx: track point 0 has time 1901-.*before the GPS epoch"):
        open_recording([realdata("gpx_car_loop/Mojstrovka.gpx")])


# ---------------------------------------------------------- bad input
def _ingest_cli(tmp_path, bag, calib=None, capsys=None, extra=()):
    calib = calib or write_calib(tmp_path)
    rc = main(["-q", "ingest", str(bag), "--calib", str(calib), "--out", str(tmp_path / "ds"), "--sequence", "s", *extra])
    err = capsys.readouterr().err.strip() if capsys else ""
    return rc, err


def _not_complete(tmp_path):
    try:
        return not verify(tmp_path / "ds").ok
    except Exception:
        return True


def test_small_bag_ingests(tmp_path):
    bag = write_bag(tmp_path / "d.bag")
    r = ingest([bag], write_calib(tmp_path), tmp_path / "ds", "s")
    assert r.frames == 40 and r.gnss["valid_poses"] > 25
    assert verify(tmp_path / "ds").ok
    # every stage timed, in order, and together the whole run
    assert list(r.stages) == ["open", "pass_one", "ground_truth", "plan", "pass_two", "fusion", "finish"]
    assert all(v >= 0 for v in r.stages.values()) and sum(r.stages.values()) == pytest.approx(r.elapsed_s, abs=0.01)


def test_truncated_bag(tmp_path, capsys):
    bag = write_bag(tmp_path / "d.bag")
    data = bag.read_bytes()
    bag.write_bytes(data[: int(0.7 * len(data))])
    rc, err = _ingest_cli(tmp_path, bag, capsys=capsys)
    assert rc == 2 and "d.bag" in err and len(err.splitlines()) == 1
    assert _not_complete(tmp_path)


def test_no_gnss_at_all(tmp_path, capsys):
    rc, err = _ingest_cli(tmp_path, write_bag(tmp_path / "d.bag", fixes=False), capsys=capsys)
    assert rc == 2 and "no GNSS topic" in err and "/thermal (sensor_msgs/msg/Image) x40" in err
    assert _not_complete(tmp_path)


def test_status_minus_one_everywhere(tmp_path):
    with pytest.raises(GroundTruthError, match=r"no usable GNSS fix among 40 \(rejected: non_finite 0, status 40"):
        ingest([write_bag(tmp_path / "d.bag", fix_status=-1)], write_calib(tmp_path), tmp_path / "ds", "s")
    assert _not_complete(tmp_path)


def test_nan_coordinates_are_gated_and_flagged(tmp_path):
    r = ingest([write_bag(tmp_path / "d.bag", nan_fix=True)], write_calib(tmp_path), tmp_path / "ds", "s")
    assert r.gnss["gated"]["non_finite"] == 2 and r.gnss["fixes_valid"] == 38
    seq = Dataset(tmp_path / "ds").sequence("s")
    assert np.isfinite(seq.poses().positions).all()


def test_all_zero_images_are_flagged(tmp_path):
    bag = write_bag(tmp_path / "d.bag", thermal=lambda k: np.zeros((H, W), np.uint16) if k in (5, 6) else
                    np.random.default_rng(k).integers(7000, 9000, (H, W)).astype(np.uint16))
    r = ingest([bag], write_calib(tmp_path), tmp_path / "ds", "s")
    seq = Dataset(tmp_path / "ds").sequence("s")
    assert r.flags["blank"] == 2 and seq.frames["blank"][[5, 6]].all() and not seq.frames["blank"][4]
    assert seq.frames["frozen"][6]  # the second blank frame also repeats the first


def test_wrong_encoding(tmp_path, capsys):
    rc, err = _ingest_cli(tmp_path, write_bag(tmp_path / "d.bag", encoding="rgb8"), capsys=capsys)
    assert rc == 2 and "no thermal image topic" in err


def test_unsorted_stamps_are_sorted_and_reported(tmp_path):
    def swap(n):
        order = list(range(n))
        order[20], order[22] = order[22], order[20]  # two thermal messages out of order
        return order

    r = ingest([write_bag(tmp_path / "d.bag", order=swap)], write_calib(tmp_path), tmp_path / "ds", "s")
    assert r.flags["reordered"] == 2 and any("out of stamp order" in w for w in r.warnings)
    st = Dataset(tmp_path / "ds").sequence("s").stamps_ns
    assert np.all(np.diff(st) > 0)


def test_calib_missing_a_key(tmp_path, capsys):
    calib = write_calib(tmp_path)
    calib.write_text(calib.read_text().replace("  T_thermal_gnss:", "  T_other:"))
    rc, err = _ingest_cli(tmp_path, write_bag(tmp_path / "d.bag"), calib=calib, capsys=capsys)
    assert rc == 2 and "missing key 'extrinsics.T_thermal_gnss'" in err and "calib.yaml" in err
    with pytest.raises(CalibError):
        ingest([tmp_path / "d.bag"], calib, tmp_path / "ds", "s")


def test_unreadable_or_missing_file(tmp_path, capsys):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    rc, err = _ingest_cli(tmp_path, junk, capsys=capsys)
    assert rc == 2 and "junk.bag: cannot read" in err
    rc, err = _ingest_cli(tmp_path, tmp_path / "missing.bag", capsys=capsys)
    assert rc == 2 and "missing.bag: no such file" in err


def test_resolution_mismatch_with_calib(tmp_path, capsys):
    rc, err = _ingest_cli(tmp_path, write_bag(tmp_path / "d.bag"), calib=write_calib(tmp_path, 640, 480), capsys=capsys)
    assert rc == 2 and "frames are 64x48 but the calibration says 640x480" in err


def test_split_drive_over_several_bags(tmp_path):
    a = write_bag(tmp_path / "a.bag", n=40)
    r_all = ingest([a], write_calib(tmp_path), tmp_path / "one", "s")
    # the same drive cut in two files at the 20th frame
    from rosbags.rosbag1 import Reader

    with Reader(a) as rd:
        msgs = [(c.topic, c.msgtype, t, raw) for c, t, raw in rd.messages()]
    for name, part in (("p1.bag", msgs[: len(msgs) // 2]), ("p2.bag", msgs[len(msgs) // 2:])):
        with Ros1Writer(tmp_path / name) as w:
            conns = {}
            for topic, mt, t, raw in part:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, mt, typestore=TS)
                w.write(conns[topic], t, raw)
    r_split = ingest([tmp_path / "p1.bag", tmp_path / "p2.bag"], write_calib(tmp_path), tmp_path / "two", "s")
    assert r_split.frames == r_all.frames
    assert (tmp_path / "one/s/poses.tum").read_text() == (tmp_path / "two/s/poses.tum").read_text()


def test_plan_converts_several_drives_with_split(tmp_path, capsys):
    plan = two_drive_plan(tmp_path)
    assert main(["-q", "ingest", "--plan", str(plan), "--out", str(tmp_path / "ds")]) == 0
    ds = Dataset(tmp_path / "ds")
    assert ds.sequences == ["train_01", "test_01"] and ds.split == {"train": ["train_01"], "test": ["test_01"]}
    assert len(ds.sequence("test_01")) == 30 and verify(tmp_path / "ds").ok
    (tmp_path / "bad.yaml").write_text("drives:\n  - {sequence: x}\n")
    assert main(["-q", "ingest", "--plan", str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "ds2")]) == 2
    assert "drives[0]: missing key 'recordings'" in capsys.readouterr().err
    assert main(["-q", "ingest", str(tmp_path / "a.bag"), "--out", str(tmp_path / "ds3")]) == 2
    assert "ingest needs --calib, --sequence" in capsys.readouterr().err


def test_plan_in_array_tasks_then_finish(tmp_path, capsys):
    """--only per drive (as a batch scheduler's array tasks would), then --finish writes the index."""
    plan = two_drive_plan(tmp_path)
    out = tmp_path / "ds"
    assert main(["-q", "ingest", "--plan", str(plan), "--out", str(out), "--only", "test_01"]) == 0
    assert (out / "test_01" / "manifest.json").exists() and not (out / "dataset.json").exists()
    assert main(["-q", "ingest", "--plan", str(plan), "--out", str(out), "--finish"]) == 2
    assert "the plan's drives train_01 are not ingested yet (run them with --only)" in capsys.readouterr().err
    assert main(["-q", "ingest", "--plan", str(plan), "--out", str(out), "--only", "train_01"]) == 0
    assert main(["-q", "ingest", "--plan", str(plan), "--out", str(out), "--finish"]) == 0
    ds = Dataset(out)
    assert ds.sequences == ["train_01", "test_01"] and ds.split == {"train": ["train_01"], "test": ["test_01"]}
    assert verify(out).ok
    assert main(["-q", "ingest", "--plan", str(plan), "--out", str(out), "--only", "nope"]) == 2
    assert "--only nope: not a drive of" in capsys.readouterr().err
    assert main(["-q", "ingest", "--plan", str(plan), "--out", str(out), "--only", "nope", "--finish"]) == 2
    assert "--finish and --ray do not go with it" in capsys.readouterr().err


def test_plan_refuses_unknown_keys_and_flags_it_does_not_use(tmp_path, capsys):
    plan = two_drive_plan(tmp_path)
    (tmp_path / "typo.yaml").write_text("calib: calib.yaml\ndrive: []\ndrives:\n  - {sequence: a, recordings: a.bag}\n")
    assert main(["-q", "ingest", "--plan", str(tmp_path / "typo.yaml"), "--out", str(tmp_path / "x")]) == 2
    assert "typo.yaml: unknown key 'drive' (a plan has calib, config, drives)" in capsys.readouterr().err
    (tmp_path / "typo2.yaml").write_text("calib: calib.yaml\ndrives:\n  - {sequence: a, recordings: a.bag, spilt: test}\n")
    assert main(["-q", "ingest", "--plan", str(tmp_path / "typo2.yaml"), "--out", str(tmp_path / "x")]) == 2
    assert "drives[0]: unknown key 'spilt' (a drive has calib, recordings, sequence, split)" in capsys.readouterr().err
    (tmp_path / "typo3.yaml").write_text("calib: calib.yaml\ndrives:\n  - {sequence: a, recordings: a.bag, split: [1]}\n")
    assert main(["-q", "ingest", "--plan", str(tmp_path / "typo3.yaml"), "--out", str(tmp_path / "x")]) == 2
    assert "drives[0]: 'split' must be a name" in capsys.readouterr().err
    for extra in (["--calib", "calib.yaml"], ["--sequence", "s"], ["--no-depth"], ["--config", "c.yaml"]):
        assert main(["-q", "ingest", "--plan", str(plan), "--out", str(tmp_path / "x"), *extra]) == 2
        assert f"{extra[0]} cannot go with it (put them in the plan)" in capsys.readouterr().err
    assert main(["-q", "ingest", str(tmp_path / "a.bag"), "--calib", "c", "--sequence", "s", "--out", str(tmp_path / "x"),
                 "--only", "s"]) == 2
    assert "--only go with --plan only" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_plan_on_a_ray_cluster_labels_loops_per_drive(tmp_path, ray_cluster):
    from thermalbench.ingest.plan import ingest_plan

    src = tmp_path / "drive"
    synthesize(src, SynthConfig(duration_s=30.0, width=64, height=48, seed=1, lidar=False))
    (tmp_path / "plan.yaml").write_text(
        "calib: drive/calib.yaml\ndrives:\n"
        "  - {sequence: d1, recordings: [drive/recording.bag], split: train}\n"
        "  - {sequence: d2, recordings: [drive/recording.bag], split: test}\n")
    res = ingest_plan(tmp_path / "plan.yaml", tmp_path / "ds", ray_address=ray_cluster)
    assert res.loops == {"d1": 1, "d2": 1}  # the 30 s drive's one revisit, labelled in each drive's task
    ds = Dataset(tmp_path / "ds")
    assert ds.split == {"train": ["d1"], "test": ["d2"]} and (tmp_path / "ds" / "d2" / "loops.csv").exists()
    assert (tmp_path / "ds" / "d1" / "poses.tum").read_text() == (tmp_path / "ds" / "d2" / "poses.tum").read_text()


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_header_only_reading_gives_the_deserialised_stamps(small_drives, fmt):
    from thermalbench.io.decode import header_ns

    rec = small_drives[fmt].recording
    topics = ["/camera/color/image_raw", "/rslidar_points", "/gnss/fix"]
    full = [(m.topic, header_ns(m.msg)) for m in open_recording([rec]).messages(topics)]
    fast = [(m.topic, header_ns(m.msg)) for m in open_recording([rec]).messages(topics, header_only=topics)]
    assert fast == full and len(full) > 100


def _direct(reader, head=frozenset(), start=None, stop=None):
    """``(topic, record time, bytes)`` of every message of a one-file ROS1 reader, read message by message."""
    from thermalbench.io.bag import _direct_ros1

    rd = reader._reader.readers[0]
    heads = {c.id for c in rd.connections if c.topic in head}
    return [(c.topic, t, bytes(raw)) for c, t, raw in _direct_ros1(rd, list(rd.connections), start, stop, heads,
                                                                   "d.bag")]


def _rosbags(reader, start=None, stop=None):
    return [(c.topic, t, bytes(raw)) for c, t, raw in reader._reader.messages(start=start, stop=stop)]


def test_uncompressed_ros1_is_read_message_by_message_with_the_same_bytes(small_drives, tmp_path):
    """The direct reader (index offsets, no chunk read whole) gives rosbags' messages byte for byte, in a window
    too, and header-only messages as their first 12 bytes; the reader takes it where a topic is header-only; a
    bz2 bag goes through rosbags and gives the same."""
    from rosbags.rosbag1 import Reader as Ros1Reader

    from thermalbench.io.decode import header_ns

    rec = small_drives["ros1"].recording
    head = ["/camera/color/image_raw", "/rslidar_points"]
    with open_recording([rec]) as r:
        whole = _rosbags(r)
        assert _direct(r) == whole and len(whole) > 200
        mid, late = whole[len(whole) // 3][1], whole[-50][1]
        assert _direct(r, start=mid, stop=late) == _rosbags(r, start=mid, stop=late) \
            == [m for m in whole if mid <= m[1] < late]
        assert _direct(r, set(head)) == [(t, s, b[:12] if t in head else b) for t, s, b in whole]
        topics = [t.name for t in r.topics()]
        assert not r._direct and len(list(r.messages(topics))) == len(whole)  # whole messages: chunk by chunk
        stamps = [(m.topic, m.record_ns, header_ns(m.msg)) for m in r.messages(topics, header_only=head)]
        assert set(r._direct.values()) == {True}
    bz2 = tmp_path / "bz2.bag"
    w = Ros1Writer(bz2)
    w.set_compression(Ros1Writer.CompressionFormat.BZ2)
    with Ros1Reader(rec) as rd, w:
        conns = {}
        for c, t, raw in rd.messages():
            if c.id not in conns:
                conns[c.id] = w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            w.write(conns[c.id], t, raw)
    with open_recording([bz2]) as r:
        assert [(m.topic, m.record_ns, header_ns(m.msg)) for m in r.messages(topics, header_only=head)] == stamps
        assert set(r._direct.values()) == {False}  # compressed chunks: rosbags decompresses them whole


def test_direct_ros1_reading_parses_one_record_header_field_by_field_per_layout(small_drives, monkeypatch):
    from thermalbench.io import bag as bag_io

    parsed = []
    real = bag_io._record_header
    monkeypatch.setattr(bag_io, "_record_header", lambda *a: parsed.append(1) or real(*a))
    with open_recording([small_drives["ros1"].recording]) as r:
        whole = _rosbags(r)
        parsed.clear()
        assert _direct(r) == whole and len(whole) > 200  # byte for byte, through the checked one-read path
        assert len(parsed) <= 3  # the first record, and any that follows a connection record in its chunk


def test_direct_ros1_reading_names_a_truncated_bag_and_a_corrupt_index(small_drives, tmp_path):
    bag = tmp_path / "d.bag"
    bag.write_bytes(small_drives["ros1"].recording.read_bytes())
    with open_recording([bag]) as r:
        topics = [t.name for t in r.topics()]
        index = r._reader.readers[0].indexes
        conn = max(index, key=lambda k: len(index[k]))
        good = index[conn][3]
        index[conn][3] = good._replace(offset=good.offset + 1)  # misaligned: a length read from inside a record
        with pytest.raises(RecordingError, match=r"d\.bag: a record header at byte \d+ runs past the end of its "
                                                 r"chunk \(corrupt index\?\)"):
            list(r.messages(topics, header_only=["/rslidar_points"]))
        index[conn][3] = index[conn][4]._replace(time=good.time)  # pointing at the next message of the topic
        with pytest.raises(RecordingError, match=r"d\.bag: the message at offset \d+ of the chunk at byte \d+ is "
                                                 r"not the one its index record names \(corrupt index\?\)"):
            list(r.messages(topics, header_only=["/rslidar_points"]))
        index[conn][3] = good
        with open(bag, "r+b") as f:
            f.truncate(bag.stat().st_size * 2 // 3)
        with pytest.raises(RecordingError, match=r"d\.bag: the bag ends inside a (record|message).*truncated file"):
            list(r.messages(topics, header_only=["/rslidar_points"]))


def test_stamps_from_a_ros1_index_equal_those_of_each_message_and_a_corrupt_index_is_named(small_drives, tmp_path,
                                                                                          monkeypatch):
    from thermalbench.io import bag as bag_io
    from thermalbench.io.bag import _ros1_stamps
    from thermalbench.io.base import RecordingReader
    from thermalbench.io.decode import header_ns

    bag = tmp_path / "d.bag"
    bag.write_bytes(small_drives["ros1"].recording.read_bytes())
    with open_recording([bag]) as r:
        for topic in ("/camera/color/image_raw", "/rslidar_points", "/gnss/fix"):
            conns = [c for c in r._reader.connections if c.topic == topic]
            assert _ros1_stamps(conns[0].owner, conns, "d.bag") is not None  # the batched path, not the fallback
            record, header = r.stamps(topic)
            each = [(m.record_ns, header_ns(m.msg)) for m in r.messages([topic])]
            assert len(record) > 20 and list(zip(record, header)) == each
            assert (record, header) == RecordingReader.stamps(r, topic)  # the interface's message-by-message way
        from thermalbench.io.bag import _SPARSE, _direct_ros1, _share

        rd = r._reader.readers[0]
        sparse = [c for c in rd.connections if c.topic in ("/magnity/image_raw", "/gnss/fix")]
        assert _share(rd, sparse) < _SPARSE < 0.9 < _share(rd, list(rd.connections)) <= 1.0
        direct = []
        monkeypatch.setattr(bag_io, "_direct_ros1", lambda *a: direct.append(a) or _direct_ros1(*a))
        got = [(m.topic, m.record_ns, header_ns(m.msg)) for m in r.messages(["/magnity/image_raw", "/gnss/fix"])]
        assert len(direct) == 1 and len(got) > 20  # the thermal frames and fixes: read one by one
        assert got == [(m.topic, m.record_ns, header_ns(m.msg)) for m in r.messages([t.name for t in r.topics()])
                       if m.topic in ("/magnity/image_raw", "/gnss/fix")]  # the same as chunk by chunk
        assert len(direct) == 1  # every topic: chunk by chunk
        monkeypatch.undo()
        index = r._reader.readers[0].indexes
        conn = next(c.id for c in r._reader.connections if c.topic == "/rslidar_points")
        good = index[conn][3]
        for bad, why in ((good._replace(offset=good.offset + 1), "a record header at byte \\d+ runs past the end"),
                         (index[conn][4]._replace(time=good.time), "the message at offset \\d+ of the chunk at byte "
                                                                   "\\d+ is not the one its index record names")):
            index[conn][3] = bad  # the batched check refuses it; message by message names the record
            assert _ros1_stamps(r._reader.readers[0], [c for c in r._reader.connections if c.id == conn], "") is None
            with pytest.raises(RecordingError, match=rf"d\.bag: {why}.*\(corrupt index\?\)"):
                r.stamps("/rslidar_points")
        index[conn][3] = good


def test_plan_frames_sorts_drops_repeated_stamps_flags_gaps_and_associates_on_arrays():
    from thermalbench.ingest.config import IngestConfig
    from thermalbench.ingest.pipeline import plan_frames

    ms = 1_000_000
    thermal = np.array([0, 100, 300, 200, 300, 400, 900, 1000], np.int64) * ms  # 300 twice, 300 before 200
    frozen = np.zeros(8, bool)
    frozen[1] = True
    rgb = np.array([5, 101, 199, 610], np.int64) * ms
    lidar = np.array([-50, 150, 350], np.int64) * ms  # sweep starts, matched within 51 ms (half a sweep)
    offsets = {"thermal": 0, "rgb": 0, "lidar": 0}
    p = plan_frames(thermal, frozen, np.zeros(8, bool), rgb, lidar, offsets, IngestConfig())
    assert (p.stamps // ms).tolist() == [0, 100, 200, 300, 400, 900, 1000] and p.reordered == 2
    assert p.duplicate.tolist() == [False, False, False, True, False, False, False]
    assert p.ordinal_to_index.tolist() == [0, 1, 3, 2, -1, 4, 5, 6]  # the second 300 is dropped
    assert p.gap_before.tolist() == [False] * 5 + [True, False] and p.frozen[1]
    assert p.rgb_idx.tolist() == [0, 1, 2, -1, -1, -1, -1]  # within half the RGB period (~100 ms)
    assert p.lidar_idx.tolist() == [0, 1, 1, 2, 2, -1, -1]  # a sweep may serve two frames
    none = plan_frames(thermal, frozen, np.zeros(8, bool), rgb, lidar, offsets, IngestConfig(), rgb=False, lidar=False)
    assert (none.rgb_idx < 0).all() and (none.lidar_idx < 0).all()


@pytest.mark.realdata
def test_the_real_husky_imu_is_not_taken_as_the_heading_unless_told_to():
    # its /imu/data orientation is 110-180 deg off the direction of travel (not the vehicle's ENU heading)
    from thermalbench.ingest.gnss import ground_truth
    from thermalbench.io.decode import decode_attitude

    reader = open_recording([realdata("husky_navsat_ros1/test1.bag")])
    fixes = [decode_fix(m) for m in reader.messages(["/fix"])]
    imu = [decode_attitude(m) for m in reader.messages(["/imu/data"])]
    calib = Rig.from_config(SynthConfig()).calib()
    stamps = np.arange(fixes[0].stamp_ns, fixes[-1].stamp_ns, 100_000_000, dtype=np.int64)
    cfg = GnssConfig(max_gap_s=1.5, window_s=1.0, heading_window_s=2.0, max_horizontal_std_m=2.0)
    gt = ground_truth(fixes, stamps, calib, cfg, 0, imu, attitude_topic="/imu/data")
    assert not gt.attitude["adopted"] and gt.attitude["median_yaw_difference_deg"] > 90
    assert gt.derived[gt.valid].all() and gt.valid.mean() > 0.8
    with pytest.raises(GroundTruthError, match=r"attitude topic /imu/data: its yaw differs .* by \d+\.\d deg "
                                               r"\(median over \d+ moving frames; gnss.attitude_max_yaw_deg 10\)"):
        ground_truth(fixes, stamps, calib, cfg, 0, imu, attitude_topic="/imu/data", attitude_required=True)


@pytest.mark.parametrize("spare_core", [True, False])
def test_source_hash_is_niced_only_where_a_core_is_spare(tmp_path, spare_core):
    import hashlib
    import os
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from thermalbench.ingest.pipeline import _background_sha256

    src = tmp_path / "a.bag"
    src.write_bytes(b"x" * 5000)
    seen = {}

    def run():
        digest = _background_sha256(src, spare_core)
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        return digest

    with ThreadPoolExecutor(1) as pool:
        assert pool.submit(run).result() == hashlib.sha256(b"x" * 5000).hexdigest()
    assert seen["nice"] == (19 if spare_core else os.getpriority(os.PRIO_PROCESS, 0))
