"""``thermalbench reproduce`` on the tiny preset: every stage of the real graph, the tables and the report, a rerun
from the cache, kill -9 during a training stage, a local Ray cluster, and the errors of bad input."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from thermalbench.cli import main
from thermalbench.reproduce import reproduce
from thermalbench.reproduce.benchmark import DEPTH_SEQUENCES, TEST_TRAJECTORIES, select_runs
from thermalbench.reproduce.report import EXTENSIONS, TABLES

pytestmark = pytest.mark.slow
LABEL = "synthetic-ltd/tiny"
THREADS = 1  # the same in every run compared here: tables are identical at the same intra-op thread count


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The whole tiny reproduction, every registered method (about 6 minutes on 2 cores)."""
    pytest.importorskip("torch", reason="the methods need the learn extra")
    out = tmp_path_factory.mktemp("tiny")
    res = reproduce("synthetic-ltd", "tiny", out, jobs=2, threads=THREADS)
    assert res.ok, res.summary()
    return out


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_tiny_covers_every_registered_method(tiny: Path) -> None:
    from baselines import registry

    runs = select_runs(None, variants=False)
    assert {r.method for r in runs} == set(registry.names())
    doc = _summary(tiny)
    assert {s["status"] for s in doc["stages"].values()} <= {"done", "cached"}
    for name, s in doc["stages"].items():
        assert s["seconds"] is not None and s["seconds"] >= 0, name
    labelled = {label.rsplit(" [", 1)[0]: fig for label, fig in doc["figures"].items()}
    tables = {stem: (tiny / "tables" / f"{stem}.md").read_text() for stem in TABLES}
    for run in runs:
        cls = registry.get(run.method)
        (display,) = _display_names(tiny, run.name)
        fig = labelled[display]
        row = f"| {display} [{LABEL}] |"
        if "trajectory" in cls.tasks:
            assert set(fig["trajectory"]) == set(TEST_TRAJECTORIES), run.name
            assert row in tables["table1"], run.name
        if "depth" in cls.tasks:
            assert set(fig["depth"]) == set(DEPTH_SEQUENCES), run.name
            assert row in tables["table2"], run.name
        if run.name in ("darkslam", "loopnet", "voedisch"):  # the loop detectors (the others' presets detect none)
            assert {s: m["gt_events"] for s, m in fig["loops"].items()} == TEST_TRAJECTORIES, run.name
            assert f"| {display} [{LABEL}] |" in tables["loops"], run.name
        if cls.measures_efficiency:
            assert row in tables["efficiency"], run.name
    # the paper's reported rows sit in tables of their own, and beside the computed ones
    assert "| DarkSLAM (reported) | **74.744** |" in tables["table1"]
    assert "computed: synthetic-ltd/tiny" in tables["table1"] and "reported: Largescale Thermal Dataset" in tables["table1"]


def _display_names(out: Path, run: str) -> set[str]:
    doc = json.loads(next((out / "stages").glob(f"score.{run}.Trajectory1-*/score.json")).read_text())
    return {doc["submission"]["meta"]["method"]}


def test_tiny_writes_every_format_the_report_and_the_database(tiny: Path) -> None:
    for stem in TABLES:
        for ext in EXTENSIONS.values():
            assert (tiny / "tables" / f"{stem}.{ext}").stat().st_size > 100, f"{stem}.{ext}"
    assert "\\begin{tabular}" in (tiny / "tables" / "table1.tex").read_text()
    assert (tiny / "tables" / "table2.csv").read_text().startswith("table,method,sequence,Abs Rel")
    report = (tiny / "report.html").read_text()
    for seq in TEST_TRAJECTORIES:
        assert f"<figcaption>{seq} (straight segments of the ground truth" in report
    # plots with axes (2026-12-17: axis labels replaced "the square is N m across" and "recall (x) against
    # precision (y)"); the loop detectors' PR curves, or a panel saying why one has none
    assert report.count(">x (m)</text>") == len(TEST_TRAJECTORIES) and report.count(">precision</text>") >= 1
    assert "AbsRel 0-20 m" in report  # depth error by range
    assert report.count("loss ") >= 6  # a training curve per trained network
    con = sqlite3.connect(tiny / "results.sqlite")
    try:
        n_stages = con.execute("SELECT COUNT(*) FROM stages WHERE status IN ('done', 'cached')").fetchone()[0]
        ate = con.execute("SELECT COUNT(*) FROM metrics WHERE task = 'trajectory' AND metric = 'ate_rmse_m'").fetchone()[0]
    finally:
        con.close()
    assert n_stages == len(_summary(tiny)["stages"])
    assert ate >= 5 * 8  # five trajectories of at least eight trajectory methods
    per_kind = _summary(tiny)["stage_seconds_by_kind"]
    assert set(per_kind) >= {"synthesise", "ingest", "train", "calibrate", "run", "score", "tables"}


def test_a_rerun_is_all_cached_and_gives_the_same_tables(tiny: Path, tmp_path: Path) -> None:
    before = {p.name: p.read_bytes() for p in (tiny / "tables").iterdir()}
    res = reproduce("synthetic-ltd", "tiny", tiny, jobs=2, threads=THREADS)
    assert {o.status for o in res.graph.outcomes.values()} == {"cached"}
    assert {p.name: p.read_bytes() for p in (tiny / "tables").iterdir()} == before


def _copy_drives(src: Path, dst: Path) -> None:
    """The synthesised and ingested drives of another reproduction (relative links inside stay valid)."""
    (dst / "stages").mkdir(parents=True)
    for p in (src / "stages").iterdir():
        if p.name.split("-")[0].split(".")[0] in ("synth", "ingest", "dataset"):
            shutil.copytree(p, dst / "stages" / p.name, symlinks=True)


def _row(out: Path, method: str) -> dict:
    """A run's figures without its efficiency (measured frames/s and memory vary from run to run)."""
    figs = _summary(out)["figures"]
    (fig,) = [v for k, v in figs.items() if k.startswith(method + " [")]
    return {k: v for k, v in fig.items() if k != "efficiency"}


def test_kill_9_during_training_then_rerun(tiny: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    _copy_drives(tiny, out)
    cmd = [sys.executable, "-m", "thermalbench", "-q", "reproduce", "--benchmark", "synthetic-ltd", "--preset", "tiny",
           "--out", str(out), "--methods", "darkslam-no-eca", "--threads", str(THREADS)]
    proc = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.time() + 300
    while not list((out / "stages").glob(".tmp-train.darkslam-no-eca-*/run/log.csv")):
        assert proc.poll() is None and time.time() < deadline, "the training stage never started"
        time.sleep(0.2)
    time.sleep(2.0)  # some steps into the training
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not list((out / "stages").glob("train.darkslam-no-eca-*"))  # not finished: not kept
    finished = {p.name for p in (out / "stages").iterdir() if not p.name.startswith(".")}
    mtimes = {n: (out / "stages" / n / "stage.json").stat().st_mtime for n in finished}
    assert subprocess.run(cmd, timeout=900).returncode == 0
    for n in finished:  # what was finished before the kill was not made again
        assert (out / "stages" / n / "stage.json").stat().st_mtime == mtimes[n], n
    assert not list((out / "stages").glob(".tmp-*"))
    assert _row(out, "DarkSLAM without ECA") == _row(tiny, "DarkSLAM without ECA")  # as the uninterrupted run's


def test_ray_rows_equal_the_local_ones(tiny: Path, tmp_path: Path, ray_cluster: str) -> None:
    out = tmp_path / "ray"
    _copy_drives(tiny, out)
    res = reproduce("synthetic-ltd", "tiny", out, methods=["darkslam-no-ska", "constant-velocity"], threads=THREADS,
                    ray_address=ray_cluster)
    assert res.ok, res.summary()
    ran = {n for n, o in res.graph.outcomes.items() if o.status == "done"}
    assert "train.darkslam-no-ska" in ran and not any(n.startswith(("synth.", "ingest.")) for n in ran)
    for method in ("DarkSLAM without SKA", "constant-velocity floor"):
        assert _row(out, method)["trajectory"] == _row(tiny, method)["trajectory"], method
    assert _row(out, "DarkSLAM without SKA")["depth"] == _row(tiny, "DarkSLAM without SKA")["depth"]


def test_bad_input_is_one_line_and_keeps_the_cache(tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from thermalbench.dataset import write_dataset_json

    out = tmp_path / "bad"
    _copy_drives(tiny, out)
    before = sorted(p.name for p in (out / "stages").iterdir())
    notest = tmp_path / "notest"
    notest.mkdir()
    write_dataset_json(notest, [], {"train": []})

    def err(*argv: str) -> str:
        assert main(["reproduce", "--out", str(out), *argv]) == 2
        text = capsys.readouterr().err.strip()
        assert "\n" not in text and "Traceback" not in text, text
        return text

    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--benchmark", "synthetic-ltd", "--out", str(out), "--preset", "huge"])
    assert exc.value.code == 2
    assert re.search(r"invalid choice: 'huge' \(choose from '?tiny'?, '?demo'?, '?cpu-small'?, '?paper'?\)",
                     capsys.readouterr().err)
    assert "unknown method 'nonesuch'; methods: darkslam, darkslam-no-eca" in err(
        "--benchmark", "synthetic-ltd", "--preset", "tiny", "--methods", "darkslam,nonesuch")
    assert f"{notest}: dataset.json has no test split" in err("--benchmark", str(notest), "--preset", "tiny")
    assert "unknown benchmark 'synthetic-kitti'" in err("--benchmark", "synthetic-kitti", "--preset", "tiny")
    pytest.importorskip("ray", reason="the ray extra is not installed")
    assert "--ray 127.0.0.1:9: no Ray cluster answers there" in err(
        "--benchmark", "synthetic-ltd", "--preset", "tiny", "--ray", "127.0.0.1:9")
    assert sorted(p.name for p in (out / "stages").iterdir()) == before  # nothing of the earlier cache is lost
