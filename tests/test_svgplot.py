"""The board's and the report's SVG plots: round ticks, axes and legend, equal aspect, an empty panel that says why."""

from __future__ import annotations

import re

import numpy as np
import pytest

from thermalbench.harness.svgplot import nice_ticks, svg_plot


@pytest.mark.parametrize(("lo", "hi", "ticks"), [(0, 1, [0, 0.5, 1.0]), (-1.3, 1.3, [-1, 0, 1]),
                                                 (0, 1500, [0, 500, 1000, 1500]), (2, 9, [2, 4, 6, 8]), (3, 3, [3])])
def test_ticks_are_round_and_inside_the_range(lo, hi, ticks):
    # the step: the smallest 1, 2 or 5 x 10^k that gives at most about 4 intervals
    assert nice_ticks(lo, hi) == pytest.approx(ticks)


def _points(svg: str) -> list[np.ndarray]:
    return [np.array([[float(v) for v in p.split(",")] for p in m.split()])
            for m in re.findall(r"<polyline [^>]*points='([^']*)'", svg)]


def test_a_top_view_keeps_one_scale_and_has_axes_and_a_legend():
    # a 100 m x 10 m track: with one scale its drawn height is a tenth of its drawn width
    gt = np.array([[0, 0], [100, 0], [100, 10], [0, 10]], float)
    svg = svg_plot([(gt, "#000", "ground truth"), (gt + 1, "#d62728", "estimate")], equal=True, xlabel="x (m)",
                   ylabel="y (m)")
    p = _points(svg)[0]
    w, h = np.ptp(p[:, 0]), np.ptp(p[:, 1])
    assert h / w == pytest.approx(0.1, rel=1e-2)
    assert ">x (m)</text>" in svg and ">y (m)</text>" in svg and ">ground truth</text>" in svg and ">estimate</text>" in svg
    assert re.search(r">100</text>", svg)  # a tick says the scale


def test_an_empty_panel_keeps_its_axes_and_says_why():
    svg = svg_plot([], equal=False, box=((0, 0), (1, 1)), xlabel="recall", ylabel="precision",
                   empty="no loop detections were submitted for this sequence")
    assert "<polyline" not in svg and ">recall</text>" in svg and "class='empty'" in svg
    assert "no loop detections were submitted" in " ".join(re.findall(r"<tspan[^>]*>([^<]*)</tspan>", svg))
    # text is escaped: a label cannot open a tag
    assert "<script" not in svg_plot([(np.zeros((2, 2)), "#000", "<script>")], equal=False)


def test_non_finite_points_are_left_out():
    svg = svg_plot([(np.array([[0, 0], [np.nan, 1], [1, 1]]), "#000", None)], equal=False)
    assert len(_points(svg)[0]) == 2 and "nan" not in svg
