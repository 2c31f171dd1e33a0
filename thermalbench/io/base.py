"""The reader interface and the dispatcher that picks a reader per input path."""

from __future__ import annotations

import abc
import heapq
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermalbench.errors import RecordingError


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a recording: name, message type (ROS 2 style, ``pkg/msg/Type``) and count."""

    name: str
    msgtype: str
    count: int


class RawMessage:
    """One message: its topic and type, the recording's own time (bag record time, ns) and the
    deserialised message ``msg`` (a rosbags message object, or a thermalbench payload for frame
    folders and GPX tracks). A bag message is deserialised on first access of ``msg``, so a
    consumer that skips a message never pays for it."""

    __slots__ = ("topic", "msgtype", "record_ns", "source", "_msg", "_load")

    def __init__(self, topic: str, msgtype: str, record_ns: int, msg: Any, source: str,
                 load: Callable[[], Any] | None = None) -> None:
        self.topic, self.msgtype, self.record_ns, self.source = topic, msgtype, record_ns, source
        self._msg, self._load = msg, load

    @property
    def msg(self) -> Any:
        if self._load is not None:
            self._msg = self._load()
            self._load = None
        return self._msg

    def __repr__(self) -> str:
        return f"RawMessage({self.topic!r}, {self.msgtype!r}, record_ns={self.record_ns})"


@dataclass(frozen=True)
class HeaderOnly:
    """The header stamp of a message whose payload was not deserialised (``.header.stamp`` works)."""

    sec: int
    nanosec: int

    @property
    def header(self) -> HeaderOnly:
        return self

    @property
    def stamp(self) -> HeaderOnly:
        return self


@dataclass(frozen=True)
class DecodeReport:
    """What a reader that derives messages from text read: ``read`` records of ``unit`` (e.g. "NMEA
    sentences"), the messages ``kept`` by kind, the records ``skipped`` by reason (non-zero counts only)."""

    unit: str
    read: int
    kept: dict[str, int]
    skipped: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        return {"unit": self.unit, "read": self.read, "kept": dict(self.kept), "skipped": dict(self.skipped)}

    def warning(self, topic: str) -> str | None:
        """One line naming ``topic`` and the reasons when anything was skipped, else None."""
        if not self.skipped:
            return None
        why = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in self.skipped.items())
        return f"{topic}: {sum(self.skipped.values())} of {self.read} {self.unit} skipped ({why})"


class RecordingReader(abc.ABC):
    """Base class: a recording is a set of topics with time-ordered messages."""

    paths: list[Path]

    @abc.abstractmethod
    def topics(self) -> list[TopicInfo]:
        """The topics present, with their message types and counts."""

    @abc.abstractmethod
    def messages(self, topics: Iterable[str], header_only: Iterable[str] = (), start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[RawMessage]:
        """Messages of ``topics`` in record-time order, those with ``start_ns <= record_ns < stop_ns``
        when either bound is given (bags seek to it rather than reading from the start).

        For the topics in ``header_only`` the message is a :class:`HeaderOnly` with the header stamp,
        read without deserialising the payload (readers that cannot do that deserialise fully).
        """

    def stamps(self, topic: str) -> tuple[list[int], list[int] | None]:
        """Record times and header stamps (ns) of every message of ``topic``, in record-time order; the header
        stamps are None for a type without a header. This reader reads each message's header
        (:meth:`messages` with ``header_only``); a bag reader that can takes them from the index and a few bytes
        of each message."""
        from thermalbench.io.decode import header_ns

        record: list[int] = []
        header: list[int] = []
        has_header = True
        for m in self.messages([topic], header_only=[topic]):
            record.append(int(m.record_ns))
            if has_header and hasattr(m.msg, "header"):
                header.append(header_ns(m.msg))
            else:
                has_header = False
        return record, header if has_header else None

    def close(self) -> None:  # noqa: B027 - most readers hold nothing open
        """Release open files (readers that hold none need not override it)."""

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def decode_report(self, topic: str) -> DecodeReport | None:
        """How the messages of ``topic`` were decoded, for readers that derive them from text and skip what they
        cannot read (NMEA sentences); None for the others."""
        return None

    def describe(self) -> str:
        """``name (type) xcount`` per topic, for error messages that list what is present."""
        return ", ".join(f"{t.name} ({t.msgtype}) x{t.count}" for t in self.topics()) or "no topics"


def in_window(record_ns: int, start_ns: int | None, stop_ns: int | None) -> bool:
    """``start_ns <= record_ns < stop_ns``, an absent bound being no bound."""
    return (start_ns is None or record_ns >= start_ns) and (stop_ns is None or record_ns < stop_ns)


class CompositeReader(RecordingReader):
    """Several readers of one drive, merged by record time."""

    def __init__(self, readers: Sequence[RecordingReader]) -> None:
        self.readers = list(readers)
        self.paths = [p for r in self.readers for p in r.paths]

    def topics(self) -> list[TopicInfo]:
        seen: dict[str, TopicInfo] = {}
        for r in self.readers:
            for t in r.topics():
                if t.name in seen:
                    prev = seen[t.name]
                    if prev.msgtype != t.msgtype:
                        raise RecordingError(f"topic {t.name} has type {prev.msgtype} in one input and {t.msgtype} in another")
                    seen[t.name] = TopicInfo(t.name, t.msgtype, prev.count + t.count)
                else:
                    seen[t.name] = t
        return list(seen.values())

    def messages(self, topics: Iterable[str], header_only: Iterable[str] = (), start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[RawMessage]:
        wanted = list(topics)
        ho = list(header_only)
        streams = [r.messages([t for t in wanted if t in {x.name for x in r.topics()}], ho, start_ns, stop_ns)
                   for r in self.readers]
        return heapq.merge(*streams, key=lambda m: m.record_ns)

    def decode_report(self, topic: str) -> DecodeReport | None:
        for r in self.readers:
            if (rep := r.decode_report(topic)) is not None:
                return rep
        return None

    def close(self) -> None:
        for r in self.readers:
            r.close()


def open_recording(paths: Sequence[str | Path], frame_timestamps: str | Path | None = None) -> RecordingReader:
    """Open one drive given as one or more paths.

    ROS1 ``.bag`` files, rosbag2 folders (with ``metadata.yaml``) and ``.mcap`` files are read
    together by one bag reader (several bag files of one drive are merged by time); a folder of
    frames (``.tif``/``.tiff``/``.png``/``.raw``) is a MAGNITY frame folder; ``.gpx`` is a GNSS track;
    ``.nmea`` / ``.log`` is a receiver's NMEA log. Bags' ``nmea_msgs/Sentence`` topics ``T`` read as ``T/fix``
    and ``T/heading`` (:mod:`thermalbench.io.nmea`).

    Raises:
        RecordingError: naming the path that does not exist or is of no known kind.
    """
    from thermalbench.io.bag import BagReader
    from thermalbench.io.frames import FrameFolderReader
    from thermalbench.io.gpx import GpxReader
    from thermalbench.io.nmea import LOG_SUFFIXES, SENTENCE, NmeaLogReader, SentenceTopics

    if not paths:
        raise RecordingError("no recording given")
    bags: list[Path] = []
    readers: list[RecordingReader] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise RecordingError(f"{p}: no such file or folder")
        if p.is_file() and p.suffix in (".bag", ".mcap"):
            bags.append(p)
        elif p.is_dir() and (p / "metadata.yaml").is_file():
            bags.append(p)
        elif p.is_file() and p.suffix.lower() == ".gpx":
            readers.append(GpxReader(p))
        elif p.is_file() and p.suffix.lower() in LOG_SUFFIXES:
            readers.append(NmeaLogReader(p))
        elif p.is_dir():
            readers.append(FrameFolderReader(p, timestamps=frame_timestamps))
        else:
            raise RecordingError(f"{p}: not a recording (expected .bag, .mcap, a rosbag2 folder, a frame folder, .gpx, "
                                 ".nmea or .log)")
    if bags:
        bag: RecordingReader = BagReader(bags)
        readers.insert(0, SentenceTopics(bag) if any(t.msgtype == SENTENCE for t in bag.topics()) else bag)
    return readers[0] if len(readers) == 1 else CompositeReader(readers)


__all__ = ["CompositeReader", "DecodeReport", "RawMessage", "RecordingError", "RecordingReader", "TopicInfo", "open_recording"]
