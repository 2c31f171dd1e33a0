"""numba kernels of the LiDAR depth ground truth: sweep binning, transform, projection with z-buffering."""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402


@njit(cache=True, inline="always")
def _pixel(pts, k, R, t, fx, fy, cx, cy, dist):  # pragma: no cover
    """Point ``k`` of world ``pts`` in the camera (``R, t``; plumb bob ``dist`` or empty): its pixel (nearest
    centre) and depth; depth 0 when it lies less than 0.1 m in front of the camera."""
    x = R[0, 0] * pts[k, 0] + R[0, 1] * pts[k, 1] + R[0, 2] * pts[k, 2] + t[0]
    y = R[1, 0] * pts[k, 0] + R[1, 1] * pts[k, 1] + R[1, 2] * pts[k, 2] + t[1]
    z = R[2, 0] * pts[k, 0] + R[2, 1] * pts[k, 1] + R[2, 2] * pts[k, 2] + t[2]
    if z <= 0.1:
        return 0, 0, 0.0
    a = x / z
    b = y / z
    if dist.shape[0] == 5:
        r2 = a * a + b * b
        radial = 1.0 + r2 * (dist[0] + r2 * (dist[1] + r2 * dist[4]))
        ad = a * radial + 2.0 * dist[2] * a * b + dist[3] * (r2 + 2.0 * a * a)
        bd = b * radial + dist[2] * (r2 + 2.0 * b * b) + 2.0 * dist[3] * a * b
        a, b = ad, bd
    return int(np.floor(fy * b + cy + 0.5)), int(np.floor(fx * a + cx + 0.5)), z


@njit(cache=True)
def project_into(pts, R, t, fx, fy, cx, cy, dist, width, height, src, depth, owner, count, single, ref):  # pragma: no cover
    """Transform world points ``(N, 3)`` by ``R, t`` into the camera, distort (plumb bob ``dist`` or
    empty), and z-buffer them into ``depth/owner/count`` (and ``single`` when ``src == ref``), in place."""
    for k in range(pts.shape[0]):
        row, col, z = _pixel(pts, k, R, t, fx, fy, cx, cy, dist)
        if z == 0.0:
            continue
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
def agreement(pts, R, t, fx, fy, cx, cy, dist, width, height, src, depth, rel, absolute, radius, mask):  # pragma: no cover
    """Set bit ``src`` of ``mask`` (int64 ``(H, W)``) at each pixel of ``depth`` that a point of this sweep
    (world ``(N, 3)``, projected as :func:`project_into` does) lands within ``radius`` pixels of with a depth
    within ``rel * d + absolute`` of the pixel's ``d``: the sweep agrees with the pixel's depth."""
    bit = np.int64(1) << np.int64(src)
    for k in range(pts.shape[0]):
        row, col, z = _pixel(pts, k, R, t, fx, fy, cx, cy, dist)
        if z == 0.0:
            continue
        if col < -radius or row < -radius or col >= width + radius or row >= height + radius:
            continue
        for yy in range(max(0, row - radius), min(height, row + radius + 1)):
            for xx in range(max(0, col - radius), min(width, col + radius + 1)):
                d = depth[yy, xx]
                if d > 0 and abs(z - d) <= rel * d + absolute:
                    mask[yy, xx] |= bit


@njit(cache=True)
def popcount(mask):  # pragma: no cover
    """Set bits of each element of an int64 ``(H, W)`` mask, as uint16."""
    h, w = mask.shape
    out = np.zeros((h, w), np.uint16)
    for y in range(h):
        for x in range(w):
            m = mask[y, x]
            c = 0
            while m != 0:
                m &= m - np.int64(1)
                c += 1
            out[y, x] = c
    return out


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


@njit(cache=True)
def filter_chain(depth, owner, reference, ref_id, dyn_r, dyn_rel, dyn_abs, occ_r, occ_up, occ_rel, occ_abs, edge_r,
                 edge_rel, do_dyn, do_occ, do_edge):  # pragma: no cover
    """The accumulated map's filters, visiting only its valid pixels (depth (H, W) float32, 0 = none).

    1. free space (``do_dyn``): a point of another sweep (``owner != ref_id``) with at least 2
       ``reference`` points within ``dyn_r`` pixels, all deeper than ``d (1 + dyn_rel) + dyn_abs``, is
       removed: the reference rays passed through it, so it moved;
    2. on the result, occlusion (``do_occ``): a point deeper than the nearest valid depth within
       ``occ_r`` pixels, or ``occ_up`` pixels above it (the gap between a LiDAR's rings on a nearer object),
       x ``(1 + occ_rel)`` + ``occ_abs`` is removed (it is seen through a nearer surface);
    3. on the result of 1 (before 2 empties the far side of silhouettes), edges (``do_edge``): a point
       with a valid neighbour within ``edge_r`` deeper than ``d (1 + edge_rel)`` or nearer than
       ``d (1 - edge_rel)`` is removed.
    """
    h, w = depth.shape
    n = 0
    for y in range(h):
        for x in range(w):
            if depth[y, x] > 0:
                n += 1
    ys = np.empty(n, np.int64)
    xs = np.empty(n, np.int64)
    k = 0
    for y in range(h):
        for x in range(w):
            if depth[y, x] > 0:
                ys[k] = y
                xs[k] = x
                k += 1
    before = depth.copy()
    if do_dyn:
        for k in range(n):
            y, x = ys[k], xs[k]
            if owner[y, x] == ref_id:
                continue
            limit = depth[y, x] * (1.0 + dyn_rel) + dyn_abs
            seen = 0
            beyond = 0
            for yy in range(max(0, y - dyn_r), min(h, y + dyn_r + 1)):
                for xx in range(max(0, x - dyn_r), min(w, x + dyn_r + 1)):
                    e = reference[yy, xx]
                    if e > 0:
                        seen += 1
                        if e > limit:
                            beyond += 1
            if seen >= 2 and beyond == seen:
                before[y, x] = 0
    out = before.copy()
    for k in range(n):
        y, x = ys[k], xs[k]
        d = before[y, x]
        if d == 0:
            continue
        if do_occ:
            dmin = d
            for yy in range(max(0, y - max(occ_r, occ_up)), min(h, y + occ_r + 1)):
                for xx in range(max(0, x - occ_r), min(w, x + occ_r + 1)):
                    e = before[yy, xx]
                    if e > 0 and e < dmin:
                        dmin = e
            if d > dmin * (1.0 + occ_rel) + occ_abs:
                out[y, x] = 0
                continue
        if do_edge:
            hi = d * (1.0 + edge_rel)
            lo = d * (1.0 - edge_rel)
            edge = False
            for yy in range(max(0, y - edge_r), min(h, y + edge_r + 1)):
                for xx in range(max(0, x - edge_r), min(w, x + edge_r + 1)):
                    e = before[yy, xx]
                    if e > 0 and (e > hi or e < lo):
                        edge = True
            if edge:
                out[y, x] = 0
    return out


@njit(cache=True)
def png_products(acc, single, support, scale):  # pragma: no cover
    """The three PNG images of a frame in one pass: ``acc`` and ``single`` (H, W) float32 metres to
    uint16 ``rint(metres x scale)`` (0 where not in (0, 65535 / scale), as ``dataset.depth_to_png16``),
    ``support`` (uint16) clipped to uint8; and the number of valid pixels of ``acc``."""
    h, w = acc.shape
    d16 = np.zeros((h, w), np.uint16)
    r16 = np.zeros((h, w), np.uint16)
    s8 = np.zeros((h, w), np.uint8)
    limit = 65535.0 / scale
    valid = 0
    for y in range(h):
        for x in range(w):
            a = acc[y, x]
            if a > 0:
                valid += 1
                if a < limit:
                    d16[y, x] = np.uint16(np.rint(a * scale))
            s = single[y, x]
            if s > 0 and s < limit:
                r16[y, x] = np.uint16(np.rint(s * scale))
            c = support[y, x]
            s8[y, x] = 255 if c > 255 else c
    return d16, r16, s8, valid
