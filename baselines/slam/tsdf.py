"""Dense map by TSDF fusion of depth maps with their poses (open3d's tensor ``VoxelBlockGrid``; the
legacy ``ScalableTSDFVolume`` of open3d 0.20 integrates nothing), saved as a PLY point cloud."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import ConfigError


@dataclass(frozen=True)
class TsdfConfig:
    voxel_size_m: float = 0.2
    block_resolution: int = 16
    block_count: int = 40000
    depth_max_m: float = 40.0
    trunc_voxels: float = 4.0
    min_weight: float = 1.0  # observations a voxel needs to be extracted (open3d's default, 3, drops one-view surfaces)

    def __post_init__(self) -> None:
        if self.voxel_size_m <= 0 or self.depth_max_m <= 0:
            raise ConfigError("tsdf: voxel_size_m and depth_max_m must be > 0")


@dataclass
class TsdfMap:
    points: NDArray[np.float64]  # (M, 3) surface points in the world
    frames: int

    def save_ply(self, path: str | Path) -> None:
        """ASCII PLY of the surface points, written atomically."""
        from thermalbench.fileio import atomic_write_text

        head = (f"ply\nformat ascii 1.0\nelement vertex {len(self.points)}\nproperty float x\nproperty float y\n"
                "property float z\nend_header\n")
        atomic_write_text(Path(path), head + "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in self.points))


def fuse(frames: Iterable[tuple[NDArray[np.floating], NDArray[np.float64]]], K: NDArray[np.float64],
         cfg: TsdfConfig | None = None) -> TsdfMap:
    """Fuse ``(depth (H, W) metres, T_world_camera (4, 4))`` pairs seen through intrinsics ``K (3, 3)``."""
    from thermalbench._open3d import open3d

    o3d = open3d()  # libusb preloaded where the system lacks it
    o3c = o3d.core

    cfg = cfg or TsdfConfig()
    grid = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
                                         attr_channels=((1,), (1,)), voxel_size=cfg.voxel_size_m,
                                         block_resolution=cfg.block_resolution, block_count=cfg.block_count)
    intr = o3c.Tensor(np.asarray(K, np.float64))
    n = 0
    for depth, T_wc in frames:
        d = np.ascontiguousarray(np.where(np.isfinite(depth) & (depth > 0), depth, 0), np.float32)
        img = o3d.t.geometry.Image(o3c.Tensor(d))
        extr = o3c.Tensor(np.linalg.inv(np.asarray(T_wc, np.float64)))  # world-to-camera
        blocks = grid.compute_unique_block_coordinates(img, intr, extr, depth_scale=1.0, depth_max=cfg.depth_max_m,
                                                       trunc_voxel_multiplier=cfg.trunc_voxels)
        grid.integrate(blocks, img, intr, extr, depth_scale=1.0, depth_max=cfg.depth_max_m,
                       trunc_voxel_multiplier=cfg.trunc_voxels)
        n += 1
    if n == 0:
        return TsdfMap(np.zeros((0, 3)), 0)
    try:
        pcd = grid.extract_point_cloud(weight_threshold=cfg.min_weight)
    except RuntimeError as exc:  # open3d raises on an empty surface instead of returning it
        if "shape {0}" not in str(exc):
            raise
        return TsdfMap(np.zeros((0, 3)), n)
    return TsdfMap(pcd.point.positions.numpy().astype(np.float64), n)
