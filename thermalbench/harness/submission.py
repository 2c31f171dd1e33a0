"""Submission format v1 (docs/submission-format.md): opening (folders and ``.zip`` archives, safely)
and strict validation against a dataset.

A submission holds ``meta.yaml`` and any subset of ``trajectories/<seq>.tum`` (or ``<seq>.txt``,
KITTI 3x4 rows, one per frame of the sequence, optionally led by the frame index),
``depth/<seq>/<frame:06d>.png|.npy`` and ``loops/<seq>.csv`` (``query,match,score``). Every error
names the file (and line) and what is wrong.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.dataset import Dataset, Sequence
from thermalbench.errors import SubmissionError, ThermalBenchError
from thermalbench.fileio import read_yaml
from thermalbench.geometry import Trajectory, format_stamp, nearest_stamps, read_kitti, read_tum
from thermalbench.harness.config import SubmissionLimits
from thermalbench.harness.meta import INPUT_KINDS, SubmissionMeta
from thermalbench.layout import DEPTH_SCALE, SubmissionLayout
from thermalbench.progress import plural

# run.json: what the run that wrote it recorded (config, weight digests, speed); not read when scoring
TOP_LEVEL = SubmissionLayout.TOP_LEVEL


# ----------------------------------------------------------------- opening
EntryCheck = Callable[[str, list[zipfile.ZipInfo]], None]


@contextmanager
def open_submission(path: str | Path, limits: SubmissionLimits | None = None,
                    check_entries: EntryCheck | None = None) -> Iterator[Path]:
    """Yield the submission's folder: ``path`` itself, or a ``.zip`` extracted into a private temporary
    folder (removed afterwards) after checking every entry. ``check_entries(archive, infos)``: a further check of
    the zip's central directory, run before anything is unpacked (the evaluation server's
    :func:`thermalbench.server.policy.entry_budget`).

    Raises:
        SubmissionError: missing path, truncated or invalid zip, an entry with ``..`` or an absolute
            path, a symlink, too many files, too many bytes or a compression ratio above the limit.
    """
    limits = limits or SubmissionLimits()
    p = Path(path)
    if not p.exists():
        raise SubmissionError(f"{p}: no such file or folder")
    if p.is_dir():
        _check_folder(p, limits)
        yield p
        return
    if not zipfile.is_zipfile(p):
        raise SubmissionError(f"{p}: not a zip archive or a folder (truncated zip?)")
    remove_stale_work_folders()
    work = Path(tempfile.mkdtemp(prefix=f"{WORK_PREFIX}{os.getpid()}-"))
    try:
        _extract(p, work, limits, check_entries)
        try:
            yield work
        except SubmissionError as exc:  # name the archive's entry, not the temporary folder
            raise SubmissionError(str(exc).replace(f"{work}/", f"{p}:").replace(str(work), str(p))) from exc
    finally:
        shutil.rmtree(work, ignore_errors=True)


WORK_PREFIX = "tb-submission-"


def remove_stale_work_folders(tmp: str | None = None) -> list[Path]:
    """Remove the extraction folders of scorers that died (kill -9, a crash): ``tb-submission-<pid>-*`` in
    the temporary folder whose process no longer runs. Returns what was removed."""
    removed = []
    for d in Path(tmp or tempfile.gettempdir()).glob(f"{WORK_PREFIX}*-*"):
        pid = d.name[len(WORK_PREFIX):].split("-", 1)[0]
        if not (pid.isdigit() and d.is_dir()) or _alive(int(pid)):
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def _check_folder(root: Path, limits: SubmissionLimits) -> None:
    n = 0
    total = 0
    for f in root.rglob("*"):
        if f.is_symlink():
            raise SubmissionError(f"{f}: symlinks are not allowed in a submission")
        if f.is_file():
            n += 1
            total += f.stat().st_size
            if n > limits.max_files:
                raise SubmissionError(f"{root}: more than {limits.max_files} files")
            if total > limits.max_total_bytes:
                raise SubmissionError(f"{root}: more than {limits.max_total_bytes} bytes")


def _extract(archive: Path, work: Path, limits: SubmissionLimits, check_entries: EntryCheck | None) -> None:
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise SubmissionError(f"{archive}: cannot open the zip: {exc}") from exc
    with zf:
        infos = zf.infolist()
        if len(infos) > limits.max_files:
            raise SubmissionError(f"{archive}: {len(infos)} entries, more than the limit of {limits.max_files}")
        total = 0
        for info in infos:
            name = info.filename
            pp = PurePosixPath(name.replace("\\", "/"))
            if pp.is_absolute() or name.startswith(("/", "\\")) or ".." in pp.parts or (pp.parts and ":" in pp.parts[0]):
                raise SubmissionError(f"{archive}: entry {name!r} points outside the submission")
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise SubmissionError(f"{archive}: entry {name!r} is a symlink; not allowed")
            total += info.file_size
            if total > limits.max_total_bytes:
                raise SubmissionError(f"{archive}: unpacks to more than {limits.max_total_bytes} bytes")
            if info.compress_size and info.file_size / info.compress_size > limits.max_compression_ratio:
                raise SubmissionError(f"{archive}: entry {name!r} expands {info.file_size / info.compress_size:.0f}x, "
                                      f"above the limit of {limits.max_compression_ratio:g}x (zip bomb?)")
        files = [PurePosixPath(i.filename) for i in infos if not i.is_dir()]
        folders = {p for f in files for p in f.parents} | {PurePosixPath(i.filename) for i in infos if i.is_dir()}
        seen: set[PurePosixPath] = set()
        for f in files:
            if f in folders or f in seen:
                raise SubmissionError(f"{archive}: entry {str(f)!r} is both a file and a folder, or twice in the archive")
            seen.add(f)
        if check_entries is not None:
            check_entries(str(archive), infos)
        root = work.resolve()
        for info in infos:
            target = (work / info.filename).resolve()
            if root not in target.parents and target != root:
                raise SubmissionError(f"{archive}: entry {info.filename!r} points outside the submission")
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            written = 0
            try:
                with zf.open(info) as src, open(target, "wb") as dst:
                    while block := src.read(1 << 20):
                        written += len(block)
                        if written > info.file_size:  # a lying header: stop before the disk fills
                            raise SubmissionError(f"{archive}: entry {info.filename!r} is larger than its header says")
                        dst.write(block)
            except (zipfile.BadZipFile, EOFError, OSError, zlib.error) as exc:
                raise SubmissionError(f"{archive}: entry {info.filename!r} is damaged: {exc} (truncated zip?)") from exc
    # archives made by zipping the folder itself hold one top-level folder: use it
    entries = [e for e in work.iterdir() if e.name != "__MACOSX"]
    if len(entries) == 1 and entries[0].is_dir() and (entries[0] / SubmissionLayout.META).exists():
        top = entries[0].rename(work / f".top-{os.getpid()}")  # so that it may hold a folder of its own name
        for e in top.iterdir():
            e.rename(work / e.name)
        top.rmdir()


# -------------------------------------------------------------- validation
@dataclass
class SequenceParts:
    """What a submission holds for one sequence."""

    trajectory: Path | None = None
    depth: dict[int, Path] = field(default_factory=dict)
    loops: Path | None = None


@dataclass
class Submission:
    """A validated submission: its meta and, per sequence, the parsed trajectory and loops and the
    paths of its depth maps (read one at a time when scoring)."""

    root: Path
    meta: SubmissionMeta
    sequences: dict[str, SequenceParts]
    trajectories: dict[str, Trajectory]
    loops: dict[str, tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]]
    warnings: list[str] = field(default_factory=list)

    @property
    def tasks(self) -> list[str]:
        return [t for t, has in (("trajectory", self.trajectories), ("depth", any(p.depth for p in self.sequences.values())),
                                 ("loops", self.loops)) if has]

    def summary(self) -> str:
        parts = [f"{self.meta.method} {self.meta.version}: "
                 f"{plural(len(self.trajectories), 'trajectory', 'trajectories')}, "
                 f"{plural(sum(len(p.depth) for p in self.sequences.values()), 'depth map')}, "
                 f"{plural(len(self.loops), 'loop file')}"]
        parts += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(parts)


def _read_meta(root: Path) -> SubmissionMeta:
    path = root / SubmissionLayout.META
    if not path.is_file():
        raise SubmissionError(f"{path}: missing (every submission needs meta.yaml)")
    meta = read_yaml(path, SubmissionError)
    return SubmissionMeta.from_mapping(meta, str(path))


def _collect(root: Path) -> dict[str, SequenceParts]:
    extra = sorted(e.name for e in root.iterdir() if e.name not in TOP_LEVEL)
    if extra:
        raise SubmissionError(f"{root}: unexpected entries {', '.join(extra)} (expected meta.yaml, run.json, trajectories/, depth/, loops/)")
    seqs: dict[str, SequenceParts] = {}
    tdir = root / SubmissionLayout.TRAJECTORIES
    if tdir.is_dir():
        for f in sorted(tdir.iterdir()):
            if f.suffix not in SubmissionLayout.TRAJECTORY_EXTS or not f.is_file():
                raise SubmissionError(f"{f}: a trajectory must be <sequence>.tum or <sequence>.txt (KITTI)")
            parts = seqs.setdefault(f.stem, SequenceParts())
            if parts.trajectory is not None:
                raise SubmissionError(f"{f}: sequence {f.stem} has two trajectory files")
            parts.trajectory = f
    ddir = root / SubmissionLayout.DEPTH
    if ddir.is_dir():
        for sd in sorted(ddir.iterdir()):
            if not sd.is_dir():
                raise SubmissionError(f"{sd}: depth/ holds one folder per sequence")
            parts = seqs.setdefault(sd.name, SequenceParts())
            for f in sorted(sd.iterdir()):
                if f.suffix not in SubmissionLayout.DEPTH_EXTS or not f.stem.isdigit():
                    raise SubmissionError(f"{f}: depth maps are named <frame>.png (uint16, m x 256) or <frame>.npy (float32 m)")
                idx = int(f.stem)
                if idx in parts.depth:
                    raise SubmissionError(f"{f}: frame {idx} has two depth maps")
                parts.depth[idx] = f
    ldir = root / SubmissionLayout.LOOPS
    if ldir.is_dir():
        for f in sorted(ldir.iterdir()):
            if f.suffix != ".csv":
                raise SubmissionError(f"{f}: loop detections are loops/<sequence>.csv")
            seqs.setdefault(f.stem, SequenceParts()).loops = f
    if not seqs:
        raise SubmissionError(f"{root}: empty submission: no trajectories/, depth/ or loops/ files")
    return seqs


def _check_tum_quaternions(path: Path, tol: float) -> None:
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        q = np.array([float(x) for x in s.replace(",", " ").split()[4:8]])
        if abs(np.linalg.norm(q) - 1.0) > tol:
            raise SubmissionError(f"{path}:{lineno}: quaternion norm {np.linalg.norm(q):.6f} is not 1 (tolerance {tol:g})")


def read_trajectory(path: Path, seq: Sequence, limits: SubmissionLimits) -> Trajectory:
    """A submitted trajectory, its stamps snapped to the sequence's frame stamps.

    Raises:
        SubmissionError: parse errors (file:line), quaternion norm, stamps that match no frame
            within the tolerance, more poses than frames, KITTI frame indices out of range.
    """
    stamps = seq.stamps_ns
    try:
        if path.suffix == ".tum":
            traj = read_tum(path)
            _check_tum_quaternions(path, limits.max_quaternion_norm_error)
        else:
            keys, poses = read_kitti(path)
            if len(keys) and keys[-1] >= len(stamps):
                raise SubmissionError(f"{path}: frame {keys[-1]} is beyond the sequence's {len(stamps)} frames")
            R = poses[:, :3, :3]
            err = np.abs(np.linalg.det(R) - 1.0) if len(R) else np.zeros(0)
            bad = np.flatnonzero(err > 1e-3)
            if len(bad):
                raise SubmissionError(f"{path}:{bad[0] + 1}: the 3x3 part is not a rotation (det {np.linalg.det(R[bad[0]]):.4f})")
            traj = Trajectory(stamps[keys], poses)
    except ThermalBenchError as exc:
        if isinstance(exc, SubmissionError):
            raise
        raise SubmissionError(str(exc)) from exc
    if len(traj) > len(stamps):
        raise SubmissionError(f"{path}: {len(traj)} poses, but sequence {seq.root.name} has {len(stamps)} frames")
    nearest = nearest_stamps(traj.stamps_ns, stamps, limits.stamp_tolerance_ns)
    bad = np.flatnonzero(nearest < 0)
    if len(bad):
        t = traj.stamps_ns[bad[0]]
        raise SubmissionError(f"{path}: pose {bad[0] + 1} (stamp {format_stamp(t)}) matches no frame of "
                              f"{seq.root.name} within {limits.stamp_tolerance_ns / 1e6:g} ms")
    if len(np.unique(nearest)) != len(nearest):
        dup = int(np.flatnonzero(np.diff(nearest) == 0)[0])
        raise SubmissionError(f"{path}: poses {dup + 1} and {dup + 2} both match frame {nearest[dup]}")
    return Trajectory(stamps[nearest], traj.poses)


def _png_size(path: Path) -> tuple[int, int]:
    """``(height, width)`` from a PNG's IHDR chunk, read without decoding the image."""
    import struct

    try:
        with open(path, "rb") as f:
            head = f.read(26)
    except OSError as exc:
        raise SubmissionError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise SubmissionError(f"{path}: not a readable PNG (no PNG signature and IHDR header)")
    w, h = struct.unpack(">II", head[16:24])
    return h, w


def _npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype[Any]]:
    """Shape and dtype of a ``.npy`` file from its header, read without loading the array."""
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, _, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy version {version}")
    except (ValueError, OSError, EOFError, SyntaxError) as exc:
        raise SubmissionError(f"{path}: not a readable .npy array: {exc}") from exc
    return tuple(int(n) for n in shape), dtype


def _check_depth_size(path: Path, size: tuple[int, ...], shape: tuple[int, int]) -> None:
    h, w = shape
    if len(size) != 2 or min(size) <= 0:
        raise SubmissionError(f"{path}: a depth map is a non-empty 2-D image, got shape {size}")
    dh, dw = size
    if dh > h or dw > w:
        raise SubmissionError(f"{path}: shape {dw}x{dh} is larger than the camera's {w}x{h} (refused before decoding)")
    if abs(dw / dh - w / h) > 0.01 * w / h:
        raise SubmissionError(f"{path}: shape {dw}x{dh} does not have the camera's aspect ratio ({w}x{h})")


def read_depth(path: Path, shape: tuple[int, int], limits: SubmissionLimits) -> NDArray[np.float32]:
    """A submitted depth map in metres (0 = no prediction), checked for dtype, shape and range.

    The map may be the camera's size ``shape (H, W)`` or smaller with its aspect ratio (it is resized in
    inverse depth when scored). Its size is read from the file's header before the pixels are decoded, so
    a small file that claims a huge image costs nothing.
    """
    import cv2

    if path.suffix == ".png":
        _check_depth_size(path, _png_size(path), shape)
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SubmissionError(f"{path}: not a readable PNG")
        if img.dtype != np.uint16 or img.ndim != 2:
            raise SubmissionError(f"{path}: depth PNG must be single-channel uint16 (metres x 256), got {img.dtype} "
                                  f"with shape {img.shape}")
        d = img.astype(np.float32) / DEPTH_SCALE
    else:
        size, dtype = _npy_header(path)
        if dtype not in (np.float16, np.float32, np.float64) or len(size) != 2:
            raise SubmissionError(f"{path}: depth .npy must be a 2-D float array (metres), got {dtype} {size}")
        _check_depth_size(path, size, shape)
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise SubmissionError(f"{path}: not a readable .npy array: {exc}") from exc
        d = arr.astype(np.float32)
        if not np.isfinite(d).all():
            raise SubmissionError(f"{path}: {int((~np.isfinite(d)).sum())} NaN/inf values (use 0 for no prediction)")
        if (d < 0).any() or (d > limits.max_depth_m).any():
            raise SubmissionError(f"{path}: values outside 0..{limits.max_depth_m:g} m (min {d.min():g}, max {d.max():g})")
    return d


def read_loops(path: Path, n_frames: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """``query, match, score`` of a loops CSV (header required), checked line by line."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise SubmissionError(f"{path}: cannot read: {exc}") from exc
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or [c.strip() for c in rows[0]] != ["query", "match", "score"]:
        raise SubmissionError(f"{path}:1: the header must be query,match,score")
    q, m, s = [], [], []
    seen: set[tuple[int, int]] = set()
    for lineno, row in enumerate(rows[1:], 2):
        if not row:
            continue
        if len(row) != 3:
            raise SubmissionError(f"{path}:{lineno}: expected 3 values (query,match,score), got {len(row)}")
        try:
            qi, mi, sc = int(row[0]), int(row[1]), float(row[2])
        except ValueError as exc:
            raise SubmissionError(f"{path}:{lineno}: {exc}") from exc
        if not (0 <= qi < n_frames and 0 <= mi < n_frames):
            raise SubmissionError(f"{path}:{lineno}: frame index out of range 0..{n_frames - 1}")
        if mi >= qi:
            raise SubmissionError(f"{path}:{lineno}: the match ({mi}) must be an earlier frame than the query ({qi})")
        if not np.isfinite(sc):
            raise SubmissionError(f"{path}:{lineno}: score is not finite")
        if (qi, mi) in seen:
            raise SubmissionError(f"{path}:{lineno}: duplicate detection {qi},{mi}")
        seen.add((qi, mi))
        q.append(qi)
        m.append(mi)
        s.append(sc)
    return np.array(q, np.int64), np.array(m, np.int64), np.array(s, np.float64)


def validate_submission(root: Path, dataset: Dataset, limits: SubmissionLimits | None = None) -> Submission:
    """Check an opened submission (see :func:`open_submission`) against ``dataset``; every depth map is
    read once. Returns the parsed submission.

    Raises:
        SubmissionError: the first problem, naming the file (and line).
    """
    limits = limits or SubmissionLimits()
    meta = _read_meta(root)
    parts = _collect(root)
    known = set(dataset.sequences)
    unknown = sorted(set(parts) - known)
    if unknown:
        raise SubmissionError(f"{root}: unknown sequence(s) {', '.join(unknown)}; the dataset has {', '.join(sorted(known))}")
    trajectories: dict[str, Trajectory] = {}
    loops: dict[str, tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]] = {}
    warnings: list[str] = []
    for name, p in sorted(parts.items()):
        seq = dataset.sequence(name)
        if p.trajectory is not None:
            trajectories[name] = read_trajectory(p.trajectory, seq, limits)
            if len(trajectories[name]) < len(seq):
                warnings.append(f"{p.trajectory.name}: {len(trajectories[name])} of {len(seq)} frames")
        if p.depth:
            shape = (seq.calib.thermal.height, seq.calib.thermal.width)
            for idx, f in p.depth.items():
                if idx >= len(seq):
                    raise SubmissionError(f"{f}: frame {idx} is beyond the sequence's {len(seq)} frames")
                read_depth(f, shape, limits)
        if p.loops is not None:
            loops[name] = read_loops(p.loops, len(seq))
    return Submission(root, meta, parts, trajectories, loops, warnings)


__all__ = ["INPUT_KINDS", "Submission", "SubmissionError", "open_submission", "read_depth", "read_loops", "read_trajectory",
           "validate_submission"]
