"""numba kernels of the LiDAR depth ground truth: projection with z-buffering and the filters."""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402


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


@njit(cache=True, parallel=True)
def occlusion_filter(depth, radius, rel, absolute):  # pragma: no cover
    """Remove see-through points: a pixel whose depth exceeds the nearest depth within ``radius``
    pixels by more than ``rel`` x that depth + ``absolute`` lies behind a nearer surface."""
    h, w = depth.shape
    out = depth.copy()
    for y in prange(h):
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


@njit(cache=True, parallel=True)
def free_space_filter(depth, owner, reference, ref_id, radius, rel, absolute):  # pragma: no cover
    """Remove points of other sweeps that lie in front of what the reference sweep saw through the
    same pixels: the reference rays passed there, so those points belonged to something that moved."""
    h, w = depth.shape
    out = depth.copy()
    for y in prange(h):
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


@njit(cache=True, parallel=True)
def edge_filter(depth, radius, rel):  # pragma: no cover
    """Remove pixels next to a depth discontinuity (a neighbour within ``radius`` differs by more than
    ``rel``): at a silhouette a point may fall in a pixel whose centre sees the other surface."""
    h, w = depth.shape
    out = depth.copy()
    for y in prange(h):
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


@njit(cache=True)
def project_into(pts, R, t, fx, fy, cx, cy, dist, width, height, src, depth, owner, count, single, ref):  # pragma: no cover
    """Transform world points ``(N, 3)`` by ``R, t`` into the camera, distort (plumb bob ``dist`` or
    empty), and z-buffer them into ``depth/owner/count`` (and ``single`` when ``src == ref``), in place."""
    has_dist = dist.shape[0] == 5
    for k in range(pts.shape[0]):
        x = R[0, 0] * pts[k, 0] + R[0, 1] * pts[k, 1] + R[0, 2] * pts[k, 2] + t[0]
        y = R[1, 0] * pts[k, 0] + R[1, 1] * pts[k, 1] + R[1, 2] * pts[k, 2] + t[1]
        z = R[2, 0] * pts[k, 0] + R[2, 1] * pts[k, 1] + R[2, 2] * pts[k, 2] + t[2]
        if z <= 0.1:
            continue
        a = x / z
        b = y / z
        if has_dist:
            r2 = a * a + b * b
            radial = 1.0 + r2 * (dist[0] + r2 * (dist[1] + r2 * dist[4]))
            ad = a * radial + 2.0 * dist[2] * a * b + dist[3] * (r2 + 2.0 * a * a)
            bd = b * radial + dist[2] * (r2 + 2.0 * b * b) + 2.0 * dist[3] * a * b
            a, b = ad, bd
        u = fx * a + cx
        v = fy * b + cy
        col = int(np.floor(u + 0.5))
        row = int(np.floor(v + 0.5))
        if col < 0 or row < 0 or col >= width or row >= height:
            continue
        zf = np.float32(z)
        if count[row, col] < 65535:
            count[row, col] += 1
        if depth[row, col] == 0 or zf < depth[row, col]:
            depth[row, col] = zf
            owner[row, col] = src
        if src == ref and (single[row, col] == 0 or zf < single[row, col]):
            single[row, col] = zf


@njit(cache=True)
def sweep_bins(p, min_r, max_r, t_bin_s):  # pragma: no cover
    """Validity (finite, range within [min_r, max_r]) and the time bin of each point ``(N, 6)``."""
    n = p.shape[0]
    ok = np.zeros(n, np.bool_)
    bins = np.zeros(n, np.int64)
    for k in range(n):
        x, y, z = p[k, 0], p[k, 1], p[k, 2]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        r2 = x * x + y * y + z * z
        if r2 < min_r * min_r or r2 > max_r * max_r:
            continue
        ok[k] = True
        bins[k] = int(np.floor(p[k, 5] / t_bin_s + 0.5))
    return ok, bins


@njit(cache=True)
def transform_binned(p, idx, T, keep):  # pragma: no cover
    """World points of the kept points: ``T[idx[k]] @ p[k, :3]`` (``T`` is ``(B, 4, 4)``)."""
    n = 0
    for k in range(p.shape[0]):
        if keep[k]:
            n += 1
    out = np.empty((n, 3))
    j = 0
    for k in range(p.shape[0]):
        if not keep[k]:
            continue
        M = T[idx[k]]
        x, y, z = p[k, 0], p[k, 1], p[k, 2]
        for r in range(3):
            out[j, r] = M[r, 0] * x + M[r, 1] * y + M[r, 2] * z + M[r, 3]
        j += 1
    return out
