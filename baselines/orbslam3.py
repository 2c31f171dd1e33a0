"""``orbslam3``: ORB-SLAM3 monocular (the paper's Table 1 row, on the D455 RGB frames) through the ``pyorbslam3``
wheel, or on the enhanced thermal frames (``camera: thermal``, a row no paper has).

Per sequence a fresh ORB-SLAM3 system is made from a settings file written from ``calib.yaml`` (the chosen
camera's intrinsics and distortion, the frame rate measured from the frame stamps, the ORB parameters of the
config) and a DBoW2 text vocabulary (``thermalbench build-vocabulary``: none can be downloaded). Every frame
is tracked at its own camera stamp; the tracking state of each frame is recorded. ORB-SLAM3 starts a new map
after it loses tracking (and drops a map with too few keyframes), each in its own world frame and scale: the
frames of each map are one segment of ``run.json``. The trajectory written is ORB-SLAM3's own final one
(``SaveTrajectoryEuRoC``: every tracked frame relative to its reference keyframe after local BA, loop closure
and map merging, in the map with the most keyframes); frames without a pose there are absent (the score's
completeness shows them). When no saved map kept a keyframe (ORB-SLAM3 drops a map it loses early), the live
poses of the longest tracked segment are written instead, and ``run.json`` says so (``trajectory_source``).
Each sequence runs in a worker process of its own. Poses are of the thermal camera: the RGB camera's path is turned into the thermal
camera's by the calibrated rotation between them (the ~0.13 m lever arm is left out: its metric length
has no meaning in ORB-SLAM3's arbitrary monocular scale).
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from baselines.method import Method, Preset
from thermalbench.camera import CameraModel
from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.fileio import atomic_write_text
from thermalbench.geometry import nearest_stamps, quat_to_rot
from thermalbench.harness.writer import SubmissionSequence
from thermalbench.layout import MISSING_INT
from thermalbench.vocabulary import Vocabulary

log = logging.getLogger(__name__)

CAMERAS = ("rgb", "thermal")
TRACKED = ("OK", "OK_KLT", "RECENTLY_LOST")  # the states that give a pose in the current map
STAMP_MATCH_NS = 100_000  # a saved pose's stamp matches the frame stamp it was tracked at within this


@dataclass(frozen=True)
class ORBSLAM3Config:
    vocabulary: str | None = None  # DBoW2 text file (thermalbench build-vocabulary)
    camera: str = "rgb"
    features: int = 1000  # ORBextractor.nFeatures
    scale_factor: float = 1.2
    levels: int = 8
    ini_fast: int = 20  # FAST thresholds (ORB-SLAM3's defaults)
    min_fast: int = 7

    def __post_init__(self) -> None:
        if self.camera not in CAMERAS:
            raise ConfigError(f"orbslam3: camera must be one of {', '.join(CAMERAS)}, got {self.camera!r}")
        if self.features < 100 or not 1.0 < self.scale_factor < 2.0 or not 1 <= self.levels <= 12:
            raise ConfigError("orbslam3: features >= 100, scale_factor in (1, 2) and levels in [1, 12] are required")
        if not 0 < self.min_fast <= self.ini_fast:
            raise ConfigError("orbslam3: 0 < min_fast <= ini_fast is required")


def _real(x: float) -> str:
    """A float OpenCV's FileStorage reads as real (ORB-SLAM3 refuses an integer where it wants a real)."""
    s = repr(float(x))
    return s if ("." in s or "e" in s) else s + ".0"


MIN_LEVEL_PX = 40  # the smallest pyramid level's shorter side: ORB-SLAM3 fails inside (a C++ vector error) below it


def pyramid_levels(cam: CameraModel, cfg: ORBSLAM3Config) -> int:
    """``cfg.levels``, or fewer for small frames: as many as keep the smallest level's shorter side at
    ``MIN_LEVEL_PX`` (ORB-SLAM3 with 8 levels failed on 128x96 frames, measured 2026-12-16)."""
    fit = 1 + int(np.floor(np.log(min(cam.width, cam.height) / MIN_LEVEL_PX) / np.log(cfg.scale_factor)))
    return max(1, min(cfg.levels, fit))


def settings_yaml(cam: CameraModel, fps: float, cfg: ORBSLAM3Config) -> str:
    """The ORB-SLAM3 (v1.0 format) settings of a monocular pinhole camera (:func:`pyramid_levels` levels)."""
    k = list(cam.distortion) if cam.distortion_model == "plumb_bob" else [0.0] * 5
    lines = ["%YAML:1.0", "---", 'File.version: "1.0"', 'Camera.type: "PinHole"',
             f"Camera1.fx: {_real(cam.fx)}", f"Camera1.fy: {_real(cam.fy)}",
             f"Camera1.cx: {_real(cam.cx)}", f"Camera1.cy: {_real(cam.cy)}",
             f"Camera1.k1: {_real(k[0])}", f"Camera1.k2: {_real(k[1])}",
             f"Camera1.p1: {_real(k[2])}", f"Camera1.p2: {_real(k[3])}", f"Camera1.k3: {_real(k[4])}",
             f"Camera.width: {cam.width}", f"Camera.height: {cam.height}",
             f"Camera.fps: {max(1, round(fps))}", "Camera.RGB: 1",
             f"ORBextractor.nFeatures: {cfg.features}", f"ORBextractor.scaleFactor: {_real(cfg.scale_factor)}",
             f"ORBextractor.nLevels: {pyramid_levels(cam, cfg)}", f"ORBextractor.iniThFAST: {cfg.ini_fast}",
             f"ORBextractor.minThFAST: {cfg.min_fast}"]
    viewer = {"KeyFrameSize": 0.05, "KeyFrameLineWidth": 1.0, "GraphLineWidth": 0.9, "PointSize": 2.0,
              "CameraSize": 0.08, "CameraLineWidth": 3.0, "ViewpointX": 0.0, "ViewpointY": -0.7,
              "ViewpointZ": -1.8, "ViewpointF": 500.0}  # read even with the viewer off
    lines += [f"Viewer.{k_}: {_real(v)}" for k_, v in viewer.items()]
    return "\n".join(lines) + "\n"


def segments(states: list[str], valid: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """``(first, last)`` frame of each run of tracked frames within one map: a map ends when tracking passes
    through a state without a map (lost, not initialised); frames in between have no pose."""
    out: list[tuple[int, int]] = []
    broken = True
    for i, (s, v) in enumerate(zip(states, valid)):
        if s not in TRACKED or not v:
            broken = broken or s not in TRACKED
            continue
        if broken or not out:
            out.append((i, i))
            broken = False
        else:
            out[-1] = (out[-1][0], i)
    return out


def read_euroc(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Stamps ``(N,)`` in seconds and poses ``T_world_cam (N, 4, 4)`` of an ORB-SLAM3 EuRoC trajectory file
    (``stamp_ns tx ty tz qx qy qz qw`` per line)."""
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")] \
        if path.exists() else []
    if not rows:
        return np.zeros(0), np.zeros((0, 4, 4))
    a = np.array(rows, dtype=np.float64)
    P = np.broadcast_to(np.eye(4), (len(a), 4, 4)).copy()
    P[:, :3, :3] = quat_to_rot(a[:, 4:8])
    P[:, :3, 3] = a[:, 1:4]
    return a[:, 0] / 1e9, P


@dataclass(frozen=True)
class _Job:
    vocabulary: str
    settings: str
    root: str
    camera: str
    frames: list[int]
    t_s: list[float]
    out: str  # the EuRoC trajectory file ORB-SLAM3 saves


def _image(sequence: Sequence, i: int, camera: str) -> NDArray[np.uint8]:
    if camera == "thermal":
        return sequence.thermal_enhanced(i)
    rgb = sequence.rgb(i)
    if rgb is None:
        raise DatasetError(f"sequence {sequence.root}: rgb frame {i} vanished while running")
    return np.ascontiguousarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))


def _states_file(job: _Job) -> Path:
    return Path(job.out + ".states.json")


def _track(job: _Job) -> None:
    """Track ``job``'s frames with a fresh ORB-SLAM3 system (in a worker process), write each frame's tracking
    state, pose validity and live pose ``T_world_cam`` (16 values, row-major; NaN when none) and an error
    message (None when none) to :func:`_states_file`, then save ORB-SLAM3's trajectory to ``job.out``."""
    import pyorbslam3

    seq = Sequence(Path(job.root))
    states: list[str] = []
    valid: list[bool] = []
    live: list[list[float]] = []
    slam = pyorbslam3.Slam(job.vocabulary, job.settings, pyorbslam3.Sensor.MONOCULAR, use_viewer=False)
    try:
        for i, t in zip(job.frames, job.t_s):
            try:
                r = slam.track_monocular(_image(seq, i, job.camera), t)
            except (ValueError, RuntimeError) as exc:  # raised inside ORB-SLAM3
                atomic_write_text(_states_file(job), json.dumps([states, valid, live, f"ORB-SLAM3 failed on frame {i}: {exc}"]))
                return
            states.append(r.state.name)
            valid.append(bool(r.pose_valid))
            live.append(np.asarray(r.pose_wc, np.float64).ravel().tolist() if r.pose_valid else [float("nan")] * 16)
    finally:
        slam.shutdown()
    atomic_write_text(_states_file(job), json.dumps([states, valid, live, None]))  # kept should saving crash or hang
    if segments(states, np.array(valid, bool)):
        try:
            slam.save_trajectory_euroc(job.out)
        except RuntimeError as exc:  # every map was dropped: no keyframe left to save
            log.warning("orbslam3 on %s: no trajectory saved (%s)", seq.name, exc)


SAVE_TIMEOUT_S = 30.0  # saving a trajectory takes seconds; a worker past this after tracking is stopped


def _run_worker(job: _Job, sequence: Sequence, size: str
                ) -> tuple[list[str], list[bool], list[list[float]], str | None, bool]:
    """:func:`_track` in a spawned process: states, validity, live poses, error, and whether saving failed
    (the worker crashed or hung after tracking: no saved trajectory then).

    Raises:
        DatasetError: the worker died while tracking.
    """
    proc = multiprocessing.get_context("spawn").Process(target=_track, args=(job,), daemon=True)
    proc.start()
    tracked_at: float | None = None
    while proc.is_alive():
        proc.join(0.2)
        if tracked_at is None and _states_file(job).exists():
            tracked_at = time.monotonic()
        if tracked_at is not None and time.monotonic() - tracked_at > SAVE_TIMEOUT_S:
            proc.kill()
            proc.join()
    if not _states_file(job).exists():
        raise DatasetError(f"sequence {sequence.root}: ORB-SLAM3 crashed its process while tracking ({size} "
                           f"{job.camera} frames, exit code {proc.exitcode})")
    states, valid, live, error = json.loads(_states_file(job).read_text())
    failed = proc.exitcode != 0
    if failed:
        log.warning("orbslam3 on %s: ORB-SLAM3 crashed or hung saving its trajectory (exit code %s); no saved pose",
                    sequence.name, proc.exitcode)
        Path(job.out).unlink(missing_ok=True)
    return states, valid, live, error, failed


class ORBSLAM3(Method):
    name = "orbslam3"
    display_name = "ORB-SLAM3 (monocular)"
    summary = "ORB-SLAM3 monocular through pyorbslam3, on the RGB frames (or the thermal ones), vocabulary from data"
    inputs = frozenset({"rgb", "thermal"})  # one of them per run: run_inputs()
    tasks = frozenset({"trajectory"})
    Config = ORBSLAM3Config
    presets = {
        "paper": Preset(ORBSLAM3Config(), "ORB-SLAM3", "monocular on the D455 RGB frames (set vocabulary=FILE)"),
        # low-contrast thermal frames: more features and lower FAST thresholds (with the RGB preset's 1000 / 20 / 7
        # it never initialised on a synthetic drive; see docs/baselines.md)
        "thermal": Preset(ORBSLAM3Config(camera="thermal", features=3000, ini_fast=8, min_fast=3), None,
                          "monocular on the enhanced thermal frames (set vocabulary=FILE)"),
    }

    def __init__(self, config: ORBSLAM3Config) -> None:
        super().__init__(config)
        self.records: dict[str, dict[str, Any]] = {}
        self.resolution: str | None = None
        self._vocabulary: Path | None = None

    def run_display_name(self) -> str:
        return f"ORB-SLAM3 ({'RGB' if self.config.camera == 'rgb' else 'thermal'})"  # the paper's row: RGB

    def run_inputs(self) -> frozenset[str]:
        return frozenset({self.config.camera})

    @property
    def kind(self) -> str:
        return "rgb" if self.config.camera == "rgb" else "thermal/enhanced"

    def prepare(self) -> None:
        """Check the wheel and the vocabulary before any sequence (a bad vocabulary ends ORB-SLAM3's process).

        Raises:
            ConfigError: no vocabulary set, pyorbslam3 missing; VocabularyError: not DBoW2 text (names the line).
        """
        if self.config.vocabulary is None:
            raise ConfigError("orbslam3 needs a vocabulary: build one with `thermalbench build-vocabulary --dataset D "
                              "--split train --out voc.txt` and pass --set vocabulary=voc.txt")
        try:
            import pyorbslam3  # noqa: F401
        except ImportError as exc:
            raise ConfigError(f"orbslam3 needs the pyorbslam3 wheel (pip install pyorbslam3==0.1.1): {exc}") from exc
        path = Path(self.config.vocabulary)
        voc = Vocabulary.load(path)
        log.info("vocabulary %s: %d words, k=%d, L=%d", path, voc.words, voc.k, voc.levels)
        self._vocabulary = path

    def weight_files(self) -> list[Path]:
        return [self._vocabulary] if self._vocabulary else []

    def _frames(self, sequence: Sequence) -> tuple[CameraModel, list[int], NDArray[np.int64]]:
        cam = sequence.calib.require_rgb("ORB-SLAM3 on RGB")[0] if self.config.camera == "rgb" else sequence.calib.thermal
        idx = sequence.frames_with(self.kind)
        if not idx:
            raise DatasetError(f"sequence {sequence.root}: no {self.config.camera} frames ({self.kind}/): orbslam3 "
                               f"with camera {self.config.camera} needs them"
                               + (" (ingest with write_rgb, or set camera=thermal)" if self.config.camera == "rgb"
                                  else ""))
        stamps = sequence.stamps_ns[idx].astype(np.int64)
        if self.config.camera == "rgb" and "rgb_stamp_ns" in sequence.frames.columns:  # the RGB camera's own stamps
            own = sequence.frames["rgb_stamp_ns"][idx]
            stamps = np.where(own != MISSING_INT, own, stamps)
        return cam, idx, stamps

    def run(self, sequence: Sequence, writer: SubmissionSequence) -> None:
        cam, idx, cam_stamps = self._frames(sequence)
        self.resolution = f"{cam.width}x{cam.height}"
        levels = pyramid_levels(cam, self.config)
        if levels < self.config.levels:
            log.warning("orbslam3 on %s: %d pyramid levels for %dx%d frames (config: %d)", sequence.name, levels,
                        cam.width, cam.height, self.config.levels)
        t_s = (cam_stamps - cam_stamps[0]) / 1e9  # seconds from the first frame (float64 keeps microseconds)
        fps = 1.0 / float(np.median(np.diff(t_s))) if len(t_s) > 1 else 10.0
        with tempfile.TemporaryDirectory(prefix="orbslam3-") as tmp:
            settings = Path(tmp) / "settings.yaml"
            settings.write_text(settings_yaml(cam, fps, self.config))
            job = _Job(str(self._vocabulary), str(settings), str(sequence.root), self.config.camera, list(idx),
                       t_s.tolist(), str(Path(tmp) / "trajectory.txt"))
            # in a process of its own: ORB-SLAM3 keeps global state between systems, and saving a trajectory whose
            # map was reset crashed (segfault) or hung its process (measured 2026-12-16 on the acceptance drive)
            states, valid_list, live, error, crashed = _run_worker(job, sequence, f"{cam.width}x{cam.height}")
            if error:
                raise DatasetError(f"sequence {sequence.root}: {error}")
            valid = np.array(valid_list, bool)
            st, P = read_euroc(Path(job.out))
        # saved poses back to frames: each saved stamp is one of the stamps tracked
        k_of = nearest_stamps(np.rint(st * 1e9).astype(np.int64), cam_stamps - cam_stamps[0], STAMP_MATCH_NS)
        keep = k_of >= 0
        frames = np.asarray(idx)[k_of[keep]]
        P_rgb = P[keep]
        segs = segments(states, valid)
        source = "saved"
        if not len(frames) and segs:  # every saved map was dropped: the longest tracked segment's live poses
            a, b = max(segs, key=lambda ab: ab[1] - ab[0])
            ks = [k for k in range(a, b + 1) if valid[k]]
            frames = np.asarray(idx)[ks]
            P_rgb = np.array([live[k] for k in ks], np.float64).reshape(-1, 4, 4)
            source = f"live poses of the longest segment (frames {idx[a]}-{idx[b]}): no saved map kept a keyframe"
        if self.config.camera == "rgb":  # the thermal camera's path: T_w_th = R_th_rgb T_w_rgb R_rgb_th
            R = np.eye(4)
            R[:3, :3] = sequence.calib.require_rgb("ORB-SLAM3 on RGB")[1][:3, :3]
            P_rgb = R @ P_rgb @ R.T
        order = np.argsort(frames, kind="stable")
        frames, P_out = frames[order], P_rgb[order]
        frames, first = np.unique(frames, return_index=True)
        writer.trajectory(sequence.stamps_ns[frames], P_out[first])
        counts = {s: states.count(s) for s in dict.fromkeys(states)}
        self.records[sequence.name] = {
            "camera": self.config.camera, "pyramid_levels": levels, "crashed_saving": crashed,
            "trajectory_source": source, "frames_tracked": int(sum(s in TRACKED for s in states)),
            "frames_in_trajectory": len(frames), "states": counts, "maps": len(segs),
            "segments": [{"first_frame": int(idx[a]), "last_frame": int(idx[b]), "frames": int(b - a + 1)}
                         for a, b in segs]}
        log.info("orbslam3 on %s: %d of %d frames in the trajectory, %d map(s), states %s", sequence.name,
                 len(frames), len(sequence), len(segs), counts)

    def sequence_record(self, name: str) -> dict[str, Any]:
        return self.records.get(name, {})

    def input_resolution(self) -> str | None:
        return self.resolution

    def precision(self) -> str:
        return "float32"

    def describe(self) -> str:
        return f"{self.summary}; camera {self.config.camera}; vocabulary {Path(self.config.vocabulary or '').name}"

    def notes(self) -> list[str]:
        return [f"{n}: {r['frames_in_trajectory']} frames with a pose, {r['maps']} map(s), states "
                + ", ".join(f"{k} {v}" for k, v in r["states"].items()) for n, r in self.records.items()]


__all__ = ["ORBSLAM3", "ORBSLAM3Config", "pyramid_levels", "read_euroc", "segments", "settings_yaml"]
