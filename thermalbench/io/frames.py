"""Raw MAGNITY frame folders: 16-bit TIFF/PNG files, or raw binary frames, plus a timestamps file.

Timestamps file (``timestamps.txt`` in the folder unless given): one line per frame, either
``<file name> <stamp>`` or just ``<stamp>`` in sorted file-name order; a stamp is integer
nanoseconds or decimal seconds. Raw binary frames (``.raw``) need ``frames.yaml`` beside them
with ``width``, ``height`` and optionally ``byte_order`` (``little`` or ``big``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermalbench.errors import RecordingError
from thermalbench.fileio import read_text, read_yaml
from thermalbench.geometry import parse_stamp_ns_or_s
from thermalbench.io.base import RawMessage, RecordingReader, TopicInfo, in_window

FRAME_TOPIC = "/thermal/frames"
FRAME_MSGTYPE = "thermalbench/msg/FrameFile"
SUFFIXES = (".tif", ".tiff", ".png", ".raw")


@dataclass(frozen=True)
class FrameFile:
    """A frame on disk with its stamp; ``width``/``height``/``byte_order`` only for raw files."""

    path: Path
    stamp_ns: int
    width: int = 0
    height: int = 0
    byte_order: str = "little"


class FrameFolderReader(RecordingReader):
    def __init__(self, folder: Path, timestamps: str | Path | None = None) -> None:
        self.folder = Path(folder)
        self.paths = [self.folder]
        files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in SUFFIXES)
        if not files:
            raise RecordingError(f"{self.folder}: no frames ({', '.join(SUFFIXES)}) in this folder")
        ts_path = Path(timestamps) if timestamps else self.folder / "timestamps.txt"
        if not ts_path.is_file():
            raise RecordingError(f"{self.folder}: no timestamps file ({ts_path} is missing); "
                                 "give one line '<file> <stamp>' per frame")
        stamps = self._read_stamps(ts_path, files)
        raw_meta: dict[str, Any] = {}
        if any(f.suffix.lower() == ".raw" for f in files):
            meta_path = self.folder / "frames.yaml"
            raw_meta = read_yaml(meta_path, RecordingError) or {}
            try:
                w, h = int(raw_meta["width"]), int(raw_meta["height"])
            except (KeyError, TypeError, ValueError, OverflowError) as exc:
                raise RecordingError(f"{meta_path}: raw frames need 'width' and 'height' ({exc})") from exc
            if not (0 < w <= 16384 and 0 < h <= 16384):
                raise RecordingError(f"{meta_path}: width {w} and height {h} must be in 1..16384")
            order = str(raw_meta.get("byte_order", "little"))
            if order not in ("little", "big"):
                raise RecordingError(f"{meta_path}: byte_order must be little or big, got {order!r}")
            raw_meta = {"width": w, "height": h, "byte_order": order}
        self.frames = [FrameFile(f, s, **(raw_meta if f.suffix.lower() == ".raw" else {})) for f, s in zip(files, stamps)]
        self.frames.sort(key=lambda fr: fr.stamp_ns)

    def _read_stamps(self, ts_path: Path, files: list[Path]) -> list[int]:
        by_name: dict[str, int] = {}
        plain: list[int] = []
        text = read_text(ts_path, RecordingError)
        for lineno, line in enumerate(text.splitlines(), 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            try:
                if len(parts) == 1:
                    plain.append(parse_stamp_ns_or_s(parts[0]))
                elif len(parts) == 2:
                    by_name[Path(parts[0]).name] = parse_stamp_ns_or_s(parts[1])
                else:
                    raise ValueError("expected '<file> <stamp>' or '<stamp>'")
            except ValueError as exc:
                raise RecordingError(f"{ts_path}:{lineno}: {exc}") from exc
        if by_name and plain:
            raise RecordingError(f"{ts_path}: mixes lines with and without file names")
        if by_name:
            missing = [f.name for f in files if f.name not in by_name]
            if missing:
                raise RecordingError(f"{ts_path}: no stamp for {len(missing)} frame(s), first {missing[0]}")
            return [by_name[f.name] for f in files]
        if len(plain) != len(files):
            raise RecordingError(f"{ts_path}: {len(plain)} stamps for {len(files)} frames")
        return plain

    def topics(self) -> list[TopicInfo]:
        return [TopicInfo(FRAME_TOPIC, FRAME_MSGTYPE, len(self.frames))]

    def messages(self, topics: Iterable[str], header_only: Iterable[str] = (), start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[RawMessage]:
        if FRAME_TOPIC not in set(topics):
            return
        for fr in self.frames:
            if not in_window(fr.stamp_ns, start_ns, stop_ns):
                continue
            yield RawMessage(FRAME_TOPIC, FRAME_MSGTYPE, fr.stamp_ns, fr, self.folder.name)
