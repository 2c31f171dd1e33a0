"""The ground truth's acceptance run (docs/ground-truth.md): every scene of the synthetic generator, each drive
ingested three ways (the default LiDAR-GNSS graph with the attitude topic, the same without it, and the GNSS alone
without it), each checked against the drive's truth with ``gt-report``.

Usage: ``python tools/gt_acceptance.py WORK [--scenes canyon open_road sparse hill] [--city-seeds 22 23]
[--duration 30] [--city-duration 40]`` (640x480 drives; about 3 minutes per drive on 2 CPU cores). Drives and
sequences already in ``WORK`` are reused. Prints one line per ingest and writes ``WORK/acceptance.json`` (the
figures, the arguments and the code version) and ``WORK/acceptance.md`` (the table of docs/ground-truth.md).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from thermalbench import __version__
from thermalbench.fileio import atomic_write_json, atomic_write_text
from thermalbench.groundtruth.report import gt_report
from thermalbench.ingest import IngestConfig, ingest
from thermalbench.synth import SynthConfig, synthesize

# the bar of issue 36: position RMSE, orientation median, depth median, within 3 %, within 10 %
BAR = {"position_rmse_m": 0.03, "orientation_median_deg": 0.1, "depth_median_m": 0.05, "within_3pct": 0.98,
       "within_10pct": 0.995}
# the ingest configs (as YAML mappings); the RGB images are not written (nothing here reads them)
WAYS: dict[str, dict[str, Any]] = {
    "attitude topic + graph": {"write_rgb": False},
    "graph without attitude": {"write_rgb": False, "topics": {"attitude": "none"}},
    "GNSS alone, no attitude": {"write_rgb": False, "topics": {"attitude": "none"}, "gnss": {"fusion": "gnss"}},
}


def measure(work: Path, scene: str, seed: int, duration: float) -> list[dict[str, Any]]:
    src = work / f"{scene}_{seed}_src"
    if not (src / "truth" / "settings.json").exists():
        synthesize(src, SynthConfig(scene=scene, seed=seed, duration_s=duration, width=640, height=480), overwrite=True,
                   jobs=2)
    rows = []
    for i, way in enumerate(WAYS):
        ds = work / f"{scene}_{seed}_{i}"
        if not (ds / "s" / "manifest.json").exists():
            res = ingest([src / "recording.bag"], src / "calib.yaml", ds, "s", IngestConfig.from_dict(WAYS[way]), jobs=2)
            warnings = list(res.warnings)
        else:
            warnings = []
        rep = gt_report(ds / "s", src / "truth").to_dict()
        manifest = json.loads((ds / "s" / "manifest.json").read_text())
        fusion = manifest["config"]["ingest"]["gnss"].get("fusion") or {}
        pose, depth = rep["truth"]["pose"], rep["truth"]["depth"]["all"]
        row = {"scene": scene, "seed": seed, "way": way, "frames": rep["frames"], "valid": pose["frames"],
               "position_rmse_m": pose["position_rmse_m"], "orientation_median_deg": pose["orientation_median_deg"],
               "orientation_p95_deg": pose["orientation_p95_deg"], "depth_median_m": depth["median_abs_m"],
               "within_3pct": depth["within_3pct"], "within_10pct": depth["within_10pct"],
               "lidar_between_degenerate": fusion.get("lidar_between_degenerate"),
               "lidar_between_gnss_inconsistent": fusion.get("lidar_between_gnss_inconsistent"),
               "fallback_frames": fallback_frames(fusion), "warnings": warnings}
        print(f"{scene} seed {seed} {way}: {pose['frames']}/{rep['frames']} poses, position RMSE "
              f"{100 * row['position_rmse_m']:.2f} cm, orientation median {row['orientation_median_deg']:.3f} deg, "
              f"depth median {100 * row['depth_median_m']:.1f} cm, {100 * row['within_3pct']:.2f} % / "
              f"{100 * row['within_10pct']:.2f} %, fallback frames {row['fallback_frames']}", flush=True)
        rows.append(row)
    return rows


def fallback_frames(fusion: dict[str, Any]) -> int | None:
    """The frames the self-check gave the GNSS-only truth (its stretches may overlap), None without a fusion."""
    check = fusion.get("self_check")
    if check is None:
        return None
    return len({i for st in check["stretches"] for i in range(st["first_frame"], st["last_frame"] + 1)})


def table(rows: list[dict[str, Any]]) -> str:
    out = ["| scene | seed | orientation source | frames with pose | position RMSE (cm) | orientation median (deg) | "
           "depth median (cm) | within 3 % | within 10 % | LiDAR pairs degenerate / against GNSS | self-check "
           "fallback frames | bar |", "|" + "---|" * 12]
    for r in rows:
        meets = (r["position_rmse_m"] <= BAR["position_rmse_m"]
                 and r["orientation_median_deg"] <= BAR["orientation_median_deg"]
                 and r["depth_median_m"] <= BAR["depth_median_m"] and r["within_3pct"] >= BAR["within_3pct"]
                 and r["within_10pct"] >= BAR["within_10pct"])
        pairs = ("-" if r["lidar_between_degenerate"] is None
                 else f"{r['lidar_between_degenerate']} / {r['lidar_between_gnss_inconsistent']}")
        out.append(f"| {r['scene']} | {r['seed']} | {r['way']} | {r['valid']} / {r['frames']} | "
                   f"{100 * r['position_rmse_m']:.2f} | {r['orientation_median_deg']:.3f} | "
                   f"{100 * r['depth_median_m']:.1f} | {100 * r['within_3pct']:.2f} % | "
                   f"{100 * r['within_10pct']:.2f} % | {pairs} | {r['fallback_frames'] if r['fallback_frames'] is not None else '-'} | "
                   f"{'met' if meets else 'not met'} |")
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("work", type=Path)
    ap.add_argument("--scenes", nargs="+", default=["canyon", "open_road", "sparse", "hill"])
    ap.add_argument("--city-seeds", type=int, nargs="+", default=[22, 23])
    ap.add_argument("--seed", type=int, default=22, help="the seed of the straight-road scenes")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of each straight-road drive (about 300 m)")
    ap.add_argument("--city-duration", type=float, default=40.0)
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    a.work.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    for scene in a.scenes:
        rows += measure(a.work, scene, a.seed, a.duration)
    for seed in a.city_seeds:
        rows += measure(a.work, "city", seed, a.city_duration)
    record = {"version": __version__, "arguments": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()},
              "bar": BAR, "rows": rows}
    atomic_write_json(a.work / "acceptance.json", record)
    atomic_write_text(a.work / "acceptance.md", table(rows))
    print(table(rows))


if __name__ == "__main__":
    main()
