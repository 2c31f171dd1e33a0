"""Sensor models of the rig: thermal camera, RGB camera, RS16 LiDAR and GNSS receiver.

Each model turns the true scene and motion into what the real driver would publish,
imperfections included; none of them knows about bag files (see ``recorder``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench.camera import CameraModel
from thermalbench.synth import _kernels
from thermalbench.synth.config import SynthConfig
from thermalbench.synth.route import Route
from thermalbench.synth.scene import MATERIALS, Hits, Scene

C0_COUNTS = 7000.0  # raw counts at 0 deg C apparent temperature
COUNTS_PER_K = 50.0
SUN_DIR = np.array([-0.35, -0.45, 0.82]) / np.linalg.norm([-0.35, -0.45, 0.82])
_SUN32 = SUN_DIR.astype(np.float32)
AIR_C = {"day": 30.0, "night": 15.0}


def _material_table(tod: str) -> dict[str, NDArray[np.float32]]:
    temp = np.array([m.temp_day_c if tod == "day" else m.temp_night_c for m in MATERIALS], np.float32)
    return {
        "temp": temp,
        "emis": np.array([m.emissivity for m in MATERIALS], np.float32),
        "texk": np.array([m.texture_k for m in MATERIALS], np.float32),
        "sun": np.array([m.sun_gain_k if tod == "day" else 0.0 for m in MATERIALS], np.float32),
        "albedo": np.array([m.albedo for m in MATERIALS], np.float32) / 255.0,
        "refl": np.array([m.reflectivity for m in MATERIALS], np.float32),
    }


class _CameraBase:
    def __init__(self, scene: Scene, route: Route, cam: CameraModel, T_body_cam: NDArray[np.float64],
                 cfg: SynthConfig, render_scale: float = 1.0) -> None:
        self.scene, self.route, self.cam, self.cfg = scene, route, cam, cfg
        self.T_body_cam = T_body_cam
        self.rays = np.ascontiguousarray(cam.pixel_rays(render_scale).reshape(-1, 3), dtype=np.float32)
        self.render_shape = cam.pixel_rays(render_scale).shape[:2] if render_scale != 1.0 else (cam.height, cam.width)
        self.mat = _material_table(cfg.time_of_day)

    def pose(self, t: float) -> NDArray[np.float64]:
        """True ``T_world_cam`` at ``t`` seconds from the start."""
        out: NDArray[np.float64] = self.route.body_poses(np.array([t]))[0] @ self.T_body_cam
        return out

    def cast(self, t: float, texture: int) -> tuple[NDArray[np.float32], Hits]:
        """World rays ``(N, 6)`` of every pixel at ``t`` and what they hit."""
        T = self.pose(t)
        rays = _kernels.camera_rays(self.rays, T[:3, :3], T[:3, 3])
        return rays, self.scene.cast_rays(rays, t, car_rays=self._car_rays(T, t), texture=texture)

    def _car_rays(self, T_world_cam: NDArray[np.float64], t: float) -> NDArray[np.int64]:
        """Indices of the pixels whose rays may hit a moving car: the cars' projected boxes, padded."""
        h, w = self.render_shape
        cam = self.cam if (h, w) == (self.cam.height, self.cam.width) else self.cam.scaled(w, h)
        R, p = T_world_cam[:3, :3], T_world_cam[:3, 3]
        corners = np.array([[dx, dy, dz] for dx in (-3, 3) for dy in (-3, 3) for dz in (-3, 3)], float)
        mask = np.zeros(h * w, bool)
        for c in self.scene.car_centres(t):
            pc = (c + corners - p) @ R  # camera frame
            if pc[:, 2].max() <= 0.05:
                continue
            pc[:, 2] = np.maximum(pc[:, 2], 0.05)
            uv = pc[:, :2] / pc[:, 2:3] * [cam.fx, cam.fy] + [cam.cx, cam.cy]
            # undistorted projection of a padded box; pad further for the lens distortion
            u0, v0 = np.floor(uv.min(0) - 0.15 * w).astype(int)
            u1, v1 = np.ceil(uv.max(0) + 0.15 * w).astype(int)
            u0, u1 = max(u0, 0), min(u1, w - 1)
            v0, v1 = max(v0, 0), min(v1, h - 1)
            if u0 > u1 or v0 > v1:
                continue
            mask.reshape(h, w)[v0:v1 + 1, u0:u1 + 1] = True
        return np.flatnonzero(mask)


class ThermalCamera(_CameraBase):
    """MAGNITY 16-bit radiometric core: raw counts from apparent temperature plus sensor effects.

    counts = C0 + COUNTS_PER_K * T_app * gain(t) + offset_drift(t) + FPN + vignetting + noise, with
    T_app = e * T_surface + (1 - e) * T_reflected, T_surface from the material, a world-anchored
    texture and sun warming; rays that miss see the cold sky (colder towards the zenith).
    """

    def __init__(self, scene: Scene, route: Route, cam: CameraModel, T_body_cam: NDArray[np.float64],
                 cfg: SynthConfig, rng: np.random.Generator) -> None:
        super().__init__(scene, route, cam, T_body_cam, cfg)
        H, W = cam.height, cam.width
        self.rng = rng
        self.fpn = (rng.standard_normal((H, W)) * cfg.thermal_fpn_counts
                    + rng.standard_normal((1, W)) * cfg.thermal_fpn_counts * 0.6).astype(np.float32)
        v, u = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((u - W / 2) / (W / 2)) ** 2 + ((v - H / 2) / (H / 2)) ** 2
        self.vignetting = (-cfg.thermal_vignetting_counts * r2 / 2.0).astype(np.float32)
        self._fixed = self.fpn + self.vignetting
        self.drift_phase = rng.uniform(0, 2 * np.pi, 2)
        sky = MATERIALS[0]
        self.t_zenith = sky.temp_day_c if cfg.time_of_day == "day" else sky.temp_night_c
        self.t_horizon = AIR_C[cfg.time_of_day] - 4.0
        self.t_reflect = 0.5 * (self.t_zenith + self.t_horizon)
        m = self.mat
        self._lut_base = (m["emis"] * m["temp"] + (1 - m["emis"]) * self.t_reflect).astype(np.float32)
        self._lut_tex = (m["emis"] * m["texk"]).astype(np.float32)
        self._lut_sun = (m["emis"] * m["sun"]).astype(np.float32)

    def apparent_temperature(self, t: float) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Noise-free apparent temperature (deg C) and z-depth (m, 0 where the sky is seen), both ``(H, W)``."""
        rays, hits = self.cast(t, texture=0)
        t_app = _kernels.thermal_apparent(rays, hits.t_hit, hits.material, hits.normal, hits.texval,
                                          self._lut_base, self._lut_tex, self._lut_sun, _SUN32,
                                          np.float32(self.t_zenith), np.float32(self.t_horizon))
        depth = np.where(np.isfinite(hits.t_hit), hits.t_hit, np.float32(0.0))
        shape = (self.cam.height, self.cam.width)
        return t_app.reshape(shape), depth.reshape(shape)

    def counts(self, t_app: NDArray[np.float32], t: float, t_since_ffc: float) -> NDArray[np.uint16]:
        """Raw 16-bit counts for an apparent-temperature image at time ``t``."""
        cfg = self.cfg
        gain = 1.0 + 0.004 * np.sin(2 * np.pi * t / 330.0 + self.drift_phase[0])
        drift = cfg.thermal_drift_counts * np.sin(2 * np.pi * t / 260.0 + self.drift_phase[1]) + 1.0 * t_since_ffc
        noise = self.rng.standard_normal(t_app.shape, dtype=np.float32)
        noise *= np.float32(cfg.thermal_noise_counts)
        return np.asarray(_kernels.thermal_counts(t_app, np.float32(COUNTS_PER_K * gain), np.float32(C0_COUNTS + drift),
                                                  self._fixed, noise), dtype=np.uint16)


class RgbCamera(_CameraBase):
    """RealSense D455 colour: Lambertian shading of the materials; dark and noisy at night.

    Rendered at ``render_scale`` of the output size and resized bilinearly (RGB costs three
    times the thermal camera at 30 Hz; see docs/synthetic-data.md).
    """

    def __init__(self, scene: Scene, route: Route, cam: CameraModel, T_body_cam: NDArray[np.float64],
                 cfg: SynthConfig, rng: np.random.Generator, render_scale: float = 0.5) -> None:
        super().__init__(scene, route, cam, T_body_cam, cfg, render_scale)
        sigma = 0.025 if cfg.time_of_day == "night" else 0.01
        # sensor noise: a bank of Gaussian noise drawn once, read at a random offset per frame
        self.noise_bank = (rng.standard_normal(cam.height * cam.width * 3 * 2, dtype=np.float32) * sigma * 4095)
        self.gamma_lut = (np.linspace(0, 1, 4096) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)

    def render(self, t: float, rng: np.random.Generator) -> NDArray[np.uint8]:
        """The ``(H, W, 3)`` rgb8 image at ``t``; ``rng`` draws this frame's noise."""
        rays, hits = self.cast(t, texture=1)
        col = _kernels.rgb_shade(rays, hits.t_hit, hits.material, hits.normal, hits.texval,
                                 self.mat["albedo"], _SUN32, np.float32(0.15))
        h, w = self.render_shape
        col = col.reshape(h, w, 3)
        if self.cfg.time_of_day == "night":
            depth = np.where(np.isfinite(hits.t_hit), hits.t_hit, np.inf).reshape(h, w)
            yy = np.linspace(0, 1, h, dtype=np.float32)[:, None]
            headlight = np.clip(1.0 - depth / 25.0, 0, 1) * (yy > 0.5)
            col = (col * (0.05 + 0.5 * headlight[..., None])).astype(np.float32)
        if (h, w) != (self.cam.height, self.cam.width):
            col = cv2.resize(col, (self.cam.width, self.cam.height), interpolation=cv2.INTER_LINEAR)
        start = int(rng.integers(0, self.noise_bank.size - col.size))
        return np.asarray(_kernels.rgb_encode(np.ascontiguousarray(col), self.noise_bank, start, self.gamma_lut),
                          dtype=np.uint8)


# RS16 point layout as the rslidar driver publishes it (point_step 32)
RS16_DTYPE = np.dtype({"names": ["x", "y", "z", "intensity", "ring", "timestamp"],
                       "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f8"],
                       "offsets": [0, 4, 8, 12, 16, 24], "itemsize": 32})
RS16_RINGS = 16
RS16_COLUMNS = 1800  # 0.2 deg azimuth steps
RS16_MAX_RANGE = 150.0
RS16_MIN_RANGE = 0.4


class Lidar:
    """RoboSense RS16: 16 beams from -15 to +15 deg, clockwise rotation, per-point times.

    Each column is fired at its own time along the sweep and its points are expressed in the
    LiDAR frame at that time, so the cloud carries real motion distortion.
    """

    def __init__(self, scene: Scene, route: Route, T_body_lidar: NDArray[np.float64], cfg: SynthConfig) -> None:
        self.scene, self.route, self.T_body_lidar, self.cfg = scene, route, T_body_lidar, cfg
        el = np.radians(np.linspace(-15.0, 15.0, RS16_RINGS))
        c = np.arange(RS16_COLUMNS)
        az = np.pi - 2 * np.pi * c / RS16_COLUMNS  # starts facing backwards, turns clockwise
        self.elevation, self.azimuth = el, az
        self.dirs = np.stack([np.cos(el)[:, None] * np.cos(az)[None, :], np.cos(el)[:, None] * np.sin(az)[None, :],
                              np.sin(el)[:, None] * np.ones_like(az)[None, :]], -1)  # (16, 1800, 3)
        self.refl = _material_table(cfg.time_of_day)["refl"]

    def sweep(self, t0: float, period: float, rng: np.random.Generator) -> tuple[NDArray[np.void], NDArray[np.float64]]:
        """One sweep starting at ``t0`` (s from the start); ``rng`` draws its noise and dropouts.

        Returns:
            the organised cloud ``(16, 1800)`` of :data:`RS16_DTYPE` with ``timestamp`` relative
            to the sweep start (the caller adds the absolute clock), and the true range ``(16, 1800)``
            (inf on no return).
        """
        cfg = self.cfg
        col_t = t0 + period * np.arange(RS16_COLUMNS) / RS16_COLUMNS
        T = self.route.body_poses(col_t) @ self.T_body_lidar  # (1800, 4, 4)
        chunks = 10
        rng_true = np.full((RS16_RINGS, RS16_COLUMNS), np.inf)
        mats = np.zeros((RS16_RINGS, RS16_COLUMNS), np.uint8)
        for k in range(chunks):
            sl = slice(k * RS16_COLUMNS // chunks, (k + 1) * RS16_COLUMNS // chunks)
            d = np.einsum("cij,rcj->rci", T[sl, :3, :3], self.dirs[:, sl])
            o = np.broadcast_to(T[sl, :3, 3][None], d.shape)
            hits = self.scene.cast(o.reshape(-1, 3), d.reshape(-1, 3), float(col_t[sl].mean()))
            rng_true[:, sl] = hits.t_hit.reshape(RS16_RINGS, -1)
            mats[:, sl] = hits.material.reshape(RS16_RINGS, -1)
        r = rng_true + rng.standard_normal(rng_true.shape) * cfg.lidar_range_noise_m
        valid = np.isfinite(rng_true) & (rng_true < RS16_MAX_RANGE) & (rng_true > RS16_MIN_RANGE)
        valid &= rng.random(r.shape) >= cfg.lidar_dropout_prob
        # weak returns from dark surfaces far away are lost
        valid &= ~((self.refl[mats] < 15) & (rng_true > 60.0))
        cloud = np.zeros((RS16_RINGS, RS16_COLUMNS), RS16_DTYPE)
        pts = self.dirs * np.where(valid, r, np.nan)[..., None]
        cloud["x"], cloud["y"], cloud["z"] = pts[..., 0], pts[..., 1], pts[..., 2]
        inten = self.refl[mats] * (1.0 - 0.3 * np.clip(rng_true / RS16_MAX_RANGE, 0, 1))
        cloud["intensity"] = np.where(valid, inten, np.nan)
        cloud["ring"] = np.arange(RS16_RINGS, dtype=np.uint16)[:, None]
        cloud["timestamp"] = (col_t - t0)[None, :]
        return cloud, np.where(valid, rng_true, np.inf)


@dataclass(frozen=True)
class GnssEpoch:
    """One receiver epoch as published, with the truth beside it."""

    t: float  # seconds from the start (true measurement time)
    status: int  # NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS (RTK)
    enu: NDArray[np.float64]  # published position (ENU, may be NaN)
    true_enu: NDArray[np.float64]
    std: NDArray[np.float64]  # (3,) 1-sigma east, north, up the receiver reports
    published: bool


class Gnss:
    """SinoGNSS RTK receiver: 2 cm noise, a degraded stretch (metre-level, correlated) and an outage.

    The degraded stretch starts at 45 % of the drive (``gnss_degraded_start``) and lasts max(3 s, 12 %); the
    outage starts at 75 % (``gnss_outage_start``) and lasts max(1.5 s, 3 %): silent for its first half, then
    ``status = -1`` fixes with NaN coordinates. A stretch that starts at 100 % is not in the drive.
    """

    def __init__(self, route: Route, T_body_gnss: NDArray[np.float64], cfg: SynthConfig, rng: np.random.Generator) -> None:
        self.route, self.T_body_gnss, self.cfg, self.rng = route, T_body_gnss, cfg, rng
        D = cfg.duration_s
        d0, o0 = cfg.gnss_degraded_start * D, cfg.gnss_outage_start * D
        self.degraded = (d0, d0 + max(3.0, 0.12 * D))
        self.outage = (o0, o0 + max(1.5, 0.03 * D))

    def epochs(self, t_first: float) -> list[GnssEpoch]:
        cfg = self.cfg
        period = 1.0 / cfg.gnss_rate_hz
        ts = np.arange(t_first, cfg.duration_s, period)
        P = self.route.body_poses(ts) @ self.T_body_gnss
        true = P[:, :3, 3]
        out = []
        walk = np.zeros(3)
        alpha = np.exp(-period / 4.0)  # 4 s correlation time of the degraded error
        for t, p in zip(ts, true):
            if self.outage[0] <= t < self.outage[1]:
                silent = t < 0.5 * (self.outage[0] + self.outage[1])
                out.append(GnssEpoch(float(t), -1, np.full(3, np.nan), p, np.full(3, np.nan), not silent))
                continue
            if self.degraded[0] <= t < self.degraded[1]:
                sig = np.array([1.0, 1.0, 2.0]) * cfg.gnss_degraded_noise_m
                walk = alpha * walk + np.sqrt(1 - alpha**2) * self.rng.standard_normal(3) * sig
                std = sig * (1.0 + 0.3 * np.sin(t))
                out.append(GnssEpoch(float(t), 0, p + walk, p, std, True))
            else:
                sig = np.array([1.0, 1.0, 1.5]) * cfg.gnss_rtk_noise_m
                out.append(GnssEpoch(float(t), 2, p + self.rng.standard_normal(3) * sig, p, sig, True))
                walk *= 0.0
        return out
