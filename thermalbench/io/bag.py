"""ROS1 bags, rosbag2 folders (sqlite3 or mcap storage) and bare MCAP files, through rosbags."""

from __future__ import annotations

import functools
import heapq
import os
import struct
from collections.abc import Iterable, Iterator
from itertools import groupby
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection, ConnectionExtRosbag1
from rosbags.rosbag1 import Reader as Rosbag1Reader
from rosbags.rosbag1.reader import Compression, decompressors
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


_OP_MSGDATA, _OP_CONNECTION = b"\x02", b"\x07"  # ROS1 bag record ops (format 2.0)
_HEAD_BYTES = 12  # a ROS1 std_msgs/Header's seq, sec, nsec


def _exactly(f: BinaryIO, n: int, where: str, what: str) -> bytes:
    data = f.read(n)
    if len(data) < n:
        raise RecordingError(f"{where}: the bag ends inside a {what} (truncated file?)")
    return data


def _length(f: BinaryIO, where: str, what: str, end: int) -> int:
    """A uint32 length at ``f``'s position, of a ``what`` that may not pass ``end`` (its chunk's last byte)."""
    (n,) = struct.unpack("<I", _exactly(f, 4, where, what))
    if f.tell() + n > end:
        raise RecordingError(f"{where}: a {what} at byte {f.tell() - 4} runs past the end of its chunk "
                             "(corrupt index?)")
    return int(n)


def _record_header(f: BinaryIO, where: str, end: int) -> dict[str, bytes]:
    """One ROS1 record header at ``f``'s position: ``name=value`` fields, each after its uint32 length."""
    n = _length(f, where, "record header", end)
    raw = _exactly(f, n, where, "record header")
    fields, pos = {}, 0
    while pos + 4 <= n:
        (m,) = struct.unpack_from("<I", raw, pos)
        name, _, value = raw[pos + 4: pos + 4 + m].partition(b"=")
        fields[name.decode("ascii", "replace")] = value
        pos += 4 + m
    return fields


def _message_layout(tpl: bytes) -> tuple[int, int, list[tuple[int, int]]] | None:
    """Where a message data record's ``conn`` and ``time`` values lie in its first bytes ``tpl`` (the header length,
    then the header), and the byte ranges that must be the same in every record of the same layout (lengths, names,
    the op); None unless the header is exactly op (message data), conn (4 bytes) and time (8 bytes)."""
    if len(tpl) < 4:
        return None
    (head_len,) = struct.unpack_from("<I", tpl)
    if len(tpl) != 4 + head_len:
        return None
    at, values = 4, {}
    while at + 4 <= len(tpl):
        (n,) = struct.unpack_from("<I", tpl, at)
        name, eq, value = tpl[at + 4: at + 4 + n].partition(b"=")
        if not eq or at + 4 + n > len(tpl):
            return None
        values[name] = (at + 4 + len(name) + 1, value)
        at += 4 + n
    if (at != len(tpl) or set(values) != {b"op", b"conn", b"time"} or values[b"op"][1] != _OP_MSGDATA
            or len(values[b"conn"][1]) != 4 or len(values[b"time"][1]) != 8):
        return None
    conn_at, time_at = values[b"conn"][0], values[b"time"][0]
    varying = sorted([(conn_at, conn_at + 4), (time_at, time_at + 8)])
    same, start = [], 0
    for a, b in varying:
        same.append((start, a))
        start = b
    same.append((start, len(tpl)))
    return conn_at, time_at, [(a, b) for a, b in same if b > a]


_U32, _U32x2 = struct.Struct("<I"), struct.Struct("<II")


def _uncompressed(reader: Rosbag1Reader) -> bool:
    none = decompressors[Compression.NONE.value]
    return all(c.decompressor is none for c in reader.chunks.values())


def _direct_ros1(reader: Rosbag1Reader, conns: list[Connection], start: int | None, stop: int | None,
                 head_only: set[int], where: str) -> Iterator[tuple[Connection, int, bytes]]:
    """The messages of ``conns`` in an uncompressed ROS1 bag, in time order, each read on its own at the offset its
    index record gives: no chunk is read whole (rosbags reads every chunk that holds a wanted message, so asking
    for the 10 Hz thermal frames reads the 30 Hz RGB beside them too). For a connection in ``head_only`` only the
    first 12 bytes of the message (the header's seq and stamp) are read."""
    bio = reader.bio
    if bio is None:
        raise RecordingError(f"{where}: the bag is closed")
    connmap = {c.id: c for c in reader.connections}
    # the layout of the first message record read field by field: later records of the same layout are read with
    # one read and checked against it (3x less Python per message); any other record is read field by field
    fast: tuple[int, bytes, int, int, list[tuple[int, int]]] | None = None
    for entry in heapq.merge(*(reader.indexes[c.id] for c in conns)):
        if start is not None and entry.time < start:
            continue
        if stop is not None and entry.time >= stop:
            return
        chunk = reader.chunks[entry.chunk_pos]
        end = chunk.datapos + chunk.datasize
        pos = chunk.datapos + entry.offset
        bio.seek(pos)
        if fast is not None:
            width, tpl, conn_at, time_at, same = fast
            raw = bio.read(width + 4)
            if len(raw) == width + 4 and all(raw[a:b] == tpl[a:b] for a, b in same):
                (conn_id,) = _U32.unpack_from(raw, conn_at)
                sec, nsec = _U32x2.unpack_from(raw, time_at)
                (size,) = _U32.unpack_from(raw, width)
                if sec * 1_000_000_000 + nsec == entry.time and conn_id in connmap and pos + width + 4 + size <= end:
                    data = _exactly(bio, min(size, _HEAD_BYTES) if conn_id in head_only else size, where, "message")
                    yield connmap[conn_id], entry.time, data
                    continue
            bio.seek(pos)
        first = True
        while True:  # a chunk may hold a connection record before the message
            head = _record_header(bio, where, end)
            size = _length(bio, where, "record", end)
            if head.get("op") != _OP_CONNECTION:
                break
            first = False
            bio.seek(size, os.SEEK_CUR)
        if head.get("op") != _OP_MSGDATA or len(head.get("conn", b"")) != 4 or len(head.get("time", b"")) != 8:
            raise RecordingError(f"{where}: no message record at offset {entry.offset} of the chunk at byte "
                                 f"{entry.chunk_pos}, which the index points to (corrupt index?)")
        sec, nsec = struct.unpack("<II", head["time"])
        (conn_id,) = struct.unpack("<I", head["conn"])
        if sec * 1_000_000_000 + nsec != entry.time or conn_id not in connmap:
            raise RecordingError(f"{where}: the message at offset {entry.offset} of the chunk at byte "
                                 f"{entry.chunk_pos} is not the one its index record names (corrupt index?)")
        if fast is None and first:
            width = bio.tell() - 4 - pos  # the header length's 4 bytes and the header
            tpl = os.pread(bio.fileno(), width, pos)
            if (layout := _message_layout(tpl)) is not None:
                fast = (width, tpl, *layout)
        data = _exactly(bio, min(size, _HEAD_BYTES) if conn_id in head_only else size, where, "message")
        yield connmap[conn_id], entry.time, data


# read message by message below this share of the chunks' bytes (:func:`_share`). Reading and decoding each message
# (images: decode_image; sweeps: decode_cloud and the points' bytes), chunk by chunk against message by message, s,
# on benchmarks/bench_ingest.py's drives (2026-12-18, 2 AVX2 cores):
#   160x120: share 0.034 (thermal, fixes) 0.20 / 0.08; 0.15 (RGB) 0.26 / 0.16; 0.85 (thermal, sweeps) 1.20 /
#            1.14-1.30; 1.0 (thermal, RGB, sweeps) 1.37 / 1.71-1.97
#   640x480: share 0.26 (thermal, fixes, attitudes: pass one) 0.13-0.14 / 0.05; 0.62 (thermal, sweeps) 0.51-0.59 /
#            0.39-0.40; 0.78 (RGB) 0.24 / 0.16-0.17; 1.0 0.70 / 0.54-0.56
# Under a half, one by one was faster in every case; above, it depends on the messages' sizes.
_SPARSE = 0.5


class _Ros1Layout:
    """Where each indexed message of a ROS1 bag starts and how far it reaches (to the next record its chunk indexes,
    or the chunk's end), from the index alone; built once per file."""

    def __init__(self, reader: Rosbag1Reader) -> None:
        # the chunks by file position, and each one's data position and size
        self.chunk_at = chunk_at = np.array(sorted(reader.chunks), np.int64)
        self.span = span = np.array([(reader.chunks[int(c)].datapos, reader.chunks[int(c)].datasize)
                                     for c in chunk_at], np.int64).reshape(-1, 2)
        self.size: dict[int, int] = {}  # connection id -> bytes of its messages
        self.chunks: dict[int, NDArray[np.int64]] = {}  # connection id -> chunks holding its messages (positions)
        if not len(chunk_at):
            self.chunk_bytes: dict[int, int] = {}
            return
        starts: dict[int, NDArray[np.int64]] = {}
        for c in reader.connections:
            ix = np.array(reader.indexes[c.id], np.int64).reshape(-1, 3)
            starts[c.id] = span[np.minimum(np.searchsorted(chunk_at, ix[:, 1]), len(chunk_at) - 1), 0] + ix[:, 2]
            self.chunks[c.id] = np.unique(ix[:, 1])
        every = np.unique(np.concatenate([span.sum(1), *starts.values()]))
        for cid, pos in starts.items():
            nxt = every[np.minimum(np.searchsorted(every, pos, "right"), len(every) - 1)]
            self.size[cid] = int(np.clip(nxt - pos, 0, None).sum())
        self.chunk_bytes = {int(c): int(n) for c, n in zip(chunk_at, span[:, 1])}

    def share(self, conns: list[Connection]) -> float:
        """The share of ``conns``' messages in the bytes of the chunks that hold them."""
        ids = [c.id for c in conns if c.id in self.size]
        if not ids:
            return 1.0
        held = np.unique(np.concatenate([self.chunks[i] for i in ids]))
        total = sum(self.chunk_bytes.get(int(c), 0) for c in held)
        return sum(self.size[i] for i in ids) / total if total else 1.0


def _share(reader: Rosbag1Reader, conns: list[Connection]) -> float:
    """The share of ``conns``' messages in the bytes of the chunks that hold them (:class:`_Ros1Layout`)."""
    return _Ros1Layout(reader).share(conns)


def _ros1_stamps(reader: Rosbag1Reader, conns: list[Connection], where: str, layout: _Ros1Layout | None = None
                 ) -> tuple[list[int], list[int]] | None:
    """Record times and header stamps of every message of ``conns`` (one topic, messages whose first field is a
    std_msgs/Header) in an uncompressed ROS1 bag: the record time from the index, the stamp from the first bytes of
    the message, read with one ``pread`` each and checked all at once: every record header must have the layout of
    the first (op, conn, time fields in the same places; rosbag writes them so), with op "message data", a
    connection of the topic and the time its index record gives. None where any is not (a connection record
    before a message, another writer's field order): the caller then reads message by message, which checks and
    names each record."""
    bio = reader.bio
    if bio is None:
        raise RecordingError(f"{where}: the bag is closed")
    index = np.array([e for c in conns for e in reader.indexes[c.id]], np.int64).reshape(-1, 3)
    if not len(index):
        return [], []
    index = index[np.argsort(index[:, 0], kind="stable")]  # (time, chunk_pos, offset) by time, as messages()
    times = index[:, 0]
    layout = layout or _Ros1Layout(reader)
    chunk_at, span = layout.chunk_at, layout.span
    if not len(chunk_at):
        return None
    k = np.searchsorted(chunk_at, index[:, 1])
    if (k >= len(chunk_at)).any() or (chunk_at[np.minimum(k, len(chunk_at) - 1)] != index[:, 1]).any():
        return None  # an index record names no chunk: message by message names it
    pos, end = span[k, 0] + index[:, 2], span[k, 0] + span[k, 1]
    fd = bio.fileno()
    (head_len,) = struct.unpack("<I", os.pread(fd, 4, int(pos[0])).ljust(4, b"\0"))
    if not 0 < head_len <= 256:
        return None
    width = 4 + head_len + 4 + _HEAD_BYTES  # header length, the header, data length, the Header's seq, sec, nsec
    raw = b"".join(os.pread(fd, width, int(p)).ljust(width, b"\0") for p in pos)
    rec = np.frombuffer(raw, np.uint8).reshape(len(pos), width)
    if (found := _message_layout(bytes(rec[0, :4 + head_len]))) is None:
        return None
    conn_at, time_at, fixed = found
    keep = np.zeros(width, bool)  # the places every record of this layout has the same as the first
    for a, b in fixed:
        keep[a:b] = True

    def u32(col: int) -> NDArray[np.int64]:
        return np.asarray(rec[:, col: col + 4].copy().view("<u4")[:, 0], np.int64)

    same = (rec[:, keep] == rec[0, keep]).all(1)
    conn_ok = np.isin(u32(conn_at), [c.id for c in conns])
    time_ok = u32(time_at) * 1_000_000_000 + u32(time_at + 4) == times
    size = u32(4 + head_len)
    fits = (pos + width <= end) & (pos + 8 + head_len + size <= end) & (size >= _HEAD_BYTES)
    if not (same & conn_ok & time_ok & fits).all():
        return None
    data = 8 + head_len  # the message: seq, then the stamp's sec and nsec
    stamp = u32(data + 4) * 1_000_000_000 + u32(data + 8)
    return times.tolist(), stamp.tolist()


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
        self._direct: dict[int, bool] = {}  # id(rosbag1 reader) -> every chunk uncompressed: read message by message
        self._layouts: dict[int, _Ros1Layout] = {}  # id(rosbag1 reader) -> its messages' extents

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
            for conn, t_rec, raw in self._raw(conns, start_ns, stop_ns, ho, source):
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

    def stamps(self, topic: str) -> tuple[list[int], list[int] | None]:
        """As :meth:`RecordingReader.stamps`; from one uncompressed ROS1 bag, without a message object or a parsed
        record header per message (:func:`_ros1_stamps`)."""
        conns = [c for c in self._reader.connections if c.topic == topic]
        owners = {id(c.owner) for c in conns}
        reader = conns[0].owner if len(owners) == 1 else None
        if (isinstance(reader, Rosbag1Reader) and conns[0].msgtype in HEADER_FIRST
                and self._direct.setdefault(id(reader), _uncompressed(reader))):
            got = _ros1_stamps(reader, conns, ", ".join(p.name for p in self.paths), self._layout(reader))
            if got is not None:
                return got
        return super().stamps(topic)

    def _raw(self, conns: list[Connection], start: int | None, stop: int | None, header_only: set[str],
             source: str) -> Iterator[tuple[Connection, int, bytes]]:
        """``(connection, record time, bytes)`` of ``conns`` merged by time over the files, as rosbags'
        ``AnyReader.messages`` gives them. Where some are header-only, an uncompressed ROS1 file is read message by
        message (:func:`_direct_ros1`), a header-only message's first 12 bytes only: pass one of ingestion reads
        0.18 of a 1.3 GB bag's bytes so, 5x faster. So is one whose wanted messages are under half of the bytes
        of the chunks that hold them (:func:`_share`; the thermal frames and fixes beside the LiDAR and RGB).
        Whole messages of most of the bag come faster chunk by chunk (rosbags): a fresh allocation per message
        makes glibc return memory to the system and fault it back in, 1.5x slower in
        ``benchmarks/bench_ingest.py``'s floor at 160x120."""
        def owner(c: Connection) -> Any:
            return c.owner

        streams: list[Iterator[tuple[Connection, int, bytes]]] = []
        for reader, group in groupby(sorted(conns, key=lambda c: id(owner(c))), key=owner):
            mine = list(group)
            heads = {c.id for c in mine if c.topic in header_only and c.msgtype in HEADER_FIRST}
            if (isinstance(reader, Rosbag1Reader) and self._direct.setdefault(id(reader), _uncompressed(reader))
                    and (heads or self._sparse(reader, mine))):
                streams.append(_direct_ros1(reader, mine, start, stop, heads, source))
            else:
                streams.append(reader.messages(connections=mine, start=start, stop=stop))
        return streams[0] if len(streams) == 1 else heapq.merge(*streams, key=lambda x: x[1])

    def _layout(self, reader: Rosbag1Reader) -> _Ros1Layout:
        """``reader``'s message extents, built once per file."""
        if id(reader) not in self._layouts:
            self._layouts[id(reader)] = _Ros1Layout(reader)
        return self._layouts[id(reader)]

    def _sparse(self, reader: Rosbag1Reader, conns: list[Connection]) -> bool:
        """Whether ``conns`` hold under :data:`_SPARSE` of their chunks' bytes."""
        return self._layout(reader).share(conns) < _SPARSE

    def _deserialize(self, raw: bytes, msgtype: str) -> object:
        try:
            return self._reader.deserialize(raw, msgtype)
        except Exception as exc:
            raise RecordingError(f"{', '.join(p.name for p in self.paths)}: cannot deserialise a {msgtype} "
                                 f"message: {exc}") from exc

    def close(self) -> None:
        self._reader.close()
