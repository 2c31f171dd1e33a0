"""Small self-contained SVG line plots for the HTML board and the reproduction report: axes with ticks and
labels (so a thumbnail has its scale), a legend, equal aspect for top views, and a panel that says why it is empty.

No plotting library: the pages embed these inline and stay one file.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

# (points (N, 2), colour, legend label or None)
Line = tuple[Any, str, str | None]

_LEFT, _BOTTOM, _TOP, _RIGHT = 46, 32, 8, 10


def nice_ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    """About ``n`` round tick values (steps of 1, 2 or 5 x 10^k) covering ``[lo, hi]``."""
    span = hi - lo
    if not math.isfinite(span) or span <= 0:
        return [lo]
    raw = span / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    return [round(first + k * step, 10) for k in range(int((hi - first) / step + 1e-9) + 1)]


def _tick_text(v: float, step: float) -> str:
    if step >= 1 or v == 0:
        return f"{v:.0f}"
    digits = max(0, -math.floor(math.log10(step)))
    return f"{v:.{digits}f}"


def _wrap(text: str, width: int) -> list[str]:
    lines: list[str] = []
    for word in text.split():
        if lines and len(lines[-1]) + 1 + len(word) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    return lines


def svg_plot(lines: Sequence[Line], *, equal: bool, box: tuple[tuple[float, float], tuple[float, float]] | None = None,
             size: int = 260, xlabel: str = "", ylabel: str = "", empty: str = "no data") -> str:
    """An inline SVG of polylines in a ``size`` x ``size`` square with axes (y up).

    Args:
        lines: ``(points (N, 2), colour, label)``; labelled lines get a legend entry.
        equal: one scale for both axes (a top view in metres).
        box: ``((x0, y0), (x1, y1))`` the axes' range (default: the data's).
        empty: what the panel says when ``lines`` hold no point (why there is nothing to draw).
    """
    pts = [np.asarray(p, float).reshape(-1, 2) for p, _, _ in lines]
    pts = [p[np.isfinite(p).all(1)] for p in pts]
    have = [p for p in pts if len(p)]
    w_plot, h_plot = size - _LEFT - _RIGHT, size - _TOP - _BOTTOM
    parts = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{size}' height='{size}' class='plot' "
             "font-family='sans-serif' font-size='10'>",
             f"<rect width='{size}' height='{size}' fill='#fff'/>",
             f"<rect x='{_LEFT}' y='{_TOP}' width='{w_plot}' height='{h_plot}' fill='none' stroke='#999'/>"]
    if box is not None:
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
    elif have:
        allp = np.concatenate(have)
        lo, hi = allp.min(0), allp.max(0)
    else:
        lo, hi = np.zeros(2), np.ones(2)
    span = np.maximum(hi - lo, 1e-9)
    if equal:  # one scale: the shorter axis widened about its centre to the plot's aspect
        scale = max(span[0] / w_plot, span[1] / h_plot)
        mid = (lo + hi) / 2
        span = np.array([scale * w_plot, scale * h_plot])
        lo, hi = mid - span / 2, mid + span / 2

    def to_px(xy: np.ndarray) -> np.ndarray:
        out = np.empty_like(xy)
        out[:, 0] = _LEFT + (xy[:, 0] - lo[0]) / span[0] * w_plot
        out[:, 1] = _TOP + h_plot - (xy[:, 1] - lo[1]) / span[1] * h_plot
        return out

    for axis in (0, 1):
        ticks = nice_ticks(float(lo[axis]), float(hi[axis]))
        step = ticks[1] - ticks[0] if len(ticks) > 1 else 1.0
        for t in ticks:
            if axis == 0:
                x = _LEFT + (t - lo[0]) / span[0] * w_plot
                parts.append(f"<line x1='{x:.1f}' y1='{_TOP + h_plot}' x2='{x:.1f}' y2='{_TOP + h_plot + 4}' stroke='#999'/>"
                             f"<text x='{x:.1f}' y='{_TOP + h_plot + 14}' text-anchor='middle'>{_tick_text(t, step)}</text>")
            else:
                y = _TOP + h_plot - (t - lo[1]) / span[1] * h_plot
                parts.append(f"<line x1='{_LEFT - 4}' y1='{y:.1f}' x2='{_LEFT}' y2='{y:.1f}' stroke='#999'/>"
                             f"<text x='{_LEFT - 6}' y='{y + 3:.1f}' text-anchor='end'>{_tick_text(t, step)}</text>")
    if xlabel:
        parts.append(f"<text x='{_LEFT + w_plot / 2:.0f}' y='{size - 4}' text-anchor='middle'>{html.escape(xlabel)}</text>")
    if ylabel:
        parts.append(f"<text transform='translate(11,{_TOP + h_plot / 2:.0f}) rotate(-90)' text-anchor='middle'>"
                     f"{html.escape(ylabel)}</text>")
    if not have:
        rows = _wrap(empty, max(12, w_plot // 6))
        y0 = _TOP + h_plot / 2 - 6 * (len(rows) - 1)
        parts.append(f"<text x='{_LEFT + w_plot / 2:.0f}' y='{y0:.0f}' text-anchor='middle' fill='#555' class='empty'>"
                     + "".join(f"<tspan x='{_LEFT + w_plot / 2:.0f}' dy='{0 if k == 0 else 12}'>{html.escape(r)}</tspan>"
                               for k, r in enumerate(rows)) + "</text>")
    for p, (_, colour, _) in zip(pts, lines):
        if len(p):
            path = " ".join(f"{x:.1f},{y:.1f}" for x, y in to_px(p))
            parts.append(f"<polyline fill='none' stroke='{html.escape(colour)}' stroke-width='1.5' points='{path}'/>")
    labelled = [(c, lab) for p, (_, c, lab) in zip(pts, lines) if lab and len(p)]
    if labelled:  # a legend on a pale box, top left, so it reads over the lines
        width = min(w_plot - 4, 30 + 6 * max(len(lab) for _, lab in labelled))
        parts.append(f"<rect x='{_LEFT + 2}' y='{_TOP + 2}' width='{width}' height='{13 * len(labelled) + 4}' "
                     "fill='#fff' fill-opacity='0.85'/>")
    for k, (colour, label) in enumerate(labelled):
        y = _TOP + 12 + 13 * k
        parts.append(f"<line x1='{_LEFT + 6}' y1='{y - 3}' x2='{_LEFT + 20}' y2='{y - 3}' stroke='{html.escape(colour)}' "
                     f"stroke-width='2'/><text x='{_LEFT + 24}' y='{y}'>{html.escape(label)}</text>")
    parts.append("</svg>")
    return "".join(parts)


__all__ = ["Line", "nice_ticks", "svg_plot"]
