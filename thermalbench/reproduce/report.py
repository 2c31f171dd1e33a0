"""What a reproduction writes from its scores: ``tables/{table1,table2,loops,efficiency}.{md,tex,csv,html}``,
``report.html`` (trajectories against the ground truth, loop PR curves, depth error by range, training curves)
and the per-run figures that ``summary.json`` and ``results.sqlite`` hold.

Each run is one computed row labelled ``METHOD [BENCHMARK/PRESET]``; the paper's reported rows (``--reported``
folder, ``leaderboard/reported``) come in tables of their own and in the "beside" tables, never averaged with the
computed ones (thermalbench.harness.leaderboard builds every table).
"""

from __future__ import annotations

import csv
import html
import json
from pathlib import Path
from typing import Any

import numpy as np

from thermalbench.fileio import atomic_write_text
from thermalbench.harness.leaderboard import Row, Table, build_tables, load_reported, mean_of, render_tables
from thermalbench.harness.svgplot import Line, svg_plot

TABLES = {"table1": "Trajectory", "table2": "Depth", "loops": "Loop closure", "efficiency": "Efficiency"}
EXTENSIONS = {"md": "md", "latex": "tex", "csv": "csv", "html": "html"}
COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf", "#393b79", "#637939")


def _scores(inputs: dict[str, Path]) -> dict[str, dict[str, dict[str, Any]]]:
    """run name -> sequence -> score JSON."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for name, folder in inputs.items():
        if name.startswith("score."):
            _, rest = name.split(".", 1)
            run, seq = rest.rsplit(".", 1)
            out.setdefault(run, {})[seq] = json.loads((folder / "score.json").read_text())
    return out


def computed_rows(scores: dict[str, dict[str, dict[str, Any]]], params: dict[str, Any]) -> list[Row]:
    """One row per run: trajectory and loops of the test trajectories, depth of the depth sequences, efficiency as
    the mean over the trajectory runs' measured figures."""
    rows = []
    for run in params["runs"]:
        per = scores.get(run["name"], {})
        if not per:
            continue
        first = next(iter(per.values()))
        meta = first["submission"]["meta"]
        traj = {s: per[s]["trajectory"][s] for s in params["trajectories"] if s in per and s in per[s]["trajectory"]}
        loops = {s: per[s]["loops"][s] for s in params["trajectories"] if s in per and s in per[s].get("loops", {})}
        depth = {s: per[s]["depth"][s] for s in params["depth_sequences"] if s in per and s in per[s].get("depth", {})}
        effs = [per[s]["efficiency"] for s in params["trajectories"] if s in per]
        eff: dict[str, Any] = {}
        if effs and all(e.get("fps") for e in effs):
            eff = {k: v for k, v in effs[0].items() if v is not None}
            eff["fps"] = float(np.mean([e["fps"] for e in effs]))
            eff["memory_mb"] = float(np.max([e.get("memory_mb") or 0.0 for e in effs]))
        label = f"{meta['method']} [{params['label']}]"
        rows.append(Row(label, False, None, first["benchmark_config"], params["label"], first["metric_version"],
                        traj, depth, loops, eff, dict(meta.get("inputs") or {}), meta["method"]))
    return rows


def write_outputs(out: Path, inputs: dict[str, Path], params: dict[str, Any]) -> dict[str, Any]:
    """Write ``out/tables/*`` and ``out/report.html``; returns every computed figure (for summary.json)."""
    scores = _scores(inputs)
    rows = computed_rows(scores, params)
    reported = load_reported(params["reported"]) if params.get("reported") else []
    every = build_tables(reported + rows)
    cites = sorted({r.citation for r in reported if r.citation})
    (out / "tables").mkdir()
    for stem, prefix in TABLES.items():
        part = [t for t in every if t.title.startswith(prefix)]
        for fmt, ext in EXTENSIONS.items():
            text = render_tables(part, fmt, cites, rows if fmt == "html" else None) if part else \
                f"(no {prefix.lower()} figures in this reproduction)\n"
            atomic_write_text(out / "tables" / f"{stem}.{ext}", text)
    atomic_write_text(out / "report.html", _report_html(rows, scores, inputs, params, every))
    figures = {r.method: {"trajectory": {s: {k: m.get(k) for k in ("ate_rmse_m", "rpe_trans_m_rmse", "rpe_rot_deg_rmse",
                                                                  "scale", "completeness", "failed")}
                                         for s, m in r.trajectory.items()},
                          "depth": {s: {k: m.get(k) for k in ("abs_rel", "sq_rel", "rmse", "a1", "a2", "a3")}
                                    for s, m in r.depth.items()},
                          "loops": {s: {k: m.get(k) for k in ("gt_events", "detected_events", "false_detections",
                                                              "precision", "recall", "auc")}
                                    for s, m in r.loops.items()},
                          "efficiency": r.efficiency}
               for r in rows}
    own = [t for t in every if t.title.endswith(f"dataset {params['label']})")]  # the computed rows' tables
    return {"rows": figures, "claims": claims(rows), "brief": render_tables(own, "md", []).split("\n", 2)[2],  # without the file marker
            "tables": {t.title: {"header": t.header, "rows": t.rows} for t in every}}


def claims(rows: list[Row]) -> list[dict[str, Any]]:
    """The paper's claims, checked on the computed rows: ``{claim, holds (None: not measurable here), evidence}``.
    Rows are found by the methods' display names (DarkSLAM, DarkSLAM without ECA / SKA, Voedisch et al., ...)."""
    by = {r.name: r for r in rows}
    out: list[dict[str, Any]] = []

    traj = {r.name: a for r in rows if r.trajectory and (a := mean_of(r.trajectory, "ate_rmse_m")) is not None
            and all(m.get("ate_rmse_m") is not None for m in r.trajectory.values())}
    if "DarkSLAM" in by and "DarkSLAM" in traj:
        others = {k: v for k, v in traj.items() if k != "DarkSLAM" and not k.startswith("DarkSLAM")}
        best = min(others.items(), key=lambda kv: kv[1]) if others else None
        out.append({"claim": "DarkSLAM has the lowest ATE", "holds": best is None or traj["DarkSLAM"] < best[1],
                    "evidence": f"DarkSLAM {traj['DarkSLAM']:.2f} m average ATE"
                                + (f"; the best other method, {best[0]}, {best[1]:.2f} m" if best else "")})
    odo = "DarkSLAM (odometry only)" if "DarkSLAM (odometry only)" in traj else "DarkSLAM"
    if odo in traj and "DarkSLAM without ECA" in traj:
        out.append({"claim": "ECA lowers the ATE", "holds": traj[odo] < traj["DarkSLAM without ECA"],
                    "evidence": f"{odo} {traj[odo]:.2f} m, without ECA {traj['DarkSLAM without ECA']:.2f} m"})
    rel = {r.name: a for r in rows if (a := mean_of(r.depth, "abs_rel")) is not None}
    if "DarkSLAM" in rel and "DarkSLAM without SKA" in rel:
        out.append({"claim": "SKA lowers the depth AbsRel", "holds": rel["DarkSLAM"] < rel["DarkSLAM without SKA"],
                    "evidence": f"DarkSLAM {rel['DarkSLAM']:.4f}, without SKA {rel['DarkSLAM without SKA']:.4f}"})
    events = {r.name: (sum(int(m.get("detected_events", 0)) for m in r.loops.values()),
                       sum(int(m.get("gt_events", 0)) for m in r.loops.values())) for r in rows if r.loops}
    voe = next((k for k in events if k.startswith("Voedisch")), None)
    if "DarkSLAM" in events and voe:
        (d, n), (v, _) = events["DarkSLAM"], events[voe]
        out.append({"claim": "LoopNet detects more loop events than Voedisch et al.", "holds": d > v,
                    "evidence": f"DarkSLAM {d} of {n}, {voe} {v} of {n}"})
    floor = traj.get("constant-velocity floor")
    if floor is not None:
        methods = sorted((k for k in traj if k != "constant-velocity floor"), key=traj.__getitem__)
        beat = [k for k in methods if traj[k] < floor]
        not_beat = [k for k in methods if traj[k] >= floor]
        out.append({"claim": "every method beats the constant-velocity floor", "holds": not not_beat,
                    "evidence": f"floor {floor:.2f} m; below it: "
                                + (", ".join(f"{k} {traj[k]:.2f} m ({100 * (1 - traj[k] / floor):.0f} % lower)"
                                             for k in beat) or "none")
                                + ("; not below it: " + ", ".join(f"{k} {traj[k]:.2f} m" for k in not_beat)
                                   if not_beat else "")})
    return out


def _claims_html(found: list[dict[str, Any]]) -> str:
    if not found:
        return ""
    word = {True: "holds", False: "does not hold", None: "not measured"}
    return ("<h2>The paper's claims on this benchmark</h2><ul>" + "".join(
        f"<li><b>{html.escape(c['claim'])}</b>: {word[c['holds']]} ({html.escape(c['evidence'])})</li>" for c in found)
        + "</ul>")


def _legend(items: list[tuple[str, str]]) -> str:
    return "<div class='legend'>" + "".join(
        f"<span><i style='background:{c}'></i>{html.escape(n)}</span>" for n, c in items) + "</div>"


def _report_html(rows: list[Row], scores: dict[str, dict[str, dict[str, Any]]], inputs: dict[str, Path],
                 params: dict[str, Any], tables: list[Table]) -> str:
    colour = {r.method: COLOURS[k % len(COLOURS)] for k, r in enumerate(rows)}
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'>",
             f"<title>thermalbench reproduction: {html.escape(params['label'])}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:1400px}figure{margin:0 1em 1em 0;display:inline-block;"
             "vertical-align:top}.legend span{margin-right:1em;white-space:nowrap}.legend i{display:inline-block;"
             "width:12px;height:12px;margin-right:4px}table{border-collapse:collapse}td,th{border:1px solid #bbb;"
             "padding:2px 6px;text-align:right}td:first-child{text-align:left}</style></head><body>",
             f"<h1>Reproduction: {html.escape(params['label'])}</h1>",
             "<p>Computed rows are this reproduction's; the tables in <code>tables/</code> put them beside the paper's "
             "reported rows. Figures of a synthetic benchmark say how the methods compare on it, not what they "
             "reach on the real dataset.</p>",
             _claims_html(claims(rows)),
             "<h2>Trajectories against the ground truth</h2><p>Top view, metres; each estimate after the benchmark's "
             "alignment; ground truth in black.</p>"]
    for seq in params["trajectories"]:
        # eleven methods: the legend goes under the plot, not over its lines
        lines: list[Line] = []
        legend = [("ground truth", "#000")]
        gt = None
        for r in rows:
            tr = r.trajectory.get(seq, {}).get("track")
            if tr and tr.get("gt"):
                gt = np.asarray(tr["gt"])[:, :2]
                lines.append((np.asarray(tr["est"])[:, :2], colour[r.method], None))
                legend.append((f"{r.name} (ATE {r.trajectory[seq]['ate_rmse_m']:.2f} m)", colour[r.method]))
        if gt is None:
            continue
        plot = svg_plot([(gt, "#000", None), *lines], equal=True, size=460, xlabel="x (m)", ylabel="y (m)")
        parts.append(f"<figure>{plot}<figcaption>{html.escape(seq)} (straight segments of the ground truth bridge "
                     f"GNSS gaps){_legend(legend)}</figcaption></figure>")
    parts.append("<h2>Loop detectors: precision-recall</h2><p>Recall of ground-truth revisit keyframes against the "
                 "precision of the detections, the score threshold swept.</p>")
    for seq in params["trajectories"]:
        curves: list[Line] = []
        pr_legend: list[tuple[str, str]] = []
        for r in rows:
            c = r.loops.get(seq, {}).get("pr_curve")
            if c and c.get("recall"):
                curves.append((np.stack([c["recall"], c["precision"]], 1), colour[r.method], None))
                pr_legend.append((f"{r.name} (AP {r.loops[seq].get('auc', 0):.2f})", colour[r.method]))
        if curves or any(seq in r.loops for r in rows):
            empty = "no loop detector made a detection on this sequence (the loop table counts 0 detected events)"
            plot = svg_plot(curves, equal=False, box=((0, 0), (1, 1)), size=320, xlabel="recall", ylabel="precision",
                            empty=empty)
            parts.append(f"<figure>{plot}<figcaption>{html.escape(seq)}{_legend(pr_legend)}</figcaption></figure>")
    parts.append("<h2>Depth error by range</h2>")
    bins: list[str] = []
    for r in rows:
        for m in r.depth.values():
            bins += [b for b in m.get("by_range", {}) if b not in bins]
    if bins:
        parts.append("<table><tr><th>method</th><th>sequence</th>" + "".join(f"<th>AbsRel {html.escape(b)} m</th>"
                                                                          for b in bins) + "</tr>")
        for r in rows:
            for seq, m in r.depth.items():
                cells = [f"{m['by_range'][b]['abs_rel']:.4f}" if b in m.get("by_range", {}) else "-" for b in bins]
                parts.append(f"<tr><td>{html.escape(r.name)}</td><td>{html.escape(seq)}</td>"
                             + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        parts.append("</table>")
    parts.append("<h2>Training curves</h2><p>Loss per step (log scale on the y axis).</p>")
    for name, folder in sorted(inputs.items()):
        log_csv = folder / "run" / "log.csv"
        if name.startswith("train.") and log_csv.exists():
            with open(log_csv, newline="") as fh:
                data = [(float(r["step"]), float(r["loss"])) for r in csv.DictReader(fh) if r.get("loss")]
            if len(data) > 1:
                pts = np.array(data)
                pts[:, 1] = np.log10(np.maximum(pts[:, 1], 1e-9))
                plot = svg_plot([(pts, '#1f77b4', None)], equal=False, size=280, xlabel="step", ylabel="log10 loss")
                parts.append(f"<figure>{plot}<figcaption>"
                             f"{html.escape(name[len('train.'):])}: steps {int(pts[0, 0])}-{int(pts[-1, 0])}, loss "
                             f"{data[0][1]:.3g} to {data[-1][1]:.3g}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


__all__ = ["TABLES", "claims", "computed_rows", "write_outputs"]
