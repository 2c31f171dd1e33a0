"""``thermalbench plot``: trajectory overlays (as the paper's figure), PR curves and depth error by range.

Figures are drawn with matplotlib's Agg backend (no screen needed) and written atomically.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import ConfigError
from thermalbench.fileio import atomic_write_with
from thermalbench.geometry import read_pose_file
from thermalbench.harness.report import ScoreReport
from thermalbench.metrics.trajectory import align_poses, associate
from thermalbench.progress import plural

log = logging.getLogger(__name__)


@dataclass
class PlotResult:
    path: Path
    what: str

    def summary(self) -> str:
        return f"wrote {self.path} ({self.what})"


def _figure() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def _figure_path(out: str | Path) -> Path:
    """``out`` checked before anything is read or drawn.

    Raises:
        OutputError: a suffix other than .png, .pdf or .svg, or a folder.
    """
    from thermalbench.errors import OutputError
    from thermalbench.fileio import guard_output

    p = guard_output(out, "figure", lambda _: True, overwrite=True)  # the folder check every output gets
    if p.suffix.lower() not in FIGURE_SUFFIXES:
        raise OutputError(f"{p}: a figure is written as .png, .pdf or .svg (by --out's suffix), not "
                          f"{p.suffix or 'a name without a suffix'}")
    return p


def _save(fig: Any, out: Path) -> None:
    atomic_write_with(out, lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches="tight", format=out.suffix[1:].lower()))


def label_of(path: str | Path) -> str:
    """A trajectory's legend label: the submission's ``method version`` from its ``meta.yaml`` (a file in a
    submission's ``trajectories/``), else the file's parent folder and name (``run1/09`` rather than ``09``)."""
    p = Path(path)
    meta = p.parent.parent / "meta.yaml" if p.parent.name == "trajectories" else None
    if meta is not None and meta.is_file():
        from thermalbench.fileio import read_yaml

        try:
            m = read_yaml(meta, ConfigError)
            if isinstance(m, dict) and m.get("method"):
                return f"{m['method']} {m.get('version', '')}".strip()
        except ConfigError as exc:  # an unreadable meta.yaml: the label falls back to the file's name
            log.debug("%s: no label from it (%s)", meta, exc)
    return f"{p.parent.name}/{p.stem}" if p.parent.name else p.stem


def gaps_as_breaks(stamps_ns: NDArray[np.int64], xy: NDArray[np.float64], factor: float = 3.0) -> NDArray[np.float64]:
    """``xy (N, 2)`` with a NaN row where consecutive stamps are more than ``factor`` median periods apart, so a
    line plot stops at a gap (a GNSS outage) instead of drawing a chord across it."""
    if len(stamps_ns) < 3:
        return xy
    dt = np.diff(stamps_ns.astype(np.float64))
    cut = np.flatnonzero(dt > factor * np.median(dt)) + 1
    return np.insert(xy.astype(np.float64), cut, np.nan, axis=0)


def plot_trajectory(gt_path: str | Path, est_paths: list[str | Path], out: str | Path, *, align: str = "sim3",
                    fmt: str = "auto", labels: list[str] | None = None) -> PlotResult:
    """Top view of estimates aligned onto the ground truth, like the paper's trajectory figure: the plane
    of the ground truth's two widest axes (x-y for ENU poses, x-z for KITTI camera poses). Each file's format is
    ``fmt`` (``auto``: detected by its column count); legends are ``labels``, else each estimate's submission
    name (:func:`label_of`), with its ATE; lines break at the ground truth's gaps."""
    out = _figure_path(out)
    from thermalbench.metrics.trajectory import TrajectoryConfig, evaluate_trajectory

    gt, gt_key = read_pose_file(gt_path, fmt)
    a, b = sorted(np.argsort(np.ptp(gt.positions, axis=0))[-2:])
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 7))
    g = gaps_as_breaks(gt.stamps_ns, gt.positions[:, [a, b]])
    ax.plot(g[:, 0], g[:, 1], "k-", lw=2, label="ground truth")
    for k, p in enumerate(est_paths):
        est, key = read_pose_file(p, fmt)
        if key != gt_key:
            raise ConfigError(f"{p}: keyed by {key} and the ground truth by {gt_key}: give both in one format")
        tol = 10_000_000 if key == "stamp" else 0
        gi, ei = associate(gt.stamps_ns, est.stamps_ns, tol)
        if len(gi) < 3:
            raise ConfigError(f"{p}: fewer than 3 poses pair with the ground truth")
        A, s = align_poses(gt.poses[gi], est.poses[ei], align)
        ate = evaluate_trajectory(gt, est, TrajectoryConfig(align=align, max_time_diff_ns=tol)).ate_rmse_m
        name = labels[k] if labels and k < len(labels) else label_of(p)
        e = gaps_as_breaks(gt.stamps_ns[gi], A[:, [a, b], 3])
        ax.plot(e[:, 0], e[:, 1], "-", lw=1.2, label=f"{name}: ATE {ate:.2f} m ({align}, scale {s:.3g})")
    ax.set_aspect("equal")
    ax.set_xlabel(f"{'xyz'[a]} (m)")
    ax.set_ylabel(f"{'xyz'[b]} (m)")
    ax.legend(loc="best")
    _save(fig, Path(out))
    plt.close(fig)
    return PlotResult(Path(out), f"{plural(len(est_paths), 'trajectory', 'trajectories')} against the ground truth")


def _load_result(path: str | Path) -> ScoreReport:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not a readable score JSON: {exc}") from exc
    return ScoreReport.from_json(data, str(path))


def plot_pr(result_paths: list[str | Path], out: str | Path) -> PlotResult:
    """Precision-recall curves of the loop detections of one or more score JSONs, one line per sequence."""
    out = _figure_path(out)
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 5))
    n = 0
    for rp in result_paths:
        res = _load_result(rp)
        for seq, lm in res.loops.items():
            curve = lm.pr_curve
            if not curve or not curve["recall"]:
                continue
            ax.step(curve["recall"], curve["precision"], where="post", label=f"{res.meta.method} {seq} (AP {lm.auc:.2f})")
            n += 1
    if n == 0:
        raise ConfigError("no loop PR curve in the given results (score a submission with loops/ first)")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.legend(loc="lower left", fontsize=8)
    _save(fig, Path(out))
    plt.close(fig)
    return PlotResult(Path(out), plural(n, "PR curve"))


def plot_depth_by_range(result_paths: list[str | Path], out: str | Path, metric: str = "abs_rel") -> PlotResult:
    """A depth metric per ground-truth range bin, one group of bars per method and sequence."""
    out = _figure_path(out)
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7, 4))
    series: list[tuple[str, dict[str, float]]] = []
    for rp in result_paths:
        res = _load_result(rp)
        for seq, d in res.depth.items():
            series.append((f"{res.meta.method} {seq}", {b: v[metric] for b, v in d.by_range.items()}))
    if not series:
        raise ConfigError("no depth results in the given results (score a submission with depth/ first)")
    bins = sorted({b for _, s in series for b in s}, key=lambda b: float(b.split("-")[0]))
    width = 0.8 / len(series)
    for k, (name, s) in enumerate(series):
        ax.bar(np.arange(len(bins)) + k * width, [s.get(b, np.nan) for b in bins], width, label=name)
    ax.set_xticks(np.arange(len(bins)) + 0.4 - width / 2, [f"{b} m" for b in bins])
    ax.set_ylabel(metric)
    ax.legend(fontsize=8)
    _save(fig, Path(out))
    plt.close(fig)
    return PlotResult(Path(out), f"{metric} in {plural(len(bins), 'range bin')} for {len(series)} series")


__all__ = ["PlotResult", "plot_depth_by_range", "plot_pr", "plot_trajectory"]
