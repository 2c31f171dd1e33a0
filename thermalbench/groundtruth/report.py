"""How far a converted sequence's ground truth can be trusted: ``thermalbench gt-report``.

Per sequence, from its own files:

- **poses**: valid frames, the GNSS fix status and the horizontal 1-sigma of the fit (``frames.csv``) over time,
  and how many orientations were derived from the track;
- **depth density by range**: the fraction of image pixels that hold a depth in each range bin, for the
  accumulated map (``depth/``) and the single sweep (``depth_raw/``).

With ``lidar``: the **LiDAR-vs-GNSS residuals**, per pair of consecutive sweeps the difference between the
motion KISS-ICP registers (:mod:`thermalbench.groundtruth.lidar_odometry`) and the motion of the LiDAR in the
sequence's ground truth (``T_world_thermal @ T_thermal_lidar`` at the sweeps' times): translation (m) and
rotation (deg).

With ``truth`` (a synthetic recording's ``truth/`` folder: ``poses.tum``, ``thermal_frames.csv``, ``depth/``; or
any trajectory, a TUM or KITTI file, with true depth maps optionally: :class:`Reference`):

- **pose errors** at every frame with a pose: position error (m) and orientation error (deg, the angle of
  ``R_est^T R_true``), against the true pose at the frame's capture time (matched within ``match_ns``);
- **depth errors** at every frame with a true depth map: median absolute error, the fractions within 3 % and
  10 % of the true depth, overall, per range bin of the true depth, and split into pixels at occlusion edges
  of the true depth (a 4-neighbour differing by more than ``edge_rel``, dilated by ``edge_dilate_px``) and
  the rest.

:func:`write_report_html` draws it into one self-contained HTML page.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench.dataset import Dataset, Sequence
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.fileio import atomic_write_text
from thermalbench.geodesy import EnuOrigin, T_enu_enu
from thermalbench.geometry import Trajectory, read_tum, rotation_angle
from thermalbench.groundtruth.depth import compare_depth
from thermalbench.layout import DEPTH_SCALE


@dataclass(frozen=True)
class GtReportConfig:
    # range bins (m) of the density and of the depth errors (by the true depth)
    range_bins_m: tuple[tuple[float, float], ...] = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0),
                                                     (80.0, 150.0))
    match_ns: int = 2_000_000  # a frame's stamp and its true capture time at most this apart
    edge_rel: float = 0.10  # a true-depth neighbour this much nearer or farther makes an occlusion edge
    edge_dilate_px: int = 1
    density_every: int = 1  # density from every n-th frame with depth

    def __post_init__(self) -> None:
        if not self.range_bins_m or any(not 0 <= a < b for a, b in self.range_bins_m):
            raise ConfigError(f"gt-report: range bins must be [low, high) with 0 <= low < high, got {self.range_bins_m}")
        if self.match_ns < 0 or self.edge_rel <= 0 or self.edge_dilate_px < 0 or self.density_every < 1:
            raise ConfigError("gt-report: match_ns >= 0, edge_rel > 0, edge_dilate_px >= 0 and density_every >= 1 "
                              "are required")


def _bin_name(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}"


def occlusion_edges(depth: NDArray[np.floating], rel: float = 0.10, dilate_px: int = 1) -> NDArray[np.bool_]:
    """Pixels of a depth map ``(H, W)`` (``> 0`` valid) next to a discontinuity: a valid 4-neighbour differs by
    more than ``rel`` of the nearer depth; dilated by ``dilate_px``."""
    d = np.asarray(depth, np.float64)
    edge = np.zeros(d.shape, bool)
    for a, b, sl_a, sl_b in ((d[:, :-1], d[:, 1:], (slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                             (d[:-1, :], d[1:, :], (slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        jump = (a > 0) & (b > 0) & (np.abs(a - b) > rel * np.minimum(a, b))
        edge[sl_a] |= jump
        edge[sl_b] |= jump
    if dilate_px:
        k = np.ones((2 * dilate_px + 1, 2 * dilate_px + 1), np.uint8)
        edge = cv2.dilate(edge.astype(np.uint8), k).astype(bool)
    return edge


class _Pooled:
    """Depths pooled over frames per named group of pixels: estimated and true, for :func:`compare_depth`."""

    def __init__(self) -> None:
        self.pred: dict[str, list[NDArray[np.float64]]] = {}
        self.truth: dict[str, list[NDArray[np.float64]]] = {}

    def add(self, name: str, pred: NDArray[np.floating], truth: NDArray[np.floating]) -> None:
        self.pred.setdefault(name, []).append(np.asarray(pred, np.float64))
        self.truth.setdefault(name, []).append(np.asarray(truth, np.float64))

    def figures(self, name: str) -> dict[str, float]:
        if name not in self.pred:
            return compare_depth(np.zeros(0), np.zeros(0))
        return compare_depth(np.concatenate(self.pred[name]), np.concatenate(self.truth[name]))


@dataclass
class GtReport:
    """What :func:`gt_report` found; ``series`` holds the per-frame curves the HTML page draws."""

    sequence: str
    frames: int
    config: GtReportConfig
    poses: dict[str, Any]
    density: dict[str, dict[str, float]]  # product -> range bin -> fraction of the image's pixels
    truth: dict[str, Any] | None = None
    series: dict[str, list[float]] = field(default_factory=dict)
    lidar: dict[str, Any] | None = None  # the LiDAR-vs-GNSS residuals

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return {"sequence": self.sequence, "frames": self.frames, "config": asdict(self.config), "poses": self.poses,
                "density": self.density, "lidar": self.lidar, "truth": self.truth}

    def summary(self) -> str:
        p = self.poses
        lines = [f"{self.sequence}: {self.frames} frames, {p['valid']} with a pose "
                 f"(position sigma median {p['sigma_median_m']:.3f} m, 95th percentile {p['sigma_p95_m']:.3f} m; "
                 f"{p['orientation_derived']} orientations from the track)"]
        dens = self.density.get("depth", {})
        if dens:
            lines.append("  depth density (share of the image's pixels) by range: "
                         + ", ".join(f"{b} m {v:.2%}" for b, v in dens.items()))
        if self.lidar:
            li = self.lidar
            lines.append(f"  LiDAR odometry vs the ground truth over {li['pairs']} sweep pairs: translation median "
                         f"{100 * li['trans_median_m']:.1f} cm (95th percentile {100 * li['trans_p95_m']:.1f} cm), "
                         f"rotation median {li['rot_median_deg']:.3f} deg ({li['rot_p95_deg']:.3f})")
        if self.truth:
            pe, dep = self.truth["pose"], self.truth["depth"]
            lines.append(f"  pose vs truth on {pe['frames']} frames: position RMSE {pe['position_rmse_m']:.3f} m, "
                         f"orientation median {pe['orientation_median_deg']:.3f} deg")
            groups = [(n, dep[n]) for n in ("all", "edges", "away_from_edges")]
            groups += [(f"{b} m", d) for b, d in dep["by_range"].items()]
            for name, d in groups:
                if d["pixels"]:
                    lines.append(f"  depth vs truth, {name.replace('_', ' ')}: {d['pixels']} px, median "
                                 f"{100 * d['median_abs_m']:.1f} cm, within 3 % {d['within_3pct']:.2%}, "
                                 f"within 10 % {d['within_10pct']:.2%}")
        return "\n".join(lines)


def _density(seq: Sequence, product: str, cfg: GtReportConfig) -> dict[str, float]:
    """Mean share of the image's pixels with a ``product`` depth in each range bin (frames that have one)."""
    frames = seq.frames_with(product)[:: cfg.density_every]
    if not frames:
        return {}
    counts = np.zeros(len(cfg.range_bins_m))
    total = 0
    for i in frames:
        d = seq.depth(i, product)
        if d is None:
            continue
        total += d.size
        for k, (lo, hi) in enumerate(cfg.range_bins_m):  # [lo, hi) of the valid depths, as the truth's bins
            counts[k] += int(np.count_nonzero((d > 0) & (d >= lo) & (d < hi)))
    return {_bin_name(lo, hi): float(c / total) if total else 0.0 for (lo, hi), c in zip(cfg.range_bins_m, counts)}


def _truth_frames(truth: Path) -> tuple[NDArray[np.int64], dict[int, bool]]:
    """The true capture stamps and which of them have a true depth map."""
    path = truth / "thermal_frames.csv"
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        caps = {int(r["capture_ns"]): r.get("truth_depth") == "1" for r in rows}
    except (OSError, KeyError, ValueError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not a truth frame table (capture_ns, truth_depth): {exc}") from exc
    return np.array(sorted(caps), np.int64), caps


def _frame_change(truth: Path, seq: Sequence) -> NDArray[np.float64]:
    """``T_seqenu_truthenu``: the truth's local ENU frame (``settings.json``'s ``enu_origin``) into the sequence's
    (its manifest's ``enu_origin``); the sequence's origin is its first valid fix unless configured."""
    import json

    path = truth / "settings.json"
    try:
        o = json.loads(path.read_text(encoding="utf-8"))["enu_origin"]
        t_origin = EnuOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["height_m"]))
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: no enu_origin (lat_deg, lon_deg, height_m) of the truth's frame: {exc}") from exc
    return T_enu_enu(_sequence_origin(seq, "the truth"), t_origin)


def _sequence_origin(seq: Sequence, what: str) -> EnuOrigin:
    """The sequence's ENU origin (its manifest's).

    Raises:
        DatasetError: the manifest has none.
    """
    so = seq.manifest.enu_origin
    if so is None:
        raise DatasetError(f"{seq.root}: the manifest has no enu_origin to place {what} in")
    return EnuOrigin(float(so["lat_deg"]), float(so["lon_deg"]), float(so["height_m"]))


@dataclass(frozen=True)
class Reference:
    """What the report compares the ground truth against: ``poses (N, 4, 4)`` in the sequence's ENU frame at its
    frames, ``ok (N,)`` where the reference has a pose for a frame, and each frame's true depth map (``depth``: frame
    index -> a uint16 PNG, metres x 256). ``frame``: how the reference was put in the sequence's frame (``enu origin`` or
    ``se3 aligned``)."""

    source: str
    poses: NDArray[np.float64]
    ok: NDArray[np.bool_]
    depth: dict[int, Path]
    frame: str


def synthetic_reference(seq: Sequence, truth: Path, cfg: GtReportConfig) -> Reference:
    """A synthetic recording's ``truth/`` folder (``poses.tum`` at the true capture times, ``thermal_frames.csv``,
    ``settings.json``'s ENU origin, ``depth/<capture_ns>.png``): each frame matched to its true capture time within
    ``cfg.match_ns``, the true pose there.

    Raises:
        DatasetError: a file of the folder missing or not what it must be; no capture time near the sequence's frames.
    """
    caps, has_depth = _truth_frames(truth)
    if not len(caps):
        raise DatasetError(f"{truth / 'thermal_frames.csv'}: no frames")
    true_poses = read_tum(truth / "poses.tum")
    T_seq_truth = _frame_change(truth, seq)
    stamps = seq.stamps_ns
    k = np.clip(np.searchsorted(caps, stamps), 1, len(caps) - 1) if len(caps) > 1 else np.zeros(len(stamps), np.int64)
    if len(caps) > 1:
        k = np.where(np.abs(caps[k - 1] - stamps) <= np.abs(caps[k] - stamps), k - 1, k)
    matched = np.abs(caps[k] - stamps) <= cfg.match_ns
    if not matched.any():
        raise DatasetError(f"{truth}: no true capture time within {cfg.match_ns / 1e6:g} ms of a frame of {seq.root}: "
                           "not this sequence's truth")
    tp_index = {int(t): j for j, t in enumerate(true_poses.stamps_ns)}
    poses = np.broadcast_to(np.eye(4), (len(stamps), 4, 4)).copy()
    ok = np.zeros(len(stamps), bool)
    depth: dict[int, Path] = {}
    for i in np.flatnonzero(matched):
        cap = int(caps[k[i]])
        j = tp_index.get(cap)
        if j is not None:
            poses[i], ok[i] = T_seq_truth @ true_poses.poses[j], True
        if has_depth[cap]:
            depth[int(i)] = truth / "depth" / f"{cap}.png"
    return Reference(str(truth), poses, ok, depth, "enu origin")


def pose_file_reference(seq: Sequence, path: Path, *, fmt: str = "auto", times: Path | None = None,
                        offset_ns: int = 0, origin: tuple[float, float, float] | None = None,
                        depth_dir: Path | None = None, max_gap_ns: int = 250_000_000) -> Reference:
    """Any trajectory as the reference: a TUM file, or KITTI (with its ``times`` file, else matched by frame index);
    ``offset_ns`` added to its stamps (its clock minus the sequence's); interpolated (SE(3)) at each frame's stamp
    where its poses around it are at most ``max_gap_ns`` apart. ``origin`` ``(lat, lon, height)``: the reference's
    ENU origin, which places it in the sequence's frame exactly; without it the reference is SE(3)-aligned (Umeyama,
    no scale) onto the sequence's valid poses, and the report says so. ``depth_dir``: true depth maps named by the
    sequence's frame index (``000123.png``, uint16, metres x 256).

    Raises:
        PoseFileError, DatasetError: the file's own errors; no frame of the sequence within the reference's time
            span (is the offset right?); too few poses to align.
    """
    from thermalbench.geometry import interpolate_poses, read_pose_file
    from thermalbench.metrics.trajectory import align_poses

    ref, key = read_pose_file(path, fmt, times)
    n = len(seq)
    if key == "index":
        idx = ref.stamps_ns.astype(np.int64)  # KITTI without times: keyed by frame index
        keep = (idx >= 0) & (idx < n)
        ok = np.zeros(n, bool)
        ok[idx[keep]] = True
        poses = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        poses[idx[keep]] = ref.poses[keep]
    else:
        shifted = Trajectory(ref.stamps_ns + int(offset_ns), ref.poses)
        poses, ok = interpolate_poses(shifted, seq.stamps_ns, max_gap_ns)
    if not ok.any():
        span = f"{ref.stamps_ns[0] / 1e9:.3f}..{ref.stamps_ns[-1] / 1e9:.3f} s" if len(ref) else "no poses"
        raise DatasetError(f"{path}: no frame of {seq.root} within its time span ({span}, offset "
                           f"{offset_ns / 1e6:g} ms; the frames: {seq.stamps_ns[0] / 1e9:.3f}..{seq.stamps_ns[-1] / 1e9:.3f}"
                           " s): is --truth-offset-ms right?")
    if origin is not None:
        frame = "enu origin"
        T = T_enu_enu(_sequence_origin(seq, "the reference"), EnuOrigin(*map(float, origin)))
        poses = np.where(ok[:, None, None], T @ poses, poses)
    else:  # onto the sequence's valid poses, by the trajectory metrics' own SE(3) alignment
        both = ok & np.asarray(seq.frames["pose_valid"], bool)
        est = seq.poses()
        mine = est.poses[np.searchsorted(est.stamps_ns, seq.stamps_ns[both])] if both.any() else np.zeros((0, 4, 4))
        try:
            poses[both] = align_poses(mine, poses[both], "se3")[0]
        except ConfigError as exc:
            raise DatasetError(f"{path}: cannot align the reference to {seq.root} without its origin ({exc}); give "
                               "--truth-origin LAT,LON,HEIGHT") from exc
        ok = both  # the frames compared: the aligned ones
        frame = "se3 aligned"
    depth = {}
    if depth_dir is not None:
        if not Path(depth_dir).is_dir():
            raise DatasetError(f"{depth_dir}: not a folder of true depth maps (<frame:06d>.png)")
        for f in Path(depth_dir).glob("*.png"):
            if f.stem.isdigit() and int(f.stem) < n:
                depth[int(f.stem)] = f
    return Reference(str(path), poses, ok, depth, frame)


def _truth_errors(seq: Sequence, ref: Reference, cfg: GtReportConfig, series: dict[str, list[float]]) -> dict[str, Any]:
    stamps = seq.stamps_ns
    # pose errors
    valid = np.asarray(seq.frames["pose_valid"], bool)
    est = seq.poses()
    pos_err, rot_err, t_err = [], [], []
    est_index = {int(s): j for j, s in enumerate(est.stamps_ns)}
    for i in np.flatnonzero(valid & ref.ok):
        e = est_index.get(int(stamps[i]))
        if e is None:
            continue
        T, P = ref.poses[i], est.poses[e]
        pos_err.append(float(np.linalg.norm(P[:3, 3] - T[:3, 3])))
        rot_err.append(float(np.degrees(rotation_angle(P[:3, :3].T @ T[:3, :3]))))
        t_err.append((int(stamps[i]) - int(stamps[0])) / 1e9)
    pe = np.array(pos_err)
    re = np.array(rot_err)
    series.update({"pose_t_s": t_err, "position_error_m": pos_err, "orientation_error_deg": rot_err})
    pose = {"frames": len(pe),
            "position_rmse_m": float(np.sqrt(np.mean(pe**2))) if len(pe) else math.nan,
            "position_median_m": float(np.median(pe)) if len(pe) else math.nan,
            "orientation_median_deg": float(np.median(re)) if len(re) else math.nan,
            "orientation_p95_deg": float(np.percentile(re, 95)) if len(re) else math.nan}
    # depth errors, pooled over every frame's pixels
    pool = _Pooled()
    frames_compared = 0
    for frame, path in sorted(ref.depth.items()):
        pred = seq.depth(frame)
        if pred is None or not path.exists():
            continue
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.shape != pred.shape:
            raise DatasetError(f"{path}: not a {pred.shape[1]}x{pred.shape[0]} 16-bit depth PNG")
        tdep = raw.astype(np.float64) / DEPTH_SCALE
        m = (pred > 0) & (tdep > 0)
        if not m.any():
            continue
        frames_compared += 1
        edges = occlusion_edges(tdep, cfg.edge_rel, cfg.edge_dilate_px)
        pool.add("all", pred[m], tdep[m])
        pool.add("edges", pred[m & edges], tdep[m & edges])
        pool.add("away_from_edges", pred[m & ~edges], tdep[m & ~edges])
        for lo, hi in cfg.range_bins_m:
            b = m & (tdep >= lo) & (tdep < hi)
            pool.add(_bin_name(lo, hi), pred[b], tdep[b])
    depth: dict[str, Any] = {"frames": frames_compared,
                             **{n: pool.figures(n) for n in ("all", "edges", "away_from_edges")},
                             "by_range": {_bin_name(lo, hi): pool.figures(_bin_name(lo, hi)) for lo, hi in cfg.range_bins_m}}
    return {"folder": ref.source, "frame": ref.frame, "pose": pose, "depth": depth}


def _lidar_residuals(seq: Sequence, series: dict[str, list[float]], progress: bool) -> dict[str, Any]:
    from thermalbench.geometry import interpolate_poses, invert
    from thermalbench.groundtruth.lidar_odometry import lidar_odometry

    odo = lidar_odometry(seq, progress=progress)
    T_wt, ok = interpolate_poses(seq.poses(), odo.stamps_ns, 250_000_000)
    T_wl = T_wt @ seq.calib.require_lidar("the LiDAR consistency check")
    trans, rot, t = [], [], []
    for k in range(1, len(odo.stamps_ns)):
        if not (ok[k] and ok[k - 1]):
            continue
        d = invert(invert(T_wl[k - 1]) @ T_wl[k]) @ (invert(odo.poses[k - 1]) @ odo.poses[k])
        trans.append(float(np.linalg.norm(d[:3, 3])))
        rot.append(float(np.degrees(rotation_angle(d[:3, :3]))))
        t.append((int(odo.stamps_ns[k]) - int(seq.stamps_ns[0])) / 1e9)
    series.update({"lidar_t_s": t, "lidar_trans_residual_m": trans, "lidar_rot_residual_deg": rot})
    tr, ro = np.array(trans), np.array(rot)
    return {"sweeps": len(odo.stamps_ns), "pairs": len(tr), "deskewed": odo.deskewed,
            "trans_median_m": float(np.median(tr)) if len(tr) else math.nan,
            "trans_p95_m": float(np.percentile(tr, 95)) if len(tr) else math.nan,
            "rot_median_deg": float(np.median(ro)) if len(ro) else math.nan,
            "rot_p95_deg": float(np.percentile(ro, 95)) if len(ro) else math.nan}


def gt_report(sequence: str | Path, truth: str | Path | None = None, config: GtReportConfig | None = None, *,
              lidar: bool = False, progress: bool = False, truth_format: str = "auto",
              truth_times: str | Path | None = None, truth_offset_ns: int = 0,
              truth_origin: tuple[float, float, float] | None = None,
              truth_depth: str | Path | None = None) -> GtReport:
    """The fidelity report of the converted sequence folder ``sequence`` (``DATASET/SEQUENCE``), against ``truth``
    when given: a synthetic recording's ``truth/`` folder (:func:`synthetic_reference`), or any pose file, TUM or
    KITTI (:func:`pose_file_reference`, with ``truth_format``, ``truth_times``, ``truth_offset_ns``,
    ``truth_origin`` and ``truth_depth``).

    Raises:
        DatasetError, PoseFileError: not a converted sequence, a truth folder that is not one or belongs to another
            drive, a pose file that cannot be read or placed.
    """
    cfg = config or GtReportConfig()
    root = Path(sequence)
    if not (root / "manifest.json").is_file():
        raise DatasetError(f"{root}: not a converted sequence (no manifest.json)")
    seq = Dataset(root.parent).sequence(root.name)
    f = seq.frames
    valid = np.asarray(f["pose_valid"], bool)
    sigma = np.asarray(f["pos_std_m"], np.float64)
    status = np.asarray(f["gnss_status"], np.float64)
    t = (seq.stamps_ns - seq.stamps_ns[0]) / 1e9 if len(seq) else np.zeros(0)
    sv = sigma[valid & np.isfinite(sigma)]
    statuses = {str(int(s)): int(np.sum(status[valid] == s)) for s in np.unique(status[valid & np.isfinite(status)])}
    poses = {"valid": int(valid.sum()),
             "sigma_median_m": float(np.median(sv)) if len(sv) else math.nan,
             "sigma_p95_m": float(np.percentile(sv, 95)) if len(sv) else math.nan,
             "sigma_max_m": float(np.max(sv)) if len(sv) else math.nan,
             "status_counts": statuses,
             "orientation_derived": int(np.sum(np.asarray(f["orientation_derived"], bool) & valid))}
    series: dict[str, list[float]] = {"t_s": t.tolist(), "sigma_m": np.where(valid, sigma, np.nan).tolist()}
    density = {p: _density(seq, p, cfg) for p in ("depth", "depth_raw")}
    report = GtReport(root.name, len(seq), cfg, poses, {k: v for k, v in density.items() if v}, None, series)
    if lidar:
        report.lidar = _lidar_residuals(seq, series, progress)
    if truth is not None:
        tpath = Path(truth)
        if tpath.is_dir():
            if not (tpath / "poses.tum").is_file():
                raise DatasetError(f"{tpath}: not a truth folder (no poses.tum)")
            ref = synthetic_reference(seq, tpath, cfg)
        elif tpath.is_file():
            ref = pose_file_reference(seq, tpath, fmt=truth_format, times=Path(truth_times) if truth_times else None,
                                      offset_ns=truth_offset_ns, origin=truth_origin,
                                      depth_dir=Path(truth_depth) if truth_depth else None)
        else:
            raise DatasetError(f"{tpath}: no such truth folder or pose file")
        report.truth = _truth_errors(seq, ref, cfg, series)
    return report


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def write_report_html(report: GtReport, out: str | Path) -> Path:
    """One self-contained HTML page (figures inline) of ``report``, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: list[tuple[str, str]] = []
    s = report.series
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(s["t_s"], s["sigma_m"], lw=1)
    ax.set_xlabel("time since the first frame (s)")
    ax.set_ylabel("position 1-sigma (m)")
    ax.set_title("GNSS position sigma per frame (gaps: no pose)")
    figs.append(("pose sigma", _png(fig)))
    plt.close(fig)
    if report.density:
        fig, ax = plt.subplots(figsize=(8, 3))
        bins = [_bin_name(a, b) for a, b in report.config.range_bins_m]
        w = 0.8 / len(report.density)
        for k, (prod, d) in enumerate(report.density.items()):
            ax.bar(np.arange(len(bins)) + k * w, [100 * d[b] for b in bins], w, label=prod)
        ax.set_xticks(np.arange(len(bins)) + 0.4 - w / 2, [f"{b} m" for b in bins])
        ax.set_ylabel("pixels with depth (% of image)")
        ax.set_title("depth density by range")
        ax.legend()
        figs.append(("density", _png(fig)))
        plt.close(fig)
    def over_time(name: str, t: str, top: str, top_label: str, bottom: str, bottom_label: str, title: str) -> None:
        """Two scatter panels over time: ``top`` in cm (metres in the series), ``bottom`` as it is."""
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        a1.plot(s[t], np.array(s[top]) * 100, ".", ms=2)
        a1.set_ylabel(top_label)
        a2.plot(s[t], s[bottom], ".", ms=2)
        a2.set_ylabel(bottom_label)
        a2.set_xlabel("time since the first frame (s)")
        a1.set_title(title)
        figs.append((name, _png(fig)))
        plt.close(fig)

    if report.lidar:
        over_time("LiDAR vs GNSS", "lidar_t_s", "lidar_trans_residual_m", "translation (cm)", "lidar_rot_residual_deg",
                  "rotation (deg)", "LiDAR odometry minus ground-truth motion, per sweep pair")
    if report.truth:
        over_time("pose errors", "pose_t_s", "position_error_m", "position error (cm)", "orientation_error_deg",
                  "orientation error (deg)", "pose vs truth")
        br = report.truth["depth"]["by_range"]
        fig, ax = plt.subplots(figsize=(8, 3))
        names = list(br)
        for k, (key, label) in enumerate((("within_3pct", "within 3 %"), ("within_10pct", "within 10 %"))):
            ax.bar(np.arange(len(names)) + 0.4 * k, [100 * br[n][key] for n in names], 0.4, label=label)
        ax.set_xticks(np.arange(len(names)) + 0.2, [f"{n} m" for n in names])
        ax.set_ylabel("pixels (% of those compared)")
        ax.set_ylim(0, 100)
        ax.set_title("depth vs truth by true range")
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
        figs.append(("depth errors", _png(fig)))
        plt.close(fig)
    body = ["<!DOCTYPE html>", "<html><head><meta charset='utf-8'>",
            f"<title>ground-truth report: {html.escape(report.sequence)}</title>",
            "<style>body{font-family:sans-serif;max-width:900px;margin:auto}pre{background:#f4f4f4;padding:8px}</style>",
            "</head><body>", f"<h1>Ground-truth report: {html.escape(report.sequence)}</h1>",
            f"<pre>{html.escape(report.summary())}</pre>"]
    body += [f"<h2>{html.escape(t)}</h2><img alt='{html.escape(t)}' src='data:image/png;base64,{b}'>" for t, b in figs]
    body.append("</body></html>")
    out = Path(out)
    atomic_write_text(out, "\n".join(body) + "\n")
    return out


__all__ = ["GtReport", "GtReportConfig", "gt_report", "occlusion_edges", "write_report_html"]
