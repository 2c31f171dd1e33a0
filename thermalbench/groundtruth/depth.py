"""LiDAR depth ground truth for the thermal camera (or the RGB camera).

For frame ``i`` with a valid pose, the sweeps of frames ``i-K .. i+K`` (default K = 5: 11 sweeps, as
KITTI) are

1. deskewed: every point is moved to the world with the LiDAR pose at its own time
   (``T_world_lidar(t) = T_world_thermal(t) @ T_thermal_lidar``, the ground truth interpolated in SE(3));
   sweeps without per-point time use the sweep stamp (deskew off, and the summary says so);
2. projected into frame ``i``'s camera with its distortion model, nearest point per pixel (z-buffer);
3. filtered: points of other sweeps that lie in front of what frame ``i``'s own sweep saw through the
   same pixels are removed (moving objects: inconsistent across sweeps), then see-through points, deeper
   than the nearest depth within a few pixels by more than a relative and absolute margin (occlusion,
   including the LiDAR-camera parallax), are removed; last, pixels next to a depth discontinuity
   (a neighbour differs by more than 10 %) are dropped: at a silhouette a point may land in a pixel
   whose centre sees the other surface;
4. consistency: a pixel is kept where ``consistency_min_sweeps`` of the sweeps put a point near it (within
   ``consistency_radius_px``) at its depth (within ``consistency_rel`` and ``consistency_abs_m``), or where
   frame ``i``'s own sweep does: a point that only one other sweep saw there (misaligned, or seen through a
   gap from that sweep's position) goes.

Products: ``depth_raw/`` (frame ``i``'s sweep alone, z-buffered, deskewed), ``depth/`` (accumulated and
filtered), ``depth_support/`` (uint8: how many sweeps agree with the pixel's depth: a confidence), all in the
KITTI PNG convention, and ``depth_valid_px`` in ``frames.csv``.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench.calib import Calib
from thermalbench.camera import CameraModel
from thermalbench.errors import ConfigError
from thermalbench.geometry import Trajectory, interpolate_poses, invert
from thermalbench.groundtruth import _depth_kernels as K
from thermalbench.layout import DEPTH_SCALE, MISSING_INT, SequenceLayout

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DepthConfig:
    # v2: the occlusion window reaches occlusion_above_px up; depth_support counts agreeing sweeps. v3: the edge
    # window is 2 px at 640 px width (scaled with it like the others; 1 px at 320)
    name: str = "depth-v3"
    sweeps_each_side: int = 5
    deskew: bool = True
    dynamic_filter: bool = True
    occlusion_filter: bool = True
    occlusion_radius_px: int = 3  # at 640 px width; scaled with the image width
    # the window reaches this far above the pixel too (at 640 px): a nearer object's LiDAR rings leave gaps of
    # about f tan(vertical resolution) pixels through which other sweeps see what lies behind it; the ground,
    # nearer below a pixel and farther above it, is not touched
    occlusion_above_px: int = 16
    occlusion_rel: float = 0.03
    occlusion_abs_m: float = 0.10
    edge_filter: bool = True
    edge_radius_px: int = 2  # at 640 px width; scaled with the image width
    edge_rel: float = 0.10
    dynamic_radius_px: int = 2
    dynamic_rel: float = 0.05
    dynamic_abs_m: float = 0.30
    # consistency across sweeps: a pixel is kept where at least consistency_min_sweeps sweeps (its own sweep
    # counting as all of them) put a point within consistency_radius_px (at 640 px) and
    # consistency_rel * d + consistency_abs_m of its depth; 1 turns the test off
    consistency_min_sweeps: int = 1
    consistency_rel: float = 0.03
    consistency_abs_m: float = 0.05
    consistency_radius_px: int = 1
    min_range_m: float = 0.5
    max_range_m: float = 150.0
    max_pose_gap_s: float = 0.25
    camera: str = "thermal"

    def __post_init__(self) -> None:
        if not 0 <= self.sweeps_each_side <= 31:
            raise ConfigError("depth: sweeps_each_side must be within 0..31 (63 sweeps at most)")
        if self.consistency_min_sweeps < 1 or self.consistency_radius_px < 0:
            raise ConfigError("depth: consistency_min_sweeps must be >= 1 and consistency_radius_px >= 0")
        if self.camera not in ("thermal", "rgb"):
            raise ConfigError(f"depth: camera must be thermal or rgb, got {self.camera!r}")


@dataclass
class SweepWorld:
    """A sweep moved to the world: points ``(M, 3)``, and what was dropped or could not be deskewed."""

    points: NDArray[np.float64]
    dropped_invalid: int
    deskewed: bool


class DepthProjector:
    """Moves sweeps to the world and projects them into one camera.

    Args:
        calib: the rig calibration.
        trajectory: ground truth ``T_world_thermal`` (stamps in ns).
        cfg: the settings.
    """

    def __init__(self, calib: Calib, trajectory: Trajectory, cfg: DepthConfig | None = None) -> None:
        self.cfg = cfg or DepthConfig()
        self.calib = calib
        self.traj = trajectory
        self.T_thermal_lidar = calib.require_lidar("LiDAR depth ground truth")
        self.cam: CameraModel = calib.thermal
        # camera frame relative to the thermal frame
        self.T_thermal_cam: NDArray[np.float64] = np.eye(4)
        if self.cfg.camera != "thermal":
            self.cam, self.T_thermal_cam = calib.require_rgb("depth ground truth in the RGB camera")
        self.scale = self.cam.width / 640.0

    def sweep_to_world(self, points: NDArray[np.float32], sweep_stamp_ns: int, has_time: bool = True) -> SweepWorld:
        """``points (N, 6)`` [x y z intensity ring t] in the LiDAR frame to world points."""
        p = np.ascontiguousarray(points, np.float64)
        deskew = self.cfg.deskew and has_time
        # 0.5 ms bins: at 15 m/s a point moves at most 4 mm within half a bin
        ok, bins = K.sweep_bins(p, self.cfg.min_range_m, self.cfg.max_range_m, 5e-4)
        if not deskew:
            bins[:] = 0
        uniq, inv = np.unique(bins, return_inverse=True)
        T_wt, valid = interpolate_poses(self.traj, sweep_stamp_ns + uniq * 500_000, int(self.cfg.max_pose_gap_s * 1e9))
        T_wl = np.ascontiguousarray(T_wt @ self.T_thermal_lidar)
        keep = ok & valid[inv]
        dropped = int(len(p) - keep.sum())
        world = K.transform_binned(p, inv.astype(np.int64), T_wl, keep)
        return SweepWorld(world, dropped, deskew)

    def project(self, sweeps: list[NDArray[np.float64]], stamp_ns: int, reference: int | None
                ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.uint16]] | None:
        """Depth of frame at ``stamp_ns`` from world ``sweeps``; ``reference`` = the frame's own sweep's
        position in the list. Returns (single-sweep depth, accumulated filtered depth, support) or None
        when the frame has no pose."""
        T_wt, ok = interpolate_poses(self.traj, np.array([stamp_ns]), int(self.cfg.max_pose_gap_s * 1e9))
        if not ok[0]:
            return None
        T_cw = invert(T_wt[0] @ self.T_thermal_cam)
        W, H = self.cam.width, self.cam.height
        cam = self.cam
        dist = np.asarray(cam.distortion, np.float64) if cam.distortion_model == "plumb_bob" else np.zeros(0)
        depth = np.zeros((H, W), np.float32)
        owner = np.full((H, W), -1, np.int32)
        count = np.zeros((H, W), np.uint16)
        single = np.zeros((H, W), np.float32)
        R, t = np.ascontiguousarray(T_cw[:3, :3]), np.ascontiguousarray(T_cw[:3, 3])
        for k, pts in enumerate(sweeps):
            K.project_into(np.ascontiguousarray(pts, np.float64), R, t, cam.fx, cam.fy, cam.cx, cam.cy, dist, W, H,
                           k, depth, owner, count, single, -1 if reference is None else reference)
        acc = self.filter(depth, owner, single, reference)
        c = self.cfg
        mask = np.zeros((H, W), np.int64)
        radius = max(0, round(c.consistency_radius_px * self.scale))
        for k, pts in enumerate(sweeps):
            K.agreement(np.ascontiguousarray(pts, np.float64), R, t, cam.fx, cam.fy, cam.cx, cam.cy, dist, W, H, k,
                        acc, c.consistency_rel, c.consistency_abs_m, radius, mask)
        agree = K.popcount(mask)
        own = (mask >> np.int64(reference)) & 1 if reference is not None else np.zeros((H, W), np.int64)
        keep = (agree >= c.consistency_min_sweeps) | (own == 1)
        acc = np.where(keep, acc, np.float32(0))
        support = np.where(acc > 0, agree, 0).astype(np.uint16)
        return single, acc, support


    def filter(self, depth: NDArray[np.float32], owner: NDArray[np.int32], single: NDArray[np.float32],
               reference: int | None) -> NDArray[np.float32]:
        """The accumulated map ``(H, W)`` after the free-space (moving objects), occlusion and edge
        filters of the config (``_depth_kernels.filter_chain`` defines them); ``owner`` says which
        sweep each pixel's point came from, ``single`` is the ``reference`` sweep's own map."""
        c = self.cfg
        return np.asarray(K.filter_chain(depth, owner, single, -1 if reference is None else reference,
                              max(1, round(c.dynamic_radius_px * self.scale)), c.dynamic_rel, c.dynamic_abs_m,
                              max(1, round(c.occlusion_radius_px * self.scale)),
                              max(0, round(c.occlusion_above_px * self.scale)), c.occlusion_rel, c.occlusion_abs_m,
                              max(1, round(c.edge_radius_px * self.scale)), c.edge_rel,
                              c.dynamic_filter and reference is not None,
                              c.occlusion_filter, c.edge_filter), dtype=np.float32)


def compare_depth(pred: NDArray[np.floating], truth: NDArray[np.floating]) -> dict[str, float]:
    """Agreement of a depth map with the true depth at pixel centres, on pixels valid in both."""
    m = (pred > 0) & (truth > 0)
    if not m.any():
        return {"pixels": 0, "median_abs_m": float("nan"), "within_3pct": float("nan"), "within_10pct": float("nan")}
    e = np.abs(pred[m] - truth[m])
    rel = e / truth[m]
    return {"pixels": int(m.sum()), "median_abs_m": float(np.median(e)), "within_3pct": float(np.mean(rel <= 0.03)),
            "within_10pct": float(np.mean(rel <= 0.10))}


def config_variant(cfg: DepthConfig, **changes: Any) -> DepthConfig:
    return replace(cfg, **changes)


def depth_config_dict(cfg: DepthConfig) -> dict[str, Any]:
    return asdict(cfg)




@dataclass
class DepthResult:
    """What :func:`depth_sequence` wrote."""

    frames_with_depth: int
    frames_without_pose: int
    frames_without_lidar: int
    deskewed: bool
    dropped_points: int
    mean_valid_px: float
    elapsed_s: float

    def summary(self) -> str:
        return (f"depth for {self.frames_with_depth} frames ({self.frames_without_pose} without a valid pose, "
                f"{self.frames_without_lidar} without a sweep: no depth), deskew {'on' if self.deskewed else 'OFF'}, "
                f"{self.mean_valid_px:.0f} valid pixels per frame, {self.dropped_points} points dropped (NaN, range, "
                f"no pose), {self.elapsed_s:.1f} s")


@dataclass
class _RangeResult:
    valid_px: NDArray[np.int64]  # of the range's frames, MISSING where no depth
    no_pose: int
    no_lidar: int
    done: int
    dropped: int
    hashes: dict[str, str]





def _depth_range(root: Path, cfg: DepthConfig, trajectory: Trajectory | None, has_time: bool, start: int, stop: int,
                 tick: Any = None) -> _RangeResult:
    """Depth products of frames ``start .. stop-1`` (sweeps up to K frames outside the range are read
    too). Runs in-process or in a worker; ``tick()`` after each frame when given."""
    from concurrent.futures import Future, ThreadPoolExecutor

    from thermalbench.dataset import Sequence, write_png

    seq = Sequence(root)
    traj = trajectory if trajectory is not None else seq.poses()
    proj = DepthProjector(seq.calib, traj, cfg)
    lid = seq.frames["lidar_stamp_ns"]
    n = len(seq)
    valid_pose = seq.frames["pose_valid"] if trajectory is None else np.ones(n, bool)
    cache: dict[int, NDArray[np.float64] | None] = {}
    res = _RangeResult(np.full(stop - start, MISSING_INT, np.int64), 0, 0, 0, 0, {})

    def world(j: int) -> NDArray[np.float64] | None:
        if j not in cache:
            pts = seq.lidar(j) if lid[j] != MISSING_INT else None
            if pts is None:
                cache[j] = None
            else:
                sw = proj.sweep_to_world(pts, int(lid[j]), has_time)
                if start <= j < stop:  # each sweep counted by the range that owns its frame
                    res.dropped += sw.dropped_invalid
                cache[j] = sw.points
            for old in [k for k in cache if k < j - 2 * cfg.sweeps_each_side - 1]:
                del cache[old]
        return cache[j]

    def write(rel: str, img: NDArray[Any]) -> tuple[str, str]:
        return rel, write_png(seq.root / rel, img)

    # PNG encoding and hashing release the GIL: a writer thread overlaps them with the next frame
    writer = ThreadPoolExecutor(1)
    pending: list[Future[tuple[str, str]]] = []
    try:
        for i in range(start, stop):
            if tick is not None:
                tick()
            if not valid_pose[i]:
                res.no_pose += 1
                continue
            if lid[i] == MISSING_INT:
                res.no_lidar += 1
                continue
            js = [j for j in range(i - cfg.sweeps_each_side, i + cfg.sweeps_each_side + 1)
                  if 0 <= j < n and valid_pose[j] and world(j) is not None]
            clouds = [c for j in js if (c := world(j)) is not None]  # all present: js is filtered on it
            out = proj.project(clouds, int(seq.stamps_ns[i]), js.index(i) if i in js else None)
            if out is None:
                res.no_pose += 1
                continue
            single, acc, support = out
            d16, r16, s8, n_valid = K.png_products(acc, single, support, DEPTH_SCALE)
            for kind, img in (("depth_raw", r16), ("depth", d16), ("depth_support", s8)):
                pending.append(writer.submit(write, SequenceLayout.rel(kind, i), img))
            while len(pending) > 12:
                res.hashes.update([pending.pop(0).result()])
            res.valid_px[i - start] = n_valid
            res.done += 1
        res.hashes.update(f.result() for f in pending)
    finally:
        writer.shutdown(wait=True, cancel_futures=True)
    return res


def _depth_worker(*args: Any) -> _RangeResult:
    from numba import set_num_threads

    set_num_threads(1)  # one worker per core: the filters' own threads would only compete
    return _depth_range(*args)


def depth_sequence(seq_root: str | Path, cfg: DepthConfig | None = None, trajectory: Trajectory | None = None,
                   progress: bool = False, *, has_time: bool | None = None, update_manifest_after: bool = True,
                   jobs: int = 1, hashes: dict[str, str] | None = None) -> DepthResult:
    """``thermalbench depth-gt``: write ``depth_raw/``, ``depth/`` and ``depth_support/`` of a sequence,
    ``depth_valid_px`` in ``frames.csv``, and the config and summary in the manifest.

    ``trajectory`` overrides the sequence's ``poses.tum`` (e.g. the synthetic truth, for evaluation).
    ``has_time`` (whether the sweeps carry per-point time) is read from the manifest unless given;
    ingestion passes it and ``update_manifest_after=False``, and writes the manifest itself, last
    (with the written files' sha256, which are added to ``hashes`` when given).
    ``jobs`` worker processes each take contiguous ranges of frames (same bytes for any ``jobs``).

    Raises:
        ConfigError: ``jobs < 1``.
    """
    import time
    from concurrent.futures import ProcessPoolExecutor

    from thermalbench.dataset import FrameTable, Sequence
    from thermalbench.fileio import atomic_write_text

    if jobs < 1:
        raise ConfigError(f"depth: jobs must be >= 1, got {jobs}")
    t0 = time.perf_counter()
    cfg = cfg or DepthConfig()
    root = Path(seq_root)
    seq = Sequence(root)
    if has_time is None:
        has_time = bool(seq.manifest.config.get("ingest", {}).get("lidar_per_point_time", True))
    n = len(seq)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="frame", desc="depth-gt", leave=False, disable=None)
    pieces = min(n, 4 * jobs) if jobs > 1 else 1
    bounds = [n * k // pieces for k in range(pieces + 1)] if n else [0, 0]
    ranges = list(zip(bounds[:-1], bounds[1:]))
    try:
        if len(ranges) > 1:
            with ProcessPoolExecutor(jobs) as pool:
                futures = [pool.submit(_depth_worker, root, cfg, trajectory, has_time, a, b) for a, b in ranges]
                parts = []
                try:
                    for (a, b), f in zip(ranges, futures):
                        parts.append(f.result())
                        if bar is not None:
                            bar.update(b - a)
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
        else:
            parts = [_depth_range(root, cfg, trajectory, has_time, 0, n, tick=bar.update if bar is not None else None)]
    finally:
        if bar is not None:
            bar.close()
    valid_px = np.concatenate([p.valid_px for p in parts]) if parts else np.zeros(0, np.int64)
    done = sum(p.done for p in parts)
    written = {k: v for p in parts for k, v in p.hashes.items()}
    if hashes is not None:
        hashes.update(written)
    cols = dict(seq.frames.columns)
    cols["depth_valid_px"] = valid_px
    atomic_write_text(seq.root / SequenceLayout.FRAMES, FrameTable(cols, seq.frames.extra).to_csv())
    res = DepthResult(done, sum(p.no_pose for p in parts), sum(p.no_lidar for p in parts), cfg.deskew and has_time,
                      sum(p.dropped for p in parts), float(valid_px[valid_px != MISSING_INT].mean()) if done else 0.0,
                      time.perf_counter() - t0)
    if update_manifest_after:
        from thermalbench.dataset import update_manifest

        update_manifest(seq.root, [*sorted(written), "frames.csv"], "depth", depth_record(cfg, res, trajectory is not None),
                        written)
    return res


def depth_record(cfg: DepthConfig, res: DepthResult, override: bool = False) -> dict[str, Any]:
    """What the manifest records of a depth-gt run (no timings, so reruns give the same bytes)."""
    summary = {k: v for k, v in asdict(res).items() if k != "elapsed_s"}
    return {"config": asdict(cfg), "summary": summary, "poses": "override" if override else "poses.tum"}


__all__ = ["DepthConfig", "DepthProjector", "DepthResult", "SweepWorld", "compare_depth", "config_variant",
           "depth_sequence"]
