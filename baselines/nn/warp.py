"""Differentiable view synthesis: ``p_s ~ K T_src_tgt D_t K^-1 p_t``, bilinear sampling.

Conventions: pixel ``(u, v)`` is the centre of column ``u``, row ``v``; sampling uses
``grid_sample(align_corners=True)`` with coordinates normalised by ``W - 1`` / ``H - 1``, which agree.
Poses are 6-vectors ``[tx, ty, tz, rx, ry, rz]`` (metres, radians), ``R = Rx(rx) Ry(ry) Rz(rz)``, meaning
``T_src_tgt``: a point in the target camera frame to the source camera frame.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def euler_to_matrix(r: Tensor) -> Tensor:
    """``(B, 3)`` angles to ``(B, 3, 3)``: ``Rx @ Ry @ Rz``."""
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    o, l = torch.ones_like(x), torch.zeros_like(x)
    cx, sx, cy, sy, cz, sz = x.cos(), x.sin(), y.cos(), y.sin(), z.cos(), z.sin()
    Rx = torch.stack([o, l, l, l, cx, -sx, l, sx, cx], 1).view(-1, 3, 3)
    Ry = torch.stack([cy, l, sy, l, o, l, -sy, l, cy], 1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, l, sz, cz, l, l, l, o], 1).view(-1, 3, 3)
    return Rx @ Ry @ Rz


def pose_vec_to_mat(vec: Tensor) -> Tensor:
    """``(B, 6)`` ``[t, r]`` to ``(B, 4, 4)`` transforms."""
    if vec.ndim != 2 or vec.shape[1] != 6:
        raise ValueError(f"pose vectors must be (B, 6), got {tuple(vec.shape)}")
    T = torch.zeros(vec.shape[0], 4, 4, dtype=vec.dtype, device=vec.device)
    T[:, :3, :3] = euler_to_matrix(vec[:, 3:])
    T[:, :3, 3] = vec[:, :3]
    T[:, 3, 3] = 1
    return T


def pixel_grid(h: int, w: int, like: Tensor) -> Tensor:
    """``(3, H*W)`` homogeneous pixel centres."""
    v, u = torch.meshgrid(torch.arange(h, dtype=like.dtype, device=like.device),
                          torch.arange(w, dtype=like.dtype, device=like.device), indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=like.dtype, device=like.device)])


def inverse_warp(src: Tensor, depth_tgt: Tensor, T_src_tgt: Tensor, K: Tensor, src_depth: Tensor | None = None
                 ) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """Synthesise the target view from ``src``.

    Args:
        src: ``(B, C, H, W)`` source image.
        depth_tgt: ``(B, 1, H, W)`` target depth (> 0).
        T_src_tgt: ``(B, 4, 4)`` target-to-source transform.
        K: ``(B, 3, 3)`` intrinsics.
        src_depth: optional ``(B, 1, H, W)`` source depth, sampled at the projections (geometry consistency).

    Returns:
        warped ``(B, C, H, W)``, valid mask ``(B, 1, H, W)`` (projection inside the source image and in
        front of it), computed depth ``(B, 1, H, W)`` (target points' depth in the source frame), and the
        sampled source depth ``(B, 1, H, W)`` or None.
    """
    b, c, h, w = src.shape
    if depth_tgt.shape != (b, 1, h, w) or T_src_tgt.shape != (b, 4, 4) or K.shape != (b, 3, 3):
        raise ValueError(f"shapes: src {tuple(src.shape)}, depth {tuple(depth_tgt.shape)}, T {tuple(T_src_tgt.shape)}, "
                         f"K {tuple(K.shape)}")
    pix = pixel_grid(h, w, depth_tgt)  # (3, HW)
    cam = (torch.linalg.inv(K) @ pix) * depth_tgt.reshape(b, 1, -1)  # (B, 3, HW)
    pts = T_src_tgt[:, :3, :3] @ cam + T_src_tgt[:, :3, 3:]
    z = pts[:, 2:3].clamp(min=1e-3)
    proj = K @ (pts / z)
    u, v = proj[:, 0], proj[:, 1]
    grid = torch.stack([2 * u / (w - 1) - 1, 2 * v / (h - 1) - 1], -1).view(b, h, w, 2)
    warped = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    valid = ((grid.abs() <= 1 + 1e-6).all(-1) & (pts[:, 2].view(b, h, w) > 1e-3)).unsqueeze(1).to(src.dtype)
    computed = pts[:, 2:3].view(b, 1, h, w)
    sampled = None
    if src_depth is not None:
        sampled = F.grid_sample(src_depth, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return warped, valid, computed, sampled
