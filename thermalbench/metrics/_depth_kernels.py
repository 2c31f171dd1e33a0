"""numba kernels of the depth metrics: the valid pixels gathered in one pass, and the per-image error sums of
every range bin in another (``thermalbench.metrics.depth`` documents the metrics)."""

from __future__ import annotations

import numpy as np
from numba import njit

N_SUMS = 9  # |d|/g, d^2/g, d^2/g^2, d^2, (ln p - ln g)^2, the three threshold counts, the pixel count


@njit(cache=True, nogil=True)  # nogil: the scoring's decode thread runs beside it
def valid_pixels(g, p, lo, hi, empty):
    """``(gv, pv)``: the ground truth in ``(lo, hi)`` and the prediction at those pixels (1-D, float64), a
    prediction that is not finite or not positive replaced by ``empty``."""
    gv = np.empty(g.size)
    pv = np.empty(g.size)
    j = 0
    for k in range(g.size):  # one pass; the untouched tail of the buffers is never paged in
        x = g[k]
        if x > lo and x < hi:
            gv[j] = x
            y = p[k]
            pv[j] = y if np.isfinite(y) and y > 0 else empty
            j += 1
    return gv[:j], pv[:j]


@njit(cache=True, nogil=True)  # nogil: the scoring's decode thread runs beside it
def error_sums(pv, gv, ratio, lo, hi, bins):
    """Sums ``(1 + B, N_SUMS)`` over all valid pixels (row 0) and over each range bin ``bins (B, 2)``
    (``[start, end)`` in metres of ground truth), the prediction scaled by ``ratio`` and clamped to
    ``[lo, hi]``."""
    out = np.zeros((1 + bins.shape[0], N_SUMS))
    t1, t2, t3 = 1.25, 1.25**2, 1.25**3
    for k in range(gv.size):
        g = gv[k]
        p = min(max(pv[k] * ratio, lo), hi)
        d = p - g
        t = max(p / g, g / p)
        lg = np.log(p) - np.log(g)
        for r in range(1 + bins.shape[0]):
            if r > 0 and not (g >= bins[r - 1, 0] and g < bins[r - 1, 1]):
                continue
            out[r, 0] += abs(d) / g
            out[r, 1] += d * d / g
            out[r, 2] += d * d / (g * g)
            out[r, 3] += d * d
            out[r, 4] += lg * lg
            out[r, 5] += t < t1
            out[r, 6] += t < t2
            out[r, 7] += t < t3
            out[r, 8] += 1.0
    return out
