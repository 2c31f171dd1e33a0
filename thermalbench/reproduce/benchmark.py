"""The benchmarks and presets of ``thermalbench reproduce``, and the stage graph they make.

``synthetic-ltd`` mirrors the paper's protocol with the synthetic rig: training drives at day and night
(``train_*``, the train split), a calibration drive with revisits for the loop threshold (``val_loops``, the val
split), five test trajectories ``Trajectory1..5`` whose ground-truth loop events are the paper's 2 / 1 / 4 / 1 / 3
(the ``blocks`` tour: one revisit per block; the label stage checks the count) and three depth sequences
``path1..3`` with LiDAR depth ground truth (test split). A ``DATASET`` folder instead brings its own sequences and
split (a test split is required; the loop threshold is calibrated on its val split, or on training sequences
with labelled loops).

A **run** is one row of the tables: a registered method, a preset, config overrides; ``@train.NAME`` in an
override is the folder of that training stage, ``@calibrate`` the calibrated loop threshold, ``@vocabulary.CAM``
an ORB vocabulary built from the training drives.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from thermalbench.errors import ConfigError
from thermalbench.reproduce.graph import Stage

BENCHMARKS = ("synthetic-ltd",)
TEST_TRAJECTORIES = {"Trajectory1": 2, "Trajectory2": 1, "Trajectory3": 4, "Trajectory4": 1, "Trajectory5": 3}
DEPTH_SEQUENCES = ("path1", "path2", "path3")
S = "thermalbench.reproduce.stages:"
# seconds a training step takes at 96x64 on one core, for the order of the stages (the longest first) and the first ETA
# (the stages' own progress lines give theirs as they run): measured by the demo preset on the slowest host seen,
# 2026-12-22, AMD EPYC family 23 model 1, two trainings at once (DarkSLAM 224 s and SC-SfM-Learner 159 s for 100 steps,
# LoopNet 60 s for 50; 2026-12-17's host took 0.91, 0.73 and 0.39 s a step); Shin et al. 2.8 s a step on 2026-12-17's
# host (two source frames and the shared encoder run per frame)
STEP_S = {"darkslam": 2.24, "sc-sfmlearner": 1.59, "shin2022": 2.8, "loopnet": 1.2}


@dataclass(frozen=True)
class Preset:
    """How big a reproduction is: the drives' resolution and lengths, and the training schedule."""

    name: str
    width: int  # of the synthetic frames
    height: int
    block_spacing_m: float
    train_drives: tuple[tuple[int, str, float], ...]  # (seed, time of day, seconds)
    calib_duration_s: float
    depth_duration_s: float
    train_width: int  # of the networks (multiples of 32)
    train_height: int
    steps: int  # PoseNet + DepthNet steps
    loop_steps: int
    depth_every: int  # depth maps of every N-th frame of the depth sequences
    fusion: str  # gnss.fusion of the drives with a LiDAR: lidar-gnss (the default) or gnss (GNSS alone: fast)
    train_preset: str = "cpu-small"  # the methods' train presets the schedule overrides
    variants: bool = True  # the variant rows too (DarkSLAM's odometry alone, ORB-SLAM3 on thermal frames)
    trajectories: tuple[str, ...] = tuple(TEST_TRAJECTORIES)  # the test trajectories it drives
    depth_sequences: tuple[str, ...] = DEPTH_SEQUENCES
    methods: tuple[str, ...] | None = None  # the methods when --methods is not given (None: every registered one)
    # seconds of each test trajectory (None: until its last revisit is over and 8 s more; the rest of a longer one
    # drives on new roads)
    trajectory_s: dict[str, float] | None = None
    description: str = ""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS = {
    "tiny": Preset("tiny", 64, 48, 30.0, ((11, "day", 30.0), (12, "night", 30.0)), 50.0, 10.0, 96, 64, 20, 20, 5,
                   "gnss", variants=False, description="the whole graph on toy drives (64x48 frames, 20 training steps at 96x64): minutes, "
                                       "for the test suite; its figures mean nothing"),
    # 100 steps (300 before 2026-12-22): the promise is 10 minutes on the slowest 2-core host these machines come as,
    # where DarkSLAM trained at 0.37 steps/s beside SC-SfM-Learner's 0.53 (AMD EPYC family 23 model 1; 1.1 steps/s on
    # 2026-12-17's host), so 300 steps took 13.5 minutes on their own
    "demo": Preset("demo", 128, 96, 30.0, ((11, "day", 30.0), (12, "night", 30.0)), 50.0, 20.0, 96, 64, 100, 50, 10,
                   "gnss", variants=False, trajectories=("Trajectory2",), depth_sequences=("path1",),
                   # Shin et al. is left out: its 300 steps took over 10 minutes on one core (its per-snippet loss
                   # image), DarkSLAM's 273 s and SC-SfM-Learner's 219 s (2026-12-17)
                   methods=("darkslam", "sc-sfmlearner", "classical-vo", "constant-velocity"),
                   description="make demo: one test trajectory and one depth sequence, DarkSLAM and the baselines that "
                               "train in minutes (100 steps), the floor; under 10 minutes on 2 cores"),
    "cpu-small": Preset("cpu-small", 128, 96, 40.0, ((11, "day", 40.0), (13, "day", 40.0), (14, "night", 40.0),
                                                      (15, "night", 40.0)),
                        80.0, 30.0, 96, 64, 1500, 400, 10, "lidar-gnss",
                        description="the meaningful comparison on 2 CPU cores: 128x96 drives, the methods' cpu-small "
                                    "training (1500 steps at 96x64)"),
    # 11 training drives of 773.6 s: the paper's 11 training road sections, 85,091 frames (here 85,096)
    "paper": Preset("paper", 640, 480, 60.0, tuple((20 + k, "day" if k % 2 == 0 else "night", 773.6) for k in range(11)),
                    300.0, 120.0, 640, 480, 100_000, 100_000, 1, "lidar-gnss", train_preset="paper",
                    trajectory_s={"Trajectory1": 349.1, "Trajectory2": 647.3, "Trajectory3": 246.0, "Trajectory4": 475.1,
                                  "Trajectory5": 332.0},  # the paper's 3,491 / 6,473 / 2,460 / 4,751 / 3,320 frames
                    description="the paper's resolution, lengths and schedule (640x480, 100 epochs x 1000 iterations): "
                                "GPUs"),
}


@dataclass(frozen=True)
class Run:
    """One row of the tables: ``method`` with ``preset`` and ``overrides``; ``needs`` the stages it reads."""

    name: str
    method: str
    preset: str | None
    overrides: dict[str, Any] = field(default_factory=dict)
    variant: bool = False  # another row of a method that has its main row (the tiny preset leaves these out)


def runs() -> list[Run]:
    """Every run of the reproduction (one row each), in table order."""
    return [
        Run("darkslam", "darkslam", "slam", {"weights": "@train.darkslam", "loop_weights": "@train.loopnet",
                                             "threshold": "@calibrate"}),
        Run("darkslam-odometry", "darkslam", "odometry", {"weights": "@train.darkslam"}, variant=True),
        Run("darkslam-no-eca", "darkslam-no-eca", "odometry", {"weights": "@train.darkslam-no-eca"}),
        Run("darkslam-no-ska", "darkslam-no-ska", "odometry", {"weights": "@train.darkslam-no-ska"}),
        Run("sc-sfmlearner", "sc-sfmlearner", "odometry", {"weights": "@train.sc-sfmlearner"}),
        Run("shin2022", "shin2022", "odometry", {"weights": "@train.shin2022"}),
        Run("loopnet", "loopnet", None, {"weights": "@train.loopnet", "threshold": "@calibrate"}),
        Run("voedisch", "voedisch", "paper", {"weights": "@train.sc-sfmlearner"}),
        Run("orbslam3-rgb", "orbslam3", "paper", {"vocabulary": "@vocabulary.rgb"}),
        Run("orbslam3-thermal", "orbslam3", "thermal", {"vocabulary": "@vocabulary.thermal"}, variant=True),
        Run("classical-vo", "classical-vo", None),
        Run("constant-velocity", "constant-velocity", None),
    ]


def _refs(value: Any) -> list[str]:
    """The stages an override reads (``@train.X`` -> ``train.X``; ``@calibrate`` -> ``calibrate``)."""
    return [value[1:]] if isinstance(value, str) and value.startswith("@") else []


def select_runs(methods: list[str] | None, variants: bool = True) -> list[Run]:
    """The runs of ``methods`` (registered names; None: all), without the variant rows unless ``variants``.

    Raises:
        ConfigError: an unknown method (the registered ones are listed).
    """
    from thermalbench.reproduce.registry import method_names

    known = method_names()
    if methods is not None:
        bad = [m for m in methods if m not in known]
        if bad:
            raise ConfigError(f"unknown method {bad[0]!r}; methods: {', '.join(known)}")
        if not methods:
            raise ConfigError(f"--methods names none; methods: {', '.join(known)}")
    return [r for r in runs() if (methods is None or r.method in methods) and (variants or not r.variant)]


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    return PRESETS[name]


def _drive_stages(p: Preset) -> tuple[list[Stage], dict[str, list[str]]]:
    """synth + ingest stages of every drive of ``synthetic-ltd`` at preset ``p``, and the split."""
    base = {"width": p.width, "height": p.height, "block_spacing_m": p.block_spacing_m}
    drives: list[tuple[str, dict[str, Any], str, int | None]] = []  # name, synth settings, split, expected events
    for seed, tod, dur in p.train_drives:
        drives.append((f"train_{tod}_{seed}", {**base, "seed": seed, "time_of_day": tod, "duration_s": dur,
                                               "lidar": False}, "train", None))
    drives.append(("val_loops", {**base, "seed": 12, "duration_s": p.calib_duration_s, "lidar": False}, "val", None))
    for k, (name, loops) in enumerate(TEST_TRAJECTORIES.items()):
        if name not in p.trajectories:
            continue
        extra = {"duration_s": p.trajectory_s[name]} if p.trajectory_s else {}
        drives.append((name, {**base, "seed": 100 + k, "time_of_day": "night" if k % 2 else "day", "turns": "blocks",
                              "blocks": loops, "lidar": False, **extra}, "test", loops))
    for k, name in enumerate(DEPTH_SEQUENCES):
        if name not in p.depth_sequences:
            continue
        drives.append((name, {**base, "seed": 200 + k, "time_of_day": "day" if k != 1 else "night",
                              "duration_s": p.depth_duration_s, "rgb": False}, "test", None))
    stages: list[Stage] = []
    split: dict[str, list[str]] = {}
    for name, synth, part, events in drives:
        frames = (synth.get("duration_s") or 30.0 * (events or 1)) * 10
        stages.append(Stage(f"synth.{name}", S + "synth_drive", {"synth": synth}, kind="synthesise",
                            estimate_s=frames * p.width * p.height / 64 / 48 * 0.0025 + 2))
        lidar = synth.get("lidar", True)  # drives without a LiDAR take their poses from the GNSS alone
        stages.append(Stage(f"ingest.{name}", S + "ingest_drive",
                            {"sequence": name, "fusion": p.fusion if lidar else "gnss", "expected_events": events},
                            (f"synth.{name}",), kind="ingest", estimate_s=frames * (0.3 if synth.get("lidar", True)
                                                                                     and p.fusion != "gnss" else 0.01)))
        split.setdefault(part, []).append(name)
    return stages, split


def dataset_digest(root: Path) -> str:
    """sha256 of a converted dataset's ``dataset.json`` and every sequence's ``manifest.json`` (which hold the
    digests of its files): the key of a ``DATASET`` benchmark's stages."""
    h = hashlib.sha256()
    index = root / "dataset.json"
    h.update(index.read_bytes())
    for m in sorted(root.glob("*/manifest.json")):
        h.update(m.parent.name.encode() + b"\0" + m.read_bytes())
    return h.hexdigest()


def build_graph(benchmark: str, preset: Preset, methods: list[str] | None, reported: Path | None) -> list[Stage]:
    """The stages of a reproduction (see the module docstring).

    Raises:
        ConfigError: an unknown benchmark or method; DatasetError: a ``DATASET`` that has no test split.
    """
    chosen = select_runs(methods if methods is not None else (list(preset.methods) if preset.methods else None),
                         variants=preset.variants)
    stages: list[Stage] = []
    if benchmark == "synthetic-ltd":
        drive_stages, split = _drive_stages(preset)
        stages += drive_stages
        stages.append(Stage("dataset", S + "assemble_dataset", {"split": split, "name": f"synthetic-ltd-{preset.name}"},
                            tuple(s.name for s in drive_stages if s.kind == "ingest"), kind="dataset", estimate_s=1))
        test = split["test"]
        calib = split["val"]
        traj = [s for s in test if s in TEST_TRAJECTORIES]
        depth = [s for s in test if s in DEPTH_SEQUENCES]
        label = f"synthetic-ltd/{preset.name}"
    else:
        root = Path(benchmark)
        from thermalbench.dataset import Dataset
        from thermalbench.errors import DatasetError

        if not (root / "dataset.json").is_file():
            raise ConfigError(f"unknown benchmark {benchmark!r}: neither one of {', '.join(BENCHMARKS)} nor a "
                              "converted dataset (a folder with dataset.json)")
        ds = Dataset(root)
        test = list(ds.split.get("test", []))
        if not test:
            raise DatasetError(f"{root}: dataset.json has no test split; reproduce scores the test split")
        calib = list(ds.split.get("val", [])) or [s for s in ds.split.get("train", [])
                                                  if (root / s / "loops.csv").exists()][:1]
        stages.append(Stage("dataset", S + "link_dataset", {"root": str(root.resolve()),
                                                            "digest": dataset_digest(root)}, kind="dataset",
                            estimate_s=1))
        depth = [s for s in test if (root / s / "depth").is_dir()]  # the test sequences with depth ground truth
        traj = [s for s in test if s not in depth] or test  # every test sequence when all have depth
        label = f"{root.name}/{preset.name}"
    trained = sorted({r[len("train."):] for run in chosen for v in run.overrides.values() for r in _refs(v)
                      if r.startswith("train.")})
    for name in trained:
        stages.append(Stage(f"train.{name}", S + "train", {"method": name, "preset": preset.train_preset,
                                                           "schedule": _schedule(preset, name)},
                            ("dataset",), gpu=True, kind="train",
                            estimate_s=STEP_S.get(name, STEP_S["darkslam"]) * (preset.loop_steps if name == "loopnet"
                                                                               else preset.steps)
                            * preset.train_width * preset.train_height / 96 / 64 + 5))
    refs = {r for run in chosen for v in run.overrides.values() for r in _refs(v)}
    if "calibrate" in refs:
        if not calib:
            raise ConfigError("no sequence to calibrate the loop threshold on: give the dataset a val split (or a "
                              "training sequence with loops.csv)")
        stages.append(Stage("calibrate", S + "calibrate", {"sequences": calib}, ("dataset", "train.loopnet"),
                            kind="calibrate", estimate_s=20))
    for cam in ("rgb", "thermal"):
        if f"vocabulary.{cam}" in refs:
            stages.append(Stage(f"vocabulary.{cam}", S + "vocabulary", {"camera": cam}, ("dataset",),
                                kind="vocabulary", estimate_s=60))
    scores = []
    for run in chosen:
        deps = tuple(sorted({r for v in run.overrides.values() for r in _refs(v)}))
        tasks = _tasks(run.method)
        for seq in dict.fromkeys(traj + depth):  # a sequence can be both (a real dataset's test drives with LiDAR)
            if seq not in traj and "depth" not in tasks:
                continue
            is_depth = seq in depth
            params = {"run": run.name, "method": run.method, "preset": run.preset, "overrides": run.overrides,
                      "sequence": seq, "depth_every": preset.depth_every if is_depth else 0}
            stages.append(Stage(f"run.{run.name}.{seq}", S + "run", params, ("dataset", *deps),
                                gpu=run.method not in ("classical-vo", "constant-velocity", "orbslam3"), kind="run",
                                estimate_s=30))
            stages.append(Stage(f"score.{run.name}.{seq}", S + "score", {"sequence": seq},
                                ("dataset", f"run.{run.name}.{seq}"), kind="score", estimate_s=3))
            scores.append(f"score.{run.name}.{seq}")
    rep_digest = _folder_digest(reported) if reported else None
    stages.append(Stage("tables", S + "tables", {"label": label, "preset": preset.name, "trajectories": traj,
                                                 "depth_sequences": depth, "reported": str(reported) if reported else None,
                                                 "reported_digest": rep_digest,
                                                 "runs": [dataclasses.asdict(r) for r in chosen]},
                        soft_deps=tuple(scores) + tuple(s.name for s in stages if s.kind == "train"), kind="tables",
                        estimate_s=10))
    return stages


def _tasks(method: str) -> frozenset[str]:
    from thermalbench.reproduce.registry import method_tasks

    return method_tasks(method)


def _schedule(p: Preset, method: str) -> dict[str, Any]:
    """The training overrides of preset ``p`` for ``method`` (empty for the paper preset: its own schedule)."""
    if p.name == "paper":
        return {}
    if method == "loopnet":
        return {"steps": p.loop_steps, "width": p.train_width, "height": p.train_height}
    return {"epochs": -(-p.steps // 100), "max_steps": p.steps, "width": p.train_width, "height": p.train_height,
            "val_every": max(1, min(50, p.steps // 2)), "checkpoint_every": max(1, min(50, p.steps // 2)),
            "tensorboard": False}


def _folder_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(folder.glob("*.yaml")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


__all__ = ["BENCHMARKS", "DEPTH_SEQUENCES", "PRESETS", "Preset", "Run", "TEST_TRAJECTORIES", "build_graph",
           "dataset_digest", "get_preset", "runs", "select_runs"]
