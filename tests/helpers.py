"""Helpers the test modules share: the repository's paths, the real fixtures, tiny bags and datasets written by the
library itself, submissions and their checks, the toy stage graph. The one home of what more than one test module
uses (fixtures live in conftest.py); test modules import from here, never from each other."""

from __future__ import annotations

import dataclasses
import io
import stat
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from thermalbench.cli import main
from thermalbench.dataset import FrameTable, SequenceWriter, write_dataset_json
from thermalbench.errors import SubmissionError
from thermalbench.geometry import make_transform, rot_z, write_tum
from thermalbench.harness.db import record, submissions
from thermalbench.harness.score import score_submission
from thermalbench.ingest import IngestConfig
from thermalbench.io.base import RawMessage
from thermalbench.reproduce.graph import Stage
from thermalbench.synth import SynthConfig
from thermalbench.synth.rig import Rig

REPO = Path(__file__).resolve().parents[1]
REALDATA = REPO.parent / "shared" / "realdata"
# Small but complete drives: every sensor, FFC freezes, GNSS degradation and outage.
SMALL = dict(duration_s=4.0, width=160, height=120, seed=3)
# Fixtures too slow for the fast tier (`make test`): a test that uses one, directly or through another fixture, must be
# marked slow (conftest.py refuses the collection otherwise). Each entry says what makes it slow.
SLOW_FIXTURES = frozenset({
    "ingested",  # three 30 s drives through the LiDAR-GNSS fusion (KISS-ICP twice a sweep)
    "drive_fused",  # a 6 s 320x240 drive through the fusion (test_depth_gt.py)
    "exported",  # DarkSLAM and LoopNet trained, then exported to ONNX and calibrated to int8 (test_engines.py)
})


def fast_ingest(**fields) -> IngestConfig:
    """The ingestion config of the tests and fixtures that do not test the LiDAR-GNSS fusion: GNSS alone
    (``gnss.fusion: gnss``; a synthetic drive has a LiDAR, so the default would run KISS-ICP twice a sweep).
    ``fields`` are IngestConfig's own; a ``gnss`` given keeps its settings but the fusion."""
    base = IngestConfig(**fields)
    return dataclasses.replace(base, gnss=dataclasses.replace(base.gnss, fusion="gnss"))


def fast_ingest_yaml(path: Path, **fields) -> Path:
    """:func:`fast_ingest` written as the YAML that ``thermalbench ingest --config`` reads."""
    fast_ingest(**fields).dump(path)
    return path


def _rewrite_bag(bag: Path, out: Path, edit) -> Path:
    """``bag`` (ROS1) rewritten message by message, one in memory at a time: ``edit(topic, t_ns, start_ns, msg)``
    returns the message to write (None: left out)."""
    from rosbags.rosbag1 import Reader
    from rosbags.rosbag1 import Writer as Ros1Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Reader(bag) as rd, Ros1Writer(out) as w:
        conns = {}
        for c, t, raw in rd.messages():
            msg = edit(c.topic, t, rd.start_time, ts.deserialize_ros1(raw, c.msgtype))
            if msg is None:
                continue
            if c.topic not in conns:
                conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=ts)
            w.write(conns[c.topic], t, ts.serialize_ros1(msg, c.msgtype))
    return out


def without_point_time(bag: Path, out: Path, until_s: float | None = None) -> Path:
    """``bag`` (ROS1) rewritten as a LiDAR driver without per-point time would record it: the sweeps' ``timestamp``
    field dropped; thermal frames after ``until_s`` seconds left out when given."""
    def edit(topic, t, start, msg):
        if until_s is not None and topic == "/magnity/image_raw" and t > start + until_s * 1e9:
            return None
        if topic == "/rslidar_points":
            msg.fields = [f for f in msg.fields if f.name != "timestamp"]
        return msg

    return _rewrite_bag(bag, out, edit)


def swapped_sweeps(bag: Path, out: Path, from_s: float, to_s: float, by_s: float) -> Path:
    """``bag`` with the LiDAR sweeps recorded between ``from_s`` and ``to_s`` (after its start) replaced by those
    ``by_s`` later (their points; the header stamps stay): odometry corrupted on purpose over a stretch."""
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Reader(bag) as rd:  # only the sweeps that replace others are kept in memory
        lo, hi = rd.start_time + (from_s + by_s - 0.2) * 1e9, rd.start_time + (to_s + by_s + 0.2) * 1e9
        later = [(t, raw, c.msgtype) for c, t, raw in rd.messages() if c.topic == "/rslidar_points" and lo <= t <= hi]
    times = np.array([t for t, _, _ in later], np.int64)

    def edit(topic, t, start, msg):
        if topic == "/rslidar_points" and start + from_s * 1e9 <= t <= start + to_s * 1e9:
            _, raw, msgtype = later[int(np.argmin(np.abs(times - (t + int(by_s * 1e9)))))]
            other = ts.deserialize_ros1(raw, msgtype)  # a fresh copy: one sweep may stand in for two
            other.header = msg.header
            # its per-point times (absolute, as the RoboSense driver's) moved with it, so they stay within the sweep
            tf = {f.name: f for f in other.fields}["timestamp"]
            data = np.array(other.data, np.uint8)
            rows = data.reshape(-1, int(other.point_step))
            stamp = rows[:, tf.offset:tf.offset + 8].copy().view("<f8")
            rows[:, tf.offset:tf.offset + 8] = (stamp - by_s).view(np.uint8)
            other.data = data
            return other
        return msg

    return _rewrite_bag(bag, out, edit)


def realdata(sub: str) -> Path:
    """Path of a real fixture under ../shared/realdata, or skip the test when it is absent."""
    path = REALDATA / sub
    if not path.exists():
        pytest.skip(f"real data {sub} not found at {path} (../shared/realdata is absent)")
    return path


W, H = 64, 48


LAP = 300  # frames per lap of the circle


META = {"method": "oracle", "version": "1", "authors": ["a tester"],
        "inputs": {"thermal": True, "rgb": False, "lidar": False, "gnss": False, "external_data": False}}


def circle_poses(n: int, radius: float = 30.0):
    a = 2 * np.pi * np.arange(n) / LAP
    pos = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], 1)
    return make_transform(rot_z(a + np.pi / 2), pos)


def gt_depth(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    d = rng.uniform(3.0, 70.0, (H, W)).astype(np.float32)
    d[rng.random((H, W)) < 0.5] = 0  # sparse, as LiDAR ground truth
    return np.rint(d * 256) / 256  # exactly representable in the PNG


def make_bench(root: Path) -> Path:
    """A dataset of two sequences: two laps of a circle (one same-direction loop event) with depth
    ground truth on 10 frames and 5 frames without a pose, and a straight line without loops."""
    calib = Rig.from_config(SynthConfig(width=W, height=H)).calib()
    specs = {"traj1": circle_poses(2 * LAP), "traj2": make_transform(
        np.broadcast_to(np.eye(3), (200, 3, 3)), np.stack([np.arange(200.0), np.zeros(200), np.zeros(200)], 1))}
    for name, poses in specs.items():
        n = len(poses)
        stamps = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
        valid = np.ones(n, bool)
        if name == "traj1":
            valid[50:55] = False
        w = SequenceWriter(root / name)
        w.frames(FrameTable.from_records({"index": i, "thermal_stamp_ns": int(stamps[i]), "pose_valid": bool(valid[i])}
                                         for i in range(n)))
        w.calib(calib)
        w.poses(stamps[valid], poses[valid])
        if name == "traj1":
            for i in range(0, 100, 10):
                w.depth(i, gt_depth(i))
        w.finish()
    write_dataset_json(root, list(specs), {"test": list(specs)})
    return root


def oracle_submission(bench: Path, out: Path, depth: str | None = "npy", loops: bool = True) -> Path:
    from thermalbench.dataset import Dataset

    sub = out / "sub"
    sub.mkdir(parents=True)
    (sub / "meta.yaml").write_text(yaml.safe_dump(META))
    ds = Dataset(bench)
    S = make_transform(rot_z(np.radians(40.0)), [3.0, -2.0, 0.5])
    (sub / "trajectories").mkdir()
    for name in ds.sequences:
        gt = ds.sequence(name).poses()
        est = gt.poses.copy()
        est[:, :3, 3] *= 0.5
        write_tum(sub / "trajectories" / f"{name}.tum", gt.stamps_ns, S @ est)
    if depth:
        (sub / "depth" / "traj1").mkdir(parents=True)
        for i in range(0, 100, 10):
            d = 2.0 * gt_depth(i)
            d[d == 0] = 10.0  # a dense prediction
            if depth == "npy":
                np.save(sub / "depth" / "traj1" / f"{i:06d}.npy", d.astype(np.float32))
            else:
                import cv2

                cv2.imwrite(str(sub / "depth" / "traj1" / f"{i:06d}.png"), np.rint(d * 256).astype(np.uint16))
    if loops:
        (sub / "loops").mkdir()
        # 400 and 100 are the same place one lap apart; 400 and 250 are opposite sides of the circle
        (sub / "loops" / "traj1.csv").write_text("query,match,score\n400,100,0.9\n400,250,0.5\n")
    return sub


def dense_depth(sub: Path, seq: str, frames: int, depth_m: float = 10.0) -> None:
    """A constant depth PNG for every frame of ``seq`` the submission has no map of (frames without ground-truth
    depth are not scored: the scores stay those of the maps already there)."""
    import cv2

    d = sub / "depth" / seq
    d.mkdir(parents=True, exist_ok=True)
    img = np.full((H, W), round(depth_m * 256), np.uint16)
    for i in range(frames):
        if not any(d.glob(f"{i:06d}.*")):
            cv2.imwrite(str(d / f"{i:06d}.png"), img)


def expect_refused(bench, sub, match, tmp_path, capsys):
    db = tmp_path / "bad.sqlite"
    with pytest.raises(SubmissionError, match=match):
        score_submission(sub, bench, db=db)
    assert main(["score", str(sub), "--dataset", str(bench), "--db", str(db)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("thermalbench: error:") and "Traceback" not in err
    assert not db.exists() or submissions(db) == []  # no row


def zip_submission(path: Path, entries: list[tuple[str, bytes]], symlink: str | None = None) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("meta.yaml", yaml.safe_dump(META))
        for name, data in entries:
            zf.writestr(name, data)
        if symlink:
            info = zipfile.ZipInfo(symlink)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            zf.writestr(info, "/etc/passwd")
    return path


def submission_with(tmp_path, files: dict[str, str | bytes], meta=None) -> Path:
    sub = tmp_path / "s"
    sub.mkdir()
    (sub / "meta.yaml").write_text(yaml.safe_dump(meta or META))
    for rel, data in files.items():
        (sub / rel).parent.mkdir(parents=True, exist_ok=True)
        (sub / rel).write_bytes(data if isinstance(data, bytes) else data.encode())
    return sub


def tum_lines(bench, name="traj1", n=None, transform=None):
    from thermalbench.dataset import Dataset

    gt = Dataset(bench).sequence(name).poses()
    out = io.StringIO()
    for k, (s, P) in enumerate(zip(gt.stamps_ns[:n], gt.poses[:n])):
        from thermalbench.geometry import rot_to_quat

        q = rot_to_quat(P[:3, :3])
        line = [f"{s // 10**9}.{s % 10**9:09d}", *(f"{v:.6f}" for v in P[:3, 3]), *(f"{v:.9f}" for v in q)]
        out.write(" ".join(transform(k, line) if transform else line) + "\n")
    return out.getvalue()


def score_report(k):
    from thermalbench.harness.meta import SubmissionMeta
    from thermalbench.harness.report import ScoreReport, TrajectoryScore

    t = TrajectoryScore(*[float(k)] * 8, None, None, 1.0, 1.0, 10, "sim3")
    return ScoreReport("ltd-v2", "x", "x", "d", "now", SubmissionMeta.from_mapping(dict(META, method=f"m{k}"), "meta"),
                       f"{k:064d}", {}, ["trajectory"], [], {"s": t}, average={"trajectory": {"ate_rmse_m": float(k)}})


def record_one(args):
    db, k = args
    return record(db, score_report(k)).id


TS = get_typestore(Stores.ROS1_NOETIC)


T = TS.types


def header_msg(ns, seq=0, frame="f"):
    return T["std_msgs/msg/Header"](seq=seq, stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                     frame_id=frame)


def image_msg(ns, img, encoding, bigendian=0, pad=0):
    h, w = img.shape[:2]
    data = img.astype(img.dtype.newbyteorder(">" if bigendian else "<")).tobytes()
    row = len(data) // h
    if pad:
        data = b"".join(data[r * row:(r + 1) * row] + b"\0" * pad for r in range(h))
    return T["sensor_msgs/msg/Image"](header=header_msg(ns), height=h, width=w, encoding=encoding, is_bigendian=bigendian,
                                      step=row + pad, data=np.frombuffer(data, np.uint8))


def fix_msg(ns, lat, lon, status=2, std=0.02):
    return T["sensor_msgs/msg/NavSatFix"](header=header_msg(ns), status=T["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
                                          latitude=lat, longitude=lon, altitude=45.0,
                                          position_covariance=np.diag([std**2, std**2, std**2]).reshape(-1),
                                          position_covariance_type=2)


def raw_message(msgtype, msg, topic="/t"):
    return RawMessage(topic, msgtype, 0, msg, "test")


def write_bag(path, n=40, thermal=None, fixes=True, encoding="mono16", fix_status=2, nan_fix=False, order=None):
    """A tiny ROS1 bag: 10 Hz thermal frames and 10 Hz fixes along a straight eastward drive at 8 m/s."""
    t0 = 1_700_000_000_000_000_000
    rng = np.random.default_rng(0)
    msgs = []
    for k in range(n):
        ns = t0 + k * 100_000_000
        img = thermal(k) if thermal else rng.integers(7000, 9000, (H, W)).astype(np.uint16)
        if encoding == "rgb8":
            img = np.repeat((img >> 8).astype(np.uint8)[..., None], 3, 2)
        msgs.append(("/thermal", "sensor_msgs/msg/Image", ns, image_msg(ns, img, encoding)))
        if fixes:
            lat = np.nan if nan_fix and k in (10, 11) else 28.22
            msgs.append(("/fix", "sensor_msgs/msg/NavSatFix", ns + 3_000_000,
                         fix_msg(ns + 3_000_000, lat, 112.99 + k * 0.8 / 98_000, fix_status)))
    record = [ns + 20_000_000 for _, _, ns, _ in msgs]
    if order is not None:  # messages arrive in this order, their header stamps unchanged
        msgs = [msgs[i] for i in order(len(msgs))]
    with Ros1Writer(path) as w:
        conns = {}
        for (topic, mt, _, msg), t_rec in zip(msgs, record):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, mt, typestore=TS)
            w.write(conns[topic], t_rec, TS.serialize_ros1(msg, mt))
    return path


def two_drive_plan(tmp_path, second_bag: bool = True) -> Path:
    """A plan of two tiny drives, train_01 (a.bag) and test_01 (b.bag, 30 frames; not written: ``second_bag``
    False), with their split."""
    write_bag(tmp_path / "a.bag")
    if second_bag:
        write_bag(tmp_path / "b.bag", n=30)
    write_calib(tmp_path)
    (tmp_path / "plan.yaml").write_text(
        "calib: calib.yaml\n"
        "drives:\n"
        "  - {sequence: train_01, recordings: [a.bag], split: train}\n"
        "  - {sequence: test_01, recordings: b.bag, split: test}\n")
    return tmp_path / "plan.yaml"


def write_calib(tmp_path, w=W, h=H):
    c = Rig.from_config(SynthConfig(width=w, height=h)).calib()
    offsets = {"thermal": 0, "rgb": 0, "lidar": 0, "gnss": 0}
    from dataclasses import replace

    c = replace(c, time_offsets_ns=offsets)
    c.save(tmp_path / "calib.yaml")
    return tmp_path / "calib.yaml"


def cloud_msg(points, fields, step, bigendian=False):
    PF = T["sensor_msgs/msg/PointField"]
    dt = np.dtype({"names": [f[0] for f in fields], "formats": [(">" if bigendian else "<") + f[2] for f in fields],
                   "offsets": [f[1] for f in fields], "itemsize": step})
    n = len(points["x"])
    arr = np.zeros(n, dt)
    for name in dt.names:
        arr[name] = points[name]
    codes = {"f4": 7, "f8": 8, "u2": 4, "u4": 6, "u1": 2}
    return T["sensor_msgs/msg/PointCloud2"](header=header_msg(10**18), height=1, width=n,
                                            fields=[PF(name=nm, offset=o, datatype=codes[k], count=1) for nm, o, k in fields],
                                            is_bigendian=bigendian, point_step=step, row_step=step * n,
                                            data=np.frombuffer(arr.tobytes(), np.uint8), is_dense=False)


HELD_OUT = ("traj1", "traj2")


def line_poses(n: int) -> np.ndarray:
    return make_transform(np.broadcast_to(np.eye(3), (n, 3, 3)), np.stack([np.arange(n, dtype=float), np.zeros(n),
                                                                         np.zeros(n)], 1))


def release_source(root: Path) -> Path:
    """A dataset as ingestion writes one: thermal frames, LiDAR sweeps, GNSS columns; traj1 (two laps of a circle,
    depth ground truth on 10 frames) and traj2 (a line) in the test split, train1 in the train split."""
    calib = Rig.from_config(SynthConfig(width=W, height=H)).calib()
    rng = np.random.default_rng(0)
    raw = rng.integers(7000, 9000, (H, W), dtype=np.uint16)
    enhanced = (raw // 40).astype(np.uint8)
    for k, (name, poses) in enumerate({"traj1": circle_poses(2 * LAP), "traj2": line_poses(200),
                                       "train1": line_poses(30)}.items()):
        n = len(poses)
        stamps = 1_700_000_000_000_000_000 + k * 10**12 + np.arange(n, dtype=np.int64) * 100_000_000
        valid = np.ones(n, bool)
        valid[5:8] = False
        w = SequenceWriter(root / name, config={"ingest": {"note": "made by the test"}})
        w.frames(FrameTable.from_records(
            {"index": i, "thermal_stamp_ns": int(stamps[i]), "pose_valid": bool(valid[i]), "gnss_status": 2,
             "pos_std_m": 0.02, "lidar_stamp_ns": int(stamps[i]) - 1000 if i % 50 == 0 else None} for i in range(n)))
        w.calib(calib)
        w.poses(stamps[valid], poses[valid])
        for i in range(n):
            w.thermal(i, raw, enhanced)
            if i % 50 == 0:
                w.lidar(i, rng.normal(0, 10, (100, 6)).astype(np.float32))
        if name == "traj1":
            for i in range(0, 100, 10):
                w.depth(i, gt_depth(i))
        w.finish()
    write_dataset_json(root, ["traj1", "traj2", "train1"], {"test": list(HELD_OUT), "train": ["train1"]})
    return root


def served_scores(doc: dict) -> dict:
    return {k: doc[k] for k in ("trajectory", "depth", "loops", "average", "benchmark_config", "metric_version")}


TOY = "tests._reproduce_toy:"


def toy_graph(calls: Path, **extra: dict) -> list[Stage]:
    """a -> b -> d, c -> d (d sums them: a 1, b 1 + 2, c 4, d 8 + 3 + 4 = 15)."""
    def p(name: str, value: int) -> dict:
        return {"name": name, "value": value, "calls": str(calls), **extra.get(name, {})}

    return [Stage("a", TOY + "write", p("a", 1), kind="synthesise"),
            Stage("b", TOY + "write", p("b", 2), ("a",), kind="train"),
            Stage("c", TOY + "write", p("c", 4), kind="train"),
            Stage("d", TOY + "write", p("d", 8), ("b", "c"), kind="tables")]
