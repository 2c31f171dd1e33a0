"""Benchmark: the evaluation server's load figures, over real HTTP on localhost.

A synthetic drive is ingested and released (its one sequence held out); a submission is made from its ground
truth with noise. Then ``thermalbench serve`` runs with ``--workers`` scoring processes and the script measures:

- uploads accepted per second (``--uploads`` archives posted by 4 clients at once) and scored per second (until
  the last is scored), beside the floor: the same archive scored in this process (``score_submission``), so
  ``workers / floor_s`` is what the workers could do at best;
- the latency of the leaderboard page (``GET /``) and of ``GET /api/leaderboard`` with ``--published`` scored and
  published submissions in the database (``--requests`` each, one client): the first request (which builds the
  board) alone, then the p50 and p99 of the others (before 2026-12-18 the p99 took in the first request too, which
  with 30 requests made it most of the first's time).

- the cost of what each request does first: opening the store and reading the board's key (``published_key``),
  the mean of 50, beside a bare connection to the same database.

The database is SQLite in the work folder, or the PostgreSQL database of ``--db postgresql://...`` (an empty one:
the script refuses a database that holds uploads).

Usage::

    python benchmarks/bench_server.py [--published 1000] [--uploads 20] [--workers 2] [--requests 50]
                                      [--db postgresql://...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import requests
import yaml
from _machine import Meter, describe

from thermalbench.dataset import Dataset, register_sequences
from thermalbench.geometry import write_tum
from thermalbench.harness.score import score_submission
from thermalbench.release import release
from thermalbench.server.store import open_store

META = {"method": "bench", "version": "1", "authors": ["the benchmark"],
        "inputs": {"thermal": True, "rgb": False, "lidar": False, "gnss": False, "external_data": False}}


def _setup(work: Path) -> tuple[Path, Path]:
    """(private ground truth, a submission archive) of a 20 s synthetic drive at 96x64."""
    py = sys.executable
    subprocess.run([py, "-m", "thermalbench", "-q", "synth", str(work / "drive"), "--duration", "20", "--width", "96",
                    "--height", "64"], check=True)
    ds = work / "ds"
    (work / "gnss.yaml").write_text("gnss:\n  fusion: gnss\n")  # the ground truth's quality does not matter here
    subprocess.run([py, "-m", "thermalbench", "-q", "ingest", str(work / "drive" / "recording.bag"), "--calib",
                    str(work / "drive" / "calib.yaml"), "--out", str(ds), "--sequence", "drive1", "--no-depth",
                    "--config", str(work / "gnss.yaml")], check=True)
    register_sequences(ds, [], {"test": ["drive1"]})
    release(ds, work / "public", work / "gt")
    sub = work / "sub"
    (sub / "trajectories").mkdir(parents=True)
    (sub / "meta.yaml").write_text(yaml.safe_dump(META))
    gt = Dataset(ds).sequence("drive1").poses()
    est = gt.poses.copy()
    est[:, :3, 3] += np.random.default_rng(0).normal(0, 0.3, (len(est), 3))
    write_tum(sub / "trajectories" / "drive1.tum", gt.stamps_ns, est)
    return work / "gt", Path(shutil.make_archive(str(work / "sub"), "zip", sub))


def _percentiles(xs: list[float]) -> dict[str, float]:
    """The first request's time (the board is built), then the p50, p99 and mean of the others (cached)."""
    a = np.asarray(xs[1:]) * 1e3
    return {"first_ms": round(float(xs[0]) * 1e3, 2), "p50_ms": round(float(np.percentile(a, 50)), 2),
            "p99_ms": round(float(np.percentile(a, 99)), 2), "mean_ms": round(float(a.mean()), 2)}


def _open_cost(db: str | Path, n: int = 50) -> dict[str, float]:
    """Mean milliseconds of a bare connection to ``db`` and of ``open_store`` + ``published_key`` (a request's start)."""
    from thermalbench.server.sql import connect

    def key() -> None:
        with open_store(db) as st:
            st.published_key()

    out = {}
    for name, f in (("connect_ms", lambda: connect(db).close()), ("open_and_key_ms", key)):
        f()
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        out[name] = round((time.perf_counter() - t0) / n * 1e3, 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--published", type=int, default=1000)
    ap.add_argument("--uploads", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--requests", type=int, default=50)
    ap.add_argument("--work", type=Path)
    ap.add_argument("--db", help="an empty PostgreSQL database (postgresql://...) instead of SQLite in the work folder")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_server_"))
    gt, archive = _setup(work) if not (work / "gt").exists() else (work / "gt", work / "sub.zip")
    with Meter() as floor:
        report = score_submission(archive, gt).report
    score_json = json.dumps(report.to_json(), sort_keys=True)
    db: str | Path = work / "server.sqlite"
    if args.db:
        db = args.db
        with open_store(db) as st:
            if st.uploads() or st.teams():
                raise SystemExit(f"{args.db}: holds teams or uploads already; give an empty database")
    else:
        for p in work.glob("server.sqlite*"):
            p.unlink()
    with open_store(db) as st:
        teams = [st.add_team(f"team{k}") for k in range(10)]
        for i in range(args.published):
            up = st.add_upload(teams[i % 10].team, f"{i:064x}", 1, str(archive), "ltd-v2", daily_limit=10**9)
            job = st.claim("bench", 10**12)
            assert job is not None and job.id == up.id
            st.finish(job.id, "bench", score_json=score_json)
            st.publish(teams[i % 10].team, job.id)
        tokens = [t.token for t in teams]
    store_open_ms = _open_cost(db)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"http://127.0.0.1:{port}"
    shutil.rmtree(work / "uploads", ignore_errors=True)
    proc = subprocess.Popen([sys.executable, "-m", "thermalbench", "-q", "serve", "--gt", str(gt), "--db", str(db),
                             "--port", str(port), "--workers", str(args.workers), "--daily-limit", str(10**6),
                             "--storage", str(work / "uploads")], start_new_session=True)
    try:
        for _ in range(600):
            try:
                requests.get(url + "/api/leaderboard", timeout=60)
                break
            except requests.ConnectionError:
                time.sleep(0.1)
        pages: dict[str, list[float]] = {"/": [], "/api/leaderboard": []}
        size = {}
        for path, times in pages.items():
            for _ in range(args.requests):
                t0 = time.perf_counter()
                r = requests.get(url + path, timeout=300)
                times.append(time.perf_counter() - t0)
                r.raise_for_status()
                size[path] = len(r.content)
        body = archive.read_bytes()

        def post(k: int) -> int:
            r = requests.post(url + "/api/submissions", data=body, timeout=300,
                              headers={"Authorization": f"Bearer {tokens[k % 10]}", "Content-Type": "application/zip"})
            r.raise_for_status()
            return int(r.json()["id"])

        with Meter() as accepted:
            with ThreadPoolExecutor(4) as pool:
                ids = list(pool.map(post, range(args.uploads)))
        with Meter() as scored:
            with open_store(db) as st:
                while any(st.upload(i).state in ("queued", "scoring") for i in ids):
                    time.sleep(0.05)
        scored_s = accepted.span.wall_s + scored.span.wall_s
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(60)
    doc = {"machine": describe(), "database": "postgresql" if args.db else "sqlite", "published": args.published,
           "workers": args.workers,
           "page": {"path": "/", "bytes": size["/"], **_percentiles(pages["/"])},
           "leaderboard_json": {"path": "/api/leaderboard", "bytes": size["/api/leaderboard"],
                                **_percentiles(pages["/api/leaderboard"])},
           "uploads": args.uploads, "accepted_per_s": round(args.uploads / accepted.span.wall_s, 2),
           "scored_per_s": round(args.uploads / scored_s, 2), "floor_score_s": round(floor.span.wall_s, 3),
           "floor_scored_per_s": round(args.workers / floor.span.wall_s, 2),
           "store_open": store_open_ms, "steal_pct": max(accepted.span.steal_pct, scored.span.steal_pct)}
    print(f"machine: {describe()}; {doc['database']}; {args.published} published submissions, {args.workers} scoring "
          "workers")
    for key in ("page", "leaderboard_json"):
        d = doc[key]
        print(f"GET {d['path']}: the first request {d['first_ms']} ms (the board built), then p50 {d['p50_ms']} ms, "
              f"p99 {d['p99_ms']} ms over the other {args.requests - 1} ({d['bytes'] / 1e6:.2f} MB)")
    print(f"uploads: {doc['accepted_per_s']} accepted/s, {doc['scored_per_s']} scored/s (floor: one archive scored in "
          f"{doc['floor_score_s']} s here, {doc['floor_scored_per_s']}/s for {args.workers} workers at best)")
    print(f"a request's start: connect {store_open_ms['connect_ms']} ms, open_store + published_key "
          f"{store_open_ms['open_and_key_ms']} ms (mean of 50)")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
