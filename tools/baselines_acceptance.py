"""Every registered method on one synthetic test drive with revisits, beside the constant-velocity floor: the
trainable ones trained with their ``cpu-small`` presets on the training drives (one per ``--train-seeds`` seed),
DarkSLAM's loop threshold calibrated on another drive, the ORB vocabularies built from the training drives;
each run validated and scored by the harness into ``WORK/results.db``; ``WORK/leaderboard.md`` is
``thermalbench leaderboard`` over those results and the paper's reported rows.

Usage: ``python tools/baselines_acceptance.py WORK [--duration 120] [--test-seed 3] [--train-duration 40]
[--train-seeds 11 13 14 15] [--calib-seed 12] [--calib-duration 80] [--steps 1500] [--loop-steps 400] [--turns left|both]``
The training and calibration drives have the test drive's road grid (block spacing).
Parts already in ``WORK`` are reused: drives (``WORK/<name>_ds``, from ``WORK/<name>_src`` recordings),
training runs (``WORK/train/<method>`` with a ``checkpoint.pt``, ``WORK/train/loopnet``), vocabularies,
submissions (``WORK/sub/<run>``); the results database is made anew from the submissions. Prints one line per
run and writes ``WORK/acceptance.json`` (figures, threshold, arguments, code versions). Trains five networks of
about 20-40 minutes each on 2 CPU cores when none are there.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any

from baselines import registry
from baselines.calibration import calibrate_loops
from baselines.method import TrainOptions, resolve
from baselines.runner import run_method, train_method
from thermalbench import __version__
from thermalbench.dataset import Dataset, write_dataset_json
from thermalbench.errors import ThermalBenchError
from thermalbench.fileio import atomic_write_text
from thermalbench.harness.leaderboard import write_leaderboard
from thermalbench.harness.score import score_submission
from thermalbench.ingest import IngestConfig, ingest
from thermalbench.synth import SynthConfig, synthesize
from thermalbench.vocabulary import VocabularyConfig, build_vocabulary

REPO = Path(__file__).resolve().parents[1]
TRAINED = ("darkslam", "darkslam-no-eca", "darkslam-no-ska", "sc-sfmlearner", "shin2022")


def drive(work: Path, name: str, seed: int, duration: float, ds: Path, sequence: str = "s",
          spacing: float | None = None, turns: str = "left") -> None:
    """The synthetic drive of ``seed`` (128x96, with RGB; road grid ``spacing`` m, default the duration's; the
    ``turns`` tour) as ``ds/sequence``, made unless there already."""
    src = work / f"{name}_src"
    if not (ds / sequence / "manifest.json").exists():
        if not (src / "recording.bag").exists():
            synthesize(src, SynthConfig(duration_s=duration, width=128, height=96, seed=seed, block_spacing_m=spacing,
                                        turns=turns), overwrite=True)
        ingest([src / "recording.bag"], src / "calib.yaml", ds, sequence, IngestConfig())


def runs(work: Path, threshold: float) -> dict[str, tuple[str, str | None, dict[str, Any]]]:
    """Each run: its method, preset and config overrides."""
    t = work / "train"
    return {
        "constant-velocity": ("constant-velocity", None, {}),
        "classical-vo": ("classical-vo", None, {}),
        "orbslam3-rgb": ("orbslam3", "paper", {"vocabulary": str(work / "voc_rgb.txt")}),
        "orbslam3-thermal": ("orbslam3", "thermal", {"vocabulary": str(work / "voc_thermal.txt")}),
        "sc-sfmlearner": ("sc-sfmlearner", None, {"weights": str(t / "sc-sfmlearner"), "depth_every": 10}),
        "shin2022": ("shin2022", None, {"weights": str(t / "shin2022"), "depth_every": 10}),
        "darkslam-no-eca": ("darkslam-no-eca", "odometry", {"weights": str(t / "darkslam-no-eca"), "depth_every": 10}),
        "darkslam-no-ska": ("darkslam-no-ska", "odometry", {"weights": str(t / "darkslam-no-ska"), "depth_every": 10}),
        "darkslam-odometry": ("darkslam", "odometry", {"weights": str(t / "darkslam"), "depth_every": 10}),
        "darkslam": ("darkslam", "slam", {"weights": str(t / "darkslam"), "loop_weights": str(t / "loopnet"),
                                          "threshold": threshold, "depth_every": 10}),
        "voedisch": ("voedisch", None, {"weights": str(t / "sc-sfmlearner")}),
        "voedisch-darkslam": ("voedisch", None, {"weights": str(t / "darkslam"), "odometry": "darkslam"}),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("work", type=Path)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--test-seed", type=int, default=3)
    ap.add_argument("--train-duration", type=float, default=40.0)
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[11, 13, 14, 15])
    ap.add_argument("--calib-seed", type=int, default=12)
    # long enough for a labelled revisit on the test drive's grid (a 40 s drive on 60 m blocks has none, and the
    # calibrated threshold then came out 1.0: no loop closed)
    ap.add_argument("--calib-duration", type=float, default=80.0)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--loop-steps", type=int, default=400)
    ap.add_argument("--turns", default="left", choices=("left", "both"),
                    help="the synthetic tour of every drive: left turns only, or laps of either sense")
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    w = a.work
    w.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    train_ds, calib_ds, test_ds = w / "train_ds", w / "calib_ds", w / "test_ds"
    # the training and calibration drives in the test drive's city: its block spacing (60 m for 120 s; a 40 s
    # drive alone gets 30 m blocks, on which the networks never saw a straight longer than about 20 m)
    spacing = SynthConfig(duration_s=a.duration).spacing_m
    for k, seed in enumerate(a.train_seeds):
        drive(w, f"train{seed}", seed, a.train_duration, train_ds, "s" if k == 0 else f"s{seed}", spacing, a.turns)
    write_dataset_json(train_ds, ["s", *(f"s{s}" for s in a.train_seeds[1:])],
                       {"train": ["s", *(f"s{s}" for s in a.train_seeds[1:])]})
    drive(w, "calib", a.calib_seed, a.calib_duration, calib_ds, spacing=spacing, turns=a.turns)
    drive(w, "test", a.test_seed, a.duration, test_ds, turns=a.turns)
    write_dataset_json(test_ds, ["s"], {"test": ["s"]})
    if not (test_ds / "s" / "loops.csv").exists():
        from thermalbench.groundtruth import label_sequence

        label_sequence(test_ds / "s")
    for name in (*TRAINED, "loopnet"):
        run = w / "train" / name
        if (run / ("loopnet.pt" if name == "loopnet" else "checkpoint.pt")).exists():
            continue
        cls = registry.get(name)
        over: dict[str, Any] = {"tensorboard": False} if name != "loopnet" else {"steps": a.loop_steps}
        if name != "loopnet":
            over["epochs"] = -(-a.steps // 100)
        cfg = resolve(cls.TrainConfig, cls.train_presets, "cpu-small", over, f"train {name}")
        print(train_method(cls, train_ds, run, cfg, TrainOptions(max_steps=None if name == "loopnet" else a.steps))
              .summary(), flush=True)
    for cam in ("rgb", "thermal"):
        voc = w / f"voc_{cam}.txt"
        if not voc.exists():
            print(build_vocabulary(train_ds, voc, VocabularyConfig(camera=cam, levels=4, frame_step=2)).summary())
    loopnet = registry.get("loopnet")
    cal = calibrate_loops(loopnet(resolve(loopnet.Config, loopnet.presets, None, {"weights": str(w / "train" / "loopnet")},
                                          "loopnet")), calib_ds, ["s"])
    print(cal.summary(), flush=True)
    results: dict[str, Any] = {}
    db = w / "results.db"
    db.unlink(missing_ok=True)  # made anew from the submissions each time (runs are reused, scoring is cheap)
    for key, (name, preset, over) in runs(w, cal.threshold).items():
        sub = w / "sub" / key
        cls = registry.get(name)
        cfg = resolve(cls.Config, cls.presets, preset, over, name)
        cmd = f"thermalbench run {name} --dataset {test_ds} --sequence s" + (f" --preset {preset}" if preset else "") \
            + "".join(f" --set {k}={v}" for k, v in over.items()) + f" --out {sub}"
        if not sub.exists():
            print(run_method(cls(cfg), test_ds, sub, sequences=["s"], preset=preset).summary(), flush=True)
        try:
            rep = score_submission(sub, test_ds, db=db).result
        except ThermalBenchError as exc:
            results[key] = {"command": cmd, "score_error": str(exc)}
            print(f"{key}: not scored: {exc}", flush=True)
            continue
        m = rep["trajectory"]["s"]  # an untracked run (ORB-SLAM3 never initialised): completeness, no ATE
        row = {k: m.get(k) for k in ("ate_rmse_m", "rpe_trans_m_rmse", "rpe_rot_deg_rmse", "completeness", "scale",
                                     "failed")}
        if "depth" in rep and "s" in rep["depth"]:
            row["depth_abs_rel"] = rep["depth"]["s"].get("abs_rel")
        if "loops" in rep and "s" in rep["loops"]:
            lp = rep["loops"]["s"]
            row["loops"] = {k: lp.get(k) for k in ("gt_events", "detected_events", "detections", "false_detections")}
        run_json = json.loads((sub / "run.json").read_text())
        row |= {"fps": run_json["fps"], "peak_rss_mb": run_json["peak_rss_mb"], "command": cmd}
        results[key] = row
        figures = (f"untracked ({row['failed']})" if row.get("failed") else
                   f"ATE {row['ate_rmse_m']:.2f} m, RPE {row['rpe_rot_deg_rmse']:.3f} deg")
        print(f"{key}: {figures}, completeness {row['completeness']:.3f}" + (f", loops {row['loops']}" if "loops" in row
                                                                              else ""), flush=True)
    board = write_leaderboard(w / "leaderboard.md", "md", db=db, reported=REPO / "leaderboard" / "reported")
    print(board.summary())
    import torch

    record = {"thermalbench": __version__, "torch": torch.__version__, "threshold": cal.threshold,
              "arguments": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()},
              "test_drive_frames": len(Dataset(test_ds).sequence("s")), "results": results}
    atomic_write_text(w / "acceptance.json", json.dumps(record, indent=2) + "\n")
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
