"""Dataset format v1: reading (and writing) a thermalbench dataset on disk.

Layout (see docs/dataset-format.md): ``DATASET/dataset.json`` (:func:`read_dataset_json`,
:func:`write_dataset_json`) and one folder per sequence, whose files :class:`thermalbench.layout.SequenceLayout`
names (``thermal/raw/<index:06d>.png``, ``depth/<index:06d>.png`` in uint16 metres x ``DEPTH_SCALE``, ...).

Every file is written under a temporary name and renamed; ``manifest.json`` lists the
sha256 of every file and is written last, so a sequence without a manifest is incomplete.
"""

from __future__ import annotations

import csv
import io
import logging
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from collections.abc import Sequence as Sequence_
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench import __version__
from thermalbench.calib import Calib
from thermalbench.errors import DatasetError
from thermalbench.fileio import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    read_json,
    read_text,
    sha256_cached,
    sha256_file,
)
from thermalbench.geometry import PoseFileError, Trajectory, read_tum, write_tum
from thermalbench.layout import (
    DEPTH_MAX_M,
    DEPTH_MISSING,
    DEPTH_SCALE,
    MISSING_INT,
    SequenceLayout,
    sequence_name_problem,
)

DATASET_FORMAT = "thermalbench-dataset"
FORMAT_VERSION = 1
LIDAR_COLUMNS = ("x", "y", "z", "intensity", "ring", "t")

# frames.csv: column -> (kind, required). Integer columns may be empty where marked optional.
FRAME_COLUMNS: dict[str, tuple[str, bool]] = {
    "index": ("int", True),
    "thermal_stamp_ns": ("int", True),
    "rgb_stamp_ns": ("int", False),
    "lidar_stamp_ns": ("int", False),
    "frozen": ("flag", True),
    "duplicate": ("flag", True),
    "gap_before": ("flag", True),
    "pose_valid": ("flag", True),
    "gnss_status": ("int", False),
    "pos_std_m": ("float", False),
    "heading_std_deg": ("float", False),
    "orientation_derived": ("flag", True),
    "blank": ("flag", True),
    "depth_valid_px": ("int", False),
}
# the columns that come from the ground truth (GNSS poses, LiDAR depth): a public release's held-out sequences
# (thermalbench release) have a frames.csv without any of them
GROUND_TRUTH_COLUMNS = ("pose_valid", "gnss_status", "pos_std_m", "heading_std_deg", "orientation_derived",
                        "depth_valid_px")


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameTable:
    """The frame table of one sequence: one numpy array per column of ``frames.csv``.

    Optional integer columns hold :data:`MISSING_INT` where empty; optional floats hold NaN;
    flags are bool. Extra columns written by newer tools are kept in ``extra`` as strings.
    """

    columns: dict[str, NDArray[Any]]
    extra: dict[str, list[str]] = field(default_factory=dict)
    public: bool = False  # a held-out sequence of a public release: no GROUND_TRUTH_COLUMNS

    def __len__(self) -> int:
        return len(self.columns["index"])

    def __getitem__(self, name: str) -> NDArray[Any]:
        """Raises: DatasetError for a ground-truth column of a public table (it has none)."""
        if self.public and name in GROUND_TRUTH_COLUMNS:
            raise DatasetError(f"frames.csv of a public release's held-out sequence has no ground truth (no column "
                               f"{name!r}); score against the private ground truth (thermalbench score --gt)")
        return self.columns[name]

    def without_ground_truth(self, drop: Iterable[str] = ()) -> FrameTable:
        """The public table of a held-out sequence: without :data:`GROUND_TRUTH_COLUMNS`, nor the columns in ``drop``
        (``lidar_stamp_ns`` where the LiDAR is withheld), nor extra columns (a newer tool's, unknown here)."""
        gone = set(GROUND_TRUTH_COLUMNS) | set(drop)
        return FrameTable({c: v for c, v in self.columns.items() if c not in gone}, {}, public=True)

    @property
    def stamps_ns(self) -> NDArray[np.int64]:
        return self.columns["thermal_stamp_ns"]

    @classmethod
    def read(cls, path: Path) -> FrameTable:
        """Parse ``frames.csv``; errors name the file, line and column."""
        text = read_text(path, DatasetError)
        if "\0" in text:
            raise DatasetError(f"{path}: holds a NUL character; frames.csv is text")
        reader = csv.DictReader(io.StringIO(text))
        try:
            header = reader.fieldnames or []
        except csv.Error as exc:
            raise DatasetError(f"{path}:1: {exc}") from exc
        # an optional column a tool added later may be absent (empty in every row); a public table has none of the
        # ground-truth columns
        public = not any(c in header for c in GROUND_TRUTH_COLUMNS)
        spec = {c: v for c, v in FRAME_COLUMNS.items() if not (public and c in GROUND_TRUTH_COLUMNS)}
        missing = [c for c, (_, required) in spec.items() if required and c not in header]
        if missing:
            raise DatasetError(f"{path}: missing column(s) {', '.join(missing)}")
        if public:  # a public table keeps only the columns it has
            spec = {c: v for c, v in spec.items() if c in header}
        raw: dict[str, list[Any]] = {c: [] for c in spec}
        extra_names = [c for c in header if c not in FRAME_COLUMNS]
        extra: dict[str, list[str]] = {c: [] for c in extra_names}
        rows = enumerate(reader, 2)
        while True:
            try:
                lineno, row = next(rows)
            except StopIteration:
                break
            except csv.Error as exc:
                raise DatasetError(f"{path}:{reader.line_num}: {exc}") from exc
            for col, (kind, required) in spec.items():
                val = (row.get(col) or "").strip()
                if val == "":
                    if required:
                        raise DatasetError(f"{path}:{lineno}: column '{col}' is empty")
                    raw[col].append(MISSING_INT if kind == "int" else np.nan)
                    continue
                try:
                    if kind == "int":
                        if not (len(val) <= 20 and -(2**63) <= int(val) < 2**63):
                            raise ValueError(val)
                        raw[col].append(int(val))
                    elif kind == "float":
                        raw[col].append(float(val))
                    else:
                        if val not in ("0", "1"):
                            raise ValueError(val)
                        raw[col].append(val == "1")
                except ValueError as exc:
                    raise DatasetError(f"{path}:{lineno}: column '{col}' has invalid value {val!r}") from exc
            for c in extra_names:
                extra[c].append(row.get(c) or "")
        dtypes = {"int": np.int64, "float": np.float64, "flag": bool}
        cols = {c: np.asarray(v, dtype=dtypes[spec[c][0]]) for c, v in raw.items()}
        n = len(cols["index"])
        if not np.array_equal(cols["index"], np.arange(n)):
            bad = int(np.flatnonzero(cols["index"] != np.arange(n))[0])
            raise DatasetError(f"{path}:{bad + 2}: index must count 0, 1, 2, ... (got {cols['index'][bad]})")
        st = cols["thermal_stamp_ns"]
        if n > 1 and np.any(np.diff(st) <= 0):
            bad = int(np.flatnonzero(np.diff(st) <= 0)[0]) + 1
            raise DatasetError(f"{path}:{bad + 2}: thermal_stamp_ns is not increasing")
        return cls(cols, extra, public)

    def to_csv(self) -> str:
        buf = io.StringIO()
        cols = [c for c in FRAME_COLUMNS if c in self.columns]  # all of them, but in a public table
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols + list(self.extra))
        for i in range(len(self)):
            row = []
            for c in cols:
                v = self.columns[c][i]
                kind = FRAME_COLUMNS[c][0]
                if kind == "flag":
                    row.append("1" if v else "0")
                elif kind == "int":
                    row.append("" if v == MISSING_INT else str(int(v)))
                else:
                    row.append("" if not np.isfinite(v) else f"{float(v):.6g}")
            row.extend(self.extra[c][i] for c in self.extra)
            w.writerow(row)
        return buf.getvalue()

    @classmethod
    def from_records(cls, records: Iterable[Mapping[str, Any]]) -> FrameTable:
        """Build a table from per-frame mappings; absent optional columns become missing."""
        recs = list(records)
        cols: dict[str, NDArray[Any]] = {}
        for c, (kind, required) in FRAME_COLUMNS.items():
            vals = []
            for i, r in enumerate(recs):
                v = r.get(c)
                if v is None or v == "":
                    if required and kind != "flag":
                        raise DatasetError(f"frame {i}: column '{c}' is required")
                    v = False if kind == "flag" else (MISSING_INT if kind == "int" else np.nan)
                vals.append(v)
            cols[c] = np.asarray(vals, dtype={"int": np.int64, "float": np.float64, "flag": bool}[kind])
        return cls(cols)


@dataclass(frozen=True)
class Manifest:
    """``manifest.json`` of a sequence: provenance, resolved config and per-file checksums."""

    data: dict[str, Any]

    @classmethod
    def read(cls, path: Path) -> Manifest:
        """Parse a sequence's ``manifest.json``.

        Raises:
            DatasetError: missing (the sequence is incomplete), not UTF-8 JSON, or not a mapping whose ``files``
                map relative paths to sha256 digests and whose ``config`` is a mapping.
        """
        if not path.is_file():
            raise DatasetError(f"{path}: missing: the sequence is incomplete")
        data = read_json(path, DatasetError)
        if not isinstance(data, dict):
            raise DatasetError(f"{path}: must be a JSON object")
        files = data.get("files", {})
        if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
            raise DatasetError(f"{path}: 'files' must map file names to sha256 digests")
        if not isinstance(data.get("config", {}), dict):
            raise DatasetError(f"{path}: 'config' must be a JSON object")
        return cls(data)

    @property
    def files(self) -> dict[str, str]:
        return dict(self.data.get("files", {}))

    @property
    def config(self) -> dict[str, Any]:
        return dict(self.data.get("config", {}))

    @property
    def enu_origin(self) -> dict[str, float] | None:
        return self.data.get("enu_origin")


class Sequence:
    """One sequence of a dataset; files are read on demand.

    Args:
        root: the sequence folder.
        verified: check each ground-truth file it reads (frames.csv, calib.yaml, poses.tum, loops.csv, depth
            maps) against the sha256 its manifest lists before using it (scoring does: tampered ground truth, a
            flipped ``pose_valid`` or a deleted manifest is an error, not a score). Digests are cached by path,
            size, mtime and inode (:func:`~thermalbench.fileio.sha256_cached`).
    """

    def __init__(self, root: Path, verified: bool = False) -> None:
        self.root = Path(root)
        self.name = self.root.name
        if not (self.root / SequenceLayout.FRAMES).is_file():
            raise DatasetError(f"{self.root}: not a sequence (no frames.csv)")
        self._listed: dict[str, str] | None = None
        if verified:
            path = self.root / SequenceLayout.MANIFEST
            if not path.is_file():
                raise DatasetError(f"{path}: missing, so the ground truth cannot be checked (the sequence is incomplete "
                                   "or was altered); re-ingest it")
            self._listed = Manifest.read(path).files
        self.frames = FrameTable.read(self._checked(SequenceLayout.FRAMES))
        self._calib: Calib | None = None
        self._on_frame: Callable[[int], None] | None = None

    def watch(self, on_frame: Callable[[int], None] | None) -> None:
        """Call ``on_frame(index)`` whenever a camera frame (thermal raw or enhanced, RGB) is read: how a
        method's run shows progress without the method saying so (None: stop)."""
        self._on_frame = on_frame

    def _checked(self, rel: str) -> Path:
        """``root/rel``, after checking it against the manifest when the sequence is ``verified``."""
        path = self.root / rel
        if self._listed is None or not path.exists():
            return path
        want = self._listed.get(rel)
        if want is None:
            raise DatasetError(f"{path}: not listed in the manifest, so it is not ground truth of this sequence")
        if sha256_cached(path) != want:
            raise DatasetError(f"{path}: its sha256 differs from the manifest's: the ground truth was changed after "
                               f"it was made (thermalbench verify {self.root.parent} lists every such file)")
        return path

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        return f"Sequence({self.name!r}, {len(self)} frames)"

    @property
    def stamps_ns(self) -> NDArray[np.int64]:
        """``(N,)`` thermal capture stamps (int64 ns, UTC)."""
        return self.frames.stamps_ns

    @property
    def calib(self) -> Calib:
        if self._calib is None:
            self._calib = Calib.load(self._checked(SequenceLayout.CALIB))
        return self._calib

    @property
    def manifest(self) -> Manifest:
        return Manifest.read(self.root / SequenceLayout.MANIFEST)

    def poses(self) -> Trajectory:
        """Ground truth ``T_world_thermal`` at the stamps of frames with a valid pose."""
        try:
            return read_tum(self._checked(SequenceLayout.POSES))
        except PoseFileError as exc:
            raise DatasetError(str(exc)) from exc

    def _read(self, index: int) -> None:
        if self._on_frame is not None and 0 <= index < len(self):
            self._on_frame(index)

    def _path(self, kind: str, index: int) -> Path:
        if not 0 <= index < len(self):
            raise DatasetError(f"{self.name}: frame index {index} out of range [0, {len(self)})")
        return SequenceLayout.path(self.root, kind, index)

    def has(self, kind: str, index: int) -> bool:
        """Whether frame ``index`` has a ``kind`` file (``depth``: LiDAR depth ground truth)."""
        return self._path(kind, index).is_file()

    def frames_with(self, kind: str) -> list[int]:
        """The frames that have a ``kind`` file, in order."""
        return [i for i in range(len(self)) if self.has(kind, i)]

    @staticmethod
    def _read_png(path: Path, flags: int) -> NDArray[Any]:
        img = cv2.imread(str(path), flags)
        if img is None:
            raise DatasetError(f"{path}: missing or unreadable image")
        return img

    def thermal_raw(self, index: int) -> NDArray[np.uint16]:
        """``(H, W)`` uint16 raw counts of frame ``index``."""
        self._read(index)
        return self._read_png(self._path("thermal/raw", index), cv2.IMREAD_UNCHANGED)

    def thermal_enhanced(self, index: int) -> NDArray[np.uint8]:
        """``(H, W)`` uint8 enhanced frame ``index``."""
        self._read(index)
        return self._read_png(self._path("thermal/enhanced", index), cv2.IMREAD_UNCHANGED)

    def rgb(self, index: int) -> NDArray[np.uint8] | None:
        """``(H, W, 3)`` RGB image matched to frame ``index``, or None when none matched."""
        path = self._path("rgb", index)
        self._read(index)
        if not path.exists():
            return None
        return np.asarray(cv2.cvtColor(self._read_png(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), dtype=np.uint8)

    def lidar(self, index: int) -> NDArray[np.float32] | None:
        """``(N, 6)`` float32 sweep (x y z intensity ring t) matched to frame ``index``, or None."""
        path = self._path("lidar", index)
        if not path.exists():
            return None
        data = np.fromfile(path, dtype=np.float32)
        if data.size % len(LIDAR_COLUMNS):
            raise DatasetError(f"{path}: size is not a multiple of {len(LIDAR_COLUMNS)} float32 values")
        return data.reshape(-1, len(LIDAR_COLUMNS))

    def depth(self, index: int, product: str = "depth") -> NDArray[np.float32] | None:
        """``(H, W)`` float32 depth in metres (``DEPTH_MISSING`` = none) of frame ``index``, or None if absent."""
        path = self._path(product, index)
        if not path.exists():
            return None
        self._checked(path.relative_to(self.root).as_posix())
        d = self._read_png(path, cv2.IMREAD_UNCHANGED)
        if d.dtype != np.uint16:
            raise DatasetError(f"{path}: depth must be uint16, got {d.dtype}")
        return d.astype(np.float32) / DEPTH_SCALE

    def loops(self) -> list[dict[str, str]]:
        """Rows of ``loops.csv`` (query, match, stamps, distance, heading, event id, direction)."""
        path = self._checked(SequenceLayout.LOOPS)
        if not path.exists():
            return []
        try:
            return list(csv.DictReader(io.StringIO(read_text(path, DatasetError))))
        except csv.Error as exc:
            raise DatasetError(f"{path}: {exc}") from exc


class Dataset:
    """A dataset folder with ``dataset.json``.

    Raises:
        DatasetError: when ``dataset.json`` is missing, of another format or version, or names
            a sequence that does not exist.
    """

    def __init__(self, root: str | os.PathLike[str], verified: bool = False) -> None:
        self.root = Path(root)
        self.verified = verified  # its sequences check their ground truth against their manifests
        info = read_dataset_json(self.root)
        self.meta = info.meta
        self.sequences: list[str] = info.sequences
        self.split: dict[str, list[str]] = info.split

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, sequences={self.sequences})"

    def sequence(self, name: str) -> Sequence:
        if name not in self.sequences:
            raise DatasetError(f"{self.root}: no sequence {name!r} (have: {', '.join(self.sequences) or 'none'})")
        return Sequence(self.root / name, self.verified)


def select_sequences(ds: Dataset, sequences: Sequence_[str] = (), split: str | None = None) -> list[str]:
    """The named sequences, or every sequence of ``split``.

    Raises:
        DatasetError: an unknown sequence or split (the known ones are named), neither or both given.
    """
    if bool(sequences) == (split is not None):
        raise DatasetError("name the sequences (--sequence) or a split (--split), not both or neither")
    if split is not None:
        if split not in ds.split:
            raise DatasetError(f"{ds.root}: no split {split!r}; it has {', '.join(ds.split) or 'none'}")
        return list(ds.split[split])
    unknown = [s for s in sequences if s not in ds.sequences]
    if unknown:
        raise DatasetError(f"{ds.root}: no sequence {unknown[0]!r}; it has {', '.join(ds.sequences)}")
    return list(dict.fromkeys(sequences))


def train_sequences(ds: Dataset, requested: Sequence_[str] = ()) -> list[str]:
    """The sequences a method trains on: ``requested`` (none of them in the test split), else the ``train``
    split, else (a dataset without one) every sequence outside its ``test`` and ``val`` splits, with a warning.
    Never a test sequence (the benchmark's discipline).

    Raises:
        DatasetError: a requested sequence that is unknown or in the test split; nothing left to train on.
    """
    test = set(ds.split.get("test", []))
    if requested:
        unknown = [n for n in requested if n not in ds.sequences]
        if unknown:
            raise DatasetError(f"{ds.root}: unknown sequence(s) {', '.join(unknown)}")
        tested = [n for n in requested if n in test]
        if tested:
            raise DatasetError(f"{ds.root}: {', '.join(tested)} in the test split; methods never train on test sequences")
        return list(dict.fromkeys(requested))
    if "train" in ds.split:
        names = [n for n in ds.split["train"] if n not in test]
        if not names:
            raise DatasetError(f"{ds.root}: its train split is empty")
        return names
    held = test | set(ds.split.get("val", []))
    names = [n for n in ds.sequences if n not in held]
    if not names:
        raise DatasetError(f"{ds.root}: no train split, and every sequence is in its test or val split: nothing to "
                           "train on")
    log.warning("%s: no train split; training on the %d sequences outside its test and val splits (%s)", ds.root,
                len(names), ", ".join(names))
    return names


def update_manifest(root: Path, changed: list[str], key: str, value: Any,
                    hashes: Mapping[str, str] | None = None) -> Manifest:
    """Re-checksum ``changed`` files of a complete sequence (from ``hashes`` where known) and record
    ``value`` under ``config[key]``."""
    path = Path(root) / SequenceLayout.MANIFEST
    data = Manifest.read(path).data
    for rel in changed:
        data["files"][rel] = (hashes or {}).get(rel) or sha256_file(Path(root) / rel)
    data.setdefault("config", {})[key] = value
    atomic_write_json(path, data)
    return Manifest(data)


@dataclass(frozen=True)
class DatasetInfo:
    """``dataset.json``: the sequences in order, the split (part -> sequences), and the whole mapping."""

    sequences: list[str]
    split: dict[str, list[str]]
    meta: dict[str, Any]


def read_dataset_json(root: Path) -> DatasetInfo:
    """The one reader of ``DATASET/dataset.json``.

    Raises:
        DatasetError: missing (not a dataset), unreadable, of another format or version, sequences that
            are not a list of names, a split naming an unknown sequence.
    """
    meta_path = Path(root) / "dataset.json"
    if not meta_path.exists():
        raise DatasetError(f"{root}: not a thermalbench dataset (no dataset.json)")
    meta = read_json(meta_path, DatasetError)
    if not isinstance(meta, dict) or meta.get("format") != DATASET_FORMAT:
        raise DatasetError(f"{meta_path}: 'format' must be {DATASET_FORMAT!r} (not a thermalbench dataset's index)")
    if meta.get("version") != FORMAT_VERSION:
        raise DatasetError(f"{meta_path}: unsupported version {meta.get('version')!r} (this tool reads {FORMAT_VERSION})")
    seqs = meta.get("sequences")
    if not isinstance(seqs, list) or not all(isinstance(s, str) for s in seqs):
        raise DatasetError(f"{meta_path}: 'sequences' must be a list of names")
    for s in seqs:  # a name is one folder of the dataset: never "../other/seq" or "/etc"
        if (why := sequence_name_problem(s)) is not None:
            raise DatasetError(f"{meta_path}: sequence {s[:40]!r} {why}")
    if len(set(seqs)) != len(seqs):
        raise DatasetError(f"{meta_path}: 'sequences' names a sequence twice")
    raw_split = meta.get("split") or {}
    if not isinstance(raw_split, dict) or not all(isinstance(v, list) and all(isinstance(n, str) for n in v)
                                                  for v in raw_split.values()):
        raise DatasetError(f"{meta_path}: 'split' must map parts to lists of sequence names")
    split = {str(k): list(v) for k, v in raw_split.items()}
    for part, names in split.items():
        unknown = [n for n in names if n not in seqs]
        if unknown:
            raise DatasetError(f"{meta_path}: split '{part}' names unknown sequence(s) {', '.join(unknown)}")
    return DatasetInfo(list(seqs), split, meta)


@contextmanager
def dataset_json_lock(root: Path) -> Iterator[None]:
    """Hold the dataset's registration lock (``flock`` on ``ROOT/.dataset.lock``) for a read-modify-write of
    ``dataset.json``: several ingestions registering at once each keep their sequence."""
    import fcntl

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".dataset.lock", "a+b") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def register_sequences(root: Path, sequences: Iterable[str], split: Mapping[str, Iterable[str]] | None = None) -> DatasetInfo:
    """Add ``sequences`` (and their ``split`` parts) to ``ROOT/dataset.json`` under the registration lock,
    keeping what it holds; returns what it holds after."""
    with dataset_json_lock(root):
        seqs: list[str] = []
        parts: dict[str, list[str]] = {}
        if (Path(root) / "dataset.json").exists():
            info = read_dataset_json(root)
            seqs, parts = list(info.sequences), {k: list(v) for k, v in info.split.items()}
        for name in sequences:
            if name not in seqs:
                seqs.append(name)
        for part, names in (split or {}).items():
            have = parts.setdefault(str(part), [])
            have += [n for n in names if n not in have]
        write_dataset_json(root, seqs, parts)
        return read_dataset_json(root)


def write_dataset_json(root: Path, sequences: list[str], split: dict[str, list[str]] | None = None,
                       name: str | None = None) -> None:
    """The one writer of ``dataset.json`` (atomically) for the given sequences and split."""
    atomic_write_json(root / "dataset.json", {
        "format": DATASET_FORMAT, "version": FORMAT_VERSION, "name": name or root.name,
        "sequences": sequences, "split": split or {}, "tool": {"name": "thermalbench", "version": __version__},
    })


def depth_to_png16(depth_m: NDArray[np.floating]) -> NDArray[np.uint16]:
    """Depth in metres to the KITTI PNG convention: ``round(metres x 256)``, 0 where invalid or beyond 255.996 m."""
    d = np.asarray(depth_m)
    if d.dtype not in (np.float32, np.float64):
        d = d.astype(np.float64)
    ok = (d > 0) & (d < DEPTH_MAX_M)  # false for NaN; x 256 is exact in float32 too
    scaled = np.rint(np.where(ok, d, DEPTH_MISSING) * DEPTH_SCALE)
    return scaled.astype(np.uint16)


# A frame's files are encoded by ``*_files`` (``[(path relative to the sequence, bytes)]``) and
# written by :func:`write_files`, which returns ``{relative path: sha256}`` for
# :attr:`SequenceWriter.hashes`, so the manifest need not re-read them; ``write_*`` do both.
FileBytes = list[tuple[str, "bytes | memoryview"]]


def png_bytes(img: NDArray[Any], what: str) -> memoryview:
    """PNG encoding of ``img`` (16-bit kept)."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise DatasetError(f"{what}: PNG encoding failed")
    return buf.data


def thermal_files(index: int, raw: NDArray[np.uint16], enhanced: NDArray[np.uint8]) -> FileBytes:
    """``thermal/raw/<index>.png`` (uint16) and ``thermal/enhanced/<index>.png`` (uint8) of a sequence."""
    if raw.dtype != np.uint16 or enhanced.dtype != np.uint8:
        raise DatasetError(f"frame {index}: raw must be uint16 and enhanced uint8")
    return [(rel, png_bytes(img, rel)) for rel, img in
            ((SequenceLayout.rel("thermal/raw", index), raw), (SequenceLayout.rel("thermal/enhanced", index), enhanced))]


def rgb_files(index: int, img: NDArray[np.uint8]) -> FileBytes:
    """``rgb/<index>.png`` from an RGB-ordered image."""
    rel = SequenceLayout.rel("rgb", index)
    return [(rel, png_bytes(cv2.cvtColor(img, cv2.COLOR_RGB2BGR), rel))]


def lidar_files(index: int, points: NDArray[np.float32]) -> FileBytes:
    """``lidar/<index>.bin``: float32 ``(N, 6)`` x y z intensity ring t."""
    pts = np.ascontiguousarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != len(LIDAR_COLUMNS):
        raise DatasetError(f"frame {index}: lidar points must be (N, {len(LIDAR_COLUMNS)}), got {pts.shape}")
    # no copy: the write is the copy (a sweep of no points, every one dropped, is an empty file: a zero-size view
    # cannot be cast)
    return [(SequenceLayout.rel("lidar", index), pts.data.cast("B") if pts.size else b"")]


def write_files(root: Path, files: FileBytes) -> dict[str, str]:
    """Write each ``(relative path, bytes)`` under ``root`` atomically; their sha256 by relative path."""
    base = os.fspath(root)
    return {rel: atomic_write_bytes(os.path.join(base, rel), data) for rel, data in files}


def write_png(path: Path, img: NDArray[Any]) -> str:
    """Encode ``img`` as PNG (16-bit kept) and write it atomically; returns the file's sha256."""
    return atomic_write_bytes(Path(path), png_bytes(img, str(path)))


def write_thermal(root: Path, index: int, raw: NDArray[np.uint16], enhanced: NDArray[np.uint8]) -> dict[str, str]:
    return write_files(root, thermal_files(index, raw, enhanced))


def write_rgb(root: Path, index: int, img: NDArray[np.uint8]) -> dict[str, str]:
    return write_files(root, rgb_files(index, img))


def write_lidar(root: Path, index: int, points: NDArray[np.float32]) -> dict[str, str]:
    return write_files(root, lidar_files(index, points))


class SequenceWriter:
    """Writes one sequence file by file (memory bounded), each atomically, manifest last.

    Args:
        root: the sequence folder (created).
        config: the resolved settings that made the sequence (recorded in the manifest).
        sources: input files (recorded with their sha256; a folder by the digest of its files).
        enu_origin: the ENU origin of the poses, if any.
    """

    def __init__(self, root: Path, config: Mapping[str, Any] | None = None, sources: Iterable[Path] = (),
                 enu_origin: Mapping[str, float] | None = None) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.config = dict(config or {})
        self.sources = [Path(p) for p in sources]
        self.source_records: list[dict[str, Any]] | None = None  # precomputed [{path, sha256}], if any
        self.enu_origin = dict(enu_origin) if enu_origin else None
        # sha256 of files written in this run (rel path -> hex); finish() hashes the others from disk
        self.hashes: dict[str, str] = {}
        (self.root / SequenceLayout.MANIFEST).unlink(missing_ok=True)  # incomplete until finish()

    def thermal(self, index: int, raw: NDArray[np.uint16], enhanced: NDArray[np.uint8]) -> None:
        self.hashes.update(write_thermal(self.root, index, raw, enhanced))

    def rgb(self, index: int, img: NDArray[np.uint8]) -> None:
        self.hashes.update(write_rgb(self.root, index, img))

    def lidar(self, index: int, points: NDArray[np.float32]) -> None:
        self.hashes.update(write_lidar(self.root, index, points))

    def depth(self, index: int, depth_m: NDArray[np.floating], product: str = "depth") -> None:
        rel = SequenceLayout.rel(product, index)
        self.hashes[rel] = write_png(self.root / rel, depth_to_png16(depth_m))

    def calib(self, calib: Calib) -> None:
        calib.save(self.root / SequenceLayout.CALIB)

    def poses(self, stamps_ns: NDArray[np.int64], poses: NDArray[np.float64]) -> None:
        write_tum(self.root / SequenceLayout.POSES, stamps_ns, poses)

    def frames(self, table: FrameTable) -> None:
        atomic_write_text(self.root / SequenceLayout.FRAMES, table.to_csv())

    def loops(self, rows: list[Mapping[str, Any]], fields: list[str]) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow(r)
        atomic_write_text(self.root / SequenceLayout.LOOPS, buf.getvalue())

    def finish(self) -> Manifest:
        """Checksum every file (those in :attr:`hashes` from their recorded sha256) and write
        ``manifest.json`` last."""
        found = []  # os.walk, not pathlib's rglob: a sequence holds thousands of files (0.2 s for 4,000)
        for folder, _, names in os.walk(self.root):
            sub = os.path.relpath(folder, self.root).replace(os.sep, "/")
            for name in names:
                if name != SequenceLayout.MANIFEST and not name.endswith(".partial") \
                        and os.path.isfile(os.path.join(folder, name)):
                    found.append(name if sub == "." else f"{sub}/{name}")
        files = {}
        for rel in sorted(found, key=lambda r: r.split("/")):  # in the order of the paths' parts, as Path sorts
            files[rel] = self.hashes.get(rel) or sha256_file(self.root / rel)
        data = {
            "format": DATASET_FORMAT, "version": FORMAT_VERSION, "sequence": self.root.name,
            "tool": {"name": "thermalbench", "version": __version__},
            "config": self.config,
            "sources": self.source_records if self.source_records is not None else
            [{"path": p.name, "sha256": sha256_file(p) if p.is_file() else None} for p in self.sources],
            "enu_origin": self.enu_origin,
            "files": files,
        }
        atomic_write_json(self.root / SequenceLayout.MANIFEST, data)
        return Manifest(data)


__all__ = ["GROUND_TRUTH_COLUMNS", "Dataset", "DatasetInfo", "FrameTable", "Manifest", "Sequence", "SequenceWriter", "atomic_path", "read_dataset_json", "select_sequences",
           "write_dataset_json"]
