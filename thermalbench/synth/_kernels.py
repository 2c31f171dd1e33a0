"""Per-ray kernels of the synthetic rig, compiled with numba (parallel over rays).

The ray caster (open3d) returns hit distances, primitive ids and normals; these kernels
turn them into world points, facade windows, world-anchored texture values and sensor
signals in one pass per frame, instead of a dozen full-frame numpy temporaries.
"""

from __future__ import annotations

import os

# numba's TBB layer needs a newer TBB than open3d ships; the portable work-queue layer is enough
os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402


@njit(parallel=True, cache=True, fastmath=True)
def camera_rays(rays_cam, R, origin):  # pragma: no cover - compiled
    """World rays ``(N, 6)`` float32 [origin, R @ d] for camera rays ``(N, 3)``."""
    n = rays_cam.shape[0]
    out = np.empty((n, 6), np.float32)
    for i in prange(n):
        x, y, z = rays_cam[i, 0], rays_cam[i, 1], rays_cam[i, 2]
        out[i, 0] = origin[0]
        out[i, 1] = origin[1]
        out[i, 2] = origin[2]
        out[i, 3] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z
        out[i, 4] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z
        out[i, 5] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z
    return out


@njit(parallel=True, cache=True, fastmath=False)
def surface(rays, t_hit, material, normals, tex, tex_off, inv_texel, is_wall, window_id, with_texture):  # pragma: no cover
    """Facade windows (``material`` is updated in place) and texture values ``(N,)`` at the hits.

    Windows: on wall faces, a regular grid of 3 m bays and 3.2 m floors above 2.5 m.
    Texture: bilinear in a periodic map, on the plane of the face's dominant normal axis.
    """
    n = rays.shape[0]
    size = tex.shape[0]
    out = np.zeros(n, np.float32)
    for i in prange(n):
        t = t_hit[i]
        if not np.isfinite(t):
            continue
        px = rays[i, 0] + rays[i, 3] * t
        py = rays[i, 1] + rays[i, 4] * t
        pz = rays[i, 2] + rays[i, 5] * t
        m = material[i]
        ax, ay, az = abs(normals[i, 0]), abs(normals[i, 1]), abs(normals[i, 2])
        if is_wall[m] and az < 0.5:
            along = py if ax > 0.5 else px
            fu = along / 3.0 - np.floor(along / 3.0)
            fz = pz / 3.2 - np.floor(pz / 3.2)
            if fu > 0.22 and fu < 0.78 and fz > 0.3 and fz < 0.82 and pz > 2.5:
                m = window_id
                material[i] = m
        if not with_texture:
            continue
        if ax > ay and ax > az:
            u, v = py, pz
        elif az >= ax and az >= ay:
            u, v = px, py
        else:
            u, v = px, pz
        u = (u + tex_off[m, 0]) * inv_texel
        v = (v + tex_off[m, 1]) * inv_texel
        u0 = np.floor(u)
        v0 = np.floor(v)
        fu = u - u0
        fv = v - v0
        i0 = int(u0) % size
        j0 = int(v0) % size
        i0 = (i0 + size) % size
        j0 = (j0 + size) % size
        i1 = (i0 + 1) % size
        j1 = (j0 + 1) % size
        a = tex[j0, i0] * (1.0 - fu) + tex[j0, i1] * fu
        b = tex[j1, i0] * (1.0 - fu) + tex[j1, i1] * fu
        out[i] = a * (1.0 - fv) + b * fv
    return out


@njit(parallel=True, cache=True, fastmath=True)
def thermal_apparent(rays, t_hit, material, normals, texval, lut_base, lut_tex, lut_sun, sun, t_zenith, t_horizon):  # pragma: no cover
    """Apparent temperature (deg C) per ray: material model on hits, sky model on misses."""
    n = rays.shape[0]
    out = np.empty(n, np.float32)
    for i in prange(n):
        if np.isfinite(t_hit[i]):
            m = material[i]
            s = normals[i, 0] * sun[0] + normals[i, 1] * sun[1] + normals[i, 2] * sun[2]
            if s < 0.0:
                s = 0.0
            out[i] = lut_base[m] + lut_tex[m] * texval[i] + lut_sun[m] * s
        else:
            dx, dy, dz = rays[i, 3], rays[i, 4], rays[i, 5]
            e = dz / np.sqrt(dx * dx + dy * dy + dz * dz)
            e = min(max(e, 0.0), 1.0)
            out[i] = t_zenith + (t_horizon - t_zenith) * (1.0 - e) ** 3
    return out


@njit(parallel=True, cache=True, fastmath=True)
def rgb_shade(rays, t_hit, material, normals, texval, albedo, sun, tex_gain):  # pragma: no cover
    """Linear RGB ``(N, 3)``: Lambert shading of the albedo with texture; a sky gradient on misses."""
    n = rays.shape[0]
    out = np.empty((n, 3), np.float32)
    for i in prange(n):
        if np.isfinite(t_hit[i]):
            m = material[i]
            s = normals[i, 0] * sun[0] + normals[i, 1] * sun[1] + normals[i, 2] * sun[2]
            s = 0.4 + 0.6 * max(s, 0.0)
            g = s * (1.0 + tex_gain * texval[i])
            for c in range(3):
                out[i, c] = albedo[m, c] * g
        else:
            dx, dy, dz = rays[i, 3], rays[i, 4], rays[i, 5]
            e = min(max(dz / np.sqrt(dx * dx + dy * dy + dz * dz), 0.0), 1.0)
            out[i, 0] = 0.75 * (1 - e) + 0.35 * e
            out[i, 1] = 0.82 * (1 - e) + 0.55 * e
            out[i, 2] = 0.92 * (1 - e) + 0.90 * e
    return out


@njit(parallel=True, cache=True, fastmath=True)
def rgb_encode(col, noise, start, lut):  # pragma: no cover
    """Linear RGB ``(H, W, 3)`` plus noise (bank slice from ``start``, in 1/4095 units) to gamma rgb8."""
    h, w, c = col.shape
    out = np.empty((h, w, c), np.uint8)
    for y in prange(h):
        base = start + y * w * c
        for x in range(w):
            for k in range(c):
                v = col[y, x, k] * 4095.0 + noise[base + x * c + k]
                q = int(v)
                if q < 0:
                    q = 0
                elif q > 4095:
                    q = 4095
                out[y, x, k] = lut[q]
    return out


@njit(parallel=True, cache=True, fastmath=True)
def thermal_counts(t_app, scale, offset, fixed, noise):  # pragma: no cover
    """uint16 counts ``offset + scale * t_app + fixed + noise``, rounded and clipped."""
    h, w = t_app.shape
    out = np.empty((h, w), np.uint16)
    for y in prange(h):
        for x in range(w):
            v = offset + scale * t_app[y, x] + fixed[y, x] + noise[y, x]
            q = int(np.floor(v + 0.5))
            if q < 0:
                q = 0
            elif q > 65535:
                q = 65535
            out[y, x] = q
    return out
