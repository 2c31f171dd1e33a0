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

import json
import logging
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench import __version__
from thermalbench.calib import Calib
from thermalbench.dataset import (
    FileBytes,
    FrameTable,
    SequenceWriter,
    lidar_files,
    read_dataset_json,
    rgb_files,
    thermal_files,
    write_dataset_json,
    write_files,
)
from thermalbench.errors import ConfigError, DatasetError, RecordingError
from thermalbench.fileio import atomic_write_json, sha256_file, sha256_tree
from thermalbench.geometry import nearest_stamps
from thermalbench.ingest.config import IngestConfig
from thermalbench.ingest.enhance import Enhancer, Histogram
from thermalbench.ingest.gnss import ground_truth
from thermalbench.io import RecordingReader, open_recording
from thermalbench.io.decode import (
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
from thermalbench.layout import MISSING_INT, SequenceLayout

log = logging.getLogger(__name__)
PLAN_FILE = ".ingest-plan.json"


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

    @property
    def fps(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def summary(self) -> str:
        lines = [f"wrote {self.sequence_dir} ({self.frames} frames, {self.elapsed_s:.1f} s, {self.fps:.1f} frames/s)"]
        lines.append("  topics: " + ", ".join(f"{k} {v}" for k, v in self.topics.items() if v))
        lines.append("  flags: " + ", ".join(f"{k} {v}" for k, v in self.flags.items()))
        lines.append("  matched: " + ", ".join(f"{k} {v}/{self.frames}" for k, v in self.matched.items()))
        g = self.gnss
        lines.append(f"  ground truth: {g['valid_poses']}/{self.frames} poses valid, fixes {g['fixes_valid']}/"
                     f"{g['fixes_total']} pass the gate")
        if self.skipped:
            lines.append(f"  resumed: {self.skipped} frames already written")
        lines.extend(f"  warning: {w}" for w in self.warnings)
        return "\n".join(lines)


# ------------------------------------------------------------------ topics
def resolve_topics(reader: RecordingReader, cfg: IngestConfig) -> dict[str, str | None]:
    """Pick each sensor's topic from the config, or by message type.

    Raises:
        RecordingError: a configured topic is absent, or a sensor is ambiguous or (thermal,
            GNSS) missing; the message lists the topics present with their types and counts.
    """
    infos = {t.name: t for t in reader.topics()}
    present = reader.describe()
    chosen: dict[str, str | None] = {}
    wanted = {"thermal": IMAGE_TYPES, "rgb": IMAGE_TYPES, "lidar": (CLOUD,), "gnss": FIX_TYPES, "attitude": (IMU,)}
    for sensor, types in wanted.items():
        name = getattr(cfg.topics, sensor)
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
        if sensor == "attitude":  # only Imu topics that carry an orientation
            cands = [c for c in cands if _carries_orientation(reader, c)]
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
    stamps_only = [t for t in (topics["rgb"], topics["lidar"]) if t]
    for m in reader.messages(list(by_topic), header_only=stamps_only):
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
        elif sensor == "rgb":
            sc.rgb_stamp.append(_header_or_record(m, cfg))
            sc.rgb_record.append(m.record_ns)
        elif sensor == "lidar":
            sc.lidar_stamp.append(_header_or_record(m, cfg))
            sc.lidar_record.append(m.record_ns)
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


def _header_or_record(m: Any, cfg: IngestConfig) -> int:
    if not cfg.time.use_header_stamp or not hasattr(m.msg, "header"):
        return int(m.record_ns)
    st = m.msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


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


def _write_window(spec: _Pass2, win: _Window, reader: RecordingReader | None = None,
                  tick: Any = None) -> tuple[dict[str, str], int, int]:
    """Decode and write the frames of one window (in a worker process, which opens the recording
    itself, or in-process on ``reader``). Returns the written files' sha256, frames written, skipped.

    Decoding and encoding run here; writing and hashing the files run in one I/O thread beside
    it (both release the GIL), a few frames behind."""
    own = reader is None
    if reader is None:
        reader = open_recording(spec.sources, frame_timestamps=spec.frame_timestamps)
    root = Path(spec.root)
    hashes: dict[str, str] = {}
    written = skipped = 0
    counters = dict(win.first)
    by_topic = {v: k for k, v in spec.topics.items()}
    io_thread = ThreadPoolExecutor(1)
    pending: deque[Future[dict[str, str]]] = deque()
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
                payload = decode_cloud(m).points
            pending.append(io_thread.submit(write_files, root, _frame_files(sensor, idx, payload, spec.enhancer)))
            while len(pending) > 8:
                hashes.update(pending.popleft().result())
            if sensor == "thermal":
                written += 1
                if tick is not None:
                    tick()
        while pending:
            hashes.update(pending.popleft().result())
    finally:
        io_thread.shutdown(wait=True, cancel_futures=True)
        if own:
            reader.close()
    return hashes, written, skipped


def ingest(recordings: Sequence[str | Path], calib_path: str | Path, out: str | Path, sequence: str,
           config: IngestConfig | None = None, *, jobs: int = 1, resume: bool = False, progress: bool = False,
           frame_timestamps: str | Path | None = None) -> IngestResult:
    """Convert one drive into ``out/sequence`` (dataset format v1) and register it in ``out/dataset.json``.

    Raises:
        RecordingError, CalibError, ConfigError, DatasetError: naming the file and the problem;
            nothing under ``out/sequence`` then looks complete (the manifest is written last).
    """
    t0 = time.perf_counter()
    cfg = config or IngestConfig()
    if jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    if not sequence or "/" in sequence or sequence.startswith("."):
        raise ConfigError(f"invalid sequence name {sequence!r}")
    calib = Calib.load(calib_path)
    out = Path(out)
    root = out / sequence
    plan_path = root / PLAN_FILE
    sources = [Path(p) for p in recordings]
    warnings: list[str] = []
    with open_recording(sources, frame_timestamps=frame_timestamps) as reader:
        topics = resolve_topics(reader, cfg)
        # hash the sources in a thread while the first pass reads them (hashlib releases the GIL)
        hasher = ThreadPoolExecutor(1)
        hashes = [hasher.submit(_background_sha256, p) for p in reader.paths]
        hasher.shutdown(wait=False)
        if root.exists() and any(root.iterdir()) and not resume:
            raise DatasetError(f"{root} already exists; pass --resume to continue it or remove it")
        sc = _scan(reader, topics, cfg, calib, progress)
        # a resumed run must see the same inputs: identified by path, size and mtime here (the sha256
        # is still being computed; it goes into the manifest)
        plan_key = {"sources": [_identity(p) for p in reader.paths], "config": cfg.to_dict(),
                    "calib_sha256": sha256_file(Path(calib_path)), "tool_version": __version__}
        if root.exists() and any(root.iterdir()):  # resuming (checked above)
            try:
                old = json.loads(plan_path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise DatasetError(f"{root}: cannot resume: no readable {PLAN_FILE} ({exc})") from exc
            if old != plan_key:
                raise DatasetError(f"{root}: cannot resume: the inputs, config, calibration or tool version changed")
            # a killed writer can leave its temporary file (``.<name>.<pid>.partial``) beside the final
            # names; it is never renamed now, so it goes (a clean run's tree has none)
            stale = sorted(root.rglob("*.partial"))
            for p in stale:
                p.unlink(missing_ok=True)
            if stale:
                log.info("%s: removed %d temporary files left by the interrupted run", root, len(stale))
        # -------------------------------------------------- frame table
        off = calib.time_offsets_ns
        st = np.asarray(sc.thermal_stamp, np.int64) + off["thermal"]
        order = np.argsort(st, kind="stable")
        reordered = int(np.sum(order != np.arange(len(order))))
        if reordered:
            warnings.append(f"{topics['thermal']}: {reordered} frames out of stamp order in the recording; sorted by stamp")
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
        frozen = np.asarray(sc.thermal_frozen)[keep]
        blank = np.asarray(sc.thermal_blank)[keep]
        ordinal_to_index = np.full(len(st), -1, np.int64)
        ordinal_to_index[keep] = np.arange(n)
        # association
        rgb_idx = np.full(n, -1, np.int64)
        rgb_st = np.asarray(sc.rgb_stamp, np.int64) + off["rgb"]
        if topics["rgb"] and len(rgb_st) and cfg.write_rgb:
            tol = (cfg.time.rgb_tolerance_ms * 1e6 if cfg.time.rgb_tolerance_ms is not None
                   else 0.5 * float(np.median(np.diff(np.sort(rgb_st)))) if len(rgb_st) > 1 else 5e7)
            rgb_idx = nearest_stamps(stamps, rgb_st, tol)
        lidar_idx = np.full(n, -1, np.int64)
        lidar_st = np.asarray(sc.lidar_stamp, np.int64) + off["lidar"]
        if topics["lidar"] and len(lidar_st) and cfg.write_lidar:
            ref = lidar_st.copy()
            if cfg.time.lidar_reference == "middle" and len(ref) > 1:
                ref = ref + int(np.median(np.diff(np.sort(ref))) // 2)
            lidar_idx = nearest_stamps(stamps, ref, cfg.time.lidar_tolerance_ms * 1e6)
            if not sc.lidar_has_time:
                warnings.append(f"{topics['lidar']}: sweeps carry no per-point time (deskew will be off)")
        gt = ground_truth(sc.fixes, stamps, calib, cfg.gnss, off["gnss"], sc.attitudes or None)
        table = FrameTable.from_records({
            "index": i, "thermal_stamp_ns": int(stamps[i]),
            "rgb_stamp_ns": int(rgb_st[rgb_idx[i]]) if rgb_idx[i] >= 0 else None,
            "lidar_stamp_ns": int(lidar_st[lidar_idx[i]]) if lidar_idx[i] >= 0 else None,
            "frozen": bool(frozen[i]), "duplicate": bool(dup_of_kept[i]), "gap_before": bool(gap[i]),
            "pose_valid": bool(gt.valid[i]), "blank": bool(blank[i]),
            "gnss_status": int(gt.status[i]) if gt.status[i] != MISSING_INT else None,
            "pos_std_m": float(gt.std_m[i]) if np.isfinite(gt.std_m[i]) else None,
            "orientation_derived": bool(gt.derived[i]),
        } for i in range(n))
        enhancer = Enhancer.fit(cfg.enhance, sc.hist if sc.hist.counts.any() else None) \
            if cfg.enhance.method == "fixed" or sc.hist.counts.any() else Enhancer(cfg.enhance, 0, 65535)
        hr = {s: _record_stats(h, r) for s, h, r in (("thermal", sc.thermal_stamp, sc.thermal_record),
                                                     ("rgb", sc.rgb_stamp, sc.rgb_record),
                                                     ("lidar", sc.lidar_stamp, sc.lidar_record),
                                                     ("gnss", [f.stamp_ns for f in sc.fixes], sc.fix_record))}
        for s, stats in hr.items():
            if stats and max(abs(stats["min"]), abs(stats["max"])) > cfg.time.header_record_warn_ms:
                warnings.append(f"{topics[s]}: header and record times differ by up to {stats['max']:.0f} ms")
        # ------------------------------------------------- pass two
        root.mkdir(parents=True, exist_ok=True)
        writer = SequenceWriter(root, config=cfg.to_dict(), enu_origin=gt.origin.to_dict())
        atomic_write_json(plan_path, plan_key)
        index_of = {"thermal": ordinal_to_index}
        records = {"thermal": sc.thermal_record}
        for sensor, idx_arr, recs in (("rgb", rgb_idx, sc.rgb_record), ("lidar", lidar_idx, sc.lidar_record)):
            if topics[sensor] and (idx_arr >= 0).any():
                index_of[sensor] = np.full(len(recs), -1, np.int64)
                index_of[sensor][idx_arr[idx_arr >= 0]] = np.flatnonzero(idx_arr >= 0)
                records[sensor] = recs
        spec = _Pass2(str(root), [str(p) for p in sources], str(frame_timestamps) if frame_timestamps else None,
                      {s: str(topics[s]) for s in index_of}, index_of, enhancer, resume)
        bar = _bar(progress, "write", n)
        written = skipped = 0
        try:
            windows = _windows(records, 4 * jobs) if jobs > 1 else []
            if len(windows) > 1:
                # each worker opens the recording and reads only its window: no frame crosses a pipe
                with ProcessPoolExecutor(min(jobs, len(windows))) as pool:
                    futures = [pool.submit(_write_window, spec, w) for w in windows]
                    try:
                        for f in futures:
                            h, w_, s_ = f.result()
                            writer.hashes.update(h)
                            written, skipped = written + w_, skipped + s_
                            if bar is not None:
                                bar.update(w_ + s_)
                    except BaseException:
                        for f in futures:
                            f.cancel()
                        raise
            else:
                h, written, skipped = _write_window(spec, _Window(None, None, {s: 0 for s in index_of}), reader,
                                                    tick=(lambda: bar.update(1)) if bar is not None else None)
                writer.hashes.update(h)
        finally:
            if bar is not None:
                bar.close()
    writer.frames(table)
    writer.calib(calib)
    valid = table["pose_valid"]
    writer.poses(stamps[valid], gt.poses[valid])
    gnss_info = {"fixes_total": gt.fixes_total, "fixes_valid": gt.fixes_valid, "gated": gt.gated,
                 "valid_poses": int(valid.sum()), "origin": gt.origin.to_dict()}
    flags = {"frozen": int(frozen.sum()), "duplicate": int(dup_of_kept.sum()), "gap_before": int(gap.sum()),
             "blank": int(blank.sum()), "pose_invalid": int((~valid).sum()), "reordered": reordered}
    matched = {"rgb": int((rgb_idx >= 0).sum()), "lidar": int((lidar_idx >= 0).sum())}
    writer.config["ingest"] = {"topics": topics, "flags": flags, "matched": matched, "gnss": gnss_info,
                               "enhancement": enhancer.to_dict(), "header_minus_record_ms": hr,
                               "lidar_per_point_time": sc.lidar_has_time, "warnings": warnings}
    writer.source_records = [{"path": p.name, "sha256": h.result()} for p, h in zip(reader.paths, hashes)]
    if cfg.depth_gt and cfg.write_lidar and matched["lidar"]:
        from thermalbench.groundtruth.depth import DepthConfig, depth_record, depth_sequence

        depth = depth_sequence(root, progress=progress, has_time=sc.lidar_has_time, update_manifest_after=False,
                               jobs=jobs, hashes=writer.hashes)
        writer.config["depth"] = depth_record(DepthConfig(), depth)
        log.info("%s", depth.summary())
    writer.finish()  # the manifest, last: a killed run never leaves a sequence that looks complete
    _register(out, sequence)
    for w in warnings:
        log.warning("%s", w)
    return IngestResult(root, n, topics, flags, matched, gnss_info, hr, written, skipped,
                        time.perf_counter() - t0, warnings)


def _background_sha256(path: Path) -> str:
    """sha256 of an input, computed in a thread at the lowest CPU priority (Linux: threads have their
    own nice value), so that on a busy machine it takes only what decoding and encoding leave."""
    import contextlib
    import os
    import threading

    # not Linux, or not permitted: the hash runs at normal priority
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    return sha256_tree(path)


def _identity(path: Path) -> dict[str, Any]:
    """Path, size and mtime of an input (a folder: of each of its files)."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return {"path": str(path), "files": [[f.relative_to(path).as_posix() if f != path else f.name,
                                          f.stat().st_size, f.stat().st_mtime_ns] for f in files]}


def _register(out: Path, sequence: str) -> None:
    seqs: list[str] = []
    split: dict[str, list[str]] = {}
    if (out / "dataset.json").exists():
        info = read_dataset_json(out)
        seqs, split = info.sequences, info.split
    if sequence not in seqs:
        seqs.append(sequence)
    write_dataset_json(out, seqs, split)
