"""LiDAR odometry of a converted sequence's sweeps with KISS-ICP (its own motion model deskews each sweep).

KISS-ICP takes each sweep's points with their per-point times, deskews them to the sweep's *last* point
(its preprocessing maps the normalised time 1 to the identity) and registers them to its local map; so the
pose after sweep ``k`` is the LiDAR's at ``lidar_stamp_ns + max(t)`` of that sweep. Sweeps without per-point
time are registered as they are (no deskew) at their stamp. Poses are ``T_lidar0_lidar``: the LiDAR at each
sweep in the frame of the LiDAR at the first.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError, DatasetError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LidarOdometryConfig:
    voxel_m: float = 1.0  # KISS-ICP's map voxel (its own default for a 100 m range)
    min_range_m: float = 1.0
    max_range_m: float = 100.0
    deskew: bool = True
    threads: int = 1

    def __post_init__(self) -> None:
        if not (self.voxel_m > 0 and 0 <= self.min_range_m < self.max_range_m and self.threads >= 1):
            raise ConfigError("lidar odometry: voxel_m > 0, 0 <= min_range_m < max_range_m and threads >= 1 are required")


@dataclass(frozen=True)
class LidarOdometry:
    """``poses (K, 4, 4)`` ``T_lidar0_lidar`` at ``stamps_ns (K,)`` (each sweep's last point), the frame index of
    each sweep, and whether the sweeps were deskewed."""

    stamps_ns: NDArray[np.int64]
    poses: NDArray[np.float64]
    frames: NDArray[np.int64]
    deskewed: bool


def lidar_odometry(seq: Sequence, config: LidarOdometryConfig | None = None, progress: bool = False) -> LidarOdometry:
    """KISS-ICP over the sweeps of ``seq`` in frame order (each sweep once).

    Raises:
        DatasetError: the sequence has fewer than two sweeps.
    """
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP
    from tqdm import tqdm

    cfg = config or LidarOdometryConfig()
    lid = np.asarray(seq.frames["lidar_stamp_ns"], np.float64)
    frames = [i for i in range(len(seq)) if np.isfinite(lid[i]) and lid[i] > 0 and seq.has("lidar", i)]
    # a sweep matched to two frames is registered once
    frames = [i for k, i in enumerate(frames) if k == 0 or lid[i] != lid[frames[k - 1]]]
    if len(frames) < 2:
        raise DatasetError(f"{seq.root}: {len(frames)} LiDAR sweeps; odometry needs two or more")
    has_time = bool(seq.manifest.config.get("ingest", {}).get("lidar_per_point_time", True))
    kc = KISSConfig()
    kc.data.max_range, kc.data.min_range, kc.data.deskew = cfg.max_range_m, cfg.min_range_m, cfg.deskew and has_time
    kc.mapping.voxel_size = cfg.voxel_m
    kc.registration.max_num_threads = cfg.threads
    odo = KissICP(kc)
    stamps, poses = [], []
    for i in tqdm(frames, desc="lidar odometry", unit="sweep", disable=not progress):
        pts = seq.lidar(i)
        if pts is None:
            raise DatasetError(f"{seq.root}: frame {i}'s LiDAR sweep went missing while reading")
        xyz = np.ascontiguousarray(pts[:, :3], np.float64)
        t = pts[:, 5].astype(np.float64)
        ok = np.isfinite(xyz).all(1) & np.isfinite(t)
        t = t[ok] if has_time else np.zeros(int(ok.sum()))
        odo.register_frame(xyz[ok], t)
        stamps.append(int(lid[i]) + (int(round(float(t.max()) * 1e9)) if has_time and len(t) else 0))
        poses.append(np.array(odo.last_pose, np.float64))
    return LidarOdometry(np.array(stamps, np.int64), np.array(poses), np.array(frames, np.int64), bool(kc.data.deskew))


__all__ = ["LidarOdometry", "LidarOdometryConfig", "lidar_odometry"]
