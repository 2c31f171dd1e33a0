"""Hostile and broken input (issue 16): each case is a way a stranger's file could hang the harness, blow up
its memory, crash it with a traceback, inject into its tables, overwrite what it must not, or make it lie.
Every case here failed before its fix; each now ends in one line on stderr and exit 2 (or a clear,
recorded result), and nothing outside the output changes."""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from thermalbench.cli import main
from thermalbench.errors import ConfigError
from thermalbench.geometry import PoseFileError, read_kitti, read_tum, write_tum

from .helpers import (
    META,
    cloud_msg,
    expect_refused,
    make_bench,
    raw_message,
    record_one,
    submission_with,
    tum_lines,
    write_bag,
    write_calib,
    zip_submission,
)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return make_bench(tmp_path_factory.mktemp("bench_ds"))


def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("thermalbench: error:") and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


# ------------------------------------------------------------ 1. hangs and memory
@pytest.mark.parametrize("col", [1, 2])
def test_a_huge_coordinate_is_refused_before_the_alignment(bench, tmp_path, capsys, col):
    # tx = 1e308 hung score in the Umeyama SVD (the covariance overflowed); ty = 1e308 gave NaN metrics
    # that were recorded as valid
    tum = tum_lines(bench, n=20, transform=lambda k, l: l[:col] + ["1e308"] + l[col + 1:] if k == 7 else l)
    sub = submission_with(tmp_path, {"trajectories/traj1.tum": tum})
    expect_refused(bench, sub, r"traj1.tum:8: coordinate 1e\+308 m is outside the physical range", tmp_path, capsys)
    assert main(["validate", str(sub), "--dataset", str(bench)]) == 2
    _one_line_error(capsys, "traj1.tum:8")


def test_non_finite_metrics_are_refused_and_never_bolded():
    from thermalbench.geometry import Trajectory, make_transform
    from thermalbench.harness.leaderboard import Row, build_tables
    from thermalbench.metrics.trajectory import MetricError, TrajectoryConfig, evaluate_trajectory

    n = 10
    stamps = np.arange(n, dtype=np.int64) * 100_000_000
    gt = Trajectory(stamps, make_transform(np.broadcast_to(np.eye(3), (n, 3, 3)), np.c_[np.arange(n), np.zeros(n), np.zeros(n)]))
    est = gt.poses.copy()
    est[3, 0, 0] = np.nan  # a rotation that is not one: the RPE through it is NaN
    with pytest.raises(MetricError, match="non-finite RPE"):
        evaluate_trajectory(gt, Trajectory(stamps, est), TrajectoryConfig(align="none"))
    # a board that already holds a NaN (an old database) still bolds the best finite value
    rows = [Row(m, False, None, "ltd-v2", "d", "1", {"T1": {"ate_rmse_m": v, "rpe_rot_deg_rmse": 1.0}})
            for m, v in (("a", float("nan")), ("b", 2.0), ("c", 3.0))]
    t = build_tables(rows)[0]
    assert [r[0] for r, b in zip(t.rows, t.bold) if b[1]] == ["b"]


def _png_header_only(w: int, h: int) -> bytes:
    """A valid PNG signature and IHDR claiming ``w x h`` 16-bit grey, then a tiny (damaged) stream."""
    ihdr = struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk + b"\0" * 64


def test_a_depth_map_larger_than_the_camera_is_refused_from_its_header(bench, tmp_path, capsys):
    # a 600 KB PNG of 20000x15000 was decoded with 8.6 GB peak memory before its size was checked
    sub = submission_with(tmp_path, {"depth/traj1/000000.png": _png_header_only(20000, 15000)})
    expect_refused(bench, sub, r"000000.png: shape 20000x15000 is larger than the camera's 64x48 \(refused before decoding\)",
            tmp_path, capsys)
    big = io.BytesIO()
    np.lib.format.write_array_header_1_0(big, {"descr": "<f4", "fortran_order": False, "shape": (150000, 200000)})
    (tmp_path / "n").mkdir()
    sub = submission_with(tmp_path / "n", {"depth/traj1/000000.npy": big.getvalue()})
    expect_refused(bench, sub, r"000000.npy: shape 200000x150000 is larger than the camera's", tmp_path, capsys)


@pytest.mark.parametrize("where", ["meta", "calib", "ingest-config"])
def test_yaml_alias_bombs_are_refused(bench, tmp_path, capsys, where):
    # "billion laughs": nine levels of nine aliases expand to 9**9 strings when copied or serialised
    # (2.5-2.9 GB, then MemoryError or a hang)
    bomb = "a: &a [x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"{c}: &{c} [*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    if where == "meta":
        sub = submission_with(tmp_path, {"loops/traj1.csv": "query,match,score\n"})
        (sub / "meta.yaml").write_text(yaml.safe_dump(META) + bomb)
        expect_refused(bench, sub, r"meta.yaml: not valid YAML: .*alias \*a is not allowed", tmp_path, capsys)
    elif where == "calib":
        from thermalbench.calib import Calib
        from thermalbench.errors import CalibError

        (tmp_path / "calib.yaml").write_text(bomb)
        with pytest.raises(CalibError, match=r"calib.yaml: not valid YAML: .*alias \*a is not allowed"):
            Calib.load(tmp_path / "calib.yaml")
    else:
        from thermalbench.ingest.config import IngestConfig

        (tmp_path / "c.yaml").write_text(bomb)
        with pytest.raises(ConfigError, match=r"c.yaml: not valid YAML: .*alias \*a is not allowed"):
            IngestConfig.load(tmp_path / "c.yaml")
        (tmp_path / "plan.yaml").write_text(bomb)
        assert main(["ingest", "--plan", str(tmp_path / "plan.yaml"), "--out", str(tmp_path / "out")]) == 2
        _one_line_error(capsys, "plan.yaml: not valid YAML", "alias *a is not allowed")
        assert not (tmp_path / "out").exists()


# ------------------------------------------------------------ 2. injection into the tables
HOSTILE = "x^^5cinput{/etc/passwd}\\write18{rm} | <script>alert(1)</script> **b** _i_ `c` [l](u) $m$ & % # ~"


def test_every_format_escapes_what_a_submission_names_itself(tmp_path):
    import csv
    from html.parser import HTMLParser

    from thermalbench.harness.leaderboard import Row, build_tables, csv_cell, latex_escape, md_escape, render_tables

    rows = [Row(HOSTILE, False, None, "ltd-v2", "d", "1", {"T1": {"ate_rmse_m": 1.0, "rpe_rot_deg_rmse": 1.0}}),
            Row("=HYPERLINK(\"http://x\")", False, None, "ltd-v2", "d", "1", {"T1": {"ate_rmse_m": -2.0, "rpe_rot_deg_rmse": 1.0}})]
    tables = build_tables(rows)
    tex = render_tables(tables, "latex", [])
    assert "^" not in tex.replace(r"\textasciicircum{}", "") and r"\input" not in tex and r"\write18" not in tex
    assert latex_escape("a\nb") == "a b"
    md = render_tables(tables, "md", [])
    body = [line for line in md.splitlines() if line.startswith("| x")]
    assert len(body) == 1 and body[0].count(" | ") == len(tables[0].header) - 1  # no extra cell: `|` is escaped
    assert "<script>" not in md and md_escape("**b**") == r"\*\*b\*\*"
    assert md_escape("[l](u)") == r"[l]\(u)" and md_escape("X [synthetic-ltd/demo]") == "X [synthetic-ltd/demo]"
    cells = [r for r in csv.reader(io.StringIO(render_tables(tables, "csv", [])))]
    names = [r[1] for r in cells if r[0] != "table"]
    assert "'=HYPERLINK(\"http://x\")" in names and csv_cell("-2.000") == "-2.000" and csv_cell("@SUM(A1)") == "'@SUM(A1)"

    class Scripts(HTMLParser):
        found = 0

        def handle_starttag(self, tag, attrs):
            Scripts.found += tag == "script"

    Scripts().feed(render_tables(tables, "html", []))
    assert Scripts.found == 1  # the page's own sorting script only


def test_a_submission_cannot_call_itself_reported(bench, tmp_path, capsys):
    # version "(reported)" was labelled and styled exactly like the paper's reported rows
    sub = submission_with(tmp_path, {"loops/traj1.csv": "query,match,score\n"}, meta={**META, "version": "(reported)"})
    expect_refused(bench, sub, r"meta.yaml: version may not contain '\(reported\)'", tmp_path, capsys)
    from thermalbench.harness.leaderboard import Row, build_tables, render_tables

    row = Row("m (reported)", False, None, "ltd-v2", "d", "1", {"T1": {"ate_rmse_m": 1.0, "rpe_rot_deg_rmse": 1.0}})
    page = render_tables(build_tables([row]), "html", [])
    assert "class='reported'" not in page.split("<tbody>")[1]  # styled by where the row came from, not its name


@pytest.mark.parametrize("key,value,match", [
    ("method", "a\nb", "method holds a control character"),
    ("version", "x" * 500, "version is 500 characters"),
    ("authors", ["ok", 3], "authors must be a name or a list"),
    ("fps", 1e300, "fps must be a positive number up to"),
    ("resolution", "9" * 400 + "x1", "resolution must be WIDTHxHEIGHT"),
])
def test_meta_fields_are_bounded(bench, tmp_path, capsys, key, value, match):
    sub = submission_with(tmp_path, {"loops/traj1.csv": "query,match,score\n"}, meta={**META, key: value})
    expect_refused(bench, sub, match, tmp_path, capsys)


# ------------------------------------------------------------ 4. documented formats that crash
def test_frame_folder_stamps_in_integer_nanoseconds(tmp_path):
    import cv2

    from thermalbench.io import open_recording

    for k in range(3):
        cv2.imwrite(str(tmp_path / f"{k:03d}.png"), np.full((4, 4), 1000 * k, np.uint16))
    (tmp_path / "timestamps.txt").write_text("".join(f"{k:03d}.png {1_600_000_000_000_000_000 + k * 100_000_000}\n"
                                                     for k in range(3)))
    stamps = [m.record_ns for m in open_recording([tmp_path]).messages(["/thermal/frames"])]
    assert stamps == [1_600_000_000_000_000_000 + k * 100_000_000 for k in range(3)]
    (tmp_path / "timestamps.txt").write_text("".join(f"{1_600_000_000 + k / 10:.1f}\n" for k in range(3)))
    stamps = [m.record_ns for m in open_recording([tmp_path]).messages(["/thermal/frames"])]
    assert stamps == [1_600_000_000_000_000_000 + k * 100_000_000 for k in range(3)]  # decimal seconds still


def test_negative_stamps_round_trip_through_tum(tmp_path):
    from thermalbench.geometry import format_stamp

    # -4.9 s was written as -5.100000000
    assert format_stamp(-4_900_000_000) == "-4.900000000" and format_stamp(-1) == "-0.000000001"
    stamps = np.array([-4_900_000_000, -1, 0, 1_000_000_001], np.int64)
    write_tum(tmp_path / "p.tum", stamps, np.broadcast_to(np.eye(4), (4, 4, 4)))
    assert read_tum(tmp_path / "p.tum").stamps_ns.tolist() == stamps.tolist()


@pytest.mark.parametrize("text,match", [
    ("1e30 0 0 0 0 0 0 1\n", r"p.tum:1: not a number: timestamp '1e30' is outside the int64 nanosecond range"),
    ("1e999999999 0 0 0 0 0 0 1\n", r"p.tum:1: not a number: timestamp .* is outside"),
    ("1 0 0 0 0 0 0 1e300\n", r"p.tum:1: quaternion component beyond"),
])
def test_tum_values_out_of_range(tmp_path, text, match):
    (tmp_path / "p.tum").write_text(text)
    with pytest.raises(PoseFileError, match=match):
        read_tum(tmp_path / "p.tum")


def test_kitti_index_and_values_out_of_range(tmp_path):
    (tmp_path / "k.txt").write_text("1e20 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(PoseFileError, match=r"k.txt:1: frame index 1e20 is not an integer in 0..1000000000"):
        read_kitti(tmp_path / "k.txt")
    (tmp_path / "k.txt").write_text("1 0 0 1e300 0 1 0 0 0 0 1 0\n")
    with pytest.raises(PoseFileError, match=r"k.txt:1: coordinate 1e\+300 m is outside"):
        read_kitti(tmp_path / "k.txt")


def test_pose_files_that_are_not_utf8(tmp_path, capsys):
    (tmp_path / "p.tum").write_bytes(b"1 0 0 0 0 0 0 1\n\xff\xfe\n")
    with pytest.raises(PoseFileError, match=r"p.tum: not UTF-8 text \(byte 16\)"):
        read_tum(tmp_path / "p.tum")
    assert main(["eval-traj", str(tmp_path / "p.tum"), str(tmp_path / "p.tum")]) == 2
    _one_line_error(capsys, "p.tum: not UTF-8")


def test_yaml_nesting_and_size_are_bounded():
    from thermalbench.fileio import parse_yaml

    with pytest.raises(ConfigError, match=r"x.yaml: not valid YAML: nested too deeply"):
        parse_yaml("[" * 100_000, "x.yaml", ConfigError)
    assert parse_yaml("a: [1, 2]\n", "x.yaml", ConfigError) == {"a": [1, 2]}
    with pytest.raises(ConfigError, match="characters, more than a YAML file of ours may hold"):
        parse_yaml("#" * (17 << 20), "x.yaml", ConfigError)


# ------------------------------------------------------------ 3. one-line errors, not tracebacks
def _copy_bench(bench: Path, tmp_path: Path) -> Path:
    import shutil

    shutil.copytree(bench, tmp_path / "ds")
    return tmp_path / "ds"


def _oracle_sub(tmp_path: Path, ds: Path) -> Path:
    from thermalbench.dataset import Dataset

    gt = Dataset(ds).sequence("traj2").poses()
    write_tum(tmp_path / "t.tum", gt.stamps_ns, gt.poses)
    return submission_with(tmp_path, {"trajectories/traj2.tum": (tmp_path / "t.tum").read_text()})


def _score_fails(capsys, sub: Path, ds: Path, *needles: str, extra: tuple[str, ...] = ()) -> str:
    assert main(["score", str(sub), "--dataset", str(ds), *extra]) == 2
    return _one_line_error(capsys, *needles)


@pytest.mark.parametrize("rel", ["traj2/frames.csv", "traj2/manifest.json", "dataset.json", "traj2/poses.tum"])
def test_ground_truth_text_that_is_not_utf8(bench, tmp_path, capsys, rel):
    ds = _copy_bench(bench, tmp_path)
    sub = _oracle_sub(tmp_path, ds)
    f = ds / rel
    f.write_bytes(f.read_bytes()[:40] + b"\xff\xfe" + f.read_bytes()[40:])
    # ground truth the manifest lists: its checksum says so first; the index and the manifest cannot be parsed
    _score_fails(capsys, sub, ds, rel.split("/")[-1], "sha256 differs" if rel in ("traj2/poses.tum", "traj2/frames.csv")
                 else "not UTF-8")
    from thermalbench.dataset import FrameTable
    from thermalbench.errors import DatasetError

    if rel == "traj2/frames.csv":  # and read on its own, as a reader of the dataset would
        with pytest.raises(DatasetError, match=r"frames.csv: not UTF-8 text \(byte 40\)"):
            FrameTable.read(f)


def test_submission_text_that_is_not_utf8(bench, tmp_path, capsys):
    sub = submission_with(tmp_path, {"loops/traj1.csv": b"query,match,score\n\xff,1,1\n"})
    expect_refused(bench, sub, r"traj1.csv: cannot read: .*|traj1.csv: not UTF-8", tmp_path, capsys)
    (sub / "meta.yaml").write_bytes(b"method: \xff\n")
    expect_refused(bench, sub, r"meta.yaml: not UTF-8 text \(byte 8\)", tmp_path, capsys)


def test_frames_csv_integers_beyond_int64(tmp_path):
    from thermalbench.dataset import FrameTable
    from thermalbench.errors import DatasetError

    ok = FrameTable.from_records([{"index": 0, "thermal_stamp_ns": 5, "pose_valid": True}]).to_csv()
    (tmp_path / "frames.csv").write_text(ok.replace(",5,", ",100000000000000000000,", 1))
    with pytest.raises(DatasetError, match=r"frames.csv:2: column 'thermal_stamp_ns' has invalid value '100000000000000000000'"):
        FrameTable.read(tmp_path / "frames.csv")
    (tmp_path / "frames.csv").write_bytes(ok.encode() + b"\0\n")
    with pytest.raises(DatasetError, match="frames.csv: holds a NUL character"):
        FrameTable.read(tmp_path / "frames.csv")


def test_calib_values_out_of_range(tmp_path):
    from thermalbench.calib import Calib
    from thermalbench.errors import CalibError
    from thermalbench.synth import SynthConfig
    from thermalbench.synth.rig import Rig

    Rig.from_config(SynthConfig(width=64, height=48)).calib().save(tmp_path / "c.yaml")
    good = yaml.safe_load((tmp_path / "c.yaml").read_text())
    (tmp_path / "u.yaml").write_bytes((tmp_path / "c.yaml").read_bytes().replace(b"thermal", b"th\xffermal", 1))
    with pytest.raises(CalibError, match=r"u.yaml: not UTF-8 text"):
        Calib.load(tmp_path / "u.yaml")
    for change, match in [(lambda d: d["time_offsets_ns"].update(gnss=10**20), r"time_offsets_ns.gnss' is 1e\+20 ns"),
                          (lambda d: d["cameras"]["thermal"].update(width=10**9), "width and height must be in 1..16384"),
                          (lambda d: d["cameras"]["thermal"].update(intrinsics=[1e400, 1, 1, 1]), "must be positive and finite"),
                          (lambda d: d["extrinsics"]["T_thermal_lidar"][0].__setitem__(3, 1e12), "translation within")]:
        bad = json.loads(json.dumps(good))
        change(bad)
        (tmp_path / "b.yaml").write_text(yaml.safe_dump(bad))
        with pytest.raises(CalibError, match=match):
            Calib.load(tmp_path / "b.yaml")


def test_gnss_fix_off_the_earth_is_gated():
    from thermalbench.ingest.config import GnssConfig
    from thermalbench.ingest.gnss import gate
    from thermalbench.io.decode import Fix

    cov = np.zeros(9)
    fixes = [Fix(0, 2, 28.2, 113.0, 1e300, cov, 0), Fix(1, 2, 28.2, 113.0, float("nan"), cov, 0),
             Fix(2, 2, 28.2, 113.0, 45.0, cov, 0)]
    ok, reasons = gate(fixes, GnssConfig())
    assert ok.tolist() == [False, True, True] and reasons["non_finite"] == 1


@pytest.mark.parametrize("section,value,match", [
    ({"time": {"gap_factor": "abc"}}, None, "c.yaml: time.gap_factor must be a number, got 'abc'"),
    ({"gnss": {"origin": [28.2]}}, None, "gnss.origin must be [lat, lon, height]"),
    ({"enhance": {"sigma_px": "big"}}, None, "c.yaml: enhance.sigma_px must be a number, got 'big'"),
    ({"write_rgb": "yes"}, None, "c.yaml: write_rgb must be true or false"),
    ({"time": [1]}, None, "c.yaml: time must be a mapping"),
])
def test_ingest_config_values_of_the_wrong_type_fail_before_anything_is_written(tmp_path, capsys, section, value, match):

    (tmp_path / "c.yaml").write_text(yaml.safe_dump(section))
    bag = write_bag(tmp_path / "d.bag", n=10)
    assert main(["-q", "ingest", str(bag), "--calib", str(write_calib(tmp_path)), "--out", str(tmp_path / "ds"),
                 "--sequence", "s", "--config", str(tmp_path / "c.yaml")]) == 2
    _one_line_error(capsys, match)
    assert not (tmp_path / "ds" / "s").exists()  # nothing half-made blocks the rerun


def test_a_sequence_name_of_300_characters(tmp_path, capsys):

    bag = write_bag(tmp_path / "d.bag", n=10)
    for name, why in [("a" * 300, "is 300 characters, more than 100"), ("../up", "may hold only"), ("a b", "may hold only")]:
        assert main(["-q", "ingest", str(bag), "--calib", str(write_calib(tmp_path)), "--out", str(tmp_path / "ds"),
                     "--sequence", name]) == 2
        _one_line_error(capsys, why)
    assert not (tmp_path / "ds").exists() or not any((tmp_path / "ds").iterdir())


@pytest.mark.parametrize("edit,match", [
    (lambda d: d.update(split=["traj1"]), "'split' must map parts to lists of sequence names"),
    (lambda d: d.update(split={"test": [1]}), "'split' must map parts to lists of sequence names"),
    (lambda d: d.update(sequences=["traj1", "../other/seq"]), "sequence '../other/seq' may hold only"),
    (lambda d: d.update(sequences=["/etc"]), "sequence '/etc' may hold only"),
    (lambda d: d.update(sequences=["traj1", "traj1"]), "names a sequence twice"),
])
def test_a_malformed_dataset_json(bench, tmp_path, capsys, edit, match):
    ds = _copy_bench(bench, tmp_path)
    sub = _oracle_sub(tmp_path, ds)
    d = json.loads((ds / "dataset.json").read_text())
    edit(d)
    (ds / "dataset.json").write_text(json.dumps(d))
    _score_fails(capsys, sub, ds, "dataset.json", match)


@pytest.mark.parametrize("edit,match", [(lambda m: m.update(files=[1]), "'files' must map file names"),
                                        (lambda m: m.update(config="x"), "'config' must be a JSON object"),
                                        (lambda m: [1], "must be a JSON object")])
def test_a_malformed_manifest(bench, tmp_path, capsys, edit, match):
    ds = _copy_bench(bench, tmp_path)
    sub = _oracle_sub(tmp_path, ds)
    m = json.loads((ds / "traj2" / "manifest.json").read_text())
    out = edit(m)
    (ds / "traj2" / "manifest.json").write_text(json.dumps(out if out is not None else m))
    _score_fails(capsys, sub, ds, "manifest.json", match)


def test_a_zip_with_a_file_and_a_folder_of_one_name(bench, tmp_path, capsys):

    z = zip_submission(tmp_path / "z.zip", [("loops", b"x"), ("loops/traj1.csv", b"query,match,score\n")])
    expect_refused(bench, z, r"z.zip: entry 'loops' is both a file and a folder", tmp_path, capsys)


def test_an_empty_depth_npy(bench, tmp_path, capsys):
    buf = io.BytesIO()
    np.save(buf, np.zeros((0, 64), np.float32))
    sub = submission_with(tmp_path, {"depth/traj1/000000.npy": buf.getvalue()})
    expect_refused(bench, sub, r"000000.npy: a depth map is a non-empty 2-D image, got shape \(0, 64\)", tmp_path, capsys)


def test_output_paths_that_are_folders(bench, tmp_path, capsys):
    sub = _oracle_sub(tmp_path, bench)
    (tmp_path / "d").mkdir()
    _score_fails(capsys, sub, bench, "is a folder", extra=("--json", str(tmp_path / "d")))
    _score_fails(capsys, sub, bench, "is a folder, not a results database", extra=("--db", str(tmp_path / "d")))
    assert main(["leaderboard", "--reported", "leaderboard/reported", "--out", str(tmp_path / "d")]) == 2
    _one_line_error(capsys, "is a folder")
    assert main(["eval-traj", str(tmp_path / "t.tum"), str(tmp_path / "t.tum"), "--json", str(tmp_path / "d")]) == 2
    _one_line_error(capsys, "is a folder")


# ------------------------------------------------------------ 5. outputs that overwrite anything
def test_outputs_never_replace_ground_truth_an_index_or_another_file(bench, tmp_path, capsys):
    import sqlite3

    ds = _copy_bench(bench, tmp_path)
    sub = _oracle_sub(tmp_path, ds)
    poses = (ds / "traj2" / "poses.tum").read_bytes()
    _score_fails(capsys, sub, ds, "inside the dataset", extra=("--json", str(ds / "traj2" / "poses.tum")))
    assert (ds / "traj2" / "poses.tum").read_bytes() == poses
    index = (ds / "dataset.json").read_bytes()
    assert main(["leaderboard", "--reported", "leaderboard/reported", "--out", str(ds / "dataset.json")]) == 2
    _one_line_error(capsys, "inside the dataset")
    assert (ds / "dataset.json").read_bytes() == index
    (tmp_path / "notes.txt").write_text("mine")
    _score_fails(capsys, sub, ds, "notes.txt: exists and is not a score JSON", extra=("--json", str(tmp_path / "notes.txt")))
    assert (tmp_path / "notes.txt").read_text() == "mine"
    # another application's database is refused before anything is added to it
    other = tmp_path / "other_app.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE users (name TEXT)")
    con.commit()
    con.close()
    _score_fails(capsys, sub, ds, "other_app.sqlite: a SQLite database without thermalbench's schema marker",
                 extra=("--db", str(other)))
    con = sqlite3.connect(other)
    assert [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")] == ["users"]
    con.close()
    # the verb's own outputs are replaced, and --overwrite insists
    assert main(["score", str(sub), "--dataset", str(ds), "--json", str(tmp_path / "s.json")]) == 0
    assert main(["score", str(sub), "--dataset", str(ds), "--json", str(tmp_path / "s.json")]) == 0
    assert main(["score", str(sub), "--dataset", str(ds), "--json", str(tmp_path / "notes.txt"), "--overwrite"]) == 0
    assert json.loads((tmp_path / "notes.txt").read_text())["benchmark_config"] == "ltd-v2"
    for fmt in ("md", "latex", "csv", "html"):
        out = tmp_path / f"board.{fmt}"
        for _ in range(2):
            assert main(["leaderboard", "--reported", "leaderboard/reported", "--format", fmt, "--out", str(out)]) == 0
    capsys.readouterr()


# ------------------------------------------------------------ 6. integrity of the ground truth
@pytest.mark.parametrize("tamper", ["move", "flip", "delete"])
def test_tampered_ground_truth_is_not_scored(bench, tmp_path, capsys, tamper):
    ds = _copy_bench(bench, tmp_path)
    sub = _oracle_sub(tmp_path, ds)
    if tamper == "move":  # every pose 5 m east
        lines = [line.split() for line in (ds / "traj2" / "poses.tum").read_text().splitlines()]
        (ds / "traj2" / "poses.tum").write_text("".join(" ".join([p[0], f"{float(p[1]) + 5:.9f}", *p[2:]]) + "\n"
                                                        for p in lines))
        _score_fails(capsys, sub, ds, "poses.tum: its sha256 differs from the manifest's")
    elif tamper == "flip":  # one pose_valid flipped
        text = (ds / "traj2" / "frames.csv").read_text().splitlines()
        header = text[0].split(",")
        col = header.index("pose_valid")
        row = text[5].split(",")
        row[col] = "0" if row[col] == "1" else "1"
        text[5] = ",".join(row)
        (ds / "traj2" / "frames.csv").write_text("\n".join(text) + "\n")
        _score_fails(capsys, sub, ds, "frames.csv: its sha256 differs from the manifest's")
    else:
        (ds / "traj2" / "manifest.json").unlink()
        _score_fails(capsys, sub, ds, "manifest.json: missing, so the ground truth cannot be checked")
        assert main(["validate", str(sub), "--dataset", str(ds)]) == 2
        _one_line_error(capsys, "manifest.json: missing")


def test_ground_truth_digests_are_cached_by_size_mtime_and_inode(tmp_path):
    import os

    from thermalbench.fileio import sha256_cached, sha256_file

    f = tmp_path / "gt.bin"
    f.write_bytes(b"a" * 1000)
    assert sha256_cached(f) == sha256_file(f)
    st = f.stat()
    with open(f, "r+b") as h:  # the same size, and the mtime put back: a cached digest is served
        h.write(b"b")
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert sha256_cached(f) != sha256_file(f)  # served from the cache: proves the cache is used
    f.write_bytes(b"a" * 1000)  # a new mtime: hashed again
    assert sha256_cached(f) == sha256_file(f)


# ------------------------------------------------------------ 7. concurrency and cleanup
def _register_many(args: tuple[Path, int]) -> None:
    from thermalbench.dataset import register_sequences

    root, k = args
    for j in range(50):
        register_sequences(root, [f"p{k}_{j}"], {"train": [f"p{k}_{j}"]})


def test_concurrent_registrations_keep_every_sequence(tmp_path):
    # 8 processes x 50 registrations kept 51 of 400 names without the lock
    from concurrent.futures import ProcessPoolExecutor

    from thermalbench.dataset import read_dataset_json

    with ProcessPoolExecutor(8) as pool:
        list(pool.map(_register_many, [(tmp_path, k) for k in range(8)]))
    info = read_dataset_json(tmp_path)
    assert len(info.sequences) == 400 and len(info.split["train"]) == 400


def test_the_leaderboard_reads_without_the_write_lock(tmp_path):
    import sqlite3

    from thermalbench.harness.db import ResultsDbError, submissions


    db = tmp_path / "r.sqlite"
    record_one((db, 0))
    writer = sqlite3.connect(db, isolation_level=None)
    writer.execute("BEGIN IMMEDIATE")  # a long write in progress
    writer.execute("INSERT INTO meta VALUES ('x', 'y')")
    try:
        assert [s.report.meta.method for s in submissions(db)] == ["m0"]  # before the fix: 60 s, then an error
    finally:
        writer.execute("ROLLBACK")
        writer.close()
    fresh = tmp_path / "fresh.sqlite"
    fresh.write_bytes(b"")
    with pytest.raises(ResultsDbError, match="fresh.sqlite"):
        submissions(fresh)
    assert fresh.read_bytes() == b""  # a reader creates nothing


def test_errors_in_a_zip_name_the_entry_not_the_temporary_folder(bench, tmp_path, capsys):

    tum = tum_lines(bench, n=5, transform=lambda k, l: l[:1] + ["nan"] + l[2:] if k == 2 else l)
    z = zip_submission(tmp_path / "a.zip", [("trajectories/traj1.tum", tum.encode())])
    err = _score_fails(capsys, z, bench, "a.zip:trajectories/traj1.tum:3: non-finite value")
    assert "tb-submission" not in err


def test_stale_extraction_folders_are_removed_and_sigterm_cleans_up(bench, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time


    tmp = tmp_path / "tmp"
    tmp.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp / f"tb-submission-{int(dead.stdout)}-abc"
    (stale / "x").mkdir(parents=True)
    mine = tmp / f"tb-submission-{os.getpid()}-live"
    mine.mkdir()
    # a zip that takes a while to score: 200 depth maps
    entries = []
    for i in range(0, 100, 10):
        buf = io.BytesIO()
        np.save(buf, np.full((48, 64), 5.0, np.float32))
        entries.append((f"depth/traj1/{i:06d}.npy", buf.getvalue()))
    entries += [("trajectories/traj1.tum", tum_lines(bench).encode())]
    z = zip_submission(tmp_path / "slow.zip", entries)
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.Popen([sys.executable, "-m", "thermalbench", "score", str(z), "--dataset", str(bench)], env=env,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not [d for d in tmp.glob("tb-submission-*") if d not in (mine, stale)]:
        time.sleep(0.01)
    work = [d for d in tmp.glob("tb-submission-*") if d not in (mine, stale)]
    assert not stale.exists()  # removed on start: its process is gone
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:  # it finished before the signal: cleaned up normally
        assert not [d for d in tmp.glob("tb-submission-*") if d != mine]
    else:
        assert proc.returncode == 143 and "terminated" in err and "Traceback" not in err
    assert work and not any(d.exists() for d in work) and mine.exists()


# ------------------------------------------------------------ 8. silent successes
def test_an_ingest_without_one_ground_truth_pose_is_an_error(tmp_path, capsys):
    from dataclasses import replace

    from thermalbench.calib import Calib


    c = Calib.load(write_calib(tmp_path))
    replace(c, time_offsets_ns={**c.time_offsets_ns, "gnss": 3600 * 10**9}).save(tmp_path / "late.yaml")  # an hour off
    bag = write_bag(tmp_path / "d.bag", n=20)
    assert main(["-q", "ingest", str(bag), "--calib", str(tmp_path / "late.yaml"), "--out", str(tmp_path / "ds"),
                 "--sequence", "s"]) == 2
    _one_line_error(capsys, "none of the 20 thermal frames got a ground-truth pose", "do they overlap")
    assert not (tmp_path / "ds" / "s").exists()


def test_lidar_points_with_a_non_finite_time_are_dropped_and_counted():
    from thermalbench.io.decode import decode_cloud


    n = 10
    pts = {"x": np.arange(n, dtype=float), "y": np.ones(n), "z": np.ones(n), "t": np.linspace(0, 0.09, n)}
    pts["t"][4] = np.nan
    pts["t"][6] = np.inf
    pts["x"][8] = np.nan  # no return: dropped, not a defect
    layout = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("t", 16, "f8")]
    cl = decode_cloud(raw_message("sensor_msgs/msg/PointCloud2", cloud_msg(pts, layout, 24)))
    assert len(cl.points) == 7 and cl.dropped_nan == 1 and cl.dropped_bad == 2 and np.isfinite(cl.points).all()


def test_training_never_falls_back_to_test_sequences(tmp_path, caplog):
    from thermalbench.dataset import Dataset, train_sequences, write_dataset_json
    from thermalbench.errors import DatasetError

    write_dataset_json(tmp_path, ["a", "b", "c"], {"test": ["c"]})
    ds = Dataset(tmp_path)
    with caplog.at_level("WARNING"):
        assert train_sequences(ds) == ["a", "b"]
    assert "no train split; training on the 2 sequences outside its test and val splits" in caplog.text
    with pytest.raises(DatasetError, match="c in the test split; methods never train on test sequences"):
        train_sequences(ds, ["a", "c"])
    write_dataset_json(tmp_path, ["c"], {"test": ["c"]})
    with pytest.raises(DatasetError, match="nothing to train on"):
        train_sequences(Dataset(tmp_path))
