"""Depth metrics (thermalbench.metrics.depth): the numba kernels against the metric's definition written out in
numpy here (the module docstring's formulas), per image and per range bin, with the edge cases of the definition;
and the fast TUM reader against its line-by-line reading."""

from __future__ import annotations

import numpy as np
import pytest

from thermalbench.metrics.depth import DEPTH_KEYS, DepthConfig, evaluate_depth, image_errors, resize_depth
from thermalbench.metrics.trajectory import MetricError


def _oracle(pred, gt, cfg):
    """The definition, written out: valid ground truth in (min, max); empty predictions set to min; median
    scaling; clamping; the Eigen metrics."""
    g = np.asarray(gt, np.float64)
    p = resize_depth(pred, g.shape)
    valid = (g > cfg.min_depth_m) & (g < cfg.max_depth_m)
    gv = g[valid]
    pv = p[valid]
    pv = np.where(np.isfinite(pv) & (pv > 0), pv, cfg.min_depth_m)
    ratio = np.median(gv) / np.median(pv) if cfg.scaling == "median" else 1.0
    pv = np.clip(pv * ratio, cfg.min_depth_m, cfg.max_depth_m)

    def errs(p_, g_):
        t = np.maximum(p_ / g_, g_ / p_)
        d = p_ - g_
        return {"abs_rel": np.mean(np.abs(d) / g_), "sq_rel": np.mean(d**2 / g_), "sq_rel_kitti": np.mean(d**2 / g_**2),
                "rmse": np.sqrt(np.mean(d**2)), "rmse_log": np.sqrt(np.mean((np.log(p_) - np.log(g_)) ** 2)),
                "a1": np.mean(t < 1.25), "a2": np.mean(t < 1.25**2), "a3": np.mean(t < 1.25**3)}

    bins = {f"{lo:g}-{hi:g}": errs(pv[m], gv[m]) for lo, hi in cfg.range_bins_m if (m := (gv >= lo) & (gv < hi)).any()}
    return errs(pv, gv), ratio, bins


def _pair(seed, shape=(48, 64), dtype=np.float32):
    rng = np.random.default_rng(seed)
    g = rng.uniform(0.5, 90, shape)
    g[rng.random(shape) < 0.8] = 0  # sparse, some beyond the 80 m cap
    p = np.where(rng.random(shape) < 0.9, g * rng.uniform(0.7, 1.4, shape) + 0.3, rng.uniform(1, 60, shape)) * 0.4
    p.flat[rng.choice(p.size, 40, replace=False)] = np.nan  # empty predictions count as errors, not skipped
    p.flat[rng.choice(p.size, 40, replace=False)] = -1.0
    return p.astype(dtype), g.astype(dtype)


@pytest.mark.parametrize("scaling", ["median", "none"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_kernels_equal_the_definition_per_image_and_per_bin(scaling, dtype):
    cfg = DepthConfig(scaling=scaling, range_bins_m=((0.0, 10.0), (10.0, 30.0), (30.0, 80.0), (100.0, 200.0)))
    for seed in range(5):
        p, g = _pair(seed, dtype=dtype)
        got, ratio, bins = image_errors(p, g, cfg)
        want, want_ratio, want_bins = _oracle(p, g, cfg)
        assert ratio == pytest.approx(want_ratio, rel=1e-12)
        assert set(got) == set(DEPTH_KEYS) and got == pytest.approx(want, rel=1e-9)
        assert set(bins) == set(want_bins) and "100-200" not in bins  # an empty bin is left out
        for name in bins:
            assert bins[name] == pytest.approx(want_bins[name], rel=1e-9)


def test_a_smaller_prediction_is_resized_in_inverse_depth_and_an_image_without_valid_pixels_is_skipped():
    cfg = DepthConfig()
    p, g = _pair(7, shape=(48, 64), dtype=np.float64)
    small = np.abs(np.nan_to_num(p[::2, ::2], nan=3.0)) + 0.5
    got, _, _ = image_errors(small, g, cfg)
    assert got == pytest.approx(_oracle(small, g, cfg)[0], rel=1e-9)
    assert image_errors(p, np.zeros_like(g), cfg) is None
    m = evaluate_depth([(p, g), (p, np.zeros_like(g))], cfg)
    assert m.images == 1 and m.images_without_valid_gt == 1
    with pytest.raises(MetricError, match=r"no depth image with valid ground truth \(1 images"):
        evaluate_depth([(p, np.zeros_like(g))], cfg)
    with pytest.raises(MetricError, match=r"a depth prediction must be \(H, W\), got shape \(48, 64, 1\)"):
        image_errors(p[..., None], g, cfg)


def test_a_perfect_prediction_scores_zero_error():
    _, g = _pair(3, dtype=np.float64)
    got, ratio, _ = image_errors(g * 2.0, g, DepthConfig())  # any scale: median scaling undoes it
    assert ratio == pytest.approx(0.5) and got["abs_rel"] == pytest.approx(0.0, abs=1e-12) and got["a1"] == 1.0


def test_the_fast_tum_reader_equals_the_line_by_line_reader(tmp_path):
    from thermalbench.geometry import _read_tum_lines, read_tum

    rng = np.random.default_rng(0)
    rows = [f"{1_600_000_000 + 0.1 * i:.9f} {x:.6f} {y:.6f} 0.5 0 0 {np.sin(a):.8f} {np.cos(a):.8f}"
            for i, (x, y, a) in enumerate(rng.normal(size=(50, 3)))]
    rows.insert(10, rows[9])  # an exactly repeated row: kept once
    rows += ["1600000005.5 1 2 3 0 0 0 1", "1.6000000056e9 1 2 3 0 0 0 1", "# a comment", ""]  # exponent: the slow path's
    f = tmp_path / "t.tum"
    f.write_text("\n".join(rows[:-2]) + "\n")
    fast, slow = read_tum(f), _read_tum_lines(f, f.read_text())
    assert np.array_equal(fast.stamps_ns, slow.stamps_ns) and np.array_equal(fast.poses, slow.poses)
    assert fast.repeated_rows == slow.repeated_rows == 1 and len(fast) == 52
    f.write_text("\n".join(rows[:5] + [rows[3]]) + "\n")  # an earlier stamp: the slow path names the line
    with pytest.raises(Exception, match=r"t.tum:6: timestamp .* is not after the previous one"):
        read_tum(f)
