"""TSDF fusion: depth of a known wall seen from several poses gives surface points on the wall."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.slam.tsdf import TsdfConfig, fuse
from thermalbench.errors import ConfigError
from thermalbench.geometry import make_transform, rot_y

K = np.array([[60.0, 0, 39.5], [0, 60.0, 29.5], [0, 0, 1]])


def _wall_depth(T_wc, z_wall=8.0, h=60, w=80):
    """Depth of the plane z = z_wall (world) seen by a camera at T_wc, by ray casting each pixel."""
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    R, c = T_wc[:3, :3], T_wc[:3, 3]
    dirs = rays @ R.T
    t = (z_wall - c[2]) / dirs[..., 2]
    return np.where(t > 0, t, 0)  # camera z-depth equals t for rays with unit z in the camera frame


def test_fused_surface_lies_on_the_wall(tmp_path):
    poses = [make_transform(rot_y(a), [x, 0.0, 0.0]) for a, x in ((0.0, 0.0), (0.1, 0.5), (-0.1, -0.5))]
    m = fuse(((_wall_depth(T), T) for T in poses), K, TsdfConfig(voxel_size_m=0.1))
    assert m.frames == 3 and len(m.points) > 500
    assert np.abs(m.points[:, 2] - 8.0).max() < 0.15  # within about a voxel of the wall
    m.save_ply(tmp_path / "map.ply")
    text = (tmp_path / "map.ply").read_text()
    assert text.startswith("ply") and f"element vertex {len(m.points)}" in text


def test_tsdf_errors_and_empty_input():
    with pytest.raises(ConfigError, match="voxel_size_m and depth_max_m must be > 0"):
        TsdfConfig(voxel_size_m=0)
    assert fuse([], K).frames == 0
