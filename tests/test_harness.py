"""The benchmark harness: submission format, validation (every bad-input branch), scoring with golden
values on a constructed dataset, the results database, eval-traj."""

from __future__ import annotations

import io
import json
import sqlite3
import zipfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import yaml

from thermalbench.cli import main
from thermalbench.errors import SubmissionError
from thermalbench.harness.config import load_benchmark_config
from thermalbench.harness.db import submissions
from thermalbench.harness.score import score_submission

from .helpers import (
    LAP,
    META,
    expect_refused,
    gt_depth,
    make_bench,
    oracle_submission,
    realdata,
    record_one,
    score_report,
    submission_with,
    tum_lines,
    zip_submission,
)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return make_bench(tmp_path_factory.mktemp("bench_ds"))






# ------------------------------------------------------------------ golden
def test_oracle_submission_golden_values(bench, tmp_path):
    sub = oracle_submission(bench, tmp_path)
    res = score_submission(sub, bench, "ltd-v1", db=tmp_path / "r.sqlite", json_out=tmp_path / "r.json").result
    t = res["trajectory"]["traj1"]
    # Sim(3) undoes the half scale, rotation and shift: no error beyond the TUM file's 9 decimals,
    # scale 2, all 595 poses paired
    assert t["ate_rmse_m"] < 1e-8 and t["rpe_trans_m_rmse"] < 1e-8 and t["scale"] == pytest.approx(2.0)
    assert t["completeness"] == 1.0 and t["pairs"] == 2 * LAP - 5
    d = res["depth"]["traj1"]
    # median scaling undoes the factor 2 on every image: AbsRel 0, all pixels within 1.25
    assert d["abs_rel"] < 1e-6 and d["a1"] == 1.0 and d["images"] == 10 and d["completeness"] == 1.0
    assert d["scale_ratio_median"] == pytest.approx(0.5) and d["scale_ratio_std"] < 1e-6
    lp = res["loops"]["traj1"]
    # one same-direction event (lap 2 over lap 1) found by the true detection; the other is false;
    # 21 query keyframes: 300..585 over lap 1, and 285, 9.4 m from frame 0 as the circle closes (one
    # run with 300: the same event); the true detection at frame 400 covers keyframe 405 only
    assert (lp["gt_events"], lp["detected_events"], lp["false_detections"]) == (1, 1, 1)
    assert lp["precision"] == 0.5 and lp["gt_queries"] == 21 and lp["recall"] == pytest.approx(1 / 21)
    assert lp["max_recall_at_100p"] == pytest.approx(1 / 21) and lp["auc"] == pytest.approx(1 / 21)
    assert lp["max_f1"] == pytest.approx(2 * (1 / 21) / (1 + 1 / 21))
    assert res["average"]["trajectory"]["ate_rmse_m"] < 1e-8 and res["average"]["loops"]["gt_events"] == 1
    assert res["benchmark_config"] == "ltd-v1" and res["metric_version"] and res["config"]["trajectory"]["align"] == "sim3"
    assert res["efficiency"] == {"fps": None, "memory_mb": None, "hardware": None, "resolution": None, "precision": None,
                                 "mode": None, "source": "declared"}
    assert res["format"] == "thermalbench-score" and res["format_version"] == 1
    assert len(res["trajectory"]["traj1"]["track"]["gt"]) == 400  # thinned for the plots
    assert json.loads((tmp_path / "r.json").read_text())["trajectory"]["traj1"]["scale"] == pytest.approx(2.0)
    rows = submissions(tmp_path / "r.sqlite")
    assert len(rows) == 1 and rows[0].report.meta.method == "oracle" and rows[0].report.depth["traj1"].a1 == 1.0
    con = sqlite3.connect(tmp_path / "r.sqlite")
    assert con.execute("SELECT value FROM metrics WHERE task='depth' AND sequence='traj1' AND key='a1'").fetchone()[0] == 1.0


def test_png_depth_zip_and_cli(bench, tmp_path, capsys):
    sub = oracle_submission(bench, tmp_path, depth="png", loops=False)
    archive = tmp_path / "sub.zip"
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(sub.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(sub))
    assert main(["validate", str(archive), "--dataset", str(bench)]) == 0
    assert "valid" in capsys.readouterr().out
    assert main(["score", str(archive), "--dataset", str(bench), "--json", str(tmp_path / "s.json")]) == 0
    res = json.loads((tmp_path / "s.json").read_text())
    assert res["depth"]["traj1"]["abs_rel"] < 1e-3 and "loops" not in res["average"]


def test_metric_depth_is_not_median_scaled(bench, tmp_path):
    sub = oracle_submission(bench, tmp_path, loops=False)
    meta = dict(META, depth_is_metric=True)
    (sub / "meta.yaml").write_text(yaml.safe_dump(meta))
    d = score_submission(sub, bench).result["depth"]["traj1"]
    # predictions twice the truth, unscaled, clamped to 80 m: the metrics computed here by hand
    want_abs, want_a1 = [], []
    for i in range(0, 100, 10):
        g = gt_depth(i).astype(np.float64)
        g = g[(g > 1e-3) & (g < 80)]
        p = np.minimum(2 * g, 80.0)
        want_abs.append(np.mean(np.abs(p - g) / g))
        want_a1.append(np.mean(np.maximum(p / g, g / p) < 1.25))
    assert d["scaling"] == "none"
    assert d["abs_rel"] == pytest.approx(np.mean(want_abs), rel=1e-6) and d["a1"] == pytest.approx(np.mean(want_a1))
    assert 0.7 < d["abs_rel"] < 0.9  # not 1: pixels beyond 40 m are capped at 80 m


# ------------------------------------------------------------- bad input




def test_archive_attacks(bench, tmp_path, capsys):
    expect_refused(bench, zip_submission(tmp_path / "a.zip", [("../evil.txt", b"x")]), "points outside the submission", tmp_path, capsys)
    expect_refused(bench, zip_submission(tmp_path / "b.zip", [("/abs/evil.txt", b"x")]), "points outside the submission", tmp_path, capsys)
    expect_refused(bench, zip_submission(tmp_path / "c.zip", [], symlink="trajectories/traj1.tum"), "is a symlink", tmp_path, capsys)
    expect_refused(bench, zip_submission(tmp_path / "d.zip", [("trajectories/traj1.tum", b"\0" * 20_000_000)]), "zip bomb", tmp_path, capsys)
    assert not (tmp_path / "evil.txt").exists() and not Path("/abs/evil.txt").exists()
    good = zip_submission(tmp_path / "e.zip", [("trajectories/traj1.tum", b"1 0 0 0 0 0 0 1\n")])
    data = good.read_bytes()
    (tmp_path / "trunc.zip").write_bytes(data[: len(data) // 2])
    expect_refused(bench, tmp_path / "trunc.zip", "not a zip archive or a folder", tmp_path, capsys)
    # the file-count limit, from a config file
    cfg = yaml.safe_load((Path(__file__).parents[1] / "thermalbench" / "configs" / "ltd-v1.yaml").read_text())
    cfg["submission"]["max_files"] = 2
    (tmp_path / "tight.yaml").write_text(yaml.safe_dump(cfg))
    many = zip_submission(tmp_path / "f.zip", [(f"loops/x{i}.csv", b"query,match,score\n") for i in range(3)])
    with pytest.raises(SubmissionError, match="more than the limit of 2"):
        score_submission(many, bench, str(tmp_path / "tight.yaml"))






@pytest.mark.parametrize("case,match", [
    ("nan", r"traj1.tum:3: non-finite value"),
    ("quat", r"traj1.tum:2: quaternion norm 2.000000 is not 1"),
    ("stamp", r"pose 4 \(stamp .*\) matches no frame of traj1 within 1 ms"),
    ("unsorted", r"traj1.tum:3: timestamp .* is not after the previous one"),
    ("too_many", r"traj2.txt: frame 200 is beyond the sequence's 200 frames"),
    ("unknown_seq", r"unknown sequence\(s\) trajectory9"),
    ("depth_size", r"000000.npy: shape 50x48 does not have the camera's aspect ratio \(64x48\)"),
    ("depth_nan", r"000010.npy: 1 NaN/inf values"),
    ("depth_dtype", r"000000.png: depth PNG must be single-channel uint16"),
    ("loop_range", r"traj1.csv:2: frame index out of range 0..599"),
    ("loop_header", r"traj1.csv:1: the header must be query,match,score"),
    ("empty", r"empty submission"),
    ("meta", r"meta.yaml: missing key\(s\) inputs"),
])
def test_bad_submissions(bench, tmp_path, capsys, case, match):
    import cv2

    files: dict[str, str | bytes] = {}
    meta = None
    if case == "nan":
        files["trajectories/traj1.tum"] = tum_lines(bench, n=5, transform=lambda k, l: l[:1] + ["nan"] + l[2:] if k == 2 else l)
    elif case == "quat":
        files["trajectories/traj1.tum"] = tum_lines(
            bench, n=5, transform=lambda k, l: l[:4] + [str(2 * float(x)) for x in l[4:]] if k == 1 else l)
    elif case == "stamp":
        from decimal import Decimal

        files["trajectories/traj1.tum"] = tum_lines(  # 5 ms after the frame: beyond the 1 ms tolerance
            bench, n=5, transform=lambda k, l: [str(Decimal(l[0]) + Decimal("0.005"))] + l[1:] if k == 3 else l)
    elif case == "unsorted":
        lines = tum_lines(bench, n=5).splitlines()
        lines[1], lines[2] = lines[2], lines[1]
        files["trajectories/traj1.tum"] = "\n".join(lines) + "\n"
    elif case == "too_many":
        files["trajectories/traj2.txt"] = "".join("1 0 0 0 0 1 0 0 0 0 1 0\n" for _ in range(201))
    elif case == "unknown_seq":
        files["loops/trajectory9.csv"] = "query,match,score\n"
    elif case == "depth_size":
        buf = io.BytesIO()
        np.save(buf, np.ones((48, 50), np.float32))
        files["depth/traj1/000000.npy"] = buf.getvalue()
    elif case == "depth_nan":
        a = np.ones((48, 64), np.float32)
        a[3, 3] = np.nan
        buf = io.BytesIO()
        np.save(buf, a)
        files["depth/traj1/000010.npy"] = buf.getvalue()
    elif case == "depth_dtype":
        files["depth/traj1/000000.png"] = cv2.imencode(".png", np.ones((48, 64), np.uint8))[1].tobytes()
    elif case == "loop_range":
        files["loops/traj1.csv"] = "query,match,score\n600,10,1.0\n"
    elif case == "loop_header":
        files["loops/traj1.csv"] = "q,m,s\n"
    elif case == "meta":
        meta = {k: v for k, v in META.items() if k != "inputs"}
        files["loops/traj1.csv"] = "query,match,score\n"
    expect_refused(bench, submission_with(tmp_path, files, meta), match, tmp_path, capsys)


def test_a_trajectory_with_under_3_matched_poses_is_scored_untracked(bench, tmp_path, capsys):
    # before 2026-12-16 this was an error and the run got no row (ORB-SLAM3 on RGB never initialised on the
    # 120 s drive); the paper's tables show such runs as "-"
    from thermalbench.harness.leaderboard import write_leaderboard

    sub = submission_with(tmp_path, {"trajectories/traj1.tum": tum_lines(bench, n=2), "trajectories/traj2.tum": ""})
    res = score_submission(sub, bench, db=tmp_path / "r.sqlite", json_out=tmp_path / "r.json")
    t = res.result["trajectory"]
    assert t["traj1"]["failed"].startswith("only 2 estimated poses within 10 ms") and "ate_rmse_m" not in t["traj1"]
    assert (t["traj1"]["estimated_poses"], t["traj1"]["matched_poses"]) == (2, 2)
    assert t["traj1"]["completeness"] == pytest.approx(2 / (2 * LAP - 5))
    assert t["traj2"]["matched_poses"] == 0 and t["traj2"]["completeness"] == 0.0
    assert res.result["average"]["trajectory"] == {"completeness": pytest.approx(1 / (2 * LAP - 5)),
                                                   "estimated_poses": 2, "matched_poses": 2}
    assert "trajectory traj2: untracked (0 of 0 estimated poses matched), completeness 0.000" in res.summary()
    back = submissions(tmp_path / "r.sqlite")[0].report
    assert set(back.untracked) == {"traj1", "traj2"} and back.trajectory == {}
    board = write_leaderboard(tmp_path / "b.md", "md", db=tmp_path / "r.sqlite").path.read_text()
    assert "| oracle 1 | - | - | - | - | - | - |" in board, board
    # a run untracked on traj2 averages over traj1 alone: not compared (bolded) with one over both
    both = oracle_submission(bench, tmp_path / "both", depth=None, loops=False)
    score_submission(both, bench, db=tmp_path / "r2.sqlite")
    (tmp_path / "s" / "trajectories" / "traj1.tum").write_text(tum_lines(bench))
    score_submission(sub, bench, db=tmp_path / "r2.sqlite")
    rows = write_leaderboard(tmp_path / "b2.md", "md", db=tmp_path / "r2.sqlite").path.read_text().splitlines()
    traj1_only = next(ln for ln in rows if ln.startswith("| oracle 1 | 0.000") and "| - | - |" in ln)
    assert traj1_only.endswith("| 0.000 | 0.000 |"), traj1_only  # its average: not bold beside the other's


def test_unknown_config_is_an_error(bench, tmp_path):
    from thermalbench.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown benchmark config .ltd-v9.; shipped: ltd-v1, ltd-v2"):
        load_benchmark_config("ltd-v9")


# ------------------------------------------------------------------- db




def test_concurrent_scorers_lose_nothing(tmp_path):
    db = tmp_path / "c.sqlite"
    with ProcessPoolExecutor(4) as pool:
        ids = list(pool.map(record_one, [(db, k) for k in range(16)]))
    assert sorted(ids) == list(range(1, 17))
    rows = submissions(db)
    assert sorted(r.report.meta.method for r in rows) == sorted(f"m{k}" for k in range(16))
    from thermalbench.harness.db import _flatten

    con = sqlite3.connect(db)
    assert con.execute("SELECT COUNT(*) FROM metrics").fetchone()[0] == 16 * len(_flatten(score_report(0)))


def test_a_database_another_scorer_is_creating_is_not_refused(tmp_path):
    # the race CI hit: one scorer has made the file (WAL header written) but not yet committed the schema;
    # a second scorer must wait for the lock and use it, not call it another application's database
    from thermalbench.harness.db import check_results_db, connect

    db = tmp_path / "fresh.sqlite"
    con = sqlite3.connect(db, isolation_level=None)
    con.execute("PRAGMA journal_mode=WAL")
    con.close()
    assert db.stat().st_size > 0
    check_results_db(db)
    with connect(db) as c:
        assert c.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone() is not None


def test_a_database_locked_past_the_timeout_says_so(tmp_path):
    from thermalbench.harness.db import ResultsDbError, connect

    db = tmp_path / "l.sqlite"
    record_one((db, 0))
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # another writer that does not let go
    try:
        with pytest.raises(ResultsDbError, match=r"l.sqlite: the results database stayed locked by another writer for 0.2 s"):
            with connect(db, timeout_s=0.2):
                pass
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    garbage = tmp_path / "g.sqlite"
    garbage.write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(ResultsDbError, match="g.sqlite: not a thermalbench results database"):
        with connect(garbage):
            pass


@pytest.mark.realdata
def test_eval_traj_cli_kitti_and_json(tmp_path, capsys):

    root = realdata("kitti_odom_eval")
    out = tmp_path / "m.json"
    assert main(["eval-traj", str(root / "gt" / "09.txt"), str(root / "example_0" / "09.txt"), "--format", "kitti",
                 "--json", str(out)]) == 0
    m = json.loads(out.read_text())
    assert m["ate_rmse_m"] == pytest.approx(8.3866, abs=1e-4) and "ATE (sim3) rmse 8.3866" in capsys.readouterr().out
    assert main(["eval-traj", str(root / "gt" / "09.txt"), str(tmp_path / "none.txt"), "--format", "kitti"]) == 2
    assert "none.txt: cannot read" in capsys.readouterr().err
    assert main(["eval-traj", "a", "b", "--align", "7dof"]) == 2


@pytest.mark.realdata
def test_plots_of_trajectories_pr_curves_and_depth_ranges(bench, tmp_path, capsys):
    import cv2


    root = realdata("kitti_odom_eval")
    out = tmp_path / "traj.png"
    assert main(["plot", "traj", str(root / "gt" / "09.txt"), str(root / "example_0" / "09.txt"), "--format", "kitti",
                 "--out", str(out)]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 300 and img.std() > 10  # a drawn figure, not a blank one
    sub = oracle_submission(bench, tmp_path)
    res_json = tmp_path / "r.json"
    score_submission(sub, bench, json_out=res_json)
    assert json.loads(res_json.read_text())["loops"]["traj1"]["pr_curve"]["precision"] == [1.0, 0.5]
    for kind in ("pr", "depth-range"):
        assert main(["plot", kind, str(res_json), "--out", str(tmp_path / f"{kind}.png")]) == 0
        assert cv2.imread(str(tmp_path / f"{kind}.png")) is not None
    assert main(["plot", "pr", str(tmp_path / "traj.png"), "--out", str(tmp_path / "x.png")]) == 2
    assert "not a readable score JSON" in capsys.readouterr().err
    assert main(["plot", "bogus", "a", "--out", str(tmp_path / "x.png")]) == 2


def test_ltd_v2_states_the_whole_loop_protocol_with_ltd_v1s_numbers():
    import dataclasses

    from thermalbench.metrics.loops import LoopProtocol

    v1, v2 = load_benchmark_config("ltd-v1"), load_benchmark_config("ltd-v2")
    assert v2.loops == v1.loops == LoopProtocol()  # ltd-v1 left three settings to these same defaults
    text = (Path(__file__).resolve().parents[1] / "thermalbench" / "configs" / "ltd-v2.yaml").read_text()
    for f in dataclasses.fields(LoopProtocol):
        assert f"\n  {f.name}: " in text, f.name  # written out, not left to the code
    assert dataclasses.replace(v2, name="ltd-v1", description=v1.description) == v1  # and nothing else changed


def test_scoring_reads_loops_csv_made_with_the_protocol_and_refuses_another(bench, tmp_path):
    import shutil

    from thermalbench.cli import main
    from thermalbench.errors import DatasetError

    ds = tmp_path / "ds"
    shutil.copytree(bench, ds)
    sub = oracle_submission(ds, tmp_path, depth=None)
    fresh = score_submission(sub, ds).result["loops"]["traj1"]  # no loops.csv: labelled from poses.tum
    assert main(["loops", str(ds / "traj1")]) == 0  # the default config's protocol
    assert score_submission(sub, ds).result["loops"]["traj1"] == fresh
    assert main(["loops", str(ds / "traj1"), "--radius", "3"]) == 0
    with pytest.raises(DatasetError, match=r"loops.csv: labelled with another loop protocol than ltd-v2's: "
                                           r"radius_m 3.0 \(needs 10.0\); run `thermalbench loops .*traj1 --config ltd-v2`"):
        score_submission(sub, ds)
