"""ROS1 bags, rosbag2 folders (sqlite3 or mcap storage) and bare MCAP files, through rosbags."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from thermalbench.errors import RecordingError
from thermalbench.io.base import RawMessage, RecordingReader, TopicInfo


class BagReader(RecordingReader):
    """One drive in one or more bag files (any mix of ROS1, rosbag2 and MCAP), merged by time.

    Message definitions stored in the bags are used; ROS 2 Humble definitions fill in for
    files that carry none.
    """

    def __init__(self, paths: list[Path]) -> None:
        self.paths = list(paths)
        try:
            self._reader = AnyReader(self.paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self._reader.open()
        except Exception as exc:  # rosbags raises several unrelated types for damaged files
            names = ", ".join(str(p) for p in self.paths)
            raise RecordingError(f"{names}: cannot read: {exc} (truncated, not indexed or not a bag?)") from exc
        self._topics: list[TopicInfo] | None = None

    def topics(self) -> list[TopicInfo]:
        if self._topics is None:
            counts: dict[str, TopicInfo] = {}
            for c in self._reader.connections:
                prev = counts.get(c.topic)
                n = (prev.count if prev else 0) + c.msgcount
                counts[c.topic] = TopicInfo(c.topic, c.msgtype, n)
            self._topics = sorted(counts.values(), key=lambda t: t.name)
        return self._topics

    def messages(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        wanted = set(topics)
        conns = [c for c in self._reader.connections if c.topic in wanted]
        if not conns:
            return
        source = ", ".join(p.name for p in self.paths)
        try:
            for conn, t_rec, raw in self._reader.messages(connections=conns):
                yield RawMessage(conn.topic, conn.msgtype, int(t_rec), self._reader.deserialize(raw, conn.msgtype), source)
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(f"{source}: reading failed part-way: {exc} (truncated file?)") from exc

    def close(self) -> None:
        self._reader.close()
