"""Pinhole camera with plumb-bob (radial-tangential) distortion.

Pixel convention (OpenCV): pixel ``(u, v)`` = (column, row) has its centre at integer
coordinates; ``u = fx * x_d + cx`` with ``x_d`` the distorted normalised coordinate.
Camera frame: x right, y down, z forward (optical frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thermalbench.errors import CalibError

DISTORTION_MODELS = ("none", "plumb_bob")


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera.

    Attributes:
        width, height: image size in pixels.
        fx, fy, cx, cy: pinhole intrinsics in pixels.
        distortion_model: ``"none"`` or ``"plumb_bob"``.
        distortion: ``(k1, k2, p1, p2, k3)`` for ``plumb_bob``; empty for ``none``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "none"
    distortion: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise CalibError(f"camera size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0) or not np.all(np.isfinite([self.fx, self.fy, self.cx, self.cy])):
            raise CalibError(f"camera focal lengths must be positive and finite, got fx={self.fx} fy={self.fy}")
        if self.distortion_model not in DISTORTION_MODELS:
            raise CalibError(f"unknown distortion model {self.distortion_model!r} (known: {', '.join(DISTORTION_MODELS)})")
        n = 5 if self.distortion_model == "plumb_bob" else 0
        if len(self.distortion) != n:
            raise CalibError(f"distortion model {self.distortion_model!r} needs {n} coefficients, got {len(self.distortion)}")

    @property
    def K(self) -> NDArray[np.float64]:
        """``(3, 3)`` intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same lens on a sensor resampled to ``width x height`` (distortion unchanged)."""
        sx, sy = width / self.width, height / self.height
        return CameraModel(
            width, height, self.fx * sx, self.fy * sy,
            (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
            self.distortion_model, self.distortion,
        )

    def distort(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Normalised undistorted coordinates ``(N, 2)`` to distorted ones ``(N, 2)``."""
        a = np.asarray(xy, dtype=np.float64)
        if self.distortion_model == "none":
            return np.array(a, dtype=np.float64)
        k1, k2, p1, p2, k3 = self.distortion
        x, y = a[..., 0], a[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        out: NDArray[np.float64] = np.stack([xd, yd], -1)
        return out

    def undistort(self, xy_d: ArrayLike, iterations: int = 20) -> NDArray[np.float64]:
        """Invert :meth:`distort` by fixed-point iteration; ``(N, 2)`` to ``(N, 2)``."""
        target = np.asarray(xy_d, dtype=np.float64)
        if self.distortion_model == "none":
            return np.array(target, dtype=np.float64)
        xy: NDArray[np.float64] = np.array(target, dtype=np.float64)
        for _ in range(iterations):
            err = self.distort(xy) - target
            xy = xy - err
        return xy

    def project(self, points_cam: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Project camera-frame points ``(N, 3)``.

        Returns:
            ``uv (N, 2)`` pixel coordinates and ``z (N,)`` depths; points with ``z <= 0``
            get ``uv = nan``.
        """
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[:, :2] / z[:, None]
        xy[z <= 0] = np.nan
        xd = self.distort(xy)
        uv = np.stack([self.fx * xd[:, 0] + self.cx, self.fy * xd[:, 1] + self.cy], -1)
        return uv, z

    def pixel_rays(self, scale: float = 1.0) -> NDArray[np.float64]:
        """Ray directions with ``z = 1`` through every pixel centre, shape ``(H, W, 3)``.

        ``scale`` < 1 returns the rays of a coarser grid over the same field of view
        (``round(H*scale) x round(W*scale)``). Casting these rays gives ``t_hit`` equal to
        the z-depth.
        """
        w, h = int(round(self.width * scale)), int(round(self.height * scale))
        cam = self if (w, h) == (self.width, self.height) else self.scaled(w, h)
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        xd = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy], -1).reshape(-1, 2)
        xy = cam.undistort(xd)
        return np.concatenate([xy, np.ones((xy.shape[0], 1))], -1).reshape(h, w, 3)

    @property
    def pinhole(self) -> CameraModel:
        """The same intrinsics without distortion: the camera of this one's undistorted images."""
        return CameraModel(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    def undistort_map(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``cv2.remap`` maps ``(H, W)`` that turn this camera's images into :attr:`pinhole` images:
        for each pinhole pixel, the (distorted) pixel of this camera on the same ray."""
        uv, _ = self.project(self.pinhole.pixel_rays().reshape(-1, 3))
        maps = uv.reshape(self.height, self.width, 2).astype(np.float32)
        return maps[..., 0], maps[..., 1]

    def to_pinhole_map(self, pinhole: CameraModel) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``cv2.remap`` maps ``(H, W)`` (this camera's size) that bring images of the undistorted camera
        ``pinhole`` (any size; e.g. ``self.scaled(w, h).pinhole``) onto this camera's pixels: for each of
        this camera's pixels, the pinhole pixel on the same ray.

        Raises:
            CalibError: ``pinhole`` has distortion.
        """
        if pinhole.distortion_model != "none":
            raise CalibError("to_pinhole_map: the target camera must have no distortion")
        uv, _ = pinhole.project(self.pixel_rays().reshape(-1, 3))
        maps = uv.reshape(self.height, self.width, 2).astype(np.float32)
        return maps[..., 0], maps[..., 1]

    def to_dict(self) -> dict[str, object]:
        """Serialisable form used in ``calib.yaml``."""
        return {
            "width": int(self.width),
            "height": int(self.height),
            "model": "pinhole",
            "intrinsics": [float(self.fx), float(self.fy), float(self.cx), float(self.cy)],
            "distortion_model": self.distortion_model,
            "distortion": [float(d) for d in self.distortion],
        }
