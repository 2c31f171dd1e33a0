"""The rig's geometry: where each sensor sits on the car, its intrinsics, and its clock.

Body frame: x forward, y left, z up, on the road surface. Cameras use optical frames
(x right, y down, z forward); the LiDAR and the antenna use x forward, y left, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thermalbench.calib import Calib
from thermalbench.camera import CameraModel
from thermalbench.geometry import invert, make_transform, rot_y, rot_z
from thermalbench.synth.config import FRAME_IDS, GPS_MINUS_UTC_NS, SynthConfig

# body -> optical frame axes: optical z = body x, optical x = -body y, optical y = -body z
_R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Rig:
    """Sensor placements ``T_body_<sensor>`` and camera models for one configuration."""

    thermal: CameraModel
    rgb: CameraModel
    T_body_thermal: NDArray[np.float64]
    T_body_rgb: NDArray[np.float64]
    T_body_lidar: NDArray[np.float64]
    T_body_gnss: NDArray[np.float64]
    time_offsets_ns: dict[str, int]

    @classmethod
    def from_config(cls, cfg: SynthConfig) -> Rig:
        W, H = cfg.width, cfg.height
        # MAGNITY 640x480 with a ~50 deg horizontal field of view and mild barrel distortion
        f_t = 0.5 * W / np.tan(np.radians(25.0))
        thermal = CameraModel(W, H, f_t, f_t, W / 2 - 0.5 + 0.0036 * W, H / 2 - 0.5 - 0.0042 * H,
                              "plumb_bob", (-0.16, 0.055, 0.0004, -0.0006, 0.0))
        # RealSense D455 colour stream at 640x480 (~80 deg horizontal)
        f_c = 0.6 * W
        rgb = CameraModel(W, H, f_c, f_c, W / 2 - 0.5 - 0.002 * W, H / 2 - 0.5 + 0.003 * H,
                          "plumb_bob", (0.012, -0.021, 0.0002, 0.0001, 0.0))
        R_t = rot_z(np.radians(0.6)) @ rot_y(np.radians(4.0)) @ _R_BODY_OPTICAL
        R_c = rot_z(np.radians(-0.8)) @ rot_y(np.radians(3.0)) @ _R_BODY_OPTICAL
        T_body_thermal = make_transform(R_t, [1.80, 0.00, 1.55])
        T_body_rgb = make_transform(R_c, [1.80, 0.12, 1.50])
        T_body_lidar = make_transform(rot_z(np.radians(1.2)), [0.90, 0.00, 1.95])
        T_body_gnss = make_transform(np.eye(3), [-0.40, 0.35, 1.85])
        offsets = {
            "thermal": -int(round(cfg.thermal_header_delay_ms * 1e6)),
            "rgb": -int(round(cfg.rgb_header_delay_ms * 1e6)),
            "lidar": -int(round(cfg.lidar_header_delay_ms * 1e6)),
            "gnss": -GPS_MINUS_UTC_NS if cfg.gps_time else 0,
        }
        return cls(thermal, rgb, T_body_thermal, T_body_rgb, T_body_lidar, T_body_gnss, offsets)

    def calib(self) -> Calib:
        """The calibration a user of this rig would have (exact: the generator knows the truth)."""
        T_thermal_body = invert(self.T_body_thermal)
        return Calib(
            thermal=self.thermal,
            rgb=self.rgb,
            T_thermal_lidar=T_thermal_body @ self.T_body_lidar,
            T_thermal_rgb=T_thermal_body @ self.T_body_rgb,
            T_thermal_gnss=T_thermal_body @ self.T_body_gnss,
            time_offsets_ns=dict(self.time_offsets_ns),
            frame_ids=dict(FRAME_IDS),
            T_body_thermal=self.T_body_thermal.copy(),
        )
