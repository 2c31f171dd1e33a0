"""Reproduce KITTI's official ``velodyne_raw`` depth map with thermalbench's depth code.

A small adapter turns KITTI's calibration and OXTS record into a thermalbench ``Calib`` and a
constant-velocity ground-truth trajectory; the projection itself is
:class:`thermalbench.groundtruth.depth.DepthProjector` (deskew, projection, z-buffer), the code that
makes the dataset's depth ground truth. The HDL-64 sweep is referenced to the moment the scanner faces
forward (when KITTI triggers the cameras): a point at azimuth ``phi`` was measured
``-phi / (2 pi) x 0.1 s`` from then (the scanner turns clockwise).

Usage: ``python tools/check_kitti_depth.py [REALDATA_DIR]`` (default ``../shared/realdata``). The last
line is ``matched_fraction=<value>``: the fraction of the official valid pixels where our depth lies
within 1 px and 10 cm.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from thermalbench.calib import Calib
from thermalbench.camera import CameraModel
from thermalbench.geometry import Trajectory, invert, make_transform, rot_z
from thermalbench.groundtruth.depth import DepthConfig, DepthProjector

SCAN_PERIOD_S = 0.1


def _kv(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, val = line.partition(":")
        try:
            out[key.strip()] = np.array([float(x) for x in val.split()])
        except ValueError:
            continue
    return out


def kitti_setup(raw: Path) -> tuple[Calib, np.ndarray, dict[str, float]]:
    """Calib (cam 2 as the 'thermal' camera, velodyne as the LiDAR) and the OXTS velocities."""
    v2c = _kv(raw / "calib_velo_to_cam.txt")
    c2c = _kv(raw / "calib_cam_to_cam.txt")
    T_cam0_velo = make_transform(v2c["R"].reshape(3, 3), v2c["T"])
    R_rect = np.eye(4)
    R_rect[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    P = c2c["P_rect_02"].reshape(3, 4)
    K = P[:, :3]
    t = np.linalg.solve(K, P[:, 3])  # P = K [I | t]
    T_cam2_velo = make_transform(np.eye(3), t) @ R_rect @ T_cam0_velo
    w, h = (int(x) for x in c2c["S_rect_02"])
    cam = CameraModel(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    calib = Calib(cam, cam, T_cam2_velo, np.eye(4), np.eye(4), {"thermal": 0, "rgb": 0, "lidar": 0, "gnss": 0})
    ox = np.array([float(x) for x in (raw / "imu_data.txt").read_text().split()])
    # OXTS: 8 vf, 9 vl, 10 vu (m/s), 19 wz (rad/s, yaw rate)
    vel = {"vf": ox[8], "vl": ox[9], "vu": ox[10], "wz": ox[19]}
    return calib, T_cam2_velo, vel


def constant_velocity_trajectory(T_cam_velo: np.ndarray, vel: dict[str, float]) -> Trajectory:
    """``T_world_cam`` around the reference time 0 (world = the camera frame at 0)."""
    taus = np.array([-0.1, -0.05, 0.0, 0.05, 0.1])
    poses = []
    for tau in taus:
        T_velo0_velo = make_transform(rot_z(vel["wz"] * tau), [vel["vf"] * tau, vel["vl"] * tau, vel["vu"] * tau])
        poses.append(T_cam_velo @ T_velo0_velo @ invert(T_cam_velo))
    return Trajectory(np.rint(taus * 1e9).astype(np.int64) + 10**18, np.array(poses))


def main() -> None:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared" / "realdata"
    base = root / "kitti_raw_0001_f5"
    calib, T_cam_velo, vel = kitti_setup(base / "raw")
    scan = np.fromfile(base / "raw" / "lidar_data.bin", dtype=np.float32).reshape(-1, 4)
    official = cv2.imread(str(base / "depth_completion" / "velodyne_raw_image_02.png"), cv2.IMREAD_UNCHANGED) / 256.0
    phi = np.arctan2(scan[:, 1], scan[:, 0])
    tau = -phi / (2 * np.pi) * SCAN_PERIOD_S
    pts = np.zeros((len(scan), 6), np.float32)
    pts[:, :4] = scan
    pts[:, 5] = tau
    traj = constant_velocity_trajectory(T_cam_velo, vel)
    results = {}
    for name, deskew in (("plain projection", False), ("constant-velocity deskew", True)):
        cfg = DepthConfig(sweeps_each_side=0, deskew=deskew, dynamic_filter=False, occlusion_filter=False,
                          edge_filter=False, min_range_m=0.1, max_pose_gap_s=1.0)
        proj = DepthProjector(calib, traj, cfg)
        world = proj.sweep_to_world(pts, 10**18).points
        single, _, _ = proj.project([world], 10**18, 0)
        valid = official > 0
        ok = np.zeros_like(valid)
        ys, xs = np.nonzero(valid)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy = np.clip(ys + dy, 0, official.shape[0] - 1)
                xx = np.clip(xs + dx, 0, official.shape[1] - 1)
                d = single[yy, xx]
                ok[ys, xs] |= (d > 0) & (np.abs(d - official[ys, xs]) <= 0.10)
        results[name] = float(ok[valid].mean())
        print(f"{name}: {int((single > 0).sum())} valid pixels (official {int(valid.sum())}), "
              f"{results[name] * 100:.2f} % of official pixels matched within 1 px and 10 cm")
    print(f"matched_fraction={results['constant-velocity deskew']:.4f}")


if __name__ == "__main__":
    main()
