"""LiDAR odometry of a converted sequence's sweeps with KISS-ICP (its own motion model deskews each sweep).

KISS-ICP takes each sweep's points with their per-point times, deskews them to the sweep's *last* point
(its preprocessing maps the normalised time 1 to the identity) and registers them to its local map; so the
pose after sweep ``k`` is the LiDAR's at ``lidar_stamp_ns + max(t)`` of that sweep. Sweeps without per-point
time are registered as they are (no deskew) at their stamp. Poses are ``T_lidar0_lidar``: the LiDAR at each
sweep in the frame of the LiDAR at the first.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.geometry import Trajectory, interpolate_poses, invert
from thermalbench.io.decode import sane_point_times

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


def register_sweeps(sweeps: Iterable[tuple[int, int, NDArray[np.float32]]], has_time: bool,
                    config: LidarOdometryConfig | None = None, progress: bool = False,
                    total: int | None = None, desc: str = "lidar odometry") -> LidarOdometry:
    """KISS-ICP over ``sweeps``: ``(frame index, sweep stamp ns, points (N, 6) x y z intensity ring t)`` in
    time order, each sweep once. ``has_time``: the points' ``t`` column is the per-point time (s after the stamp).

    Raises:
        DatasetError: fewer than two sweeps.
    """
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP
    from tqdm import tqdm

    cfg = config or LidarOdometryConfig()
    kc = KISSConfig()
    kc.data.max_range, kc.data.min_range, kc.data.deskew = cfg.max_range_m, cfg.min_range_m, cfg.deskew and has_time
    kc.mapping.voxel_size = cfg.voxel_m
    kc.registration.max_num_threads = cfg.threads
    odo = KissICP(kc)
    stamps, poses, frames = [], [], []
    for i, stamp, pts in tqdm(sweeps, desc=desc, unit="sweep", total=total, disable=not progress):
        xyz = np.ascontiguousarray(pts[:, :3], np.float64)
        t = sane_point_times(pts[:, 5])
        ok = np.isfinite(xyz).all(1) & np.isfinite(t)
        t = t[ok] if has_time else np.zeros(int(ok.sum()))
        odo.register_frame(xyz[ok], t)
        stamps.append(int(stamp) + (int(round(float(t.max()) * 1e9)) if has_time and len(t) else 0))
        poses.append(np.array(odo.last_pose, np.float64))
        frames.append(i)
    if len(frames) < 2:
        raise DatasetError(f"{len(frames)} LiDAR sweeps; odometry needs two or more")
    return LidarOdometry(np.array(stamps, np.int64), np.array(poses), np.array(frames, np.int64), bool(kc.data.deskew))


def deskew_to_end(points: NDArray[np.float32], stamp_ns: int, T_world_lidar: Trajectory,
                  max_gap_ns: int) -> tuple[NDArray[np.float32], int] | None:
    """The sweep ``points (N, 6)`` moved into the LiDAR frame at its last point, each point with the pose of
    ``T_world_lidar`` at its own time (0.5 ms bins), its ``t`` column zeroed; and the last point's stamp. None where
    the trajectory does not cover the sweep.
    """
    t = sane_point_times(points[:, 5])
    fin = np.isfinite(t)
    if not fin.any():
        return None
    t0, t1 = float(t[fin].min()), float(t[fin].max())
    bins = np.round((np.where(fin, t, t0) - t0) / 5e-4).astype(np.int64)
    ub, inv = np.unique(bins, return_inverse=True)
    end_ns = int(stamp_ns) + int(round(t1 * 1e9))
    at = np.append(int(stamp_ns) + np.round((t0 + ub * 5e-4) * 1e9).astype(np.int64), end_ns)
    T, ok = interpolate_poses(T_world_lidar, at, max_gap_ns)
    if not ok.all():
        return None
    M = invert(T[-1]) @ T[:-1]  # T_lidarend_lidar(t) per bin
    inv = inv.ravel()
    p = points[:, :3].astype(np.float64)
    out = points.copy()
    out[:, :3] = np.einsum("nij,nj->ni", M[inv, :3, :3], p) + M[inv, :3, 3]
    out[:, 5] = 0.0
    return out, end_ns


def sweep_frames(lidar_stamp_ns: NDArray[np.int64], has_sweep: Callable[[int], bool]) -> list[int]:
    """The frames whose sweep is registered: a matched, present sweep, and a sweep matched to two frames once."""
    lid = np.asarray(lidar_stamp_ns, np.float64)
    frames = [i for i in range(len(lid)) if np.isfinite(lid[i]) and lid[i] > 0 and has_sweep(i)]
    return [i for k, i in enumerate(frames) if k == 0 or lid[i] != lid[frames[k - 1]]]


def lidar_odometry(seq: Sequence, config: LidarOdometryConfig | None = None, progress: bool = False) -> LidarOdometry:
    """KISS-ICP over the sweeps of ``seq`` in frame order (each sweep once).

    Raises:
        DatasetError: the sequence has fewer than two sweeps.
    """
    lid = np.asarray(seq.frames["lidar_stamp_ns"], np.int64)
    frames = sweep_frames(lid, lambda i: seq.has("lidar", i))
    if len(frames) < 2:
        raise DatasetError(f"{seq.root}: {len(frames)} LiDAR sweeps; odometry needs two or more")
    has_time = bool(seq.manifest.config.get("ingest", {}).get("lidar_per_point_time", True))

    def sweeps() -> Iterator[tuple[int, int, NDArray[np.float32]]]:
        for i in frames:
            pts = seq.lidar(i)
            if pts is None:
                raise DatasetError(f"{seq.root}: frame {i}'s LiDAR sweep went missing while reading")
            yield i, int(lid[i]), pts

    return register_sweeps(sweeps(), has_time, config, progress, total=len(frames))


__all__ = ["LidarOdometry", "LidarOdometryConfig", "deskew_to_end", "lidar_odometry", "register_sweeps", "sweep_frames"]
