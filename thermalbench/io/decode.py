"""Message payloads to arrays: images, point clouds and GNSS fixes.

Every decoder takes a :class:`~thermalbench.io.base.RawMessage` and raises
:class:`~thermalbench.errors.RecordingError` naming the topic and the problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import RecordingError
from thermalbench.io.base import RawMessage
from thermalbench.io.frames import FRAME_MSGTYPE, FrameFile
from thermalbench.io.gpx import GPX_MSGTYPE
from thermalbench.io.nmea import NMEA_FIX, NMEA_HEADING

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CLOUD = "sensor_msgs/msg/PointCloud2"
FIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
IMAGE_TYPES = (IMAGE, COMPRESSED, FRAME_MSGTYPE)
FIX_TYPES = (FIX, GPX_MSGTYPE, NMEA_FIX)
COVARIANCE_TYPE_DIAGONAL_KNOWN = 2  # sensor_msgs/NavSatFix
ATTITUDE_TYPES = (IMU, NMEA_HEADING)  # a full orientation, or a dual-antenna receiver's heading only

# encoding -> (numpy dtype, channels, conversion to the output layout)
_ENCODINGS: dict[str, tuple[str, int, int | None]] = {
    "mono16": ("u2", 1, None), "16uc1": ("u2", 1, None), "mono8": ("u1", 1, None), "8uc1": ("u1", 1, None),
    "rgb8": ("u1", 3, None), "bgr8": ("u1", 3, cv2.COLOR_BGR2RGB), "bgra8": ("u1", 4, cv2.COLOR_BGRA2RGB),
    "rgba8": ("u1", 4, cv2.COLOR_RGBA2RGB), "8uc3": ("u1", 3, None),
}
# PointField datatype -> numpy type
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
TIME_FIELDS = ("timestamp", "time", "t", "offset_time", "time_stamp")


def header_ns(msg: Any) -> int:
    """``header.stamp`` as int64 nanoseconds."""
    st = msg.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def decode_image(m: RawMessage) -> tuple[int, NDArray[Any]]:
    """Header stamp (ns) and the image: ``(H, W)`` uint16/uint8 for mono, ``(H, W, 3)`` uint8 RGB for colour."""
    if m.msgtype == FRAME_MSGTYPE:
        return _decode_frame_file(m.msg)
    msg = m.msg
    stamp = header_ns(msg)
    if m.msgtype == COMPRESSED:
        buf = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise RecordingError(f"{m.topic}: CompressedImage ({msg.format!r}) does not decode")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
        return stamp, img
    if m.msgtype != IMAGE:
        raise RecordingError(f"{m.topic}: {m.msgtype} is not an image type")
    enc = str(msg.encoding).lower()
    if enc not in _ENCODINGS:
        raise RecordingError(f"{m.topic}: unsupported image encoding {msg.encoding!r} "
                             f"(supported: {', '.join(sorted(_ENCODINGS))})")
    kind, ch, conv = _ENCODINGS[enc]
    itemsize = np.dtype(kind).itemsize
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * ch * itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < step * (h - 1) + row:
        raise RecordingError(f"{m.topic}: image {w}x{h} {enc} needs {row} bytes per row and {step * h} in all; "
                             f"message has step {step} and {data.size} bytes")
    rows = np.lib.stride_tricks.as_strided(data, shape=(h, row), strides=(step, 1))
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    img = np.ascontiguousarray(rows).view(dtype).reshape((h, w, ch) if ch > 1 else (h, w))
    img = img.astype(np.dtype(kind).newbyteorder("="), copy=False)
    if conv is not None:
        img = cv2.cvtColor(img, conv)
    return stamp, img


def _decode_frame_file(fr: FrameFile) -> tuple[int, NDArray[Any]]:
    if fr.path.suffix.lower() == ".raw":
        dtype = np.dtype(">u2" if fr.byte_order == "big" else "<u2")
        data = np.fromfile(fr.path, dtype=dtype)
        if data.size != fr.width * fr.height:
            raise RecordingError(f"{fr.path}: {data.size} values, expected {fr.width}x{fr.height}")
        return fr.stamp_ns, data.reshape(fr.height, fr.width).astype(np.uint16)
    img = cv2.imread(str(fr.path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordingError(f"{fr.path}: cannot read the frame")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return fr.stamp_ns, img


@dataclass(frozen=True)
class Cloud:
    """A decoded sweep: ``points (N, 6)`` float32 [x y z intensity ring t], ``t`` in seconds after
    the header stamp (0 when the cloud has no per-point time), and what was dropped: points without a return
    (a NaN coordinate, as organised clouds mark them) and points with a return but a NaN or infinite intensity,
    ring or per-point time (a broken driver: ingestion warns of these)."""

    stamp_ns: int
    points: NDArray[np.float32]
    has_time: bool
    dropped_nan: int
    dropped_bad: int = 0


def decode_cloud(m: RawMessage) -> Cloud:
    """Decode a ``PointCloud2`` of any field layout, datatype, endianness and point step."""
    if m.msgtype != CLOUD:
        raise RecordingError(f"{m.topic}: {m.msgtype} is not sensor_msgs/PointCloud2")
    msg = m.msg
    stamp = header_ns(msg)
    fields = {f.name: f for f in msg.fields}
    for need in ("x", "y", "z"):
        if need not in fields:
            raise RecordingError(f"{m.topic}: PointCloud2 has no field {need!r} (fields: {', '.join(fields)})")
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _FIELD_TYPES:
            raise RecordingError(f"{m.topic}: field {f.name!r} has unknown datatype {f.datatype}")
        if f.count != 1:
            continue
        names.append(f.name)
        formats.append(endian + _FIELD_TYPES[f.datatype])
        offsets.append(int(f.offset))
    step = int(msg.point_step)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    n = int(msg.width) * int(msg.height)
    data = np.asarray(msg.data, dtype=np.uint8)
    row_step = int(msg.row_step) or step * int(msg.width)
    need_bytes = row_step * (int(msg.height) - 1) + step * int(msg.width) if n else 0
    if data.size < need_bytes or step <= 0:
        raise RecordingError(f"{m.topic}: PointCloud2 of {n} points needs {need_bytes} bytes, has {data.size}")
    if n == 0:
        return Cloud(stamp, np.zeros((0, 6), np.float32), False, 0)
    if row_step == step * int(msg.width):
        pts = np.frombuffer(data, dtype=dt, count=n)  # a view: no copy of the payload
    else:  # padded rows
        rows = [np.frombuffer(data[r * row_step: r * row_step + step * int(msg.width)], dtype=dt)
                for r in range(int(msg.height))]
        pts = np.concatenate(rows)
    out = np.zeros((n, 6), np.float32)
    out[:, 0], out[:, 1], out[:, 2] = pts["x"], pts["y"], pts["z"]
    if "intensity" in fields:
        out[:, 3] = pts["intensity"]
    if "ring" in fields:
        out[:, 4] = pts["ring"]
    tname = next((t for t in TIME_FIELDS if t in names), None)
    if tname is not None:
        out[:, 5] = _relative_seconds(pts[tname], _FIELD_TYPES[fields[tname].datatype], stamp)
    finite = _rows_finite(out)
    kept = out if finite.all() else np.compress(finite, out, axis=0)  # compress: ~4x faster than out[finite]
    returns = int(_rows_finite(out[:, :3]).sum()) if len(kept) < n else n
    return Cloud(stamp, kept, tname is not None, n - returns, returns - len(kept))


def _rows_finite(a: NDArray[np.float32]) -> NDArray[np.bool_]:
    """``(N,)``: whether every value of each row of ``a (N, C)`` is finite; column by column, which is 6x faster
    than ``np.isfinite(a).all(axis=1)`` (a reduction along a short axis) on a 28,800-point sweep."""
    finite = np.isfinite(a[:, 0])
    for c in range(1, a.shape[1]):
        finite &= np.isfinite(a[:, c])
    return finite


MAX_POINT_DT_S = 1.0  # a point's time within its sweep: a 10 Hz sweep spans 0.1 s; beyond 1 s it is no time


def sane_point_times(t: NDArray[Any]) -> NDArray[np.float64]:
    """Per-point times in seconds after the sweep's stamp, NaN (no time) where not finite or further than
    :data:`MAX_POINT_DT_S` from it: garbage bytes in a payload cannot move a sweep's stamp or its deskew."""
    out: NDArray[np.float64] = np.array(t, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        out[~(np.abs(out) <= MAX_POINT_DT_S)] = np.nan
    return out


def _relative_seconds(t: NDArray[Any], kind: str, stamp_ns: int) -> NDArray[np.float64]:
    """Per-point times to seconds after the header stamp, whatever the driver's convention
    (:func:`sane_point_times`: NaN where it is none).

    Floats above 1e8 are absolute seconds (RoboSense, Velodyne), below it relative seconds;
    integers above 1e15 are absolute nanoseconds, below it relative nanoseconds (Ouster, Livox).
    """
    if kind.startswith("f"):
        t = t.astype(np.float64)
        with np.errstate(invalid="ignore", over="ignore"):
            # the convention from the median of a sample of the finite times: one garbage value cannot flip it
            sample = t[:: max(1, len(t) // 256)]
            sample = np.abs(sample[np.isfinite(sample)])
            if len(sample) and float(np.median(sample)) > 1e8:
                sec, nsec = divmod(stamp_ns, 1_000_000_000)
                return sane_point_times((t - sec) - nsec * 1e-9)
        return sane_point_times(t)
    ti = t.astype(np.int64)
    if len(ti) and float(np.median(np.abs(ti[:: max(1, len(ti) // 256)]))) > 1e15:
        return sane_point_times((ti - stamp_ns).astype(np.float64) * 1e-9)
    return sane_point_times(ti.astype(np.float64) * 1e-9)


@dataclass(frozen=True)
class Fix:
    """A GNSS fix: header stamp, NavSatFix status (-1..2), WGS84 position and covariance (m^2)."""

    stamp_ns: int
    status: int
    lat: float
    lon: float
    alt: float
    cov: NDArray[np.float64]
    cov_type: int
    # the receiver said nothing of its accuracy and the status is all there is (an NMEA GGA without a GST): the
    # gate lets it pass on its status (gnss.nmea_min_status_without_accuracy)
    quality_only: bool = False


def decode_fix(m: RawMessage) -> Fix:
    if m.msgtype == GPX_MSGTYPE:
        g = m.msg
        return Fix(g.stamp_ns, 0, g.latitude, g.longitude, g.altitude, np.full(9, np.nan), 0)
    if m.msgtype == NMEA_FIX:  # GGA: the quality mapped to a status (thermalbench.io.nmea); GST's sigmas, if any
        n = m.msg
        s_lat, s_lon, s_alt = n.std_m
        if s_lat > 0 and s_lon > 0:  # ENU, as a NavSatFix's: east (longitude), north (latitude), up
            cov = np.diag([s_lon**2, s_lat**2, s_alt**2 if s_alt > 0 else np.nan]).reshape(9)
            return Fix(n.stamp_ns, n.status, n.latitude, n.longitude, n.altitude, cov, COVARIANCE_TYPE_DIAGONAL_KNOWN)
        return Fix(n.stamp_ns, n.status, n.latitude, n.longitude, n.altitude, np.full(9, np.nan), 0, quality_only=True)
    if m.msgtype != FIX:
        raise RecordingError(f"{m.topic}: {m.msgtype} is not sensor_msgs/NavSatFix")
    msg = m.msg
    cov = np.asarray(msg.position_covariance, dtype=np.float64).reshape(9)
    return Fix(header_ns(msg), int(msg.status.status), float(msg.latitude), float(msg.longitude),
               float(msg.altitude), cov, int(msg.position_covariance_type))


@dataclass(frozen=True)
class Attitude:
    """An orientation measurement: header stamp, quaternion ``(x, y, z, w)`` of the vehicle frame in
    ENU, and its 1-sigma (rad) roll, pitch, yaw from the covariance (NaN if unknown). ``heading_only``: the
    yaw alone is measured (a dual-antenna receiver's true heading); roll and pitch are not."""

    stamp_ns: int
    q_xyzw: NDArray[np.float64]
    std_rad: NDArray[np.float64]
    heading_only: bool = False


def has_orientation(msg: Any) -> bool:
    """REP 145: ``orientation_covariance[0] == -1`` means the message carries no orientation."""
    return float(np.asarray(msg.orientation_covariance, np.float64).reshape(9)[0]) != -1.0


def decode_attitude(m: RawMessage) -> Attitude:
    if m.msgtype == NMEA_HEADING:  # clockwise from north -> the ENU yaw of the vehicle's x axis
        yaw = np.radians(90.0 - float(m.msg.heading_deg))
        q = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
        return Attitude(int(m.msg.stamp_ns), q, np.full(3, np.nan), heading_only=True)
    if m.msgtype != IMU:
        raise RecordingError(f"{m.topic}: {m.msgtype} is not sensor_msgs/Imu")
    msg = m.msg
    if not has_orientation(msg):
        raise RecordingError(f"{m.topic}: the Imu messages carry no orientation (covariance[0] = -1)")
    # scalar math on the four components and the covariance's diagonal: numpy's per-call cost on arrays this
    # small was most of the decoding (20 -> 9 us a deserialised message)
    o = msg.orientation
    xyzw = (float(o.x), float(o.y), float(o.z), float(o.w))
    norm = math.hypot(*xyzw)
    if not math.isfinite(norm) or norm < 0.5:
        raise RecordingError(f"{m.topic}: invalid orientation quaternion {list(xyzw)}")
    cov = [float(v) for v in np.asarray(msg.orientation_covariance, np.float64).reshape(9)]
    std = [math.sqrt(max(cov[i], 0.0)) for i in (0, 4, 8)] if all(map(math.isfinite, cov)) else [math.nan] * 3
    return Attitude(header_ns(msg), np.array([c / norm for c in xyzw]), np.array(std))
