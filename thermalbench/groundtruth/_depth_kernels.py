"""numba kernels of the LiDAR depth ground truth: projection with z-buffering and the filters."""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402


@njit(cache=True)
def zbuffer(u, v, z, src, width, height):  # pragma: no cover - compiled
    """Nearest point per pixel: depth (H, W) float32 (0 = none), the source id of that point, and
    the number of points that fell in the pixel (support)."""
    depth = np.zeros((height, width), np.float32)
    owner = np.full((height, width), -1, np.int32)
    count = np.zeros((height, width), np.uint16)
    for k in range(u.shape[0]):
        x = int(np.floor(u[k] + 0.5))
        y = int(np.floor(v[k] + 0.5))
        if x < 0 or y < 0 or x >= width or y >= height or z[k] <= 0:
            continue
        if count[y, x] < 65535:
            count[y, x] += 1
        if depth[y, x] == 0 or z[k] < depth[y, x]:
            depth[y, x] = z[k]
            owner[y, x] = src[k]
    return depth, owner, count


@njit(cache=True)
def occlusion_filter(depth, radius, rel, absolute):  # pragma: no cover
    """Remove see-through points: a pixel whose depth exceeds the nearest depth within ``radius``
    pixels by more than ``rel`` x that depth + ``absolute`` lies behind a nearer surface."""
    h, w = depth.shape
    out = depth.copy()
    for y in range(h):
        for x in range(w):
            d = depth[y, x]
            if d == 0:
                continue
            r = radius
            dmin = d
            for yy in range(max(0, y - r), min(h, y + r + 1)):
                for xx in range(max(0, x - r), min(w, x + r + 1)):
                    e = depth[yy, xx]
                    if e > 0 and e < dmin:
                        dmin = e
            if d > dmin * (1.0 + rel) + absolute:
                out[y, x] = 0
    return out


@njit(cache=True)
def free_space_filter(depth, owner, reference, ref_id, radius, rel, absolute):  # pragma: no cover
    """Remove points of other sweeps that lie in front of what the reference sweep saw through the
    same pixels: the reference rays passed there, so those points belonged to something that moved."""
    h, w = depth.shape
    out = depth.copy()
    for y in range(h):
        for x in range(w):
            d = depth[y, x]
            if d == 0 or owner[y, x] == ref_id:
                continue
            seen = 0
            beyond = 0
            for yy in range(max(0, y - radius), min(h, y + radius + 1)):
                for xx in range(max(0, x - radius), min(w, x + radius + 1)):
                    e = reference[yy, xx]
                    if e > 0:
                        seen += 1
                        if e > d * (1.0 + rel) + absolute:
                            beyond += 1
            if seen >= 2 and beyond == seen:
                out[y, x] = 0
    return out


@njit(cache=True)
def edge_filter(depth, radius, rel):  # pragma: no cover
    """Remove pixels next to a depth discontinuity (a neighbour within ``radius`` differs by more than
    ``rel``): at a silhouette a point may fall in a pixel whose centre sees the other surface."""
    h, w = depth.shape
    out = depth.copy()
    for y in range(h):
        for x in range(w):
            d = depth[y, x]
            if d == 0:
                continue
            for yy in range(max(0, y - radius), min(h, y + radius + 1)):
                for xx in range(max(0, x - radius), min(w, x + radius + 1)):
                    e = depth[yy, xx]
                    if e > 0 and (e > d * (1.0 + rel) or e < d * (1.0 - rel)):
                        out[y, x] = 0
    return out
