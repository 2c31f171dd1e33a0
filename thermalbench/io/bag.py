"""ROS1 bags, rosbag2 folders (sqlite3 or mcap storage) and bare MCAP files, through rosbags."""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.interfaces import ConnectionExtRosbag1
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from thermalbench.errors import RecordingError
from thermalbench.io.base import HeaderOnly, RawMessage, RecordingReader, TopicInfo

# message types whose first field is std_msgs/Header
HEADER_FIRST = frozenset({"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/PointCloud2",
                          "sensor_msgs/msg/NavSatFix", "sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry"})


def _header_stamp(raw: bytes | memoryview, ros1: bool) -> HeaderOnly:
    """The header stamp straight from the serialised bytes (ROS1: seq, sec, nsec; CDR: 4-byte
    encapsulation, then sec, nanosec in the encapsulation's byte order)."""
    if ros1:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    else:
        order = "<" if bytes(raw[:2]) in (b"\x00\x01", b"\x00\x03") else ">"
        sec, nsec = struct.unpack_from(order + "iI", raw, 4)
    return HeaderOnly(int(sec), int(nsec))


class BagReader(RecordingReader):
    """One drive in one or more bag files (any mix of ROS1, rosbag2 and MCAP), merged by time.

    Message definitions stored in the bags are used; ROS 2 Humble definitions fill in for
    files that carry none.
    """

    def __init__(self, paths: list[Path]) -> None:
        self.paths = list(paths)
        store = get_typestore(Stores.ROS2_HUMBLE)
        from thermalbench.io.nmea import SENTENCE, SENTENCE_DEF

        store.register(get_types_from_msg(SENTENCE_DEF, SENTENCE))  # nmea_msgs is not in Humble's core set
        try:
            self._reader = AnyReader(self.paths, default_typestore=store)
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

    def messages(self, topics: Iterable[str], header_only: Iterable[str] = (), start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[RawMessage]:
        wanted = set(topics)
        ho = set(header_only)
        conns = [c for c in self._reader.connections if c.topic in wanted]
        if not conns:
            return
        source = ", ".join(p.name for p in self.paths)
        try:
            for conn, t_rec, raw in self._reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                if conn.topic in ho and conn.msgtype in HEADER_FIRST:
                    yield RawMessage(conn.topic, conn.msgtype, int(t_rec),
                                     _header_stamp(raw, isinstance(conn.ext, ConnectionExtRosbag1)), source)
                else:
                    yield RawMessage(conn.topic, conn.msgtype, int(t_rec), None, source,
                                     load=functools.partial(self._deserialize, raw, conn.msgtype))
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(f"{source}: reading failed part-way: {exc} (truncated file?)") from exc

    def _deserialize(self, raw: bytes, msgtype: str) -> object:
        try:
            return self._reader.deserialize(raw, msgtype)
        except Exception as exc:
            raise RecordingError(f"{', '.join(p.name for p in self.paths)}: cannot deserialise a {msgtype} "
                                 f"message: {exc}") from exc

    def close(self) -> None:
        self._reader.close()
