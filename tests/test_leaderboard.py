"""The leaderboard: the paper's reported rows reproduce its own averages; scored rows sit beside them."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from thermalbench.cli import main
from thermalbench.errors import ConfigError
from thermalbench.harness.db import record
from thermalbench.harness.leaderboard import build_tables, load_reported, rows_from_db, write_leaderboard

REPORTED = Path(__file__).parents[1] / "leaderboard" / "reported"


def test_reported_rows_reproduce_the_papers_averages():
    rows = load_reported(REPORTED)
    traj, depth, loops, eff = build_tables(rows)
    by = {r[0]: r for r in traj.rows}
    # the "Average" columns of the paper's Table 1, from the per-trajectory figures alone
    assert by["DarkSLAM (reported)"][-2:] == ["44.930", "0.289"]
    assert by["SC-SfM-Learner (reported)"][-2:] == ["73.081", "0.296"]
    assert by["DarkSLAM without ECA (reported)"][-2:] == ["108.466", "0.302"]
    # best in bold: DarkSLAM's ATE on Trajectory1 (column 1), SC-SfM-Learner's RPE on Trajectory2
    row = [r[0] for r in traj.rows].index("DarkSLAM (reported)")
    assert traj.bold[row][1] and traj.bold[[r[0] for r in traj.rows].index("SC-SfM-Learner (reported)")][4]
    avg = {(r[0], r[1]): r for r in depth.rows if r[1] == "average"}
    assert avg[("DarkSLAM (reported)", "average")][2:5] == ["0.3579", "10.7766", "16.5227"]  # Table 2's averages
    lp = {r[0]: r for r in loops.rows}
    assert lp["DarkSLAM (reported)"][-2:] == ["10 / 11", "90.9 %"] and lp["Voedisch et al. (reported)"][-2] == "6 / 11"
    assert eff.rows == [["DarkSLAM (reported)", "thermal", "12.0", "3162", "RTX 3090 24 GB, 640x480",
                         "pose estimation with loop closure detection", "reported"]]


def _result(method, ate):
    meta = {"method": method, "version": "1", "authors": ["x"], "inputs": {"thermal": True}, "fps": 20.0}
    a = np.linspace(0, 2 * np.pi, 50)
    track = {"gt": np.stack([np.cos(a), np.sin(a), 0 * a], 1).tolist(), "est": np.stack([np.cos(a), 1.1 * np.sin(a), 0 * a], 1).tolist()}
    return {"submission": {"meta": meta, "sha256": "0" * 64}, "benchmark_config": "ltd-v1", "metric_version": "1",
            "tool_version": "1", "dataset": "d", "scored_at": "now",
            "efficiency": {"fps": 20.0, "memory_mb": 900, "hardware": "cpu", "source": "declared"},
            "trajectory": {"Trajectory1": {"ate_rmse_m": ate, "rpe_rot_deg_rmse": 0.1, "track": track}},
            "loops": {"Trajectory1": {"gt_events": 2, "detected_events": 2, "auc": 0.5,
                                      "pr_curve": {"threshold": [0.9, 0.5], "precision": [1.0, 0.5], "recall": [0.5, 0.5]}}}}


@pytest.mark.parametrize("fmt", ["md", "latex", "csv", "html"])
def test_every_format_shows_scored_rows_beside_reported_ones(tmp_path, fmt):
    db = tmp_path / "r.sqlite"
    record(db, _result("MyMethod", 12.5))
    out = tmp_path / f"board.{fmt}"
    assert main(["leaderboard", "--db", str(db), "--reported", str(REPORTED), "--format", fmt, "--out", str(out)]) == 0
    text = out.read_text()
    assert "MyMethod 1" in text and "DarkSLAM" in text
    if fmt == "md":
        assert "**12.500**" in text  # better than every reported ATE on Trajectory1: bold
    if fmt == "latex":
        assert r"\textbf{12.500}" in text and r"\begin{tabular}" in text
    if fmt == "html":
        class Rows(HTMLParser):
            def __init__(self):
                super().__init__()
                self.tables, self.rows = 0, 0

            def handle_starttag(self, tag, attrs):
                self.tables += tag == "table"
                self.rows += tag == "tr"

        p = Rows()
        p.feed(text)
        assert p.tables == 4 and p.rows > 20 and "<script>" in text  # sortable tables


def test_leaderboard_errors(tmp_path):
    with pytest.raises(ConfigError, match="format must be one of md, latex, csv, html"):
        write_leaderboard(tmp_path / "x", "pdf", reported=REPORTED)
    with pytest.raises(ConfigError, match="nothing to show"):
        write_leaderboard(tmp_path / "x", "md", reported=tmp_path)
    (tmp_path / "bad.yaml").write_text("rows: []\n")
    with pytest.raises(ConfigError, match="bad.yaml: a reported-results file needs 'citation'"):
        load_reported(tmp_path)


def test_html_renders_in_headless_chromium(tmp_path):
    import shutil
    import subprocess

    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        pytest.skip("no Chromium on this machine (make install puts Debian's chromium there)")
    db = tmp_path / "r.sqlite"
    record(db, _result("MyMethod", 12.5))
    out = tmp_path / "board.html"
    write_leaderboard(out, "html", db=db, reported=REPORTED)
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom", out.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout

    class Dom(HTMLParser):
        def __init__(self):
            super().__init__()
            self.tags: dict[str, int] = {}
            self.cells: list[str] = []
            self._td = False

        def handle_starttag(self, tag, attrs):
            self.tags[tag] = self.tags.get(tag, 0) + 1
            self._td = self._td or tag == "td"  # a bold figure's text sits in a <b> inside its cell

        def handle_endtag(self, tag):
            self._td = self._td and tag != "td"

        def handle_data(self, data):
            if self._td and data.strip():
                self.cells.append(data.strip())

    d = Dom()
    d.feed(dom)
    # rendered by the browser: 4 tables (trajectory, depth, loops, efficiency); the plots' SVGs
    assert d.tags.get("table") == 4 and d.tags.get("polyline", 0) == 3 and d.tags.get("svg", 0) == 2
    assert "MyMethod 1" in d.cells and "DarkSLAM (reported)" in d.cells and "44.930" in d.cells and "20.0" in d.cells


def test_averages_are_bolded_only_among_rows_over_the_same_sequences(tmp_path):
    db = tmp_path / "r.sqlite"
    record(db, _result("OneSequence", 0.5))  # Trajectory1 only: its average (0.5) beats every reported one
    traj = build_tables(load_reported(REPORTED) + rows_from_db(db))[0]
    by = {r[0]: i for i, r in enumerate(traj.rows)}
    mine, orb, paper = by["OneSequence 1"], by["ORB-SLAM3 (RGB) (reported)"], by["DarkSLAM (reported)"]
    assert traj.rows[mine][-2] == "0.500" and traj.rows[orb][-2] == "308.773"
    # ORB-SLAM3 is reported on Trajectory1 only, too: the two averages compare, and 0.500 is the better
    assert traj.bold[mine][-2] and not traj.bold[orb][-2]
    # the best average of the five-trajectory rows stays bold (it lost to 0.500 when all averages compared)
    assert traj.bold[paper][-2] and traj.rows[paper][-2] == "44.930"
