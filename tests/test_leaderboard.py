"""The leaderboard: the paper's reported rows reproduce its own averages; scored rows sit beside them."""

from __future__ import annotations

import html
import json
import re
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
    assert eff.rows == [["DarkSLAM (reported)", "thermal", "12.0", "3162", "640x480", "-", "RTX 3090 24 GB",
                         "pose estimation with loop closure detection", "reported"]]
    # the titles say which benchmark config and dataset the figures are of
    assert traj.title == ("Trajectory: ATE (m, sim3 aligned) and RPE (deg, 1-frame) (ltd-v2, dataset Largescale "
                          "Thermal Dataset)")


PAPER = ("ltd-v2", "Largescale Thermal Dataset")


def _result(method, ate, config="ltd-v2", dataset="Largescale Thermal Dataset", metric_version="1.1.0"):
    """A score report of a method on the paper's Trajectory1, built from the report types."""
    from thermalbench.harness.meta import SubmissionMeta
    from thermalbench.harness.report import Efficiency, ScoreReport, TrajectoryScore
    from thermalbench.metrics.loops import LoopMetrics

    meta = SubmissionMeta(method, "1", ("x",), {"thermal": True}, fps=20.0)
    a = np.linspace(0, 2 * np.pi, 50)
    track = {"gt": np.stack([np.cos(a), np.sin(a), 0 * a], 1).tolist(), "est": np.stack([np.cos(a), 1.1 * np.sin(a), 0 * a], 1).tolist()}
    traj = TrajectoryScore(ate, ate, ate, ate, 0.1, 0.1, 0.1, 0.1, None, None, 1.0, 1.0, 50, "sim3", track=track)
    loops = LoopMetrics(2, 2, 0, 2, 1.0, 1.0, 1.0, 0.5, 1.0, 2,
                        {"threshold": [0.9, 0.5], "precision": [1.0, 0.5], "recall": [0.5, 0.5]})
    import hashlib

    sha = hashlib.sha256(f"{method} {config} {dataset} {metric_version}".encode()).hexdigest()  # one per submission
    return ScoreReport(config, metric_version, "1", dataset, "now", meta, sha, {}, ["trajectory", "loops"], [],
                       {"Trajectory1": traj}, {}, {"Trajectory1": loops}, {},
                       Efficiency(20.0, 900, "cpu", "96x64", "float32", "declared"))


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
        # sortable tables: one config and dataset (trajectory, depth, loops, efficiency), then trajectory and loops
        # with the computed row beside the reported ones (2026-12-16: 4 before those)
        assert p.tables == 6 and p.rows > 20 and "<script>" in text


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
    # rendered by the browser: 4 tables (trajectory, depth, loops, efficiency) and the reported-beside-computed
    # trajectory and loop tables (2026-12-16: 4 before those); the plots' SVGs (2026-12-17: the reported rows'
    # empty PR panels left out, so one trajectory and one PR curve of the computed row)
    assert d.tags.get("table") == 6 and d.tags.get("polyline", 0) == 3 and d.tags.get("svg", 0) == 2
    assert "MyMethod 1" in d.cells and "DarkSLAM (reported)" in d.cells and "44.930" in d.cells and "20.0" in d.cells

    # the layout at 1400 px: every column of the five-trajectory table on screen (no table and not the page
    # scrolls sideways), and no method name wraps
    probe = """<script>
    var root = document.documentElement, res = {viewport: root.clientWidth, page: root.scrollWidth, wide: [], wrapped: []};
    document.querySelectorAll('div.wide').forEach(function (d) {
      res.wide.push([d.scrollWidth, d.clientWidth, Math.round(d.querySelector('table').getBoundingClientRect().right)]);
    });
    document.querySelectorAll('table.board td:first-child').forEach(function (td) {
      var r = document.createRange(); r.selectNodeContents(td);
      var tops = new Set(Array.from(r.getClientRects()).map(function (b) { return Math.round(b.top); }));
      if (tops.size > 1) res.wrapped.push(td.textContent);
    });
    document.body.setAttribute('data-layout', JSON.stringify(res));
    </script></body>"""
    record(db, _result("MyMethod with a long descriptive name", 3.5))
    write_leaderboard(out, "html", db=db, reported=REPORTED)
    probed = tmp_path / "probed.html"
    probed.write_text(out.read_text().replace("</body>", probe))
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                          "--window-size=1400,900", "--dump-dom", probed.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    found = re.search(r'data-layout="([^"]*)"', dom)
    assert found, dom[-2000:]
    layout = json.loads(html.unescape(found.group(1)))
    assert layout["viewport"] <= 1400 and layout["page"] <= layout["viewport"], layout
    assert len(layout["wide"]) == 6 and all(sw <= cw and right <= layout["viewport"] for sw, cw, right in layout["wide"]), layout
    assert layout["wrapped"] == [], layout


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


def test_tables_are_keyed_by_benchmark_config_and_dataset_and_mixed_metric_versions_are_marked(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    record(db, _result("Synthetic", 3.0, dataset="synthetic"))  # another dataset: tables of its own
    record(db, _result("Old", 50.0, metric_version="1.0.0"))  # the paper's dataset, an older metric version
    record(db, _result("New", 40.0))
    tables = build_tables(load_reported(REPORTED) + rows_from_db(db))
    titles = [t.title for t in tables]
    assert sum("dataset synthetic" in t for t in titles) == 3 and sum("Largescale" in t for t in titles) == 4
    paper = next(t for t in tables if t.title.startswith("Trajectory") and "Largescale" in t.title)
    labels = [r[0] for r in paper.rows]
    assert "Synthetic 1" not in labels and "Old 1 [metrics 1.0.0]" in labels and "New 1" in labels
    assert paper.notes and "scored with metric version X, the others with 1.1.0" in paper.notes[0]
    out = tmp_path / "b.md"
    assert main(["leaderboard", "--db", str(db), "--reported", str(REPORTED), "--out", str(out)]) == 0
    assert "Rows marked [metrics X]" in out.read_text()
    # asked for one benchmark config, rows of another are an error, not a silent mix
    record(db, _result("V1", 1.0, config="ltd-v1"))
    capsys.readouterr()
    assert main(["leaderboard", "--db", str(db), "--reported", str(REPORTED), "--config", "ltd-v2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--config ltd-v2: cannot combine results of other benchmark configs: V1 1 (ltd-v1)" in err and err.count("\n") == 1


def test_reported_files_declare_their_config_and_dataset(tmp_path):
    (tmp_path / "r.yaml").write_text("citation: x\nrows: []\n")
    with pytest.raises(ConfigError, match="r.yaml: a reported-results file declares the 'benchmark_config'"):
        load_reported(tmp_path)


def test_score_reports_round_trip_and_other_format_versions_are_refused(tmp_path):
    from thermalbench.harness.report import ScoreReport

    rep = _result("M", 1.0)
    again = ScoreReport.from_json(rep.to_json(), "r.json")
    assert again == rep and again.to_json() == rep.to_json()
    with pytest.raises(ConfigError, match="r.json: score format version 9; this thermalbench reads 1"):
        ScoreReport.from_json(rep.to_json() | {"format_version": 9}, "r.json")
    with pytest.raises(ConfigError, match="r.json: not a thermalbench-score JSON"):
        ScoreReport.from_json({"submission": {}}, "r.json")
    broken = rep.to_json()
    del broken["trajectory"]["Trajectory1"]["ate_rmse_m"]
    with pytest.raises(ConfigError, match="r.json: trajectory.Trajectory1: .*ate_rmse_m"):
        ScoreReport.from_json(broken, "r.json")


def test_each_computed_run_stands_beside_the_reported_row_it_is_for(tmp_path):
    from thermalbench.harness.leaderboard import paper_row_of

    names = ["DarkSLAM", "DarkSLAM without ECA", "Voedisch et al.", "ORB-SLAM3 (RGB)"]
    assert paper_row_of("DarkSLAM without ECA", names) == "DarkSLAM without ECA"  # the longest, not "DarkSLAM"
    assert paper_row_of("DarkSLAM (odometry only)", names) == "DarkSLAM"
    assert paper_row_of("Voedisch et al. on the darkslam PoseNet", names) == "Voedisch et al."
    assert paper_row_of("ORB-SLAM3 (thermal)", names) is None and paper_row_of("DarkSLAMX", names) is None
    db = tmp_path / "r.sqlite"
    for method, ate in (("constant-velocity floor", 40.0), ("DarkSLAM without ECA", 20.0), ("DarkSLAM", 10.0),
                        ("Voedisch et al. on the darkslam PoseNet", 15.0)):
        record(db, _result(method, ate, dataset="drive"))
    text = write_leaderboard(tmp_path / "b.md", "md", db=db, reported=REPORTED).path.read_text()
    part = text[text.index("## Trajectory (Table 1): each reported row"):text.index("## Loop closure (loop table)")]
    lines = [ln for ln in part.splitlines() if ln.startswith("| ") and not ln.startswith("| method")]
    labels = [ln.split(" | ")[0][2:] for ln in lines]
    assert labels == ["SC-SfM-Learner (reported)", "Shin et al. (reported)", "ORB-SLAM3 (RGB) (reported)",
                      "DarkSLAM without ECA (reported)", "DarkSLAM without ECA 1", "DarkSLAM (reported)", "DarkSLAM 1",
                      "constant-velocity floor 1", "Voedisch et al. on the darkslam PoseNet 1"], labels
    assert lines[4] == "| DarkSLAM without ECA 1 | DarkSLAM without ECA | computed: drive | Trajectory1 | 20.000 | 0.100 | 1.000 |"
    assert "| constant-velocity floor 1 | - | computed: drive |" in lines[7]
    assert "Voedisch et al. (not in this table)" in lines[8]  # its paper row is in the loop table only
    loops = text[text.index("## Loop closure (loop table): each"):]
    assert "| Voedisch et al. (reported) | Voedisch et al. | reported: Largescale Thermal Dataset | 5 sequences | 6 / 11 " \
           "| 54.5 % |\n| Voedisch et al. on the darkslam PoseNet 1 | Voedisch et al. | computed: drive | Trajectory1 | 2 / 2 " \
           "| 100.0 % |" in loops


def test_scoring_twice_leaves_one_row_and_db_lists_and_removes(tmp_path, capsys):
    from thermalbench.harness.db import submissions

    db = tmp_path / "r.sqlite"
    first = record(db, _result("Twice", 3.0))
    again = record(db, _result("Twice", 3.0))
    assert (first.status, again.status, again.id) == ("added", "kept", first.id) and len(submissions(db)) == 1
    other = record(db, _result("Twice", 3.0, config="ltd-v1"))  # another config: another row
    replaced = record(db, _result("Twice", 3.0), replace=True)
    assert other.status == "added" and replaced.status == "replaced" and replaced.replaced_id == first.id
    assert sorted(s.id for s in submissions(db)) == sorted([other.id, replaced.id])
    assert main(["db", "list", str(db)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and out[0].split("\t")[1:4] == ["Twice", "1", "ltd-v1"]
    assert main(["db", "remove", str(db), str(other.id), "999"]) == 2
    assert "no submission 999" in capsys.readouterr().err and len(submissions(db)) == 2  # nothing removed
    assert main(["db", "remove", str(db), str(other.id)]) == 0
    assert [s.id for s in submissions(db)] == [replaced.id]


def test_latex_is_booktabs_with_figures_right_aligned_and_labels(tmp_path):
    import shutil
    import subprocess

    db = tmp_path / "r.sqlite"
    record(db, _result("MyMethod", 12.5))
    tex = write_leaderboard(tmp_path / "b.tex", "latex", db=db, reported=REPORTED).path.read_text()
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex and r"\hline" not in tex
    assert r"\label{tab:trajectory-ate-m-sim3-1}" in tex
    assert r"\begin{tabular}{lrrrrrrrrrrrr}" in tex  # the method's name left, every figure right
    if shutil.which("pdflatex") is None:
        pytest.skip("no TeX here (pdflatex): the compile check needs one")
    doc = "\\documentclass{article}\\usepackage{booktabs}\\usepackage[margin=5mm,landscape]{geometry}\\begin{document}\n"
    (tmp_path / "doc.tex").write_text(doc + tex + "\\end{document}\n")
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "doc.tex"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-2000:]
