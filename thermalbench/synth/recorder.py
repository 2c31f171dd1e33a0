"""Write the rig's messages into a real recording: ROS1 bag, rosbag2 folder (sqlite3) or bare MCAP.

Messages are built with rosbags' typestores (ROS1 Noetic or ROS2 Humble definitions), so
every reader that understands those message types reads the result.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from thermalbench.errors import SynthError

MSGTYPE_IMAGE = "sensor_msgs/msg/Image"
MSGTYPE_CLOUD = "sensor_msgs/msg/PointCloud2"
MSGTYPE_FIX = "sensor_msgs/msg/NavSatFix"
MSGTYPE_IMU = "sensor_msgs/msg/Imu"


def recording_path(out: Path, fmt: str) -> Path:
    """Where ``synth`` puts the recording of format ``fmt`` inside ``out``."""
    return out / {"ros1": "recording.bag", "ros2": "recording", "mcap": "recording.mcap"}[fmt]


class Recorder:
    """A writer for one recording; ``write`` takes messages in record-time order.

    Args:
        fmt: ``ros1``, ``ros2`` (sqlite3 storage) or ``mcap`` (a bare ``.mcap`` file).
        path: the final path; the writer works under a temporary name and :meth:`finish`
            renames it, so an interrupted run never leaves a recording that looks complete.
    """

    def __init__(self, fmt: str, path: Path) -> None:
        self.fmt = fmt
        self.path = path
        self.ros1 = fmt == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = path.parent / f".{path.name}.partial"
        self._cleanup_tmp()
        if self.ros1:
            self.writer: Any = Ros1Writer(self.tmp)
        else:
            plugin = StoragePlugin.SQLITE3 if fmt == "ros2" else StoragePlugin.MCAP
            self.writer = Ros2Writer(self.tmp, version=9, storage_plugin=plugin)
        self.writer.open()
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        T = self.ts.types
        self.Header, self.Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
        self.Image, self.Cloud, self.Field = T[MSGTYPE_IMAGE], T[MSGTYPE_CLOUD], T["sensor_msgs/msg/PointField"]
        self.Fix, self.FixStatus = T[MSGTYPE_FIX], T["sensor_msgs/msg/NavSatStatus"]
        self.Imu, self.Quat, self.Vec3 = T[MSGTYPE_IMU], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]

    def _cleanup_tmp(self) -> None:
        if self.tmp.is_dir():
            shutil.rmtree(self.tmp)
        elif self.tmp.exists():
            self.tmp.unlink()

    def add_topic(self, topic: str, msgtype: str) -> None:
        self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        self.counts[topic] = 0
        self._seq[topic] = 0

    # ------------------------------------------------------------ messages
    def header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        stamp = self.Time(sec=sec, nanosec=nsec)
        if self.ros1:
            seq = self._seq[topic]
            self._seq[topic] = seq + 1
            return self.Header(seq=seq, stamp=stamp, frame_id=frame_id)
        return self.Header(stamp=stamp, frame_id=frame_id)

    def image(self, topic: str, stamp_ns: int, frame_id: str, img: NDArray[Any], encoding: str) -> Any:
        h, w = img.shape[:2]
        data = np.ascontiguousarray(img).view(np.uint8).reshape(-1)
        return self.Image(header=self.header(topic, stamp_ns, frame_id), height=h, width=w, encoding=encoding,
                          is_bigendian=0, step=data.size // h, data=data)

    def cloud(self, topic: str, stamp_ns: int, frame_id: str, cloud: NDArray[np.void]) -> Any:
        dt = cloud.dtype
        if dt.fields is None or dt.names is None:
            raise SynthError(f"{topic}: a point cloud needs a structured dtype, got {dt}")
        codes = {"<f4": 7, "<f8": 8, "<u2": 4, "<u4": 6, "<i4": 5, "|u1": 2}
        fields = [self.Field(name=n, offset=dt.fields[n][1], datatype=codes[dt.fields[n][0].str], count=1)
                  for n in dt.names]
        h, w = cloud.shape
        data = np.ascontiguousarray(cloud).view(np.uint8).reshape(-1)
        return self.Cloud(header=self.header(topic, stamp_ns, frame_id), height=h, width=w, fields=fields,
                          is_bigendian=False, point_step=dt.itemsize, row_step=dt.itemsize * w, data=data,
                          is_dense=False)

    def navsatfix(self, topic: str, stamp_ns: int, frame_id: str, status: int, lla: NDArray[np.float64],
                  std: NDArray[np.float64]) -> Any:
        if np.all(np.isfinite(std)):
            cov = np.diag(np.asarray(std, np.float64) ** 2).reshape(-1)
            cov_type = 2  # COVARIANCE_TYPE_DIAGONAL_KNOWN
        else:
            cov, cov_type = np.zeros(9), 0
        return self.Fix(header=self.header(topic, stamp_ns, frame_id),
                        status=self.FixStatus(status=int(status), service=3),
                        latitude=float(lla[0]), longitude=float(lla[1]), altitude=float(lla[2]),
                        position_covariance=cov, position_covariance_type=cov_type)

    def attitude(self, topic: str, stamp_ns: int, frame_id: str, q_xyzw: NDArray[np.float64],
                 std_rad: NDArray[np.float64]) -> Any:
        """An Imu message carrying only an orientation (REP 145: covariance[0] = -1 marks the rest absent)."""
        absent = np.zeros(9)
        absent[0] = -1.0
        return self.Imu(header=self.header(topic, stamp_ns, frame_id),
                        orientation=self.Quat(x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]), w=float(q_xyzw[3])),
                        orientation_covariance=np.diag(np.asarray(std_rad, np.float64) ** 2).reshape(-1),
                        angular_velocity=self.Vec3(x=0.0, y=0.0, z=0.0), angular_velocity_covariance=absent.copy(),
                        linear_acceleration=self.Vec3(x=0.0, y=0.0, z=0.0), linear_acceleration_covariance=absent.copy())

    def write(self, topic: str, record_ns: int, msg: Any) -> int:
        """Serialise and write ``msg`` with bag time ``record_ns``; returns its size in bytes."""
        conn = self.connections[topic]
        if self.ros1:
            raw = self.ts.serialize_ros1(msg, conn.msgtype)
        else:
            raw = self.ts.serialize_cdr(msg, conn.msgtype)
        self.writer.write(conn, int(record_ns), raw)
        self.counts[topic] += 1
        return len(raw)

    # ----------------------------------------------------------- lifecycle
    def finish(self) -> Path:
        """Close the writer and move the recording to its final path."""
        self.writer.close()
        if self.fmt == "mcap":
            files = sorted(self.tmp.glob("*.mcap"))
            files[0].replace(self.path)
            shutil.rmtree(self.tmp)
        else:
            if self.path.is_dir():
                shutil.rmtree(self.path)
            self.tmp.replace(self.path)
            if self.fmt == "ros2":
                # rosbag2 names its storage file after the folder; keep the names consistent
                for f in self.path.glob(f".{self.path.name}.partial*"):
                    f.rename(self.path / f.name.replace(f".{self.path.name}.partial", self.path.name))
                meta = self.path / "metadata.yaml"
                meta.write_text(meta.read_text().replace(f".{self.path.name}.partial", self.path.name))
        return self.path

    def abort(self) -> None:
        """Drop the partial recording after a failure."""
        try:
            self.writer.close()
        except Exception:  # noqa: BLE001 - the writer may be half-open; the files go anyway
            pass
        self._cleanup_tmp()
