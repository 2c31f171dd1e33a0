"""The hostile-input probe of 2026-12-22 (issue 35): the regressions and tracebacks it found, each a case that
failed before its fix and now ends in one line on stderr and exit 2, with nothing written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from thermalbench.cli import main

from .helpers import make_bench, oracle_submission, tum_lines, two_drive_plan, write_bag, write_calib

BIG_STAMP = "9" * 5000 + ".0"  # more digits than int() reads (4300): a ValueError from the fast stamp parser


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    root = tmp_path_factory.mktemp("probe")
    return make_bench(root / "bench")


def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("thermalbench: error:") and "Traceback" not in err, err
    assert len(err) < 600, err  # the offending value is shown cut short
    for n in needles:
        assert n in err, (n, err)
    return err


def _big_stamp_tum(bench: Path, path: Path) -> Path:
    lines = tum_lines(bench, "traj2").splitlines()
    lines[3] = " ".join([BIG_STAMP, *lines[3].split()[1:]])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def _cases(bench: Path, tmp: Path) -> dict[str, tuple[list[str], tuple[str, ...], Path | None]]:
    """name -> (argv, what the error says, a path that must not exist afterwards)."""
    sub = oracle_submission(bench, tmp / "o")
    _big_stamp_tum(bench, sub / "trajectories" / "traj2.tum")
    est = _big_stamp_tum(bench, tmp / "est.tum")
    gt = tmp / "gt.tum"
    gt.write_text(tum_lines(bench, "traj2"))
    (tmp / "folder").mkdir()
    (tmp / "afile").write_text("mine")
    big = ("est.tum:4", "outside the int64 nanosecond range", "(5002 characters)")
    return {
        "score-big-stamp": (["score", str(sub), "--dataset", str(bench)], ("traj2.tum:4", "(5002 characters)"), None),
        "eval-traj-big-stamp": (["eval-traj", str(gt), str(est)], big, None),
        "eval-traj-nan-tolerance": (["eval-traj", str(gt), str(gt), "--max-time-diff-ms", "nan"],
                                    ("--max-time-diff-ms", "nan"), None),
        "eval-traj-negative-tolerance": (["eval-traj", str(gt), str(gt), "--max-time-diff-ms", "-1"],
                                         ("--max-time-diff-ms",), None),
        "plot-unknown-suffix": (["plot", "traj", str(gt), str(gt), "--out", str(tmp / "x.xyz")],
                                ("x.xyz", ".png, .pdf or .svg"), tmp / "x.xyz"),
        "plot-into-a-folder": (["plot", "traj", str(gt), str(gt), "--out", str(tmp / "folder")],
                               ("folder", "is a folder"), None),
        "dump-config-into-a-folder": (["dump-config", "ingest", str(tmp / "folder")], ("folder", "is a folder"), None),
        "dump-calib-into-a-folder": (["dump-config", "calib", str(tmp / "folder")], ("folder", "is a folder"), None),
    }


CASES = ["score-big-stamp", "eval-traj-big-stamp", "eval-traj-nan-tolerance", "eval-traj-negative-tolerance",
         "plot-unknown-suffix", "plot-into-a-folder", "dump-config-into-a-folder", "dump-calib-into-a-folder"]


@pytest.mark.parametrize("case", CASES)
def test_the_probes_cases_are_one_line_errors(bench, tmp_path, capsys, case):
    argv, needles, absent = _cases(bench, tmp_path)[case]
    capsys.readouterr()
    assert main(argv) == 2
    _one_line_error(capsys, *needles)
    if absent is not None:
        assert not absent.exists()
    assert list((tmp_path / "folder").iterdir()) == []


def test_a_score_against_the_private_ground_truth_with_a_big_stamp(served, tmp_path, capsys):  # noqa: F811
    gt, _, _ = served
    from thermalbench.dataset import Dataset

    sub = oracle_submission(gt, tmp_path / "o", depth=None, loops=False)
    lines = (sub / "trajectories" / "traj2.tum").read_text().splitlines()
    lines[3] = " ".join([BIG_STAMP, *lines[3].split()[1:]])
    (sub / "trajectories" / "traj2.tum").write_text("\n".join(lines) + "\n")
    assert Dataset(gt).sequences
    assert main(["score", str(sub), "--gt", str(gt)]) == 2
    _one_line_error(capsys, "traj2.tum:4")


def test_ingest_into_a_file_is_refused_before_anything_is_read(tmp_path, capsys):
    bag = write_bag(tmp_path / "d.bag", n=20)
    (tmp_path / "out").write_text("mine")
    assert main(["-q", "ingest", str(bag), "--calib", str(write_calib(tmp_path)), "--out", str(tmp_path / "out"),
                 "--sequence", "s"]) == 2
    _one_line_error(capsys, "out: not a folder; ingest --out is the dataset folder")
    assert (tmp_path / "out").read_text() == "mine"


def test_ingest_into_a_folder_whose_dataset_json_is_another_programs_writes_nothing(tmp_path, capsys):
    bag = write_bag(tmp_path / "d.bag", n=20)
    out = tmp_path / "ds"
    out.mkdir()
    (out / "dataset.json").write_text('{"name": "not ours", "version": 3}')
    assert main(["-q", "ingest", str(bag), "--calib", str(write_calib(tmp_path)), "--out", str(out),
                 "--sequence", "s"]) == 2
    _one_line_error(capsys, "dataset.json: 'format' must be 'thermalbench-dataset' (not a thermalbench dataset's index)")
    assert sorted(p.name for p in out.iterdir()) == ["dataset.json"]


def test_lidar_point_times_of_random_bytes_neither_crash_odometry_nor_move_a_stamp():
    """Huge finite per-point times (random payload bytes) were an OverflowError in the fusion's odometry; they are
    no time (NaN), as a NaN time is, so the sweep keeps its stamp."""
    from thermalbench.groundtruth.lidar_odometry import deskew_to_end
    from thermalbench.io.decode import MAX_POINT_DT_S, sane_point_times

    t = np.array([0.0, 0.05, 1e300, -3e38, np.inf, np.nan, 0.09, MAX_POINT_DT_S, -MAX_POINT_DT_S * 1.01])
    got = sane_point_times(t)
    assert np.array_equal(np.isnan(got), [False, False, True, True, True, True, False, False, True])
    from thermalbench.geometry import Trajectory, make_transform

    stamps = np.array([0, 10**9], np.int64)
    traj = Trajectory(stamps, np.stack([np.eye(4), make_transform(np.eye(3), [1.0, 0, 0])]))
    pts = np.zeros((4, 6), np.float32)
    pts[:, 5] = [0.0, 0.05, 3e38, 0.1]
    moved, end = deskew_to_end(pts, 100_000_000, traj, 2 * 10**9)
    assert end == 100_000_000 + round(float(np.float32(0.1)) * 1e9) and np.isfinite(moved).all()


def test_a_plan_with_a_missing_recording_ingests_nothing_and_a_rerun_resumes_per_drive(tmp_path, capsys):
    plan = two_drive_plan(tmp_path, second_bag=False)
    out = tmp_path / "ds"
    argv = ["-q", "ingest", "--plan", str(plan), "--out", str(out)]
    assert main(argv) == 2
    _one_line_error(capsys, "plan.yaml: drives[1] (test_01):", "b.bag does not exist; no drive was ingested")
    assert not out.exists()
    # the first drive finished by a run of its own (an array task, or a run killed before the second drive)
    assert main([*argv, "--only", "train_01"]) == 0
    first = (out / "train_01" / "manifest.json").read_bytes()
    write_bag(tmp_path / "b.bag", n=30)
    assert main(argv) == 0  # before: "train_01 already exists; pass --resume"
    from thermalbench.dataset import Dataset

    ds = Dataset(out)
    assert ds.sequences == ["train_01", "test_01"] and len(ds.sequence("test_01")) == 30
    assert main(argv) == 0  # a third run: both drives checked against their inputs and kept
    assert Dataset(out).sequences == ["train_01", "test_01"]
    import json

    assert json.loads((out / "train_01" / "manifest.json").read_bytes())["files"] == json.loads(first)["files"]


def test_a_cli_score_of_held_out_sequences_says_its_json_holds_their_ground_truth_and_no_track_leaves_it_out(
        served, tmp_path, caplog):
    import json

    gt, good, _ = served
    assert main(["score", good, "--gt", str(gt), "--json", str(tmp_path / "s.json")]) == 0
    err = [r.getMessage() for r in caplog.records if "ground-truth track" in r.getMessage()]
    assert len(err) == 1 and "JSON holds the aligned ground-truth track of held-out sequence(s) traj1, traj2" in err[0]
    caplog.clear()
    assert json.loads((tmp_path / "s.json").read_text())["trajectory"]["traj1"]["track"]["gt"]
    assert main(["score", good, "--gt", str(gt), "--json", str(tmp_path / "n.json"), "--no-track"]) == 0
    assert not [r for r in caplog.records if "ground-truth track" in r.getMessage()]
    doc = json.loads((tmp_path / "n.json").read_text())
    assert doc["trajectory"]["traj1"]["track"] == {} and doc["trajectory"]["traj1"]["ate_rmse_m"] >= 0


@pytest.mark.parametrize("absolute", [False, True])
def test_one_garbage_point_time_does_not_change_how_a_sweeps_times_are_read(absolute):
    from thermalbench.io.decode import decode_cloud

    from .helpers import cloud_msg, raw_message

    n = 50
    stamp = 1_000_000_000_000_000_000
    t = np.linspace(0, 0.09, n) + (stamp / 1e9 if absolute else 0.0)
    t[7] = 3e38  # random payload bytes: a huge finite time
    pts = {"x": np.arange(n, dtype=float), "y": np.ones(n), "z": np.ones(n), "t": t}
    layout = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("t", 16, "f8")]
    cl = decode_cloud(raw_message("sensor_msgs/msg/PointCloud2", cloud_msg(pts, layout, 24)))  # stamped 1e18 ns
    assert len(cl.points) == n - 1 and cl.dropped_bad == 1
    assert np.allclose(cl.points[:, 5], np.delete(np.linspace(0, 0.09, n), 7), atol=1e-6)


def test_a_zip_whose_top_folder_holds_a_folder_of_its_own_name(bench, tmp_path, capsys):
    """``trajectories/meta.yaml`` and ``trajectories/trajectories/traj2.tum``: the archive of a folder named
    trajectories. Moving its top folder's entries up crashed (ENOTEMPTY); it is that folder's submission."""
    import zipfile

    import yaml

    from .helpers import META

    z = tmp_path / "t.zip"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("trajectories/meta.yaml", yaml.safe_dump(META))
        zf.writestr("trajectories/trajectories/traj2.tum", tum_lines(bench, "traj2"))
    assert main(["validate", str(z), "--dataset", str(bench)]) == 0
    assert "1 trajectory" in capsys.readouterr().out


def test_lidar_odometry_over_sweeps_with_garbage_point_times_keeps_their_stamps():
    """register_sweeps (the fusion's KISS-ICP pass) raised OverflowError on a huge finite point time."""
    from thermalbench.groundtruth.lidar_odometry import register_sweeps

    rng = np.random.default_rng(3)
    sweeps = []
    for k in range(3):
        pts = np.zeros((2000, 6), np.float32)
        pts[:, :3] = rng.uniform(-30, 30, (2000, 3))
        pts[:, 5] = np.linspace(0, 0.099, 2000)
        pts[17, 5] = 3.0e38  # finite, and no time a point of a sweep can have
        sweeps.append((k, 10**18 + k * 100_000_000, pts))
    odo = register_sweeps(sweeps, has_time=True)
    assert odo.stamps_ns.tolist() == [10**18 + k * 100_000_000 + round(float(np.float32(0.099)) * 1e9)
                                      for k in range(3)]
    assert np.isfinite(odo.poses).all()


def test_a_sweep_whose_every_point_was_dropped_is_an_empty_file():
    """Every point of a sweep dropped (garbage times): the memoryview of no points could not be cast, and the ingest
    crashed in its writer."""
    from thermalbench.dataset import lidar_files

    ((rel, data),) = lidar_files(7, np.zeros((0, 6), np.float32))
    assert rel.endswith("000007.bin") and bytes(data) == b""
