"""``thermalbench ingest``: one drive's recordings to a dataset v1 sequence, streaming.

Two passes over the recording: the first reads stamps, GNSS fixes and the thermal histogram
(and detects frozen and blank frames); from them the frame table, the association and the
ground truth are decided. The second decodes and writes each frame's files, each atomically,
in ``jobs`` worker processes; memory stays bounded whatever the recording's length.
``resume`` skips frames whose files already exist (a killed run never leaves a corrupt file
under a final name), after checking that inputs and config are the same, and removes the
temporary files a killed run left.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Generator, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from thermalbench import __version__
from thermalbench.calib import Calib
from thermalbench.concurrency import ordered_map
from thermalbench.dataset import (
    LIDAR_COLUMNS,
    FileBytes,
    FrameTable,
    SequenceWriter,
    lidar_files,
    register_sequences,
    rgb_files,
    thermal_files,
    write_files,
)
from thermalbench.errors import ConfigError, DatasetError, RecordingError
from thermalbench.fileio import atomic_write_json, sha256_file, sha256_tree
from thermalbench.geometry import nearest_stamps
from thermalbench.ingest.config import IngestConfig
from thermalbench.ingest.enhance import Enhancer, Histogram
from thermalbench.ingest.gnss import GroundTruth, GroundTruthError, ground_truth
from thermalbench.io import RecordingReader, open_recording
from thermalbench.io.base import TopicInfo
from thermalbench.io.decode import (
    ATTITUDE_TYPES,
    CLOUD,
    FIX_TYPES,
    IMAGE_TYPES,
    IMU,
    decode_attitude,
    decode_cloud,
    decode_fix,
    decode_image,
    has_orientation,
)
from thermalbench.layout import MISSING_INT, SequenceLayout, sequence_name_problem

if TYPE_CHECKING:  # the fusion's modules load only where it runs (not for gnss.fusion: gnss)
    from thermalbench.groundtruth.lidar_odometry import LidarOdometryConfig
    from thermalbench.ingest.fusion import FusionResult, StructureObs

log = logging.getLogger(__name__)
PLAN_FILE = ".ingest-plan.json"


# what each count of IngestResult.flags means, as its summary says it
FLAG_MEANINGS = {
    "frozen": "frozen (the image repeats the previous one)",
    "duplicate": "duplicate (carried twice; one copy kept)",
    "gap_before": "gap_before (frames missing before them)",
    "blank": "blank (a constant image)",
    "pose_invalid": "without a ground-truth pose (pose_valid 0: no trustworthy GNSS fix close enough to their stamp)",
    "reordered": "reordered (recorded out of order, sorted by stamp)",
}


@dataclass
class IngestResult:
    """What :func:`ingest` wrote, with the figures a maintainer checks."""

    sequence_dir: Path
    frames: int
    topics: dict[str, str | None]
    flags: dict[str, int]
    matched: dict[str, int]
    gnss: dict[str, Any]
    header_record_ms: dict[str, dict[str, float]]
    written: int
    skipped: int
    elapsed_s: float
    warnings: list[str] = field(default_factory=list)
    # wall seconds of each stage, in order: open (the recording, its topics, the calibration), pass_one,
    # ground_truth, plan (the frame table, the enhancement's fit), pass_two, fusion, finish (+ depth ground truth)
    stages: dict[str, float] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def summary(self) -> str:
        lines = [f"wrote {self.sequence_dir}: {self.frames} frames, ingested in {self.elapsed_s:.1f} s wall "
                 f"({self.fps:.1f} frames/s)"]
        lines.append("  topics: " + ", ".join(f"{k} {v}" for k, v in self.topics.items() if v))
        flagged = [f"{v} {FLAG_MEANINGS.get(k, k)}" for k, v in self.flags.items() if v]
        lines.append("  frames flagged (frames.csv, docs/dataset-format.md): " + ("; ".join(flagged) or "none"))
        matched = [f"{k} {v}/{self.frames}" for k, v in self.matched.items() if self.topics.get(k)]
        lines.append("  frames matched to: " + (", ".join(matched) or "nothing (the recording has no RGB or LiDAR)"))
        g = self.gnss
        lines.append(f"  ground truth: {g['valid_poses']}/{self.frames} poses valid, fixes {g['fixes_valid']}/"
                     f"{g['fixes_total']} pass the gate")
        if self.skipped:
            lines.append(f"  resumed: {self.skipped} frames already written")
        lines.extend(f"  warning: {w}" for w in self.warnings)
        return "\n".join(lines)


# ------------------------------------------------------------------ topics
@dataclass
class TopicsResult:
    """What ``thermalbench topics`` found: every topic (name, type, count) and the sensor ingest would read
    each as, or the problem that stops ingest choosing (an ambiguous or missing sensor topic)."""

    recordings: list[str]
    topics: list[TopicInfo]
    chosen: dict[str, str | None]  # sensor -> topic (None: the recording has none)
    problem: str | None = None

    def listing(self) -> str:
        """The topic table, and which sensors the recording lacks (without the problem line)."""
        role = {t: s for s, t in self.chosen.items() if t}
        width = max([len(t.name) for t in self.topics] + [5])
        twidth = max([len(t.msgtype) for t in self.topics] + [4])
        lines = [f"{'topic':<{width}}  {'type':<{twidth}}  {'count':>7}  ingest reads it as"]
        lines += [f"{t.name:<{width}}  {t.msgtype:<{twidth}}  {t.count:>7}  {role.get(t.name, '-')}" for t in self.topics]
        absent = [s for s, t in self.chosen.items() if t is None]
        if absent and not self.problem:
            lines.append(f"none for: {', '.join(absent)} (ingest goes on without them)")
        return "\n".join(lines)

    def summary(self) -> str:
        return self.listing() + (f"\ningest cannot choose: {self.problem}" if self.problem else "")


def inspect_topics(recordings: Sequence[str | Path], cfg: IngestConfig | None = None,
                   frame_timestamps: str | Path | None = None) -> TopicsResult:
    """The topics of a drive's ``recordings`` and the sensor ``ingest`` with ``cfg`` would read each as.

    A choice ingest cannot make (a configured topic absent, two thermal candidates) is the result's ``problem``,
    not an error, so the listing still shows what is there.

    Raises:
        RecordingError: a recording that cannot be opened.
    """
    cfg = cfg or IngestConfig()
    with open_recording(list(recordings), frame_timestamps) as reader:
        topics = reader.topics()
        try:
            chosen, problem = resolve_topics(reader, cfg), None
        except RecordingError as exc:
            chosen, problem = {}, str(exc).split("; present:")[0]
    return TopicsResult([str(r) for r in recordings], topics, chosen, problem)


def resolve_topics(reader: RecordingReader, cfg: IngestConfig) -> dict[str, str | None]:
    """Pick each sensor's topic from the config, or by message type.

    Raises:
        RecordingError: a configured topic is absent, or a sensor is ambiguous or (thermal,
            GNSS) missing; the message lists the topics present with their types and counts.
    """
    infos = {t.name: t for t in reader.topics()}
    present = reader.describe()
    chosen: dict[str, str | None] = {}
    wanted = {"thermal": IMAGE_TYPES, "rgb": IMAGE_TYPES, "lidar": (CLOUD,), "gnss": FIX_TYPES, "attitude": ATTITUDE_TYPES}
    for sensor, types in wanted.items():
        name = getattr(cfg.topics, sensor)
        if sensor == "attitude" and name == "none":  # never an attitude source
            chosen[sensor] = None
            continue
        if name is not None:
            if name not in infos:
                raise RecordingError(f"{sensor} topic {name} is not in the recording; present: {present}")
            if infos[name].msgtype not in types:
                raise RecordingError(f"{sensor} topic {name} has type {infos[name].msgtype}, expected one of "
                                     f"{', '.join(types)}")
            chosen[sensor] = name
    images = [t for t in infos.values() if t.msgtype in IMAGE_TYPES and t.name not in chosen.values()]
    if "thermal" not in chosen or ("rgb" not in chosen and images):
        kinds = {t.name: _image_kind(reader, t.name) for t in images}
        for sensor, kind in (("thermal", "mono"), ("rgb", "color")):
            if sensor in chosen:
                continue
            cands = [n for n, k in kinds.items() if k == kind]
            if len(cands) > 1:
                raise RecordingError(f"ambiguous {sensor} topic: {', '.join(cands)}; set topics.{sensor} in the "
                                     f"config; present: {present}")
            chosen[sensor] = cands[0] if cands else None
    for sensor in ("lidar", "gnss", "attitude"):
        if sensor in chosen:
            continue
        cands = [t.name for t in infos.values() if t.msgtype in wanted[sensor]]
        if sensor == "attitude":  # only Imu topics that carry an orientation; NMEA headings
            cands = [c for c in cands if infos[c].msgtype != IMU or _carries_orientation(reader, c)]
        if len(cands) > 1:
            raise RecordingError(f"ambiguous {sensor} topic: {', '.join(cands)}; set topics.{sensor} in the config; "
                                 f"present: {present}")
        chosen[sensor] = cands[0] if cands else None
    if not chosen.get("thermal"):
        raise RecordingError(f"no thermal image topic (single-channel Image, CompressedImage or frames); present: {present}")
    if not chosen.get("gnss"):
        raise RecordingError(f"no GNSS topic (NavSatFix or GPX), so no ground truth; present: {present}")
    return {k: chosen.get(k) for k in ("thermal", "rgb", "lidar", "gnss", "attitude")}


def _carries_orientation(reader: RecordingReader, topic: str) -> bool:
    for m in reader.messages([topic]):
        return has_orientation(m.msg)
    return False


def _image_kind(reader: RecordingReader, topic: str) -> str:
    for m in reader.messages([topic]):
        _, img = decode_image(m)
        return "mono" if img.ndim == 2 else "color"
    return "empty"


# --------------------------------------------------------------- pass one
@dataclass
class _Scan:
    thermal_stamp: list[int] = field(default_factory=list)
    thermal_record: list[int] = field(default_factory=list)
    thermal_frozen: list[bool] = field(default_factory=list)
    thermal_blank: list[bool] = field(default_factory=list)
    rgb_stamp: list[int] = field(default_factory=list)
    rgb_record: list[int] = field(default_factory=list)
    lidar_stamp: list[int] = field(default_factory=list)
    lidar_record: list[int] = field(default_factory=list)
    lidar_has_time: bool = True
    fixes: list[Any] = field(default_factory=list)
    fix_record: list[int] = field(default_factory=list)
    attitudes: list[Any] = field(default_factory=list)
    shape: tuple[int, int] | None = None
    hist: Histogram = field(default_factory=Histogram)


def _thermal_array(topic: str, img: NDArray[Any]) -> NDArray[np.uint16]:
    if img.ndim != 2:
        raise RecordingError(f"{topic}: thermal frames must be single-channel, got shape {img.shape}")
    if img.dtype == np.uint8:
        return img.astype(np.uint16)
    if img.dtype != np.uint16:
        raise RecordingError(f"{topic}: thermal frames must be 16-bit or 8-bit, got {img.dtype}")
    return img


def _scan(reader: RecordingReader, topics: dict[str, str | None], cfg: IngestConfig, calib: Calib,
          progress: bool) -> _Scan:
    sc = _Scan()
    prev: NDArray[Any] | None = None
    by_topic = {v: k for k, v in topics.items() if v}
    bar = _bar(progress, "scan")
    if topics["lidar"]:
        first = next(iter(reader.messages([topics["lidar"]])), None)
        sc.lidar_has_time = first is not None and decode_cloud(first).has_time
    # RGB and LiDAR: their stamps alone (from a bag's index and a few bytes of each message)
    if topics["rgb"]:
        sc.rgb_record, sc.rgb_stamp = _stamps(reader, topics["rgb"], cfg)
        del by_topic[topics["rgb"]]
    if topics["lidar"]:
        sc.lidar_record, sc.lidar_stamp = _stamps(reader, topics["lidar"], cfg)
        del by_topic[topics["lidar"]]
    for m in reader.messages(list(by_topic)):
        sensor = by_topic[m.topic]
        if sensor == "thermal":
            stamp, img = decode_image(m)
            raw = _thermal_array(m.topic, img)
            if sc.shape is None:
                sc.shape = raw.shape
                if raw.shape != (calib.thermal.height, calib.thermal.width):
                    raise RecordingError(f"{m.topic}: frames are {raw.shape[1]}x{raw.shape[0]} but the calibration "
                                         f"says {calib.thermal.width}x{calib.thermal.height}")
            elif raw.shape != sc.shape:
                raise RecordingError(f"{m.topic}: frame {len(sc.thermal_stamp)} is {raw.shape[1]}x{raw.shape[0]}, "
                                     f"earlier frames {sc.shape[1]}x{sc.shape[0]}")
            if prev is None:
                frozen = False
            elif cfg.time.frozen_max_abs_diff == 0:
                frozen = np.array_equal(raw, prev)
            else:
                frozen = int(np.abs(raw.astype(np.int32) - prev).max()) <= cfg.time.frozen_max_abs_diff
            blank = int(raw.min()) == int(raw.max())
            if not frozen and not blank:
                sc.hist.add(raw)
            sc.thermal_stamp.append(stamp if cfg.time.use_header_stamp else m.record_ns)
            sc.thermal_record.append(m.record_ns)
            sc.thermal_frozen.append(frozen)
            sc.thermal_blank.append(blank)
            prev = raw
            if bar is not None:
                bar.update(1)
        elif sensor == "attitude":
            sc.attitudes.append(decode_attitude(m))
        else:
            sc.fixes.append(decode_fix(m))
            sc.fix_record.append(m.record_ns)
    if bar is not None:
        bar.close()
    if not sc.thermal_stamp:
        raise RecordingError(f"thermal topic {topics['thermal']} has no messages")
    return sc


def _stamps(reader: RecordingReader, topic: str, cfg: IngestConfig) -> tuple[list[int], list[int]]:
    """Record times and stamps of ``topic``: the header stamps where ``time.use_header_stamp`` and the type has a
    header, else the record times."""
    record, header = reader.stamps(topic)
    return record, header if cfg.time.use_header_stamp and header is not None else record


def _bar(progress: bool, desc: str, total: int | None = None):  # type: ignore[no-untyped-def]
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc=desc, leave=False, disable=None)


def _record_stats(header: list[int], record: list[int]) -> dict[str, float]:
    if not header:
        return {}
    d = (np.asarray(record, np.int64) - np.asarray(header, np.int64)) / 1e6
    return {"median": float(np.median(d)), "min": float(d.min()), "max": float(d.max())}


# ---------------------------------------------------------------- writing
@dataclass(frozen=True)
class _Pass2:
    """What every writing window needs: where to write, what to read, which message goes where."""

    root: str
    sources: list[str]
    frame_timestamps: str | None
    topics: dict[str, str]  # sensor -> topic, for thermal, rgb, lidar
    index_of: dict[str, NDArray[np.int64]]  # sensor -> frame index of each message ordinal (-1: not kept)
    enhancer: Enhancer
    resume: bool


@dataclass(frozen=True)
class _Window:
    """Messages with ``start_ns <= record_ns < stop_ns``; ``first``: each sensor's ordinal of its first one."""

    start_ns: int | None
    stop_ns: int | None
    first: dict[str, int]


def _windows(records: dict[str, list[int]], pieces: int) -> list[_Window]:
    """Split the recording into ``pieces`` record-time windows of about equal thermal frames.

    Only when every topic's record times come in order (as a bag's do): a message's ordinal
    inside a window is then its window's first ordinal plus its rank. Otherwise one window.
    """
    whole = [_Window(None, None, {s: 0 for s in records})]
    arrays = {s: np.asarray(r, np.int64) for s, r in records.items()}
    if pieces <= 1 or any(np.any(np.diff(a) < 0) for a in arrays.values()):
        return whole
    th = arrays["thermal"]
    cuts = sorted({int(th[len(th) * k // pieces]) for k in range(1, pieces)} - {int(th[0])})
    starts: list[int | None] = [None, *cuts]
    stops: list[int | None] = [*cuts, None]
    return [_Window(a, b, {s: int(np.searchsorted(r, a, "left")) if a is not None else 0 for s, r in arrays.items()})
            for a, b in zip(starts, stops)]


def _frame_files(kind: str, index: int, payload: Any, enhancer: Enhancer) -> FileBytes:
    """One frame's files, encoded by the dataset module."""
    if kind == "thermal":
        return thermal_files(index, payload, enhancer(payload))
    if kind == "rgb":
        return rgb_files(index, payload)
    return lidar_files(index, payload)


def _frame_done(root: Path, kind: str, index: int) -> bool:
    if kind == "thermal":
        return all(SequenceLayout.path(root, k, index).exists() for k in SequenceLayout.THERMAL)
    return SequenceLayout.path(root, kind, index).exists()


_IO_BATCH = 8  # files handed to the I/O thread at a time (two thermal frames' with their RGB and LiDAR)
_WORKER_READER: RecordingReader | None = None  # a pass-two worker process's reader, opened once for all its windows


def _open_worker_reader(sources: list[str], frame_timestamps: str | None) -> None:
    """A pass-two worker's initializer: open the recording once (a bag's index costs about 0.2 s to read), not
    once per window. The process's exit closes it."""
    global _WORKER_READER
    _WORKER_READER = open_recording(sources, frame_timestamps=frame_timestamps)


def _encode_and_write(root: Path, files: FileBytes, items: list[tuple[str, int, Any]],
                      enhancer: Enhancer) -> dict[str, str]:
    """Write encoded ``files`` and encode and write decoded frames (``(sensor, frame index, payload)``); every
    written file's sha256."""
    files = list(files)
    for sensor, idx, payload in items:
        files.extend(_frame_files(sensor, idx, payload, enhancer))
    return write_files(root, files)


def _write_window(spec: _Pass2, win: _Window, reader: RecordingReader | None = None,
                  tick: Any = None, encode_beside: bool = False) -> tuple[dict[str, str], int, int, int]:
    """Decode and write the frames of one window (in a worker process, on the reader its initializer opened,
    or in-process on ``reader``). Returns the written files' sha256, frames written, skipped, and
    the LiDAR points with a return dropped for a non-finite intensity, ring or time.

    Reading and decoding run here; writing and hashing the files run in one I/O thread beside it (both release
    the GIL), a few frames behind. ``encode_beside`` (where this process has a second core, see
    :func:`_write_frames`): the I/O thread also encodes each frame (PNG encoding, half of a 160x120 drive's
    work, releases the GIL too) while it keeps up, and this thread encodes those that come while it is two
    hand-overs behind, so that neither waits long for the other; else every frame is encoded here. Either
    way the files are the same bytes."""
    reader = reader or _WORKER_READER
    own = reader is None
    if reader is None:
        reader = open_recording(spec.sources, frame_timestamps=spec.frame_timestamps)
    root = Path(spec.root)
    hashes: dict[str, str] = {}
    written = skipped = dropped = 0
    counters = dict(win.first)
    by_topic = {v: k for k, v in spec.topics.items()}
    io_thread = ThreadPoolExecutor(1)
    pending: deque[Future[dict[str, str]]] = deque()
    batch: FileBytes = []  # encoded here
    items: list[tuple[str, int, Any]] = []  # decoded, for the I/O thread to encode
    queued = 0  # files in batch and items
    try:
        for m in reader.messages(list(by_topic), start_ns=win.start_ns, stop_ns=win.stop_ns):
            sensor = by_topic[m.topic]
            k = counters[sensor]
            counters[sensor] += 1
            table = spec.index_of[sensor]
            idx = int(table[k]) if k < len(table) else -1
            if idx < 0:
                continue
            if spec.resume and _frame_done(root, sensor, idx):
                if sensor == "thermal":
                    skipped += 1
                    if tick is not None:
                        tick()
                continue
            if sensor == "thermal":
                payload: Any = _thermal_array(m.topic, decode_image(m)[1])
            elif sensor == "rgb":
                payload = decode_image(m)[1]
                if payload.ndim != 3:
                    raise RecordingError(f"{m.topic}: RGB frames must have 3 channels, got shape {payload.shape}")
            else:
                cloud = decode_cloud(m)
                payload, dropped = cloud.points, dropped + cloud.dropped_bad
            while pending and pending[0].done():
                hashes.update(pending.popleft().result())
            if encode_beside and len(pending) < 2:
                items.append((sensor, idx, payload))
            else:
                batch.extend(_frame_files(sensor, idx, payload, spec.enhancer))
            queued += 2 if sensor == "thermal" else 1
            if queued >= _IO_BATCH:  # a few messages' files per hand-over: fewer futures, fewer GIL switches
                pending.append(io_thread.submit(_encode_and_write, root, batch, items, spec.enhancer))
                batch, items, queued = [], [], 0
                while len(pending) > 2:
                    hashes.update(pending.popleft().result())
            if sensor == "thermal":
                written += 1
                if tick is not None:
                    tick()
        if queued:
            pending.append(io_thread.submit(_encode_and_write, root, batch, items, spec.enhancer))
        while pending:
            hashes.update(pending.popleft().result())
    finally:
        io_thread.shutdown(wait=True, cancel_futures=True)
        if own:
            reader.close()
    return hashes, written, skipped, dropped


# ------------------------------------------------------- frame table (pure)
@dataclass
class FramePlan:
    """The frame table of a drive before ground truth: which thermal messages become frames (sorted by stamp,
    exact-duplicate stamps dropped), their flags, and the RGB and LiDAR message each frame is matched to."""

    stamps: NDArray[np.int64]  # (N,) frame stamps, clock offsets applied
    ordinal_to_index: NDArray[np.int64]  # thermal message ordinal -> frame index (-1: dropped duplicate)
    duplicate: NDArray[np.bool_]  # (N,) the frame's stamp was repeated (the repeat was dropped)
    gap_before: NDArray[np.bool_]
    frozen: NDArray[np.bool_]
    blank: NDArray[np.bool_]
    rgb_idx: NDArray[np.int64]  # (N,) matched RGB message ordinal, -1 none
    rgb_stamps: NDArray[np.int64]  # every RGB message's stamp, offsets applied
    lidar_idx: NDArray[np.int64]
    lidar_stamps: NDArray[np.int64]
    reordered: int  # thermal messages out of stamp order in the recording

    def __len__(self) -> int:
        return len(self.stamps)


def plan_frames(thermal_stamps: NDArray[np.int64], frozen: NDArray[np.bool_], blank: NDArray[np.bool_],
                rgb_stamps: NDArray[np.int64], lidar_stamps: NDArray[np.int64], offsets: dict[str, int],
                cfg: IngestConfig, *, rgb: bool = True, lidar: bool = True) -> FramePlan:
    """Frames and their association from the stamps of pass one (arrays in message order, before offsets).

    ``rgb`` / ``lidar``: whether that sensor is associated at all (a topic was found and is written).
    """
    st = np.asarray(thermal_stamps, np.int64) + offsets["thermal"]
    order = np.argsort(st, kind="stable")
    reordered = int(np.sum(order != np.arange(len(order))))
    st_sorted = st[order]
    dup = np.concatenate([[False], np.diff(st_sorted) == 0])
    keep = order[~dup]  # message ordinals kept, in stamp order
    dup_of_kept = np.zeros(len(keep), bool)
    kept_pos = np.cumsum(~dup) - 1
    dup_of_kept[kept_pos[dup]] = True
    stamps = st[keep]
    n = len(stamps)
    period = float(np.median(np.diff(stamps))) if n > 1 else 1e8
    gap = np.concatenate([[False], np.diff(stamps) > cfg.time.gap_factor * period])
    ordinal_to_index = np.full(len(st), -1, np.int64)
    ordinal_to_index[keep] = np.arange(n)
    rgb_idx = np.full(n, -1, np.int64)
    rgb_st = np.asarray(rgb_stamps, np.int64) + offsets["rgb"]
    if rgb and len(rgb_st):
        tol = (cfg.time.rgb_tolerance_ms * 1e6 if cfg.time.rgb_tolerance_ms is not None
               else 0.5 * float(np.median(np.diff(np.sort(rgb_st)).astype(np.float64))) if len(rgb_st) > 1 else 5e7)
        rgb_idx = nearest_stamps(stamps, rgb_st, tol)
    lidar_idx = np.full(n, -1, np.int64)
    lidar_st = np.asarray(lidar_stamps, np.int64) + offsets["lidar"]
    if lidar and len(lidar_st):
        ref = lidar_st.copy()
        if cfg.time.lidar_reference == "middle" and len(ref) > 1:
            ref = ref + int(np.median(np.diff(np.sort(ref))) // 2)
        lidar_idx = nearest_stamps(stamps, ref, cfg.time.lidar_tolerance_ms * 1e6)
    return FramePlan(stamps, ordinal_to_index, dup_of_kept, gap, np.asarray(frozen, bool)[keep],
                     np.asarray(blank, bool)[keep], rgb_idx, rgb_st, lidar_idx, lidar_st, reordered)


def frame_table(plan: FramePlan, gt: GroundTruth) -> FrameTable:
    """``frames.csv`` of a planned drive and its ground truth."""
    return FrameTable.from_records({
        "index": i, "thermal_stamp_ns": int(plan.stamps[i]),
        "rgb_stamp_ns": int(plan.rgb_stamps[plan.rgb_idx[i]]) if plan.rgb_idx[i] >= 0 else None,
        "lidar_stamp_ns": int(plan.lidar_stamps[plan.lidar_idx[i]]) if plan.lidar_idx[i] >= 0 else None,
        "frozen": bool(plan.frozen[i]), "duplicate": bool(plan.duplicate[i]), "gap_before": bool(plan.gap_before[i]),
        "pose_valid": bool(gt.valid[i]), "blank": bool(plan.blank[i]),
        "gnss_status": int(gt.status[i]) if gt.status[i] != MISSING_INT else None,
        "pos_std_m": float(gt.std_m[i]) if np.isfinite(gt.std_m[i]) else None,
        "heading_std_deg": (float(gt.heading_std_deg[i]) if gt.heading_std_deg is not None
                            and np.isfinite(gt.heading_std_deg[i]) else None),
        "orientation_derived": bool(gt.derived[i]),
    } for i in range(len(plan)))


# ----------------------------------------------------------------- resume
def _check_output(out: Path, root: Path) -> None:
    """Before anything is read or written: ``out`` is a folder (or absent) and, where it has a ``dataset.json``, a
    thermalbench dataset's; ``root`` (its sequence) is a folder or absent.

    Raises:
        DatasetError: naming the path that is not what it must be.
    """
    from thermalbench.dataset import read_dataset_json

    for p, what in ((out, "the dataset folder"), (root, "the sequence's folder")):
        if p.exists() and not p.is_dir():
            raise DatasetError(f"{p}: not a folder; ingest --out is {what} (a new one, or a thermalbench dataset)")
    if (out / "dataset.json").exists():
        read_dataset_json(out)  # another program's dataset.json: its error names it, before a frame is written


def _check_resume(root: Path, plan_key: dict[str, Any]) -> None:
    """A resumed run must see the same inputs, config, calibration and tool; the temporary files a killed
    writer left (``.<name>.<pid>.partial``, never renamed now) are removed (a clean run's tree has none).

    Raises:
        DatasetError: no readable plan, or a changed one.
    """
    try:
        old = json.loads((root / PLAN_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{root}: cannot resume: no readable {PLAN_FILE} ({exc})") from exc
    if old != plan_key:
        raise DatasetError(f"{root}: cannot resume: the inputs, config, calibration or tool version changed")
    stale = sorted(root.rglob("*.partial"))
    for p in stale:
        p.unlink(missing_ok=True)
    if stale:
        log.info("%s: removed %d temporary files left by the interrupted run", root, len(stale))


# ------------------------------------------------------------- pass two
def _header_stats(sc: _Scan, topics: dict[str, str | None], cfg: IngestConfig,
                  warnings: list[str]) -> dict[str, dict[str, float]]:
    """Header minus record time per sensor (ms); a warning where they differ beyond the config's limit."""
    hr = {s: _record_stats(h, r) for s, h, r in (("thermal", sc.thermal_stamp, sc.thermal_record),
                                                 ("rgb", sc.rgb_stamp, sc.rgb_record),
                                                 ("lidar", sc.lidar_stamp, sc.lidar_record),
                                                 ("gnss", [f.stamp_ns for f in sc.fixes], sc.fix_record))}
    for s, stats in hr.items():
        if stats and max(abs(stats["min"]), abs(stats["max"])) > cfg.time.header_record_warn_ms:
            warnings.append(f"{topics[s]}: header and record times differ by up to {stats['max']:.0f} ms")
    return hr


def _pass_two_spec(root: Path, sources: list[Path], frame_timestamps: str | Path | None, topics: dict[str, str | None],
                   plan: FramePlan, sc: _Scan, enhancer: Enhancer, resume: bool) -> tuple[_Pass2, dict[str, list[int]]]:
    """What the writers of pass two need: per sensor, message ordinal -> frame index, and the record times."""
    index_of = {"thermal": plan.ordinal_to_index}
    records = {"thermal": sc.thermal_record}
    for sensor, idx_arr, recs in (("rgb", plan.rgb_idx, sc.rgb_record), ("lidar", plan.lidar_idx, sc.lidar_record)):
        if topics[sensor] and (idx_arr >= 0).any():
            index_of[sensor] = np.full(len(recs), -1, np.int64)
            index_of[sensor][idx_arr[idx_arr >= 0]] = np.flatnonzero(idx_arr >= 0)
            records[sensor] = recs
    spec = _Pass2(str(root), [str(p) for p in sources], str(frame_timestamps) if frame_timestamps else None,
                  {s: str(topics[s]) for s in index_of}, index_of, enhancer, resume)
    return spec, records


def _write_frames(spec: _Pass2, records: dict[str, list[int]], reader: RecordingReader, writer: SequenceWriter,
                  jobs: int, progress: bool, n: int) -> tuple[int, int, int]:
    """Pass two: decode and write every frame, in ``jobs`` worker processes (each opens the recording and
    reads only its window: no frame crosses a pipe) or in-process. Returns frames written, skipped, and LiDAR
    points with a return dropped for a non-finite intensity, ring or time."""
    bar = _bar(progress, "write", n)
    written = skipped = dropped = 0
    try:
        windows = _windows(records, 4 * jobs) if jobs > 1 else []
        workers = min(jobs, len(windows)) if len(windows) > 1 else 1
        # each process's I/O thread encodes too where every process has two cores (--jobs 1 on 2 cores: 160x120
        # 0.83x -> 1.04x the single-core floor, benchmarks/README.md); with a core per process it gained nothing
        # (640x480 --jobs 2: 1.53x against 1.52x) and took 10 MiB more
        beside = 2 * workers <= _cores()
        if len(windows) > 1:
            with ProcessPoolExecutor(workers, initializer=_open_worker_reader,
                                     initargs=(spec.sources, spec.frame_timestamps)) as pool:
                futures = [pool.submit(_write_window, spec, w, None, None, beside) for w in windows]
                try:
                    for f in futures:
                        h, w_, s_, d_ = f.result()
                        writer.hashes.update(h)
                        written, skipped, dropped = written + w_, skipped + s_, dropped + d_
                        if bar is not None:
                            bar.update(w_ + s_)
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
        else:
            h, written, skipped, dropped = _write_window(spec, _Window(None, None, {s: 0 for s in spec.index_of}), reader,
                                                tick=(lambda: bar.update(1)) if bar is not None else None,
                                                encode_beside=beside)
            writer.hashes.update(h)
    finally:
        if bar is not None:
            bar.close()
    return written, skipped, dropped


def _finish(writer: SequenceWriter, root: Path, table: FrameTable, calib: Calib, plan: FramePlan, gt: GroundTruth,
            info: dict[str, Any], cfg: IngestConfig, lidar_has_time: bool, jobs: int,
            progress: bool) -> tuple[dict[str, int], dict[str, int], dict[str, Any]]:
    """Frames, calibration, poses, the ingest record and (optionally) depth ground truth, then the manifest,
    last: a killed run never leaves a sequence that looks complete. Returns flags, matched, GNSS figures."""
    writer.frames(table)
    writer.calib(calib)
    valid = table["pose_valid"]
    writer.poses(plan.stamps[valid], gt.poses[valid])
    gnss_info = {"fixes_total": gt.fixes_total, "fixes_valid": gt.fixes_valid, "gated": gt.gated,
                 "valid_poses": int(valid.sum()), "origin": gt.origin.to_dict(), "attitude": gt.attitude,
                 "method": gt.method, "fusion": info["fusion"], "fixes_unknown_accuracy": gt.fixes_unknown_accuracy}
    if info["decoded"]:
        gnss_info["decoded"] = info["decoded"]
    flags = {"frozen": int(plan.frozen.sum()), "duplicate": int(plan.duplicate.sum()),
             "gap_before": int(plan.gap_before.sum()), "blank": int(plan.blank.sum()),
             "pose_invalid": int((~valid).sum()), "reordered": plan.reordered}
    matched = {"rgb": int((plan.rgb_idx >= 0).sum()), "lidar": int((plan.lidar_idx >= 0).sum())}
    writer.config["ingest"] = {"topics": info["topics"], "flags": flags, "matched": matched, "gnss": gnss_info,
                               "enhancement": info["enhancement"], "header_minus_record_ms": info["hr"],
                               "lidar_per_point_time": lidar_has_time, "warnings": info["warnings"]}
    if cfg.depth_gt and cfg.write_lidar and matched["lidar"]:
        from thermalbench.groundtruth.depth import DepthConfig, depth_record, depth_sequence

        depth = depth_sequence(root, progress=progress, has_time=lidar_has_time, update_manifest_after=False,
                               jobs=jobs, hashes=writer.hashes)
        writer.config["depth"] = depth_record(DepthConfig(), depth)
        log.info("%s", depth.summary())
    writer.finish()
    return flags, matched, gnss_info


def _fusion_method(cfg: IngestConfig, topics: dict[str, str | None], plan: FramePlan, lidar_has_time: bool,
                   warnings: list[str]) -> str:
    """``gnss.fusion`` resolved: ``lidar-gnss`` where asked for (or by default where sweeps with per-point time
    are written), else ``gnss``.

    Raises:
        ConfigError: lidar-gnss asked for without a written LiDAR topic.
    """
    has_lidar = bool(topics["lidar"]) and cfg.write_lidar and bool((plan.lidar_idx >= 0).sum() >= 2)
    if cfg.gnss.fusion == "gnss":
        return "gnss"
    if cfg.gnss.fusion == "lidar-gnss":
        if not has_lidar:
            raise ConfigError("gnss.fusion: lidar-gnss needs a LiDAR topic matched to two or more frames and "
                              "write_lidar: true")
        if not lidar_has_time:
            warnings.append(f"{topics['lidar']}: sweeps carry no per-point time: the LiDAR odometry of the "
                            "lidar-gnss fusion cannot deskew them")
        return "lidar-gnss"
    if not has_lidar:
        return "gnss"
    if not lidar_has_time:
        warnings.append(f"gnss.fusion: {topics['lidar']} has no per-point time, so the sweeps cannot be deskewed: "
                        "the ground truth is from the GNSS alone (set gnss.fusion: lidar-gnss to fuse anyway)")
        return "gnss"
    return "lidar-gnss"


_DESKEW: tuple[Any, int] | None = None  # a structure worker's trajectory T_world_lidar and gap (ns), or None


def _set_deskew(trajectory: Any, max_gap_ns: int) -> None:
    """A structure worker's initializer: deskew each sweep with ``trajectory`` first (None: take them as read)."""
    global _DESKEW
    _DESKEW = None if trajectory is None else (trajectory, max_gap_ns)


def _sweep_structure(root: str, up: NDArray[np.float64], fc: Any, item: tuple[int, int]) -> StructureObs | None:
    """The walls and road plane (:func:`thermalbench.ingest.fusion.structure`) of frame ``item[0]``'s sweep (stamp
    ``item[1]``), read from the sequence and deskewed first where the worker has a trajectory; None where the
    trajectory does not cover the sweep. A worker of :func:`thermalbench.concurrency.ordered_map`."""
    from thermalbench.groundtruth.lidar_odometry import deskew_to_end
    from thermalbench.ingest.fusion import structure

    i, stamp = item
    pts = np.fromfile(Path(root) / SequenceLayout.rel("lidar", i), np.float32).reshape(-1, len(LIDAR_COLUMNS))
    if _DESKEW is not None:
        d = deskew_to_end(pts, stamp, *_DESKEW)
        if d is None:
            return None
        pts = d[0]
    return structure(pts, up, fc)


def _structures(root: Path, frames: list[int], lid: NDArray[np.int64], up: NDArray[np.float64], fc: Any, jobs: int,
                trajectory: Any = None, max_gap_ns: int = 0) -> Generator[StructureObs | None, None, None]:
    """The structure of each sweep of ``frames``, in order, fitted in ``jobs`` worker processes while KISS-ICP
    registers the sweeps here (it holds the GIL, so a thread would not overlap it)."""
    return ordered_map(functools.partial(_sweep_structure, str(root), up, fc), [(i, int(lid[i])) for i in frames],
                       jobs, initializer=_set_deskew, initargs=(trajectory, max_gap_ns))


def _fused(root: Path, plan: FramePlan, sc: _Scan, calib: Calib, cfg: IngestConfig, gt: GroundTruth,
           warnings: list[str], progress: bool, required: bool, jobs: int = 1
           ) -> tuple[GroundTruth, dict[str, Any]] | None:
    """The LiDAR-GNSS ground truth from the sweeps written under ``root`` (:mod:`thermalbench.ingest.fusion`), or
    None (and a warning) where it fails and was not asked for. The sweeps' structure is fitted in ``jobs`` worker
    processes beside the odometry.

    Raises:
        FusionError: it fails and ``gnss.fusion: lidar-gnss`` was asked for.
    """
    from thermalbench.groundtruth.lidar_odometry import LidarOdometryConfig, register_sweeps, sweep_frames
    from thermalbench.ingest.fusion import FusionError, between_failures, family_summary, fuse, self_check

    fc = cfg.fusion
    lid = np.where(plan.lidar_idx >= 0, plan.lidar_stamps[np.maximum(plan.lidar_idx, 0)], MISSING_INT)
    frames = sweep_frames(lid, lambda i: bool(plan.lidar_idx[i] >= 0))
    T_body_lidar = calib.T_body_thermal @ calib.require_lidar("LiDAR odometry")
    up = T_body_lidar[:3, :3].T[:, 2]
    obs: list[StructureObs] = []
    fits = _structures(root, frames, lid, up, fc, jobs) if fc.structure else None

    def sweeps() -> Iterator[tuple[int, int, NDArray[np.float32]]]:
        for i in frames:
            path = root / SequenceLayout.rel("lidar", i)
            pts = np.fromfile(path, np.float32).reshape(-1, len(LIDAR_COLUMNS))
            if fits is not None:
                obs.append(cast("StructureObs", next(fits)))  # None comes only from a deskewing worker
            yield i, int(lid[i]), pts

    lo_cfg = LidarOdometryConfig(fc.lidar_voxel_m, fc.lidar_min_range_m, fc.lidar_max_range_m)
    try:
        try:
            odo = register_sweeps(sweeps(), sc.lidar_has_time, lo_cfg, progress, total=len(frames))
        finally:
            if fits is not None:
                fits.close()
        res = fuse(odo, obs if fc.structure else None, sc.fixes, plan.stamps, calib, cfg.gnss, fc,
                   calib.time_offsets_ns["gnss"], gt, sc.attitudes if gt.attitude and gt.attitude["adopted"] else None)
        for p in range(2, fc.passes + 1):  # deskew with the solved trajectory, register and solve again
            structure_obs = obs if fc.structure else None
            res = _fusion_pass(root, frames, lid, res, structure_obs, lo_cfg, plan, sc, calib, cfg, gt, progress, p,
                               jobs)
    except (FusionError, DatasetError) as exc:
        if required:
            raise FusionError(f"{root}: {exc}") from exc
        warnings.append(f"gnss.fusion: {exc}; the ground truth is from the GNSS alone")
        return None
    rec = res.record
    if not rec["converged"]:
        msg = (f"gnss.fusion: the LiDAR-GNSS graph did not converge in {rec['iterations']} iterations "
               f"(fusion.max_iterations)")
        if required:
            raise FusionError(f"{root}: {msg}")
        warnings.append(msg + "; the ground truth is from the GNSS alone")
        return None
    yd = rec["heading_vs_track_deg"]["median"]
    if yd is not None and yd > cfg.gnss.attitude_max_yaw_deg:
        msg = (f"gnss.fusion: the fused heading differs from the GNSS track's by {yd:.1f} deg (median over "
               f"{rec['heading_vs_track_deg']['frames']} frames; gnss.attitude_max_yaw_deg "
               f"{cfg.gnss.attitude_max_yaw_deg:g}): check T_thermal_lidar")
        if required:
            raise FusionError(f"{root}: {msg}")
        warnings.append(msg + "; the ground truth is from the GNSS alone")
        return None
    checked, stretches = self_check(res, gt, plan.stamps, cfg.fusion)
    chi2 = res.between_chi2 if res.between_chi2 is not None else np.zeros(0)
    rec["self_check"] = {"lidar_outliers": int(between_failures(res, cfg.fusion).sum()),
                         "chi2_median": round(float(np.nanmedian(chi2)), 3) if np.isfinite(chi2).any() else None,
                         "families": family_summary(res, cfg.fusion),
                         "failed": {f: sum(st.pairs for st in stretches if st.family == f)
                                    for f in sorted({st.family for st in stretches})},
                         "stretches": [dataclasses.asdict(st) for st in stretches],
                         "fallback_frames": len({i for st in stretches for i in range(st.first_frame, st.last_frame + 1)})}
    for st in stretches:
        msg = f"gnss.fusion self-check: {st.describe()}"
        if required:
            raise FusionError(f"{root}: {msg}; gnss.fusion lidar-gnss was asked for, so nothing is written (the "
                              "default falls back to the GNSS-only truth there)")
        warnings.append(msg + "; the GNSS-only truth is used there")
    log.info("lidar-gnss fusion: %d sweeps, %d GNSS factors, %d iterations, %d valid poses (GNSS alone: %d)",
             rec["sweeps"], rec["factors"].get("gnss", 0), rec["iterations"], rec["valid_poses"], rec["valid_poses_gnss_only"])
    return checked, rec


def _fusion_pass(root: Path, frames: list[int], lid: NDArray[np.int64], prev: FusionResult,
                 obs: list[StructureObs] | None, lo_cfg: LidarOdometryConfig, plan: FramePlan, sc: _Scan, calib: Calib,
                 cfg: IngestConfig, gt: GroundTruth, progress: bool, number: int, jobs: int = 1) -> FusionResult:
    """One more pass of the fusion: each sweep deskewed with the previous pass's trajectory (a sweep it does not
    cover is left out), KISS-ICP on them without its own deskew, their structure fitted again (in ``jobs`` worker
    processes) where ``obs`` (the first pass's) is not None, and the graph again."""
    from thermalbench.groundtruth.lidar_odometry import deskew_to_end, register_sweeps
    from thermalbench.ingest.fusion import fuse

    gap = int(cfg.fusion.max_gap_s * 1e9)
    up = (calib.T_body_thermal @ calib.require_lidar("LiDAR-GNSS fusion"))[:3, :3].T[:, 2]
    fresh: list[StructureObs] = []
    fits = _structures(root, frames, lid, up, cfg.fusion, jobs, prev.lidar, gap) if obs is not None else None

    def sweeps() -> Iterator[tuple[int, int, NDArray[np.float32]]]:
        for i in frames:
            pts = np.fromfile(root / SequenceLayout.rel("lidar", i), np.float32).reshape(-1, len(LIDAR_COLUMNS))
            d = deskew_to_end(pts, int(lid[i]), prev.lidar, gap)
            fit = next(fits) if fits is not None else None  # the planes of the deskewed sweep (the worker deskews
            if d is not None:  # it the same way): they belong to the pose at its end
                if fit is not None:
                    fresh.append(fit)
                yield i, d[1], d[0]

    try:
        odo = register_sweeps(sweeps(), False, lo_cfg, progress, total=len(frames),
                              desc=f"lidar odometry, pass {number}")
    finally:
        if fits is not None:
            fits.close()
    odo = dataclasses.replace(odo, deskewed=True)
    res = fuse(odo, fresh if obs is not None else None, sc.fixes, plan.stamps, calib, cfg.gnss,
               cfg.fusion, calib.time_offsets_ns["gnss"], gt,
               sc.attitudes if gt.attitude and gt.attitude["adopted"] else None, previous=prev.lidar)
    res.record["passes"] = number
    return res


def _decode_reports(reader: RecordingReader, topics: dict[str, str | None],
                    warnings: list[str]) -> dict[str, dict[str, Any]]:
    """The decode reports of the GNSS and attitude topics (readers that derive them from text, such as NMEA),
    and the warning of each that skipped records."""
    out: dict[str, dict[str, Any]] = {}
    for sensor in ("gnss", "attitude"):
        name = topics.get(sensor)
        if not name or name in out or (rep := reader.decode_report(name)) is None:
            continue
        out[name] = rep.to_dict()
        if (w := rep.warning(name)) is not None:
            warnings.append(w)
    return out


def ingest(recordings: Sequence[str | Path], calib_path: str | Path, out: str | Path, sequence: str,
           config: IngestConfig | None = None, *, jobs: int = 1, resume: bool = False, progress: bool = False,
           frame_timestamps: str | Path | None = None, register: bool = True) -> IngestResult:
    """Convert one drive into ``out/sequence`` (dataset format v1) and register it in ``out/dataset.json``
    (unless ``register`` is False: a plan writes the index once, from every finished drive):
    topics, pass one (:func:`_scan`), the resume check, the frame table and association (:func:`plan_frames`),
    GNSS ground truth, the enhancement fit, pass two (:func:`_write_frames`), then :func:`_finish`.

    Raises:
        RecordingError, CalibError, ConfigError, DatasetError: naming the file and the problem;
            nothing under ``out/sequence`` then looks complete (the manifest is written last).
    """
    t0 = time.perf_counter()
    stages: dict[str, float] = {}

    def lap(name: str) -> None:
        stages[name] = time.perf_counter() - t0 - sum(stages.values())

    cfg = config or IngestConfig()
    if jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    if (why := sequence_name_problem(sequence)) is not None:
        raise ConfigError(f"sequence name {sequence[:40]!r}{'...' if len(sequence) > 40 else ''} {why}")
    calib = Calib.load(calib_path)
    out = Path(out)
    root = out / sequence
    _check_output(out, root)
    sources = [Path(p) for p in recordings]
    warnings: list[str] = []
    with open_recording(sources, frame_timestamps=frame_timestamps) as reader:
        topics = resolve_topics(reader, cfg)
        cfg = _fit_to_rig(cfg, calib, topics, warnings)
        # hash the sources in a thread while the first pass reads them (hashlib releases the GIL)
        hasher = ThreadPoolExecutor(1)
        hashes = [hasher.submit(_background_sha256, p, jobs < _cores()) for p in reader.paths]
        hasher.shutdown(wait=False)
        resuming = root.exists() and any(root.iterdir())
        if resuming and not resume:
            raise DatasetError(f"{root} already exists; pass --resume to continue it or remove it")
        lap("open")
        sc = _scan(reader, topics, cfg, calib, progress)
        lap("pass_one")
        # a resumed run must see the same inputs: identified by path, size and mtime here (the sha256
        # is still being computed; it goes into the manifest)
        plan_key = {"sources": [_identity(p) for p in reader.paths], "config": cfg.to_dict(),
                    "calib_sha256": sha256_file(Path(calib_path)), "tool_version": __version__}
        if resuming:
            _check_resume(root, plan_key)
        off = calib.time_offsets_ns
        plan = plan_frames(np.asarray(sc.thermal_stamp, np.int64), np.asarray(sc.thermal_frozen, bool),
                           np.asarray(sc.thermal_blank, bool), np.asarray(sc.rgb_stamp, np.int64),
                           np.asarray(sc.lidar_stamp, np.int64), off, cfg,
                           rgb=bool(topics["rgb"]) and cfg.write_rgb, lidar=bool(topics["lidar"]) and cfg.write_lidar)
        if plan.reordered:
            warnings.append(f"{topics['thermal']}: {plan.reordered} frames out of stamp order in the recording; "
                            "sorted by stamp")
        if topics["lidar"] and len(plan.lidar_stamps) and cfg.write_lidar and not sc.lidar_has_time:
            warnings.append(f"{topics['lidar']}: sweeps carry no per-point time (deskew will be off)")
        method = _fusion_method(cfg, topics, plan, sc.lidar_has_time, warnings)  # before anything is written
        gt = ground_truth(sc.fixes, plan.stamps, calib, cfg.gnss, off["gnss"], sc.attitudes or None,
                          attitude_topic=str(topics["attitude"]), attitude_required=cfg.topics.attitude is not None)
        lap("ground_truth")
        if gt.attitude is not None and not gt.attitude["adopted"]:
            warnings.append(str(gt.attitude["reason"]))
        if unknown := gt.fixes_unknown_accuracy:
            warnings.append(f"{topics['gnss']}: {unknown} of the fixes used report no accuracy (NMEA without a GST "
                            "sentence) and passed on their quality alone (gnss.nmea_min_status_without_accuracy): the "
                            "ground truth's accuracy is unknown there")
        if not gt.valid.any():  # before anything is written: a sequence without ground truth benchmarks nothing
            fix_t = [f.stamp_ns + off["gnss"] for f in sc.fixes]
            raise GroundTruthError(
                f"{sources[0]}: none of the {len(plan)} thermal frames got a ground-truth pose; the GNSS fixes span "
                f"{_span(fix_t)} and the frames {_span(plan.stamps.tolist())} (do they overlap? is "
                f"time_offsets_ns.gnss right?); {gt.fixes_valid} of {gt.fixes_total} fixes passed the gate")
        decoded = _decode_reports(reader, topics, warnings)
        table = frame_table(plan, gt)
        enhancer = Enhancer.fit(cfg.enhance, sc.hist if sc.hist.counts.any() else None) \
            if cfg.enhance.method == "fixed" or sc.hist.counts.any() else Enhancer(cfg.enhance, 0, 65535)
        hr = _header_stats(sc, topics, cfg, warnings)
        root.mkdir(parents=True, exist_ok=True)
        writer = SequenceWriter(root, config=cfg.to_dict(), enu_origin=gt.origin.to_dict())
        atomic_write_json(root / PLAN_FILE, plan_key)
        spec, records = _pass_two_spec(root, sources, frame_timestamps, topics, plan, sc, enhancer, resume)
        lap("plan")
        written, skipped, dropped = _write_frames(spec, records, reader, writer, jobs, progress, len(plan))
        lap("pass_two")
        if dropped:
            warnings.append(f"{topics['lidar']}: {dropped} points with a return but a NaN or infinite intensity, ring "
                            "or per-point time were dropped")
    fusion_record: dict[str, Any] | None = None
    if method == "lidar-gnss":
        fused = _fused(root, plan, sc, calib, cfg, gt, warnings, progress, required=cfg.gnss.fusion == "lidar-gnss",
                       jobs=jobs)
        if fused is not None:
            gt, fusion_record = fused
            table = frame_table(plan, gt)
    lap("fusion")
    writer.source_records = [{"path": p.name, "sha256": h.result()} for p, h in zip(reader.paths, hashes)]
    info = {"topics": topics, "enhancement": enhancer.to_dict(), "hr": hr, "warnings": warnings, "decoded": decoded,
            "fusion": fusion_record}
    flags, matched, gnss_info = _finish(writer, root, table, calib, plan, gt, info, cfg, sc.lidar_has_time, jobs,
                                        progress)
    if register:
        _register(out, sequence)
    lap("finish")
    for w in warnings:
        log.warning("%s", w)
    log.debug("ingest stages (s): %s", ", ".join(f"{k} {v:.3f}" for k, v in stages.items()))
    return IngestResult(root, len(plan), topics, flags, matched, gnss_info, hr, written, skipped,
                        time.perf_counter() - t0, warnings, stages)


def _fit_to_rig(cfg: IngestConfig, calib: Calib, topics: dict[str, str | None], warnings: list[str]) -> IngestConfig:
    """The config with the sensors the calibration lacks left out (a thermal + GNSS rig's calibration has no RGB
    or LiDAR block): their topics are not written, with a warning, and the manifest records the config as used.

    Raises:
        ConfigError: ``gnss.fusion: lidar-gnss`` asked for on a rig without a LiDAR in its calibration.
    """
    if topics.get("rgb") and cfg.write_rgb and calib.rgb is None:
        warnings.append(f"{topics['rgb']}: the calibration has no cameras.rgb, so RGB frames are not written")
        cfg = dataclasses.replace(cfg, write_rgb=False)
    if calib.T_thermal_lidar is None:
        if cfg.gnss.fusion == "lidar-gnss":
            raise ConfigError("gnss.fusion: lidar-gnss needs the LiDAR, and the calibration has no "
                              "extrinsics.T_thermal_lidar")
        if topics.get("lidar") and (cfg.write_lidar or cfg.depth_gt):
            warnings.append(f"{topics['lidar']}: the calibration has no extrinsics.T_thermal_lidar, so the LiDAR is "
                            "not written and there is no depth ground truth")
            cfg = dataclasses.replace(cfg, write_lidar=False, depth_gt=False)
    return cfg


def _span(stamps_ns: list[int]) -> str:
    if not stamps_ns:
        return "nothing"
    return f"{min(stamps_ns) / 1e9:.3f}..{max(stamps_ns) / 1e9:.3f} s"


def _cores() -> int:
    """The CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _background_sha256(path: Path, spare_core: bool) -> str:
    """sha256 of an input, computed in a thread. Where pass two leaves a core spare (fewer jobs than cores), at the
    lowest CPU priority (Linux: threads have their own nice value), so that it takes only what decoding and
    encoding leave (160x120, --jobs 1 on 2 cores: about 0.06 s sooner done while the decoding thread encoded every
    frame; with the I/O thread encoding too, 1.12x and 1.14x the floor against 1.11x and 1.10x at normal priority,
    two alternated 3-round runs each: no worse). Else at normal priority: the manifest
    waits for it, and a niced hash starves beside the workers and then runs alone (640x480, --jobs 2 on 2 cores:
    about 0.25 s later done)."""
    if spare_core:  # not Linux, or not permitted: the hash runs at normal priority
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    return sha256_tree(path)


def _identity(path: Path) -> dict[str, Any]:
    """Path, size and mtime of an input (a folder: of each of its files)."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return {"path": str(path), "files": [[f.relative_to(path).as_posix() if f != path else f.name,
                                          f.stat().st_size, f.stat().st_mtime_ns] for f in files]}


def _register(out: Path, sequence: str) -> None:
    register_sequences(out, [sequence])
