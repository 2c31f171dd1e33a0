"""Rig calibration: camera intrinsics, extrinsics and clock offsets (``calib.yaml``).

Time offsets: ``capture_ns = header_stamp_ns + time_offsets_ns[sensor]``, i.e. the value to
add to a sensor's message stamps to obtain the true capture time on the common UTC clock.
A GNSS receiver that stamps in GPS time has an offset of about -18 s (GPS is ahead of UTC).

Extrinsics follow ``T_dest_src``: ``T_thermal_lidar`` maps LiDAR-frame points into the
thermal camera's optical frame; ``T_thermal_gnss`` holds the antenna phase centre (the
lever arm) in the thermal frame. The optional ``T_body_thermal`` places the camera in the
vehicle frame (x forward, y left, z up); ingestion uses it to turn a GNSS track's heading into
camera orientation.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from thermalbench.camera import CameraModel
from thermalbench.errors import CalibError
from thermalbench.fileio import atomic_write_text, read_yaml
from thermalbench.geometry import is_rotation

CALIB_FORMAT = "thermalbench-calib"
CALIB_VERSION = 1
MAX_TIME_OFFSET_NS = 86_400 * 10**9  # a clock offset between two sensors of one rig: at most a day
SENSORS = ("thermal", "rgb", "lidar", "gnss")
EXTRINSICS = ("T_thermal_lidar", "T_thermal_rgb", "T_thermal_gnss")
# The vehicle frame (x forward along the direction of travel, y left, z up) in the thermal frame's
# terms; used to derive orientation from a GNSS track. Optional: a level, forward-looking camera.
_R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
DEFAULT_T_BODY_THERMAL = np.block([[_R_BODY_OPTICAL, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])


@dataclass(frozen=True)
class Calib:
    """Calibration of the thermal rig.

    Attributes:
        thermal, rgb: camera models.
        T_thermal_lidar, T_thermal_rgb, T_thermal_gnss: ``(4, 4)`` extrinsics.
        time_offsets_ns: per sensor, nanoseconds to add to header stamps.
        frame_ids: the ``header.frame_id`` each sensor publishes (informative).
    """

    thermal: CameraModel
    rgb: CameraModel
    T_thermal_lidar: NDArray[np.float64]
    T_thermal_rgb: NDArray[np.float64]
    T_thermal_gnss: NDArray[np.float64]
    time_offsets_ns: dict[str, int]
    frame_ids: dict[str, str] = field(default_factory=dict)
    T_body_thermal: NDArray[np.float64] = field(default_factory=lambda: DEFAULT_T_BODY_THERMAL.copy())

    def to_dict(self) -> dict[str, Any]:
        """The ``calib.yaml`` content as plain Python objects."""
        return {
            "format": CALIB_FORMAT,
            "version": CALIB_VERSION,
            "cameras": {"thermal": self.thermal.to_dict(), "rgb": self.rgb.to_dict()},
            "extrinsics": {name: np.asarray(getattr(self, name)).round(12).tolist()
                           for name in (*EXTRINSICS, "T_body_thermal")},
            "time_offsets_ns": {k: int(self.time_offsets_ns[k]) for k in SENSORS},
            "frame_ids": dict(self.frame_ids),
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write ``calib.yaml`` atomically."""
        text = "# thermalbench rig calibration; see docs/dataset-format.md\n"
        text += yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=120)
        atomic_write_text(Path(path), text)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calib:
        """Read and validate ``calib.yaml``.

        Raises:
            CalibError: naming the file and the key that is missing or invalid.
        """
        path = Path(path)
        return cls.from_dict(read_yaml(path, CalibError), source=str(path))

    @classmethod
    def from_dict(cls, data: Any, source: str = "calib") -> Calib:
        """Validate the parsed YAML mapping ``data``; errors name ``source`` and the key."""

        def need(mapping: Any, key: str, where: str) -> Any:
            if not isinstance(mapping, dict):
                raise CalibError(f"{source}: '{where}' must be a mapping")
            if key not in mapping:
                raise CalibError(f"{source}: missing key '{where + '.' if where else ''}{key}'")
            return mapping[key]

        if not isinstance(data, dict):
            raise CalibError(f"{source}: calibration must be a YAML mapping")
        fmt = data.get("format")
        if fmt != CALIB_FORMAT:
            raise CalibError(f"{source}: 'format' must be {CALIB_FORMAT!r}, got {fmt!r}")
        ver = need(data, "version", "")
        if ver != CALIB_VERSION:
            raise CalibError(f"{source}: unsupported calibration version {ver!r} (this tool reads {CALIB_VERSION})")
        cams = need(data, "cameras", "")
        models = {}
        for name in ("thermal", "rgb"):
            cam = need(cams, name, "cameras")
            where = f"cameras.{name}"
            try:
                intr = [float(x) for x in need(cam, "intrinsics", where)]
                if len(intr) != 4:
                    raise CalibError(f"{source}: '{where}.intrinsics' needs 4 values [fx, fy, cx, cy]")
                models[name] = CameraModel(
                    int(need(cam, "width", where)), int(need(cam, "height", where)), intr[0], intr[1], intr[2], intr[3],
                    distortion_model=str(need(cam, "distortion_model", where)),
                    distortion=tuple(float(x) for x in need(cam, "distortion", where)),
                )
            except CalibError as exc:
                if str(exc).startswith(source):
                    raise
                raise CalibError(f"{source}: '{where}': {exc}") from exc
            except (TypeError, ValueError, OverflowError) as exc:
                raise CalibError(f"{source}: '{where}' holds a non-numeric value: {exc}") from exc
            m = models[name]
            if not (0 < m.width <= 16384 and 0 < m.height <= 16384):
                raise CalibError(f"{source}: '{where}' width and height must be in 1..16384, got {m.width}x{m.height}")
            if not all(np.isfinite([m.fx, m.fy, m.cx, m.cy, *m.distortion])) or m.fx <= 0 or m.fy <= 0:
                raise CalibError(f"{source}: '{where}.intrinsics' must be finite with fx, fy > 0")
        ext = need(data, "extrinsics", "")
        mats = {}
        for name in (*EXTRINSICS, "T_body_thermal"):
            if name == "T_body_thermal" and name not in ext:
                mats[name] = DEFAULT_T_BODY_THERMAL.copy()
                continue
            raw = need(ext, name, "extrinsics")
            try:
                T = np.asarray(raw, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise CalibError(f"{source}: 'extrinsics.{name}' is not a numeric 4x4 matrix") from exc
            if T.shape != (4, 4):
                raise CalibError(f"{source}: 'extrinsics.{name}' must be 4x4, got shape {T.shape}")
            if not np.allclose(T[3], [0, 0, 0, 1]):
                raise CalibError(f"{source}: 'extrinsics.{name}' last row must be [0, 0, 0, 1]")
            if not is_rotation(T[:3, :3], tol=1e-6):
                raise CalibError(f"{source}: 'extrinsics.{name}' rotation is not orthonormal with det +1")
            if not np.all(np.isfinite(T)) or np.abs(T[:3, 3]).max() > 1000:
                raise CalibError(f"{source}: 'extrinsics.{name}' must be finite with a translation within ±1000 m")
            mats[name] = T
        offs = need(data, "time_offsets_ns", "")
        offsets = {}
        for name in SENSORS:
            val = need(offs, name, "time_offsets_ns")
            if isinstance(val, bool) or not isinstance(val, int):
                raise CalibError(f"{source}: 'time_offsets_ns.{name}' must be an integer (nanoseconds), got {val!r}")
            if abs(val) > MAX_TIME_OFFSET_NS:
                raise CalibError(f"{source}: 'time_offsets_ns.{name}' is {val:g} ns, beyond the ±1 day a clock offset "
                                 "between two sensors of one rig can be")
            offsets[name] = int(val)
        frame_ids = data.get("frame_ids") or {}
        if not isinstance(frame_ids, dict):
            raise CalibError(f"{source}: 'frame_ids' must be a mapping")
        return cls(models["thermal"], models["rgb"], mats["T_thermal_lidar"], mats["T_thermal_rgb"],
                   mats["T_thermal_gnss"], offsets, {str(k): str(v) for k, v in frame_ids.items()},
                   mats["T_body_thermal"])
