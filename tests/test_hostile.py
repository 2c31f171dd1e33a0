"""Hostile and broken input (issue 16): each case is a way a stranger's file could hang the harness, blow up
its memory, crash it with a traceback, inject into its tables, overwrite what it must not, or make it lie.
Every case here failed before its fix; each now ends in one line on stderr and exit 2 (or a clear,
recorded result), and nothing outside the output changes."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
import yaml

from thermalbench.cli import main
from thermalbench.errors import ConfigError
from thermalbench.geometry import PoseFileError, format_stamp, read_kitti, read_tum, write_tum

from .test_harness import META, _expect, _sub_with, _tum_lines, make_bench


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
    tum = _tum_lines(bench, n=20, transform=lambda k, l: l[:col] + ["1e308"] + l[col + 1:] if k == 7 else l)
    sub = _sub_with(tmp_path, {"trajectories/traj1.tum": tum})
    _expect(bench, sub, r"traj1.tum:8: coordinate 1e\+308 m is outside the physical range", tmp_path, capsys)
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
    sub = _sub_with(tmp_path, {"depth/traj1/000000.png": _png_header_only(20000, 15000)})
    _expect(bench, sub, r"000000.png: shape 20000x15000 is larger than the camera's 64x48 \(refused before decoding\)",
            tmp_path, capsys)
    big = io.BytesIO()
    np.lib.format.write_array_header_1_0(big, {"descr": "<f4", "fortran_order": False, "shape": (150000, 200000)})
    (tmp_path / "n").mkdir()
    sub = _sub_with(tmp_path / "n", {"depth/traj1/000000.npy": big.getvalue()})
    _expect(bench, sub, r"000000.npy: shape 200000x150000 is larger than the camera's", tmp_path, capsys)


@pytest.mark.parametrize("where", ["meta", "calib", "ingest-config"])
def test_yaml_alias_bombs_are_refused(bench, tmp_path, capsys, where):
    # "billion laughs": nine levels of nine aliases expand to 9**9 strings when copied or serialised
    # (2.5-2.9 GB, then MemoryError or a hang)
    bomb = "a: &a [x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"{c}: &{c} [*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    if where == "meta":
        sub = _sub_with(tmp_path, {"loops/traj1.csv": "query,match,score\n"})
        (sub / "meta.yaml").write_text(yaml.safe_dump(META) + bomb)
        _expect(bench, sub, r"meta.yaml: not valid YAML: .*alias \*a is not allowed", tmp_path, capsys)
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
    sub = _sub_with(tmp_path, {"loops/traj1.csv": "query,match,score\n"}, meta={**META, "version": "(reported)"})
    _expect(bench, sub, r"meta.yaml: version may not contain '\(reported\)'", tmp_path, capsys)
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
    sub = _sub_with(tmp_path, {"loops/traj1.csv": "query,match,score\n"}, meta={**META, key: value})
    _expect(bench, sub, match, tmp_path, capsys)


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
