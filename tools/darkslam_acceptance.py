"""DarkSLAM's acceptance run: train the cpu-small presets on synthetic training drives (one sequence per
``--train-seeds`` seed), calibrate the loop threshold on another drive, run the SLAM system on test drives
(one per ``--test-seeds`` seed) that revisit their own streets, with and without loop closure, beside the
constant-velocity floor, and score all three with the harness (ATE after Sim(3) alignment).

Usage: ``python tools/darkslam_acceptance.py WORK [--duration 40] [--steps 1500] [--loop-steps 400]
[--train-seeds 11 13 14 15] [--test-seeds 3 4]``
(about 20 minutes on 2 CPU cores with the defaults; steps beyond the presets' own lengths keep every
other setting of the preset). Parts already in ``WORK`` (drives, ``run/checkpoint.pt``, ``loop/loopnet.pt``,
submissions) are reused. Prints one line per run and writes ``WORK/acceptance.json`` (the figures, the
threshold, the arguments and the code versions).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

import torch

from baselines.calibration import calibrate_loops
from baselines.darkslam.config import LOOP_PRESETS, SlamConfig, resolve_config
from baselines.darkslam.method import DarkSLAM, LoopNetConfig, LoopNetMethod
from baselines.darkslam.train import train_darkslam
from baselines.darkslam.train_loopnet import train_loopnet
from baselines.floors import ConstantVelocity, FloorConfig
from baselines.runner import run_method
from thermalbench import __version__
from thermalbench.fileio import atomic_write_text
from thermalbench.harness.score import score_submission
from thermalbench.ingest import IngestConfig, ingest
from thermalbench.synth import SynthConfig, synthesize


def drive(work: Path, name: str, seed: int, duration: float, ds: Path | None = None, sequence: str = "s") -> Path:
    """The synthetic drive of ``seed`` as sequence ``sequence`` of the dataset ``ds`` (default
    ``WORK/<name>_ds``), made unless there already."""
    ds = ds or work / f"{name}_ds"
    if not (ds / sequence / "manifest.json").exists():
        synthesize(work / f"{name}_src", SynthConfig(duration_s=duration, width=128, height=96, seed=seed), overwrite=True)
        ingest([work / f"{name}_src" / "recording.bag"], work / f"{name}_src" / "calib.yaml", ds, sequence,
               IngestConfig(write_rgb=False))
    return ds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("work", type=Path)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--loop-steps", type=int, default=400)
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[11, 13, 14, 15],
                    help="one training drive per seed, each a sequence of WORK/train_ds (the first named s)")
    ap.add_argument("--test-seeds", type=int, nargs="+", default=[3, 4], help="one test drive per seed")
    ap.add_argument("--calib-seed", type=int, default=12)
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    a.work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for k, seed in enumerate(a.train_seeds):
        train_ds = drive(a.work, f"train{seed}", seed, a.duration, a.work / "train_ds", "s" if k == 0 else f"s{seed}")
    calib_ds = drive(a.work, "calib", a.calib_seed, a.duration)
    run = a.work / "run"
    if not (run / "checkpoint.pt").exists():
        # the cpu-small preset, run for --steps steps (its own length is 1500)
        cfg = resolve_config("cpu-small", {"epochs": -(-a.steps // 100)})
        print(train_darkslam(train_ds, cfg, run, max_steps=a.steps).summary(), flush=True)
    loop = a.work / "loop"
    if not (loop / "loopnet.pt").exists():
        r = train_loopnet(train_ds, dataclasses.replace(LOOP_PRESETS["cpu-small"], steps=a.loop_steps), loop)
        print(r.summary(), flush=True)
    # the loop threshold, calibrated on a third drive (seen by no training: LoopNet's similarities on its own
    # training drive are higher than on new streets) and frozen for the test drive
    cal = calibrate_loops(LoopNetMethod(LoopNetConfig(weights=str(loop))), calib_ds, ["s"])
    threshold = cal.threshold
    print(cal.summary())
    out: dict[str, dict[str, dict[str, float]]] = {}
    for seed in a.test_seeds:
        test_ds = drive(a.work, f"test{seed}", seed, a.duration)
        out[f"test drive seed {seed}"] = per = {}
        subs = {"darkslam (loop closure)": "sub_lc", "darkslam (odometry only)": "sub_odo",
                "constant-velocity floor": "sub_cv"}
        for name, folder in subs.items():
            sub = a.work / f"{folder}_{seed}"
            if not sub.exists():
                if name.startswith("constant"):
                    method: DarkSLAM | ConstantVelocity = ConstantVelocity(FloorConfig())
                else:
                    method = DarkSLAM(SlamConfig(weights=str(run), loop_weights=str(loop), threshold=threshold,
                                                 loop_closure="loop closure" in name, depth_every=0))
                print(run_method(method, test_ds, sub, sequences=["s"]).summary(), flush=True)
            score = score_submission(sub, test_ds).result
            m = score["trajectory"]["s"]
            per[name] = {k: m[k] for k in ("ate_rmse_m", "rpe_trans_m_rmse", "t_rel_pct", "scale") if k in m}
            loops = score.get("loops", {}).get("s", {})
            extra = (f"; loops: {loops.get('detections', 0)} detected, {loops.get('false_detections', 0)} false"
                     if "loop closure" in name and loops else "")
            print(f"seed {seed} {name}: ATE (Sim(3)) {m['ate_rmse_m']:.2f} m, RPE {m['rpe_trans_m_rmse']:.3f} m{extra}",
                  flush=True)
        met = (per["darkslam (loop closure)"]["ate_rmse_m"] < per["darkslam (odometry only)"]["ate_rmse_m"]
               < per["constant-velocity floor"]["ate_rmse_m"])
        print(f"seed {seed}: loop closure < odometry < floor: {'yes' if met else 'no'}", flush=True)
    record = {"thermalbench": __version__, "torch": torch.__version__, "threshold": threshold,
              "arguments": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()}, "results": out}
    atomic_write_text(a.work / "acceptance.json", json.dumps(record, indent=2) + "\n")
    print(f"done in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
