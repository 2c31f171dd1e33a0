"""``classical-vo``: a non-learned monocular visual odometry on the enhanced thermal frames (OpenCV), the row
between "knowing nothing" (the constant-velocity floor) and the learned methods.

Per frame: corners (Shi-Tomasi) tracked from the previous frame by pyramidal Lucas-Kanade; the tracks
undistorted with the sequence's calibration; the essential matrix by RANSAC and the relative pose by
``recoverPose`` (unit translation); the relative scale from triangulation: the depths of the tracks both
pairs triangulated, the previous pair's brought into the current pair's first frame, median ratio
(:func:`relative_scale`). A frame whose motion cannot be estimated (too few tracks or inliers, too little
parallax) keeps the previous motion (constant velocity) and is counted. Monocular: the overall scale is
arbitrary (the harness aligns with Sim(3)).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from baselines.method import Method, Preset
from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError
from thermalbench.geometry import invert, make_transform
from thermalbench.harness.writer import SubmissionSequence

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClassicalVOConfig:
    max_corners: int = 600
    min_tracks: int = 150  # fewer tracked corners: detect anew
    quality: float = 0.01
    min_distance_px: float = 8.0
    ransac_px: float = 1.0  # RANSAC threshold of the essential matrix, in pixels
    min_inliers: int = 20
    min_parallax_px: float = 0.5  # median track length below it: no motion estimated (constant velocity)
    min_scale_points: int = 10  # common triangulated tracks the relative scale needs (else the last scale)

    def __post_init__(self) -> None:
        if self.max_corners < 8 or self.min_inliers < 5 or self.ransac_px <= 0:
            raise ConfigError("classical-vo: max_corners >= 8, min_inliers >= 5 and ransac_px > 0 are required")


def relative_pose(p_prev: NDArray[np.float64], p_cur: NDArray[np.float64], ransac_thresh: float, min_inliers: int
                  ) -> tuple[NDArray[np.float64], NDArray[np.bool_]] | None:
    """``T_cur_prev`` (4, 4) with unit translation from normalised image points ``(N, 2)`` of the same tracks
    in two frames, and the inliers; None when the essential matrix or too few inliers."""
    if len(p_prev) < max(8, min_inliers):
        return None
    E, mask = cv2.findEssentialMat(p_prev, p_cur, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=ransac_thresh)
    if E is None or E.shape != (3, 3):
        return None
    n, R, t, mask = cv2.recoverPose(E, p_prev, p_cur, np.eye(3), mask=mask)
    if n < min_inliers:
        return None
    return make_transform(R, t[:, 0]), mask[:, 0] > 0


def triangulate(T_cur_prev: NDArray[np.float64], p_prev: NDArray[np.float64], p_cur: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """Points ``(N, 3)`` in the previous camera's frame from normalised points of both frames."""
    P0 = np.hstack([np.eye(3), np.zeros((3, 1))])
    X = cv2.triangulatePoints(P0, T_cur_prev[:3], p_prev.T, p_cur.T)
    return (X[:3] / X[3]).T


def relative_scale(prev_pts_in_prev: dict[int, NDArray[np.float64]], T_prev_pprev: NDArray[np.float64],
                   cur_pts_in_prev: dict[int, NDArray[np.float64]], min_points: int) -> float | None:
    """The scale of the current pair's unit translation relative to the previous pair's: for tracks both pairs
    triangulated, ``median(|X_prev| / |X_cur|)`` with the previous pair's points (in its first frame, at its
    scale) moved into the current pair's first frame by ``T_prev_pprev``. None with too few common tracks."""
    common = [k for k in cur_pts_in_prev if k in prev_pts_in_prev]
    if len(common) < min_points:
        return None
    a = np.array([prev_pts_in_prev[k] for k in common]) @ T_prev_pprev[:3, :3].T + T_prev_pprev[:3, 3]
    b = np.array([cur_pts_in_prev[k] for k in common])
    ok = (a[:, 2] > 0) & (b[:, 2] > 0)
    if ok.sum() < min_points:
        return None
    return float(np.median(np.linalg.norm(a[ok], axis=1) / np.linalg.norm(b[ok], axis=1)))


class ClassicalVO(Method):
    name = "classical-vo"
    display_name = "classical monocular VO (OpenCV)"
    summary = "Shi-Tomasi corners, Lucas-Kanade tracking, essential matrix with RANSAC, scale from triangulation"
    inputs = frozenset({"thermal"})
    tasks = frozenset({"trajectory"})
    Config = ClassicalVOConfig
    presets = {"default": Preset(ClassicalVOConfig(), None, "on the enhanced thermal frames at full resolution")}

    def __init__(self, config: ClassicalVOConfig) -> None:
        super().__init__(config)
        self.held = 0  # frames that kept the previous motion
        self.resolution: str | None = None

    def _tracks(self, prev: NDArray[np.uint8], cur: NDArray[np.uint8], pts: NDArray[np.float32],
                ids: NDArray[np.int64]) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int64]]:
        nxt, status, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts, None, winSize=(21, 21), maxLevel=3)
        ok = status[:, 0] == 1
        return pts[ok], nxt[ok], ids[ok]

    def _detect(self, img: NDArray[np.uint8]) -> NDArray[np.float32]:
        c = self.config
        pts = cv2.goodFeaturesToTrack(img, c.max_corners, c.quality, c.min_distance_px)
        return np.zeros((0, 1, 2), np.float32) if pts is None else pts.astype(np.float32)

    def run(self, sequence: Sequence, writer: SubmissionSequence) -> None:
        c, cam = self.config, sequence.calib.thermal
        K = cam.K.astype(np.float64)
        dist = np.asarray(cam.distortion, np.float64) if cam.distortion_model != "none" else None
        self.resolution = f"{cam.width}x{cam.height}"
        poses = np.broadcast_to(np.eye(4), (len(sequence), 4, 4)).copy()
        step = np.eye(4)  # the last estimated T_cur_prev (metric up to the overall scale)
        prev_img = sequence.thermal_enhanced(0)
        pts = self._detect(prev_img)
        ids = np.arange(len(pts), dtype=np.int64)
        next_id = len(pts)
        last_points: dict[int, NDArray[np.float64]] = {}
        for i in range(1, len(sequence)):
            img = sequence.thermal_enhanced(i)
            p0, p1, tid = self._tracks(prev_img, img, pts, ids) if len(pts) else (pts, pts, ids)
            est = None
            if len(p0) >= c.min_inliers and np.median(np.linalg.norm((p1 - p0)[:, 0], axis=1)) >= c.min_parallax_px:
                n0 = cv2.undistortPoints(p0, K, dist)[:, 0].astype(np.float64)
                n1 = cv2.undistortPoints(p1, K, dist)[:, 0].astype(np.float64)
                est = relative_pose(n0, n1, c.ransac_px / float(K[0, 0]), c.min_inliers)
            if est is None:
                self.held += 1
                last_points = {}
            else:
                T, inl = est
                X = triangulate(T, n0[inl], n1[inl])
                cur_points = {int(k): x for k, x in zip(tid[inl], X)}
                s = relative_scale(last_points, step, cur_points, c.min_scale_points) if last_points else None
                s = s if s is not None and np.isfinite(s) and s > 0 else float(np.linalg.norm(step[:3, 3])) or 1.0
                T[:3, 3] *= s
                last_points = {k: x * s for k, x in cur_points.items()}
                step = T
            poses[i] = poses[i - 1] @ invert(step)
            prev_img, pts, ids = img, p1, tid
            if len(pts) < c.min_tracks:
                new = self._detect(img)
                pts = np.concatenate([pts, new]) if len(pts) else new
                ids = np.concatenate([ids, np.arange(next_id, next_id + len(new), dtype=np.int64)])
                next_id += len(new)
        writer.trajectory(sequence.stamps_ns, poses)

    def input_resolution(self) -> str | None:
        return self.resolution

    def precision(self) -> str:
        return "float64"

    def notes(self) -> list[str]:
        return [f"{self.held} frames kept the previous motion (too few tracks, inliers or parallax)"]


__all__ = ["ClassicalVO", "ClassicalVOConfig", "relative_pose", "relative_scale", "triangulate"]
