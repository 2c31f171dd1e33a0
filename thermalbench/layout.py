"""Where every file of a dataset sequence (format v1, docs/dataset-format.md) and of a submission lives:
the one home of those paths, the depth PNG scale and the missing-depth value.

A sequence folder::

    calib.yaml, frames.csv, poses.tum, loops.csv, manifest.json
    thermal/raw/<index:06d>.png        uint16 raw counts
    thermal/enhanced/<index:06d>.png   uint8 enhanced
    rgb/<index:06d>.png                rgb8 (PNG, RGB order on read)
    lidar/<index:06d>.bin              float32 (N, 6): x y z intensity ring t
    depth/<index:06d>.png              uint16 metres x DEPTH_SCALE, DEPTH_MISSING where none
    depth_raw/, depth_support/         the depth products before filtering, and their support

A submission: ``meta.yaml``, ``run.json``, ``trajectories/<seq>.tum|.txt``, ``depth/<seq>/<index:06d>.png|.npy``,
``loops/<seq>.csv``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thermalbench.errors import DatasetError

DEPTH_SCALE = 256.0  # depth PNGs hold round(metres x 256) as uint16 (KITTI's convention)
DEPTH_MISSING = 0  # the value of a pixel without depth, in PNGs and in metres alike
DEPTH_MAX_M = 65535 / DEPTH_SCALE  # the deepest value a depth PNG holds (255.996 m)
MISSING_INT = int(np.iinfo(np.int64).min)  # an empty integer cell of frames.csv, read into int64 arrays
INDEX_DIGITS = 6
MAX_NAME_CHARS = 100  # a sequence name: a folder name on every file system, a table cell
_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")


def sequence_name_problem(name: object) -> str | None:
    """Why ``name`` cannot name a sequence (None when it can): a sequence name is one folder of the dataset,
    1-100 characters of ``A-Z a-z 0-9 . _ -`` that do not start with a dot, so no name reaches outside the
    dataset (``..``, ``/etc``) or breaks a file system or a table."""
    if not isinstance(name, str) or not name:
        return "must be a non-empty name"
    if len(name) > MAX_NAME_CHARS:
        return f"is {len(name)} characters, more than {MAX_NAME_CHARS}"
    if name.startswith(".") or not set(name) <= _NAME_CHARS:
        return "may hold only A-Z a-z 0-9 . _ - and not start with a dot (one folder of the dataset)"
    return None


@dataclass(frozen=True)
class FrameKind:
    """One kind of per-frame file: ``<folder>/<index:06d><ext>``."""

    name: str
    folder: str
    ext: str

    def rel(self, index: int) -> str:
        """The file of frame ``index`` relative to the sequence folder."""
        return f"{self.folder}/{index:0{INDEX_DIGITS}d}{self.ext}"


class SequenceLayout:
    """The files of one sequence folder; every reader and writer of a sequence takes its paths from here."""

    CALIB = "calib.yaml"
    FRAMES = "frames.csv"
    POSES = "poses.tum"
    LOOPS = "loops.csv"
    MANIFEST = "manifest.json"
    KINDS: dict[str, FrameKind] = {k.name: k for k in (
        FrameKind("thermal/raw", "thermal/raw", ".png"),
        FrameKind("thermal/enhanced", "thermal/enhanced", ".png"),
        FrameKind("rgb", "rgb", ".png"),
        FrameKind("lidar", "lidar", ".bin"),
        FrameKind("depth", "depth", ".png"),
        FrameKind("depth_raw", "depth_raw", ".png"),
        FrameKind("depth_support", "depth_support", ".png"),
    )}
    THERMAL = ("thermal/raw", "thermal/enhanced")  # every frame has both

    @classmethod
    def kind(cls, name: str) -> FrameKind:
        """Raises: DatasetError naming the known kinds."""
        if name not in cls.KINDS:
            raise DatasetError(f"unknown frame kind {name!r}; kinds: {', '.join(cls.KINDS)}")
        return cls.KINDS[name]

    @classmethod
    def rel(cls, kind: str, index: int) -> str:
        """``kind``'s file of frame ``index``, relative to the sequence folder."""
        return cls.kind(kind).rel(index)

    @classmethod
    def path(cls, root: Path, kind: str, index: int) -> Path:
        return Path(root) / cls.rel(kind, index)

    @classmethod
    def parse(cls, rel: str) -> tuple[FrameKind, int] | None:
        """``(kind, index)`` of a per-frame file's relative path, or None for any other file."""
        folder, _, name = rel.rpartition("/")
        stem, dot, ext = name.partition(".")
        for k in cls.KINDS.values():
            if k.folder == folder and k.ext == f"{dot}{ext}" and stem.isdigit() and len(stem) == INDEX_DIGITS:
                return k, int(stem)
        return None


class SubmissionLayout:
    """The files of a submission folder (docs/submission-format.md)."""

    META = "meta.yaml"
    RUN = "run.json"
    TRAJECTORIES = "trajectories"
    DEPTH = "depth"
    LOOPS = "loops"
    TOP_LEVEL = frozenset({META, RUN, TRAJECTORIES, DEPTH, LOOPS})
    TRAJECTORY_EXTS = (".tum", ".txt")  # TUM, KITTI
    DEPTH_EXTS = (".png", ".npy")  # uint16 metres x DEPTH_SCALE, float32 metres

    @classmethod
    def trajectory(cls, sequence: str, ext: str = ".tum") -> str:
        return f"{cls.TRAJECTORIES}/{sequence}{ext}"

    @classmethod
    def depth(cls, sequence: str, index: int, ext: str = ".npy") -> str:
        return f"{cls.DEPTH}/{sequence}/{index:0{INDEX_DIGITS}d}{ext}"

    @classmethod
    def loops(cls, sequence: str) -> str:
        return f"{cls.LOOPS}/{sequence}.csv"


__all__ = ["DEPTH_MAX_M", "DEPTH_MISSING", "DEPTH_SCALE", "MISSING_INT", "FrameKind", "SequenceLayout", "SubmissionLayout"]
