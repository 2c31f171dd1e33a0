"""calib.yaml and dataset format v1: round trips and every error branch."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from thermalbench.calib import Calib
from thermalbench.dataset import Dataset, FrameTable, Sequence, SequenceWriter, write_dataset_json
from thermalbench.errors import CalibError, DatasetError
from thermalbench.geometry import make_transform, rot_z
from thermalbench.layout import MISSING_INT
from thermalbench.synth import SynthConfig
from thermalbench.synth.rig import Rig

CALIB = Rig.from_config(SynthConfig()).calib()


def test_calib_round_trip(tmp_path):
    CALIB.save(tmp_path / "calib.yaml")
    back = Calib.load(tmp_path / "calib.yaml")
    assert back.thermal == CALIB.thermal and back.rgb == CALIB.rgb
    for name in ("T_thermal_lidar", "T_thermal_rgb", "T_thermal_gnss"):
        np.testing.assert_allclose(getattr(back, name), getattr(CALIB, name), atol=1e-11)
    assert back.time_offsets_ns == CALIB.time_offsets_ns


def _broken(tmp_path, edit):
    data = CALIB.to_dict()
    edit(data)
    path = tmp_path / "calib.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


# 2026-12-17: T_thermal_lidar, the RGB camera and each time offset became optional (a thermal + GNSS rig has
# neither LiDAR nor RGB; an absent offset is 0), the version message names the one version read, and a camera's
# keys are checked as a whole (all its missing keys in one message)
@pytest.mark.parametrize("edit, match", [
    (lambda d: d["extrinsics"].pop("T_thermal_gnss"), r"missing key 'extrinsics.T_thermal_gnss' \(the GNSS antenna"),
    (lambda d: d["cameras"]["thermal"].pop("intrinsics"), r"missing key\(s\) cameras.thermal.intrinsics"),
    (lambda d: d["time_offsets_ns"].__setitem__("radar", 0), r"unknown sensor\(s\) radar under 'time_offsets_ns'"),
    (lambda d: d.pop("cameras"), r"missing key 'cameras'"),
    (lambda d: d["extrinsics"].__setitem__("T_thermal_rgb", [[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     r"'extrinsics.T_thermal_rgb' rotation is not orthonormal"),
    (lambda d: d["extrinsics"].__setitem__("T_thermal_rgb", [[1, 0, 0], [0, 1, 0]]), r"must be 4x4"),
    (lambda d: d["time_offsets_ns"].__setitem__("thermal", 0.5), r"'time_offsets_ns.thermal' must be an integer"),
    (lambda d: d.__setitem__("version", 7), r"'version' must be 1 \(the calibration version this tool reads\), got 7"),
    (lambda d: d["cameras"]["rgb"].__setitem__("distortion_model", "kb4"), r"cameras.rgb.*unknown distortion"),
    (lambda d: d["cameras"]["rgb"].__setitem__("width", "wide"), r"'cameras.rgb' width and height must be integers"),
])
def test_calib_errors_name_the_key(tmp_path, edit, match):
    path = _broken(tmp_path, edit)
    with pytest.raises(CalibError, match=match) as info:
        Calib.load(path)
    assert str(path) in str(info.value)


def test_calib_unreadable_and_not_yaml(tmp_path):
    with pytest.raises(CalibError, match="nope.yaml: cannot read"):
        Calib.load(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
    with pytest.raises(CalibError, match="not valid YAML"):
        Calib.load(tmp_path / "bad.yaml")


def _write_sequence(root, n=5, size=(48, 64)):
    w = SequenceWriter(root, config={"made_by": "test"}, enu_origin={"lat_deg": 1.0, "lon_deg": 2.0, "height_m": 3.0})
    stamps = 1_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    rng = np.random.default_rng(0)
    records = []
    for i in range(n):
        raw = rng.integers(6000, 9000, size, dtype=np.uint16)
        w.thermal(i, raw, (raw >> 6).astype(np.uint8))
        if i % 2 == 0:
            w.rgb(i, rng.integers(0, 255, size + (3,), dtype=np.uint8))
            w.lidar(i, rng.standard_normal((100, 6)).astype(np.float32))
        d = np.zeros(size)
        d[10:20, 10:30] = 12.3456
        w.depth(i, d)
        records.append({"index": i, "thermal_stamp_ns": int(stamps[i]),
                        "rgb_stamp_ns": int(stamps[i] + 3_000_000) if i % 2 == 0 else None,
                        "frozen": i == 3, "pose_valid": True, "gnss_status": 2, "pos_std_m": 0.02})
    w.frames(FrameTable.from_records(records))
    w.poses(stamps, make_transform(rot_z(np.linspace(0, 1, n)), np.stack([np.arange(n), np.zeros(n), np.zeros(n)], 1)))
    w.calib(CALIB)
    w.loops([{"query": 4, "match": 0, "event_id": 0, "direction": "same"}], ["query", "match", "event_id", "direction"])
    return w.finish()


def test_dataset_round_trip(tmp_path):
    manifest = _write_sequence(tmp_path / "seq01")
    write_dataset_json(tmp_path, ["seq01"], {"test": ["seq01"]})
    ds = Dataset(tmp_path)
    assert ds.sequences == ["seq01"] and ds.split == {"test": ["seq01"]}
    seq = ds.sequence("seq01")
    assert len(seq) == 5
    assert seq.frames["frozen"].tolist() == [False, False, False, True, False]
    assert seq.frames["rgb_stamp_ns"][1] == MISSING_INT
    assert seq.thermal_raw(0).dtype == np.uint16 and seq.thermal_enhanced(0).dtype == np.uint8
    assert seq.rgb(0).shape == (48, 64, 3) and seq.rgb(1) is None
    assert seq.lidar(0).shape == (100, 6) and seq.lidar(1) is None
    d = seq.depth(2)
    assert d[15, 15] == pytest.approx(12.3456, abs=1 / 512) and d[0, 0] == 0
    assert len(seq.poses()) == 5 and seq.calib.thermal == CALIB.thermal
    assert seq.loops()[0]["match"] == "0"
    m = seq.manifest
    assert m.config == {"made_by": "test"} and m.enu_origin["lat_deg"] == 1.0
    assert "thermal/raw/000004.png" in m.files and "manifest.json" not in m.files
    assert "frames.csv" in m.files and len(m.files["frames.csv"]) == 64
    assert manifest.files == m.files
    # FrameTable round trip through CSV is exact
    assert FrameTable.read(seq.root / "frames.csv").to_csv() == (seq.root / "frames.csv").read_text()


def test_incomplete_sequence_has_no_manifest(tmp_path):
    _write_sequence(tmp_path / "s")
    SequenceWriter(tmp_path / "s")  # a new writer on the same folder: incomplete until finish()
    with pytest.raises(DatasetError, match="missing: the sequence is incomplete"):
        _ = Sequence(tmp_path / "s").manifest


@pytest.mark.parametrize("meta, match", [
    (None, "not a thermalbench dataset"),
    ({"format": "other"}, "'format' must be"),
    ({"format": "thermalbench-dataset", "version": 9, "sequences": []}, "unsupported version 9"),
    ({"format": "thermalbench-dataset", "version": 1, "sequences": "a"}, "'sequences' must be a list"),
    ({"format": "thermalbench-dataset", "version": 1, "sequences": ["a"], "split": {"test": ["b"]}},
     "split 'test' names unknown sequence"),
])
def test_dataset_json_errors(tmp_path, meta, match):
    if meta is not None:
        (tmp_path / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=match):
        Dataset(tmp_path)


def test_sequence_errors(tmp_path):
    _write_sequence(tmp_path / "seq01")
    write_dataset_json(tmp_path, ["seq01"])
    ds = Dataset(tmp_path)
    with pytest.raises(DatasetError, match="no sequence 'seq09'"):
        ds.sequence("seq09")
    seq = ds.sequence("seq01")
    with pytest.raises(DatasetError, match="frame index 5 out of range"):
        seq.thermal_raw(5)
    (seq.root / "thermal/raw/000001.png").unlink()
    with pytest.raises(DatasetError, match="000001.png: missing or unreadable"):
        seq.thermal_raw(1)
    (seq.root / "lidar/000000.bin").write_bytes(b"\0" * 10)
    with pytest.raises(DatasetError, match="not a multiple of 6"):
        seq.lidar(0)
    with pytest.raises(DatasetError, match="not a sequence"):
        Sequence(tmp_path / "nowhere")


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("index,", "idx,", 1), "missing column"),
    (lambda t: t.replace("\n1,", "\n7,", 1), r"frames.csv:3: index must count"),
    (lambda t: t.replace("1100000000", "900000000", 1), r"frames.csv:3: thermal_stamp_ns is not increasing"),
    (lambda t: t.replace(",0,0,0,1,", ",0,0,2,1,", 1), r"column 'gap_before' has invalid value '2'"),
])
def test_frame_table_errors_name_line_and_column(tmp_path, edit, match):
    _write_sequence(tmp_path / "s")
    path = tmp_path / "s" / "frames.csv"
    path.write_text(edit(path.read_text()))
    with pytest.raises(DatasetError, match=match):
        FrameTable.read(path)


def test_writer_rejects_wrong_types(tmp_path):
    w = SequenceWriter(tmp_path / "s")
    with pytest.raises(DatasetError, match="raw must be uint16"):
        w.thermal(0, np.zeros((4, 4), np.uint8), np.zeros((4, 4), np.uint8))
    with pytest.raises(DatasetError, match=r"lidar points must be \(N, 6\)"):
        w.lidar(0, np.zeros((4, 3), np.float32))


def test_the_layout_names_every_frame_file_once_and_parses_it_back(tmp_path):
    from thermalbench.errors import DatasetError
    from thermalbench.layout import SequenceLayout, SubmissionLayout

    for kind in SequenceLayout.KINDS:
        rel = SequenceLayout.rel(kind, 42)
        assert SequenceLayout.parse(rel) == (SequenceLayout.kind(kind), 42)
    assert SequenceLayout.rel("thermal/raw", 7) == "thermal/raw/000007.png"
    assert SequenceLayout.rel("lidar", 7) == "lidar/000007.bin"
    assert SequenceLayout.parse("thermal/raw/7.png") is None and SequenceLayout.parse("calib.yaml") is None
    assert SubmissionLayout.depth("s", 3) == "depth/s/000003.npy" and SubmissionLayout.loops("s") == "loops/s.csv"
    with pytest.raises(DatasetError, match="unknown frame kind 'ir'; kinds: thermal/raw, thermal/enhanced, rgb"):
        SequenceLayout.rel("ir", 0)


def test_dataset_json_has_one_reader_with_named_errors(tmp_path):
    from thermalbench.dataset import read_dataset_json

    write_dataset_json(tmp_path, ["a", "b"], {"train": ["a"], "test": ["b"]})
    info = read_dataset_json(tmp_path)
    assert info.sequences == ["a", "b"] and info.split == {"train": ["a"], "test": ["b"]}
    cases = [('{"format": "other"}', "'format' must be 'thermalbench-dataset'"),
             ('{"format": "thermalbench-dataset", "version": 9}', "unsupported version 9"),
             ('{"format": "thermalbench-dataset", "version": 1, "sequences": "a"}', "'sequences' must be a list"),
             ('{"format": "thermalbench-dataset", "version": 1, "sequences": ["a"], "split": {"test": "a"}}',
              "'split' must map parts to lists"),
             ('{"format": "thermalbench-dataset", "version": 1, "sequences": ["a"], "split": {"test": ["z"]}}',
              "split 'test' names unknown sequence"),
             ("{", "dataset.json: not valid JSON")]
    for text, match in cases:
        (tmp_path / "dataset.json").write_text(text)
        with pytest.raises(DatasetError, match=match):
            read_dataset_json(tmp_path)
    with pytest.raises(DatasetError, match="not a thermalbench dataset"):
        read_dataset_json(tmp_path / "none")
