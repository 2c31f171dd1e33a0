"""``thermalbench reproduce``: the paper's experiment from one command (docs/reproduce.md).

:func:`reproduce` builds the stage graph of a benchmark and preset (:mod:`thermalbench.reproduce.benchmark`), runs
what is not cached in ``OUT/stages`` (:mod:`thermalbench.reproduce.graph`), and writes ``OUT/tables/``,
``OUT/report.html`` (copied from the tables stage), ``OUT/summary.json`` (every figure, every stage's status and
seconds) and ``OUT/results.sqlite``.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermalbench import __version__
from thermalbench.errors import ConfigError
from thermalbench.fileio import atomic_write_text
from thermalbench.reproduce.benchmark import PRESETS, Preset, build_graph, get_preset
from thermalbench.reproduce.graph import GraphResult, Progress, code_digest, run_graph

DEFAULT_REPORTED = Path(__file__).resolve().parents[2] / "leaderboard" / "reported"


@dataclass
class ReproduceResult:
    out: Path
    graph: GraphResult
    summary_path: Path
    tables: list[Path]
    preset: Preset

    @property
    def ok(self) -> bool:
        return not self.graph.failed()

    @property
    def claims(self) -> list[dict[str, Any]]:
        t = self.graph.outcomes.get("tables")
        found: list[dict[str, Any]] = (t.result or {}).get("claims", []) if t is not None else []
        return found

    def summary(self) -> str:
        t = self.graph.outcomes.get("tables")
        brief = str((t.result or {}).get("brief", "")) if t is not None else ""
        lines = ([brief.rstrip()] if brief else []) + [self.graph.summary()]
        word = {True: "holds", False: "does not hold", None: "not measured"}
        if self.claims:
            lines.append(f"What this run says (preset {self.preset.name}: {self.preset.description}):")
        lines += [f"  {c['claim']}: {word[c['holds']]} ({c['evidence']})" for c in self.claims]
        if self.tables:
            lines.append(f"tables in {self.out / 'tables'}, report {self.out / 'report.html'}, figures "
                         f"{self.summary_path}")
        return "\n".join(lines)


def reproduce(benchmark: str, preset: str, out: str | Path, *, methods: list[str] | None = None, jobs: int = 1,
              threads: int | None = None, ray_address: str | None = None, reported: str | Path | None = None,
              progress: Progress | None = None) -> ReproduceResult:
    """Run the reproduction of ``benchmark`` (``synthetic-ltd`` or a converted dataset's folder) at ``preset``
    into ``out``; stages already in ``out/stages`` are reused.

    Raises:
        ConfigError: an unknown preset, benchmark or method (the known ones listed), a Ray address that does not
            answer; DatasetError: a dataset without a test split. Nothing in ``out`` is touched then.
    """
    p = get_preset(preset)
    rep = Path(reported) if reported is not None else (DEFAULT_REPORTED if DEFAULT_REPORTED.is_dir() else None)
    if rep is not None and not rep.is_dir():
        raise ConfigError(f"--reported {rep}: not a folder of reported-results YAML files")
    stages = build_graph(benchmark, p, methods, rep)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    code = code_digest()
    t0 = time.time()
    result = run_graph(stages, out / "stages", jobs=jobs, threads=threads, ray_address=ray_address, progress=progress)
    tables_stage = result.outcomes["tables"]
    written: list[Path] = []
    if tables_stage.status in ("done", "cached") and tables_stage.path is not None:
        for name in ("tables", "report.html"):
            src, dst = tables_stage.path / name, out / name
            tmp = out / f".{name}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            (shutil.copytree if src.is_dir() else shutil.copy2)(src, tmp)
            if dst.is_dir():
                shutil.rmtree(dst)
            tmp.replace(dst)
        written = sorted((out / "tables").iterdir())
    figures = (tables_stage.result or {}).get("rows", {}) if tables_stage.status in ("done", "cached") else {}
    by_kind: dict[str, float] = {}
    for o in result.outcomes.values():
        by_kind[o.kind] = by_kind.get(o.kind, 0.0) + (o.seconds or 0.0)
    doc: dict[str, Any] = {
        "benchmark": benchmark, "preset": p.to_dict(), "methods": methods, "jobs": jobs, "ray": ray_address,
        "thermalbench": __version__, "code_digest": code, "started_at": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(t0)),
        "wall_s": round(result.wall_s, 1),
        "stage_seconds_by_kind": {k: round(v, 1) for k, v in by_kind.items()},
        "stages": {o.name: {"kind": o.kind, "status": o.status, "seconds": o.seconds, "error": o.error,
                            "key": o.key, "result": o.result if o.kind not in ("tables",) else None}
                   for o in result.outcomes.values()},
        "figures": figures,
        "claims": (tables_stage.result or {}).get("claims", []) if tables_stage.status in ("done", "cached") else [],
    }
    summary_path = out / "summary.json"
    atomic_write_text(summary_path, json.dumps(doc, indent=2, default=str) + "\n")
    _write_sqlite(out / "results.sqlite", doc)
    return ReproduceResult(out, result, summary_path, written, p)


def _write_sqlite(path: Path, doc: dict[str, Any]) -> None:
    """``stages(name, kind, status, seconds, error)`` and ``metrics(run, task, sequence, metric, value)``, made anew
    (under a temporary name, then renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)
    con = sqlite3.connect(tmp)
    try:
        con.execute("CREATE TABLE stages (name TEXT PRIMARY KEY, kind TEXT, status TEXT, seconds REAL, error TEXT)")
        con.execute("CREATE TABLE metrics (run TEXT, task TEXT, sequence TEXT, metric TEXT, value REAL)")
        con.executemany("INSERT INTO stages VALUES (?, ?, ?, ?, ?)",
                        [(n, s["kind"], s["status"], s["seconds"], s["error"]) for n, s in doc["stages"].items()])
        rows = []
        for run, fig in doc["figures"].items():
            for task in ("trajectory", "depth", "loops"):
                for seq, metrics in fig.get(task, {}).items():
                    rows += [(run, task, seq, k, float(v)) for k, v in metrics.items() if isinstance(v, (int, float))
                             and not isinstance(v, bool)]
            rows += [(run, "efficiency", None, k, float(v)) for k, v in fig.get("efficiency", {}).items()
                     if isinstance(v, (int, float)) and not isinstance(v, bool)]
        con.executemany("INSERT INTO metrics VALUES (?, ?, ?, ?, ?)", rows)
        con.commit()
    finally:
        con.close()
    tmp.replace(path)


__all__ = ["PRESETS", "ReproduceResult", "reproduce"]
