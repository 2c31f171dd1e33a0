"""``thermalbench leaderboard``: the paper's tables from the results database and the reported rows.

Tables are keyed by (benchmark config, dataset): rows scored under another config or on another dataset
never meet in one table, and each title says which config and dataset it shows. Within a table, rows of
different metric versions are marked and footnoted. Per key, as in the DarkSLAM paper: trajectories (ATE m / RPE deg per sequence and the average,
best in bold; an average is compared, and bolded, only among rows averaged over the same sequences),
depth (AbsRel, SqRel, RMSE, a1..a3 per sequence and the average) and loops (ground-truth loop events, detected per sequence, success rate). Reported rows (``leaderboard/reported/*.yaml``: figures
copied from papers, with their citation) are marked as such beside the scored submissions. Last, per task, a
table of each reported row followed by the computed runs that stand for it (their averages, with their source).
Output:
Markdown, LaTeX, CSV or a self-contained HTML page with sortable tables.
"""

from __future__ import annotations

import csv
import dataclasses
import html
import io
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from thermalbench.errors import ConfigError
from thermalbench.fileio import atomic_write_text, guard_output, read_yaml
from thermalbench.harness.report import ScoreReport
from thermalbench.harness.svgplot import svg_plot

FORMATS = ("md", "latex", "csv", "html")
TRAJ_COLS = (("ate_rmse_m", "ATE (m)", "min"), ("rpe_rot_deg_rmse", "RPE (deg)", "min"))
DEPTH_COLS = (("abs_rel", "Abs Rel", "min"), ("sq_rel", "Sq Rel", "min"), ("rmse", "RMSE", "min"),
              ("a1", "a1", "max"), ("a2", "a2", "max"), ("a3", "a3", "max"))


@dataclass
class Row:
    method: str
    reported: bool
    citation: str | None
    benchmark_config: str
    dataset: str
    metric_version: str
    trajectory: dict[str, dict[str, Any]] = field(default_factory=dict)
    depth: dict[str, dict[str, Any]] = field(default_factory=dict)
    loops: dict[str, dict[str, Any]] = field(default_factory=dict)
    efficiency: dict[str, Any] = field(default_factory=dict)
    inputs: dict[str, bool] = field(default_factory=dict)
    name: str = ""  # the method's name without its version (computed rows); reported rows: their method

    @property
    def base(self) -> str:
        return self.name or self.method

    @property
    def plots(self) -> list[tuple[str, str]]:
        """``(title, svg)`` per sequence: the aligned trajectory on the ground truth (its ATE in the title), the
        loop PR curve (a panel saying why when there is none). Reported rows have none: a paper's figures come
        without their tracks or curves."""
        out: list[tuple[str, str]] = []
        if self.reported:
            return out
        for seq, m in self.trajectory.items():
            tr = m.get("track") if isinstance(m, dict) else None
            if tr and (tr.get("gt") or tr.get("est")):  # the evaluation server's board has no ground-truth track
                ate = m.get("ate_rmse_m")
                align = f"{m['align']} aligned" if m.get("align") else "aligned"
                lines = [(np.asarray(tr["gt"])[:, :2], "#000", "ground truth")] if tr.get("gt") else []
                if tr.get("est"):
                    lines.append((np.asarray(tr["est"])[:, :2], "#d62728", f"estimate ({align})"))
                out.append((f"{seq}: trajectory" + (f", ATE {ate:.2f} m" if isinstance(ate, (int, float)) else ""),
                            svg_plot(lines, equal=True, xlabel="x (m)", ylabel="y (m)")))
        for seq, m in self.loops.items():
            if not isinstance(m, dict):
                continue
            c = m.get("pr_curve")
            curve = [(np.stack([c["recall"], c["precision"]], 1), "#1f77b4", None)] if c and c.get("recall") else []
            why = ("no ground-truth loop events in this sequence" if m.get("gt_events") == 0 else
                   "no loop detections were submitted for this sequence" if m.get("detections") == 0 else
                   "no PR curve was recorded for this sequence")
            out.append((f"{seq}: loop PR curve" + (f" (AP {m.get('auc', 0):.2f})" if curve else ""),
                        svg_plot(curve, equal=False, box=((0, 0), (1, 1)), xlabel="recall", ylabel="precision",
                                 empty=why)))
        return out

    @property
    def label(self) -> str:
        return f"{self.method} (reported)" if self.reported else self.method


def load_reported(folder: str | Path) -> list[Row]:
    """Rows of every ``*.yaml`` in ``folder`` (``citation`` and ``rows: [{method, trajectory, depth, loops}]``).

    Raises:
        ConfigError: a file without a citation or with a malformed row, naming the file.
    """
    rows: list[Row] = []
    for f in sorted(Path(folder).glob("*.yaml")):
        data = read_yaml(f, ConfigError)
        if not isinstance(data, dict) or not data.get("citation") or not isinstance(data.get("rows"), list):
            raise ConfigError(f"{f}: a reported-results file needs 'citation' and a list of 'rows'")
        for key in ("benchmark_config", "dataset"):
            if not isinstance(data.get(key), str):
                raise ConfigError(f"{f}: a reported-results file declares the '{key}' its figures correspond to")
        for k, r in enumerate(data["rows"]):
            if not isinstance(r, dict) or "method" not in r or set(r) - {"method", "trajectory", "depth", "loops",
                                                                           "efficiency", "inputs"}:
                raise ConfigError(f"{f}: row {k + 1}: needs 'method' and only trajectory / depth / loops / "
                                  "efficiency / inputs")
            eff = dict(r.get("efficiency") or {})
            eff.setdefault("source", "reported")
            rows.append(Row(str(r["method"]), True, str(data["citation"]), data["benchmark_config"], data["dataset"],
                            "reported", r.get("trajectory") or {}, r.get("depth") or {}, r.get("loops") or {}, eff,
                            r.get("inputs") or {}))
    return rows


def row_of(r: ScoreReport, reported: bool = False, citation: str | None = None, label: str | None = None) -> Row:
    """The leaderboard row of one score (``label``: the name shown, default ``method version``)."""
    return Row(label or f"{r.meta.method} {r.meta.version}", reported, citation, r.benchmark_config, r.dataset,
               r.metric_version, r.per_sequence("trajectory"), r.per_sequence("depth"), r.per_sequence("loops"),
               {k: v for k, v in dataclasses.asdict(r.efficiency).items() if v is not None}, dict(r.meta.inputs),
               r.meta.method)


def rows_from_db(db: str | Path) -> list[Row]:
    from thermalbench.harness.db import submissions

    return [row_of(s.report, s.reported, s.citation) for s in submissions(db)]


@dataclass
class Table:
    title: str
    header: list[str]
    rows: list[list[str]]
    bold: list[list[bool]]
    notes: list[str] = field(default_factory=list)
    # per row: the paper's figures (from a reported-results file) rather than a computed run; only
    # load_reported makes such a row, whatever a submission calls itself
    reported: list[bool] = field(default_factory=list)

    def is_reported(self, i: int) -> bool:
        return i < len(self.reported) and self.reported[i]


def _fmt(v: Any, digits: int) -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{digits}f}"


def _seqs(rows: list[Row], task: str) -> list[str]:
    seen: list[str] = []
    for r in rows:
        for s in getattr(r, task):
            if s not in seen:
                seen.append(s)
    return seen


def _metric_table(rows: list[Row], task: str, cols: tuple[tuple[str, str, str], ...], title: str, digits: int,
                  by_sequence_rows: bool) -> Table:
    rows = [r for r in rows if getattr(r, task)]
    seqs = _seqs(rows, task)
    values: list[list[float | None]] = []
    avg_groups: list[list[int]]
    labels: list[list[str]] = []
    kinds: list[bool] = []
    if not by_sequence_rows:  # one row per method: per sequence, then the average
        header = ["method"] + [f"{s} {c[1]}" for s in seqs + ["Average"] for c in cols]
        for r in rows:
            t = getattr(r, task)
            vals: list[float | None] = []
            for s in seqs:
                vals += [t.get(s, {}).get(k) for k, _, _ in cols]
            for k, _, _ in cols:
                vals.append(mean_of(t, k))
            values.append(vals)
            labels.append([r.label])
            kinds.append(r.reported)
        directions = [c[2] for _ in seqs + ["Average"] for c in cols]
        groups = [list(range(len(rows)))]
        # averages over different sequence sets do not compare: their best is bolded per set of sequences
        n_avg = len(cols)
        sets: dict[frozenset[str], list[int]] = {}
        for i, r in enumerate(rows):  # the sequences with figures (an untracked sequence has none)
            t = getattr(r, task)
            sets.setdefault(frozenset(s for s in seqs if t.get(s, {}).get(cols[0][0]) is not None), []).append(i)
        avg_groups = list(sets.values())
    else:  # one row per (method, sequence), as the paper's depth table
        header = ["method", "sequence"] + [c[1] for c in cols]
        groups = []
        for s in seqs + ["average"]:
            g = []
            avg_sets: dict[frozenset[str], list[int]] = {}
            for r in rows:
                t = getattr(r, task)
                if s == "average":
                    vals = []
                    for k, _, _ in cols:
                        vals.append(mean_of(t, k))
                elif s in t:
                    vals = [t[s].get(k) for k, _, _ in cols]
                else:
                    continue
                if s == "average":  # averages compare only over the same sequences
                    avg_sets.setdefault(frozenset(t), []).append(len(values))
                g.append(len(values))
                values.append(vals)
                labels.append([r.label, s])
                kinds.append(r.reported)
            groups += list(avg_sets.values()) if s == "average" else [g]
        directions = [c[2] for c in cols]
        n_avg = 0
        avg_groups = []
    bold = [[False] * len(v) for v in values]

    def mark_best(row_groups: list[list[int]], columns: range) -> None:  # best per column within each group
        for g in row_groups:
            for j in columns:
                col = [(float(v), i) for i in g if (v := values[i][j]) is not None and np.isfinite(float(v))]
                if len(col) > 1:
                    best = (min if directions[j] == "min" else max)(v for v, _ in col)
                    for v, i in col:
                        bold[i][j] = v == best

    split = len(directions) - n_avg  # the average columns compare per sequence set
    mark_best(groups, range(split))
    mark_best(avg_groups, range(split, len(directions)))
    out_rows = [lab + [_fmt(v, digits) for v in vals] for lab, vals in zip(labels, values)]
    out_bold = [[False] * len(lab) + b for lab, b in zip(labels, bold)]
    return Table(title, header, out_rows, out_bold, reported=kinds)


def _loop_table(rows: list[Row], title: str) -> Table:
    rows = [r for r in rows if r.loops]
    seqs = _seqs(rows, "loops")
    header = ["method"] + [f"{s} detected / loops" for s in seqs] + ["total", "success rate"]
    out, bold = [], []
    rates = []
    for r in rows:
        cells, det, tot = [r.label], 0, 0
        for s in seqs:
            m = r.loops.get(s)
            if m is None:
                cells.append("-")
                continue
            cells.append(f"{int(m['detected_events'])} / {int(m['gt_events'])}")
            det += int(m["detected_events"])
            tot += int(m["gt_events"])
        rate = det / tot if tot else None
        rates.append(rate)
        out.append(cells + [f"{det} / {tot}", _fmt(100 * rate if rate is not None else None, 1) + (" %" if rate is not None else "")])
    best = max((x for x in rates if x is not None), default=None)
    for k, cells in enumerate(out):
        bold.append([False] * (len(cells) - 1) + [rates[k] is not None and len(rows) > 1 and rates[k] == best])
    return Table(title, header, out, bold, reported=[r.reported for r in rows])


def _efficiency_table(rows: list[Row], title: str) -> Table:
    rows = [r for r in rows if r.efficiency.get("fps") or r.efficiency.get("memory_mb")]
    header = ["method", "inputs", "FPS", "memory (MB)", "resolution", "precision", "hardware", "mode", "source"]
    out = []
    for r in rows:
        e = r.efficiency
        used = ", ".join(k for k, v in r.inputs.items() if v) or "-"
        out.append([r.label, used, _fmt(e.get("fps"), 1), _fmt(e.get("memory_mb"), 0), str(e.get("resolution") or "-"),
                    str(e.get("precision") or "-"), str(e.get("hardware") or "-"), str(e.get("mode") or "-"),
                    str(e.get("source") or "declared")])
    return Table(title, header, out, [[False] * len(header) for _ in out], reported=[r.reported for r in rows])


def paper_row_of(name: str, reported: list[str]) -> str | None:
    """The reported row that a computed run of method ``name`` stands beside: the same name, or the longest
    reported name that ``name`` begins with, followed by a space or a comma ("Voedisch et al. on the darkslam
    PoseNet" beside "Voedisch et al.", "DarkSLAM without ECA" beside itself and not beside "DarkSLAM");
    None when there is none ("ORB-SLAM3 (thermal)" has no "ORB-SLAM3 (RGB)" row)."""
    best: str | None = None
    for r in reported:
        if (name == r or name.startswith((r + " ", r + ","))) and (best is None or len(r) > len(best)):
            best = r
    return best


def mean_of(per_seq: dict[str, dict[str, Any]], key: str) -> float | None:
    """The mean of ``key`` over the sequences that have it (None when none does): a row's average."""
    v = [m[key] for m in per_seq.values() if isinstance(m, dict) and isinstance(m.get(key), (int, float))]
    return float(np.mean(v)) if v else None


def _beside_tables(rows: list[Row]) -> list[Table]:
    """Per task with both kinds of row: every reported row, then the computed runs that stand for it (by
    :func:`paper_row_of`), then the computed runs that stand for none; each row's average over its own
    sequences, with where it comes from. Reported and computed figures are of different datasets (or
    submissions): nothing is bolded."""
    cols = {"trajectory": [(k, h) for k, h, _ in TRAJ_COLS] + [("completeness", "completeness")],
            "depth": [(k, h) for k, h, _ in DEPTH_COLS], "loops": []}
    names = {"trajectory": "Trajectory (Table 1)", "depth": "Depth (Table 2)", "loops": "Loop closure (loop table)"}
    tables = []
    for task in ("trajectory", "depth", "loops"):
        reported = [r for r in rows if r.reported and getattr(r, task)]
        computed = [r for r in rows if not r.reported and getattr(r, task)]
        if not reported or not computed:
            continue
        every = list(dict.fromkeys(r.base for r in rows if r.reported))  # a paper row of any table
        stands = {id(c): paper_row_of(c.base, every) for c in computed}
        order: list[Row] = []
        for rep in reported:
            order += [rep] + [c for c in computed if stands[id(c)] == rep.base]
        here = {rep.base for rep in reported}
        order += [c for c in computed if stands[id(c)] not in here]
        header = ["method", "stands for", "source", "sequences"] + (
            [h for _, h in cols[task]] if task != "loops" else ["detected / loops", "success rate"])
        out = []
        for r in order:
            per = getattr(r, task)
            seqs = list(per)
            row_of = r.base if r.reported else stands[id(r)]
            what = "-" if row_of is None else row_of if row_of in here else f"{row_of} (not in this table)"
            src = f"{'reported' if r.reported else 'computed'}: {r.dataset}"
            cells = [r.label, what, src, ", ".join(seqs) if len(seqs) <= 3 else f"{len(seqs)} sequences"]
            if task == "loops":
                det = sum(int(m.get("detected_events", 0)) for m in per.values())
                tot = sum(int(m.get("gt_events", 0)) for m in per.values())
                cells += [f"{det} / {tot}", _fmt(100 * det / tot, 1) + " %" if tot else "-"]
            else:
                cells += [_fmt(mean_of(per, k), 3 if task == "trajectory" else 4) for k, _ in cols[task]]
            out.append(cells)
        t = Table(f"{names[task]}: each reported row with the runs computed for it (averages over each row's own "
                  "sequences)", header, out, [[False] * len(header) for _ in out], reported=[r.reported for r in order])
        t.notes = ["Reported rows are the paper's figures on its dataset; computed rows are scored here on the "
                   "dataset their source names. Figures compare within one source and dataset, in the tables above."]
        tables.append(t)
    return tables


def _titles(config: str, dataset: str) -> dict[str, str]:
    """Table titles from the benchmark config (its alignment and loop protocol) and the dataset."""
    from thermalbench.harness.config import available_configs, load_benchmark_config

    key = f"{config}, dataset {dataset}"
    if config not in available_configs():
        return {"trajectory": f"Trajectory: ATE (m) and RPE (deg) ({key})", "depth": f"Depth ({key})",
                "loops": f"Loop closure detection ({key})", "efficiency": f"Efficiency ({key})"}
    c = load_benchmark_config(config)
    return {"trajectory": f"Trajectory: ATE (m, {c.trajectory.align} aligned) and RPE (deg, {c.trajectory.rpe_delta}-frame) "
                          f"({key})",
            "depth": f"Depth ({c.depth.scaling} scaling, {c.depth.min_depth_m:g}-{c.depth.max_depth_m:g} m) ({key})",
            "loops": f"Loop closure detection (keyframes every {c.loops.keyframe_every} frames, {c.loops.radius_m:g} m, "
                     f"{c.loops.min_separation_frames} frames apart) ({key})",
            "efficiency": f"Efficiency (declared, measured or reported, as the source column says) ({key})"}


def _versions_note(rows: list[Row]) -> tuple[list[Row], list[str]]:
    """Rows scored with an older metric version than the newest in the table are marked; the note says so."""
    scored = sorted({r.metric_version for r in rows if not r.reported}, key=lambda v: [int(x) for x in v.split(".")
                                                                                       if x.isdigit()])
    if len(scored) < 2:
        return rows, []
    newest = scored[-1]
    marked = [dataclasses.replace(r, method=f"{r.method} [metrics {r.metric_version}]")
              if not r.reported and r.metric_version != newest else r for r in rows]
    return marked, [f"Rows marked [metrics X] were scored with metric version X, the others with {newest}: "
                    "their figures do not compare exactly (docs/metrics.md says what changed)."]


def build_tables(rows: list[Row]) -> list[Table]:
    """The tables of every (benchmark config, dataset) the rows belong to, in order of first appearance."""
    keys = list(dict.fromkeys((r.benchmark_config, r.dataset) for r in rows))
    tables = []
    for config, dataset in keys:
        group, notes = _versions_note([r for r in rows if (r.benchmark_config, r.dataset) == (config, dataset)])
        titles = _titles(config, dataset)
        part = []
        if any(r.trajectory for r in group):
            part.append(_metric_table(group, "trajectory", TRAJ_COLS, titles["trajectory"], 3, False))
        if any(r.depth for r in group):
            part.append(_metric_table(group, "depth", DEPTH_COLS, titles["depth"], 4, True))
        if any(r.loops for r in group):
            part.append(_loop_table(group, titles["loops"]))
        if any(r.efficiency.get("fps") or r.efficiency.get("memory_mb") for r in group):
            part.append(_efficiency_table(group, titles["efficiency"]))
        for t in part:
            t.notes = notes
        tables += part
    return tables + _beside_tables(rows)


def _plain(s: str) -> str:
    """One line of text: control characters (newlines, tabs, escapes) become spaces."""
    return "".join(" " if (ord(c) < 32 or 0x7F <= ord(c) < 0xA0 or c in "\u2028\u2029") else c for c in s)


_MD_SPECIAL = set("\\`*_|~$")


def md_escape(s: str) -> str:
    """Text for a Markdown table cell: the characters that end a cell or start emphasis, code or math
    (``\\ ` * _ | ~ $``) backslash-escaped, ``& < >`` as entities (no raw HTML, no autolink), ``](`` broken so no
    link or image forms (brackets themselves stay: ``DarkSLAM [synthetic-ltd/demo]``), on one line."""
    out = []
    for c in _plain(s):
        out.append("&amp;" if c == "&" else "&lt;" if c == "<" else "&gt;" if c == ">" else "\\" + c if c in _MD_SPECIAL else c)
    return "".join(out).replace("](", "]\\(")


MARKER = "generated by thermalbench leaderboard"


def is_board(path: Path) -> bool:
    """Whether ``path`` is a board this module wrote (its marker in the first lines; CSV: its header cell)."""
    with open(path, "rb") as f:
        head = f.read(512).decode("utf-8", "replace")
    return MARKER in head or head.startswith("table,")


def _md(tables: list[Table], cites: list[str]) -> str:
    out = [f"<!-- {MARKER} -->\n"]
    for t in tables:
        out.append(f"## {md_escape(t.title)}\n")
        out.append("| " + " | ".join(md_escape(h) for h in t.header) + " |")
        out.append("|" + "---|" * len(t.header))
        for r, b in zip(t.rows, t.bold):
            out.append("| " + " | ".join(f"**{md_escape(c)}**" if bb else md_escape(c) for c, bb in zip(r, b)) + " |")
        out += [f"\n{md_escape(n)}" for n in t.notes]
        out.append("")
    out += [f"Reported: {md_escape(c)}" for c in cites]
    return "\n".join(out) + "\n"


_LATEX = {"\\": r"\textbackslash{}", "{": r"\{", "}": r"\}", "$": r"\$", "&": r"\&", "#": r"\#", "%": r"\%", "_": r"\_",
          "^": r"\textasciicircum{}", "~": r"\textasciitilde{}", "<": r"\textless{}", ">": r"\textgreater{}",
          "|": r"\textbar{}", '"': r"\textquotedbl{}"}


def latex_escape(s: str) -> str:
    """Text for LaTeX: each of its ten special characters (``\\ { } $ & # % _ ^ ~``) and ``< > | "`` as a
    command, so no input can form a command (``^^5c`` is a backslash to TeX: ``^`` is escaped) or a new line."""
    return "".join(_LATEX.get(c, c) for c in _plain(s))


def _numeric_column(t: Table, j: int) -> bool:
    """Whether column ``j`` holds figures (each cell a number, ``-``, ``a / b`` or a percentage)."""
    cells = [r[j] for r in t.rows if j < len(r)]
    return bool(cells) and all(re.fullmatch(r"-|[-+]?\d+(\.\d+)?( %)?|\d+ / \d+", c.strip()) for c in cells)


def _latex_label(title: str, k: int) -> str:
    words = re.findall(r"[a-z0-9]+", title.lower())[:4]
    return "tab:" + "-".join(words + [str(k + 1)])


def _latex(tables: list[Table], cites: list[str]) -> str:
    """booktabs tables (``\\usepackage{booktabs}``): names left-aligned, figures right-aligned, a ``\\label`` each."""
    out = [f"% {MARKER}", r"% needs \usepackage{booktabs}"]
    for k, t in enumerate(tables):
        align = "".join("r" if j > 0 and _numeric_column(t, j) else "l" for j in range(len(t.header)))
        out += [r"\begin{table}[t]", r"\centering", f"\\caption{{{latex_escape(t.title)}}}",
                f"\\label{{{_latex_label(t.title, k)}}}", r"\begin{tabular}{" + align + "}", r"\toprule",
                " & ".join(latex_escape(h) for h in t.header) + r" \\", r"\midrule"]
        for r, b in zip(t.rows, t.bold):
            out.append(" & ".join(f"\\textbf{{{latex_escape(c)}}}" if bb else latex_escape(c) for c, bb in zip(r, b)) + r" \\")
        out += [r"\bottomrule", r"\end{tabular}"] + [f"\\par {latex_escape(n)}" for n in t.notes] + [r"\end{table}", ""]
    out += [f"% reported: {_plain(c)}" for c in cites]
    return "\n".join(out) + "\n"


def csv_cell(s: str) -> str:
    """A CSV cell a spreadsheet shows as text: one starting with ``= + - @`` (or a tab or carriage return)
    that is not a number gets a leading ``'`` (OWASP's rule against formula injection)."""
    if s and s[0] in "=+-@\t\r":
        try:
            float(s)
        except ValueError:
            return "'" + s
    return s


def _csv(tables: list[Table]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for t in tables:
        w.writerow(["table", *(csv_cell(h) for h in t.header)])
        for r in t.rows:
            w.writerow([csv_cell(t.title), *(csv_cell(c) for c in r)])
    return buf.getvalue()


_SORT_JS = """
document.querySelectorAll('table.board th[data-col]').forEach(function (th) {
  th.addEventListener('click', function () {
    var table = th.closest('table'), body = table.tBodies[0];
    var rows = Array.from(body.rows), asc = th.dataset.asc !== '1';
    th.dataset.asc = asc ? '1' : '0';
    var idx = parseInt(th.dataset.col, 10);
    rows.sort(function (a, b) {
      var x = a.cells[idx].textContent, y = b.cells[idx].textContent;
      var nx = parseFloat(x), ny = parseFloat(y);
      var c = (isNaN(nx) || isNaN(ny)) ? x.localeCompare(y) : nx - ny;
      return asc ? c : -c;
    });
    rows.forEach(function (r) { body.appendChild(r); });
  });
});
"""


_CSS = ("body{font-family:sans-serif;margin:1.5em;max-width:1400px}"
        ".wide{overflow-x:auto;margin-bottom:1.5em}"  # a narrow window scrolls the table, not the page
        "table{border-collapse:collapse;font-variant-numeric:tabular-nums}"
        "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
        "th{cursor:pointer;background:#eee;font-weight:600}th.group{text-align:center;cursor:default}"
        "td:first-child,th:first-child{text-align:left;white-space:nowrap}"  # method names on one line
        "td{white-space:nowrap}"
        ".reported{color:#555;font-style:italic}.legend{color:#333;max-width:75em}"
        ".plots{display:flex;flex-wrap:wrap;gap:1em}figure{margin:0}figcaption{font-size:90%;max-width:260px}"
        "details.method summary{cursor:pointer;font-weight:600;margin:.6em 0}")

BOLD_RULE = ("Bold: the best figure of its column (the lowest error; the highest a1-a3 and success rate), "
             "compared only among rows scored on the same sequences, so an average is bolded only among rows "
             "averaged over the same sequences. Italic grey rows are figures reported in a paper (their citation "
             "is at the foot); the others were computed here by thermalbench score. Click a column's header to "
             "sort by it.")


def _header_groups(header: list[str]) -> list[tuple[str, int]] | None:
    """``[(group, span)]`` when the header reads as ``<sequence> <figure>`` pairs (``Trajectory1 ATE (m)``,
    ``Trajectory1 RPE (deg)``, ...): the HTML table then shows the sequence once over its figures and the
    figures' names in a second row, so five trajectories fit the page. None: one header row."""
    words = [h.split(" ", 1) for h in header]
    groups: list[tuple[str, int]] = []
    for w in words[1:]:
        g = w[0] if len(w) == 2 else ""
        if groups and groups[-1][0] == g and g:
            groups[-1] = (g, groups[-1][1] + 1)
        else:
            groups.append((g, 1))
    return groups if any(n > 1 for _, n in groups) else None


def _html_head(t: Table) -> str:
    """The header rows; each column's own ``<th>`` carries ``data-col`` (the column it sorts)."""
    def th(j: int, text: str, extra: str = "") -> str:
        return f"<th data-col='{j}'{extra}>{html.escape(text)}</th>"

    groups = _header_groups(t.header)
    if groups is None:
        return "<tr>" + "".join(th(j, h) for j, h in enumerate(t.header)) + "</tr>"
    top, sub = [th(0, t.header[0], " rowspan='2'")], []
    j = 1
    for g, n in groups:
        if n > 1:
            top.append(f"<th colspan='{n}' class='group'>{html.escape(g)}</th>")
            sub += [th(k, t.header[k].split(" ", 1)[1]) for k in range(j, j + n)]
        else:
            top.append(th(j, t.header[j], " rowspan='2'"))
        j += n
    return "<tr>" + "".join(top) + "</tr><tr>" + "".join(sub) + "</tr>"


def _html(tables: list[Table], cites: list[str], rows: list[Row] | None = None, title: str = "thermalbench leaderboard",
          preamble: str = "") -> str:
    parts = ["<!DOCTYPE html>", f"<!-- {MARKER} -->",
             f"<html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<meta name='viewport' content='width=device-width'><style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"] + ([preamble] if preamble else [])
    if tables:
        parts.append(f"<p class='legend'>{html.escape(BOLD_RULE)}</p>")
    for t in tables:
        parts.append(f"<h2>{html.escape(t.title)}</h2><div class='wide'><table class='board'><thead>{_html_head(t)}"
                     "</thead><tbody>")
        for i, (r, b) in enumerate(zip(t.rows, t.bold)):
            cls = " class='reported'" if t.is_reported(i) else ""
            parts.append(f"<tr{cls}>" + "".join(f"<td>{'<b>' if bb else ''}{html.escape(c)}{'</b>' if bb else ''}</td>"
                                                for c, bb in zip(r, b)) + "</tr>")
        parts.append("</tbody></table></div>")
        parts += [f"<p class='note'>{html.escape(n)}</p>" for n in t.notes]
    parts += [f"<p class='reported'>Reported: {html.escape(c)}</p>" for c in cites]
    plotted = [r for r in rows or [] if r.plots]
    if plotted:
        parts.append("<h2>Per-method plots</h2><p>Trajectories: top view in metres, the ground truth in black and "
                     "the estimate after the benchmark's alignment in red, its ATE in the caption. Loop PR curves: "
                     "the precision of the detections against the recall of ground-truth revisit keyframes, the "
                     "score threshold swept. Click a method's name to open its plots.</p>")
    for row in plotted:  # one method's plots open from its name
        parts.append(f"<details class='method'><summary>{html.escape(row.label)}</summary><div class='plots'>")
        parts += [f"<figure>{svg}<figcaption>{html.escape(title)}</figcaption></figure>" for title, svg in row.plots]
        parts.append("</div></details>")
    parts.append(f"<script>{_SORT_JS}</script></body></html>")
    return "\n".join(parts) + "\n"


def render_tables(tables: list[Table], fmt: str, cites: list[str], rows: list[Row] | None = None,
                  title: str = "thermalbench leaderboard", preamble: str = "") -> str:
    """``tables`` as one document of ``fmt`` (md, latex, csv or html; html adds the plots of ``rows``, and is titled
    ``title`` with the HTML ``preamble``, already escaped, before the tables).

    Raises:
        ConfigError: an unknown format.
    """
    if fmt not in FORMATS:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    return {"md": lambda: _md(tables, cites), "latex": lambda: _latex(tables, cites), "csv": lambda: _csv(tables),
            "html": lambda: _html(tables, cites, rows, title, preamble)}[fmt]()


@dataclass
class LeaderboardResult:
    path: Path
    tables: int
    rows: int

    def summary(self) -> str:
        return f"wrote {self.path} ({self.tables} tables, {self.rows} methods)"


def write_leaderboard(out: str | Path, fmt: str, db: str | Path | None = None, reported: str | Path | None = None,
                      config: str | None = None, overwrite: bool = False) -> LeaderboardResult:
    """Write the board from the database's submissions and the reported rows: one set of tables per
    (benchmark config, dataset); with ``config``, the rows must all be of that benchmark config.

    Raises:
        ConfigError: unknown format, nothing to show, or rows of another benchmark config than ``config``;
            ResultsDbError: an unreadable database; OutputError: ``out`` is a folder, inside a dataset, or a file
            that is not a board written by this function (unless ``overwrite``).
    """
    if fmt not in FORMATS:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    guard_output(out, "leaderboard", is_board, overwrite)
    rows = (load_reported(reported) if reported else []) + (rows_from_db(db) if db else [])
    if not rows:
        raise ConfigError("nothing to show: no reported rows and no scored submissions")
    other = sorted({f"{r.label} ({r.benchmark_config})" for r in rows if config is not None and r.benchmark_config != config})
    if other:
        raise ConfigError(f"--config {config}: cannot combine results of other benchmark configs: {', '.join(other[:3])}"
                          f"{' ...' if len(other) > 3 else ''} (leave --config out for one table per config)")
    tables = build_tables(rows)
    cites = sorted({r.citation for r in rows if r.reported and r.citation})
    atomic_write_text(Path(out), render_tables(tables, fmt, cites, rows))
    return LeaderboardResult(Path(out), len(tables), len({r.label for r in rows}))


__all__ = ["FORMATS", "LeaderboardResult", "Row", "Table", "build_tables", "load_reported", "mean_of", "paper_row_of",
           "render_tables", "rows_from_db", "write_leaderboard"]
