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
    rgb: CameraModel | None  # None: a rig without an RGB camera
    T_thermal_lidar: NDArray[np.float64] | None  # None: a rig without a LiDAR
    T_thermal_rgb: NDArray[np.float64] | None  # given with ``rgb``
    T_thermal_gnss: NDArray[np.float64]
    time_offsets_ns: dict[str, int]
    frame_ids: dict[str, str] = field(default_factory=dict)
    T_body_thermal: NDArray[np.float64] = field(default_factory=lambda: DEFAULT_T_BODY_THERMAL.copy())

    def to_dict(self) -> dict[str, Any]:
        """The ``calib.yaml`` content as plain Python objects (an absent RGB camera or LiDAR left out)."""
        cams = {"thermal": self.thermal.to_dict()} | ({"rgb": self.rgb.to_dict()} if self.rgb is not None else {})
        return {
            "format": CALIB_FORMAT,
            "version": CALIB_VERSION,
            "cameras": cams,
            "extrinsics": {name: np.asarray(getattr(self, name)).round(12).tolist()
                           for name in (*EXTRINSICS, "T_body_thermal") if getattr(self, name) is not None},
            "time_offsets_ns": {k: int(self.time_offsets_ns.get(k, 0)) for k in SENSORS},
            "frame_ids": dict(self.frame_ids),
        }

    def require_rgb(self, what: str) -> tuple[CameraModel, NDArray[np.float64]]:
        """The RGB camera and ``T_thermal_rgb``, which ``what`` needs.

        Raises:
            CalibError: the rig's calibration has no RGB camera.
        """
        if self.rgb is None or self.T_thermal_rgb is None:
            raise CalibError(f"{what} needs the RGB camera, and the calibration has no cameras.rgb (with "
                             "extrinsics.T_thermal_rgb)")
        return self.rgb, self.T_thermal_rgb

    def require_lidar(self, what: str) -> NDArray[np.float64]:
        """``T_thermal_lidar``, which ``what`` needs.

        Raises:
            CalibError: the rig's calibration has no LiDAR.
        """
        if self.T_thermal_lidar is None:
            raise CalibError(f"{what} needs the LiDAR, and the calibration has no extrinsics.T_thermal_lidar")
        return self.T_thermal_lidar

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
        return cls.from_dict(read_yaml(path, CalibError), source=str(path), base=path.parent)

    @classmethod
    def from_dict(cls, data: Any, source: str = "calib", base: Path | None = None) -> Calib:
        """Validate the parsed YAML mapping ``data``; every problem is collected and reported in one
        :class:`CalibError` naming ``source`` and each key. ``base``: the folder ``camera_info`` paths are
        relative to (the calibration file's)."""
        problems: list[str] = []
        if not isinstance(data, dict):
            raise CalibError(f"{source}: calibration must be a YAML mapping (thermalbench dump-config calib writes a "
                             "template)")
        unknown = sorted(str(k) for k in set(data) - TOP_KEYS)
        if unknown:
            problems.append(f"unknown key(s) {', '.join(unknown)} (a calibration has {', '.join(sorted(TOP_KEYS))})")
        if data.get("format") != CALIB_FORMAT:
            problems.append(f"'format' must be {CALIB_FORMAT!r}, got {data.get('format')!r}")
        if data.get("version") != CALIB_VERSION:
            problems.append(f"'version' must be {CALIB_VERSION} (the calibration version this tool reads), got "
                            f"{data.get('version')!r}")
        cams = data.get("cameras")
        models: dict[str, CameraModel | None] = {"thermal": None, "rgb": None}
        if not isinstance(cams, dict):
            problems.append("missing key 'cameras' (a mapping with 'thermal' and, for a rig with one, 'rgb')")
        else:
            extra = sorted(str(k) for k in set(cams) - {"thermal", "rgb"})
            if extra:
                problems.append(f"unknown camera(s) {', '.join(extra)} under 'cameras' (thermal, rgb)")
            if "thermal" not in cams:
                problems.append("missing key 'cameras.thermal'")
            for name in ("thermal", "rgb"):
                if cams.get(name) is not None:
                    models[name] = _camera(cams[name], f"cameras.{name}", base, problems)
        ext = data.get("extrinsics")
        if not isinstance(ext, dict):
            problems.append("missing key 'extrinsics' (a mapping with at least 'T_thermal_gnss')")
            ext = {}
        extra = sorted(str(k) for k in set(ext) - {*EXTRINSICS, "T_body_thermal"})
        if extra:
            problems.append(f"unknown extrinsic(s) {', '.join(extra)} ({', '.join((*EXTRINSICS, 'T_body_thermal'))})")
        mats: dict[str, NDArray[np.float64] | None] = {}
        for name in (*EXTRINSICS, "T_body_thermal"):
            if ext.get(name) is None:
                mats[name] = None
                if name == "T_thermal_gnss":
                    problems.append("missing key 'extrinsics.T_thermal_gnss' (the GNSS antenna in the thermal frame: "
                                    "the lever arm)")
                continue
            mats[name] = _transform(ext[name], f"extrinsics.{name}", problems)
        if cams is not None and isinstance(cams, dict) and cams.get("rgb") is not None and ext.get("T_thermal_rgb") is None:
            problems.append("missing key 'extrinsics.T_thermal_rgb' (cameras.rgb is given)")
        offs = data.get("time_offsets_ns", {})
        offsets = dict.fromkeys(SENSORS, 0)
        if not isinstance(offs, dict):
            problems.append("'time_offsets_ns' must map sensors to integer nanoseconds")
            offs = {}
        extra = sorted(str(k) for k in set(offs) - set(SENSORS))
        if extra:
            problems.append(f"unknown sensor(s) {', '.join(extra)} under 'time_offsets_ns' ({', '.join(SENSORS)})")
        for name in SENSORS:
            val = offs.get(name, 0)
            if isinstance(val, bool) or not isinstance(val, int):
                problems.append(f"'time_offsets_ns.{name}' must be an integer (nanoseconds), got {val!r}")
            elif abs(val) > MAX_TIME_OFFSET_NS:
                problems.append(f"'time_offsets_ns.{name}' is {val:g} ns, beyond the ±1 day a clock offset between "
                                "two sensors of one rig can be")
            else:
                offsets[name] = int(val)
        frame_ids = data.get("frame_ids") or {}
        if not isinstance(frame_ids, dict):
            problems.append("'frame_ids' must be a mapping")
            frame_ids = {}
        if problems:
            head = f"{source}: {len(problems)} problems: " if len(problems) > 1 else f"{source}: "
            raise CalibError(head + "; ".join(problems) + (" (thermalbench dump-config calib writes a commented "
                                                           "template)" if len(problems) > 1 else ""))
        thermal, gnss = models["thermal"], mats["T_thermal_gnss"]
        if thermal is None or gnss is None:  # each absence is a problem above
            raise CalibError(f"{source}: missing 'cameras.thermal' or 'extrinsics.T_thermal_gnss'")
        return cls(thermal, models["rgb"], mats["T_thermal_lidar"], mats["T_thermal_rgb"],
                   gnss, offsets, {str(k): str(v) for k, v in frame_ids.items()},
                   mats["T_body_thermal"] if mats["T_body_thermal"] is not None else DEFAULT_T_BODY_THERMAL.copy())


TOP_KEYS = {"format", "version", "cameras", "extrinsics", "time_offsets_ns", "frame_ids"}
ROS_KEYS = {"image_width", "image_height", "camera_matrix", "distortion_model", "distortion_coefficients",
            "camera_name", "rectification_matrix", "projection_matrix"}


def _camera(block: Any, where: str, base: Path | None, problems: list[str]) -> CameraModel | None:
    """A camera block: ours (``width``, ``height``, ``intrinsics``, ``distortion_model``, ``distortion``), a ROS
    ``camera_info`` mapping inline, or ``{camera_info: FILE}`` (a ROS camera calibration YAML, as
    ``camera_calibration`` and ``kalibr``'s exporters write it; relative to the calibration file)."""
    if isinstance(block, dict) and set(block) == {"camera_info"}:
        if not isinstance(block["camera_info"], str):
            problems.append(f"'{where}.camera_info' must be the path of a ROS camera_info YAML")
            return None
        path = Path(block["camera_info"])
        path = path if path.is_absolute() or base is None else base / path
        try:
            block = read_yaml(path, CalibError)
        except CalibError as exc:
            problems.append(f"'{where}.camera_info': {exc}")
            return None
        where = f"{where}.camera_info ({path.name})"
        if not isinstance(block, dict) or not {"image_width", "camera_matrix"} <= set(block):
            problems.append(f"'{where}' is not a ROS camera_info YAML (image_width, image_height, camera_matrix, "
                            "distortion_model, distortion_coefficients)")
            return None
    if not isinstance(block, dict):
        problems.append(f"'{where}' must be a mapping")
        return None
    if "camera_matrix" in block or "image_width" in block:
        return _ros_camera(block, where, problems)
    allowed = {"width", "height", "model", "intrinsics", "distortion_model", "distortion"}
    extra = sorted(str(k) for k in set(block) - allowed)
    if extra:
        problems.append(f"unknown key(s) {', '.join(f'{where}.{k}' for k in extra)} (a camera has "
                        f"{', '.join(sorted(allowed))}, or is a ROS camera_info)")
    missing = [k for k in ("width", "height", "intrinsics") if block.get(k) is None]
    if missing:
        problems.append(f"missing key(s) {', '.join(f'{where}.{k}' for k in missing)}")
        return None
    w, h, intr = block["width"], block["height"], block["intrinsics"]
    model = block.get("distortion_model", "none")
    dist = block.get("distortion", [])
    return _model(w, h, intr, model, dist, where, problems)


def _ros_camera(block: dict[str, Any], where: str, problems: list[str]) -> CameraModel | None:
    """A ROS ``camera_info`` YAML: ``camera_matrix.data`` is the row-major 3x3 K, ``distortion_coefficients.data``
    the plumb_bob k1 k2 p1 p2 k3."""
    missing = [k for k in ("image_width", "image_height", "camera_matrix") if k not in block]
    if missing:
        problems.append(f"'{where}' (ROS camera_info) lacks {', '.join(missing)}")
        return None
    K = block["camera_matrix"].get("data") if isinstance(block["camera_matrix"], dict) else None
    if not (isinstance(K, list) and len(K) == 9):
        problems.append(f"'{where}.camera_matrix.data' must hold the 9 values of K (row-major)")
        return None
    model = str(block.get("distortion_model") or "none")
    coeffs = block.get("distortion_coefficients") or {}
    dist = coeffs.get("data", []) if isinstance(coeffs, dict) else coeffs
    if isinstance(dist, list) and model == "plumb_bob" and len(dist) < 5:
        dist = list(dist) + [0.0] * (5 - len(dist))  # ROS drivers may write k1 k2 p1 p2 only
    if model == "plumb_bob" and isinstance(dist, list) and not any(dist):
        model, dist = "none", []
    return _model(block["image_width"], block["image_height"], [K[0], K[4], K[2], K[5]], model, dist, where, problems)


def _model(w: Any, h: Any, intr: Any, model: Any, dist: Any, where: str, problems: list[str]) -> CameraModel | None:
    if isinstance(w, bool) or isinstance(h, bool) or not isinstance(w, int) or not isinstance(h, int):
        problems.append(f"'{where}' width and height must be integers (pixels), got {w!r} and {h!r}")
        return None
    if not (0 < w <= 16384 and 0 < h <= 16384):
        problems.append(f"'{where}' width and height must be in 1..16384, got {w}x{h}")
        return None
    nums = intr if isinstance(intr, list) else None
    if nums is None or len(nums) != 4 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in nums):
        problems.append(f"'{where}.intrinsics' needs 4 numbers [fx, fy, cx, cy] in pixels, got {intr!r}")
        return None
    if not isinstance(dist, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in dist):
        problems.append(f"'{where}.distortion' must be a list of numbers, got {dist!r}")
        return None
    try:
        fx, fy, cx, cy = (float(x) for x in nums)
        cam = CameraModel(w, h, fx, fy, cx, cy, distortion_model=str(model), distortion=tuple(float(x) for x in dist))
    except CalibError as exc:
        problems.append(f"'{where}': {exc}")
        return None
    if not all(np.isfinite([cam.cx, cam.cy, *cam.distortion])):
        problems.append(f"'{where}.intrinsics' must be finite")
        return None
    return cam


def _transform(raw: Any, where: str, problems: list[str]) -> NDArray[np.float64] | None:
    try:
        T = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        problems.append(f"'{where}' is not a numeric 4x4 matrix")
        return None
    if T.shape != (4, 4):
        problems.append(f"'{where}' must be 4x4, got shape {T.shape}")
    elif not np.all(np.isfinite(T)) or np.abs(T[:3, 3]).max() > 1000:
        problems.append(f"'{where}' must be finite with a translation within ±1000 m")
    elif not np.allclose(T[3], [0, 0, 0, 1]):
        problems.append(f"'{where}' last row must be [0, 0, 0, 1]")
    elif not is_rotation(T[:3, :3], tol=1e-6):
        problems.append(f"'{where}' rotation is not orthonormal with det +1")
    else:
        return T
    return None


TEMPLATE = """\
# thermalbench rig calibration (docs/dataset-format.md). Fill in the thermal camera, the GNSS lever arm and the
# clock offsets; a rig without an RGB camera or a LiDAR leaves those blocks out (commented here). Check it with
# `thermalbench ingest ... --calib calib.yaml` or in Python: thermalbench.calib.Calib.load("calib.yaml").
format: thermalbench-calib
version: 1
cameras:
  thermal:
    # either ours: the image size, pinhole intrinsics in pixels and the lens distortion ...
    width: null                  # e.g. 640 (pixels)
    height: null                 # e.g. 480
    intrinsics: null             # [fx, fy, cx, cy] in pixels, e.g. [410.0, 410.0, 319.5, 239.5]
    distortion_model: none       # none, or plumb_bob (OpenCV's k1 k2 p1 p2 k3)
    distortion: []               # plumb_bob: [k1, k2, p1, p2, k3]
    # ... or, instead of the five keys above, a ROS camera calibration YAML (camera_calibration, kalibr):
    # camera_info: thermal_camera_info.yaml   (relative to this file)
  # rgb:                         # only for a rig with an RGB camera (the same keys, or camera_info: FILE)
  #   width: 640
  #   height: 480
  #   intrinsics: [380.0, 380.0, 320.0, 240.0]
  #   distortion_model: none
  #   distortion: []
extrinsics:                      # T_dest_src, 4x4, metres: p_thermal = T_thermal_x @ p_x (thermal optical frame:
                                 # x right, y down, z forward)
  T_thermal_gnss:                # the GNSS antenna phase centre in the thermal frame (the lever arm)
  - [1.0, 0.0, 0.0, 0.0]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  # T_thermal_lidar: [[...], [...], [...], [0, 0, 0, 1]]   only for a rig with a LiDAR
  # T_thermal_rgb: [[...], [...], [...], [0, 0, 0, 1]]     only with cameras.rgb
  # T_body_thermal: the camera in the vehicle frame (x forward, y left, z up); default: level, looking forward
time_offsets_ns:                 # added to each sensor's header stamps to get UTC (GPS-time receivers: -18 s)
  thermal: 0
  gnss: 0
  # rgb: 0
  # lidar: 0
frame_ids: {}                    # informative: the header.frame_id each sensor publishes
"""
