"""Rigid transforms, quaternions and the TUM pose file format.

Conventions (used everywhere in thermalbench):

* A transform is a 4x4 homogeneous matrix named ``T_dest_src`` so that
  ``p_dest = T_dest_src @ p_src``.
* Quaternions are ``(qx, qy, qz, qw)``, Hamilton convention, scalar last (TUM order).
* Timestamps are int64 nanoseconds; TUM files hold seconds with nine decimals, so a
  round trip through a TUM file keeps every nanosecond.
"""

from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thermalbench.errors import ConfigError, ThermalBenchError

FloatArray = NDArray[np.float64]
log = logging.getLogger(__name__)


class PoseFileError(ThermalBenchError, ValueError):
    """A pose file cannot be parsed; the message names the file and line."""


# The physical range of a position in a pose file: 10,000 km from the origin covers any local metric frame
# on Earth (and UTM eastings and northings); beyond it a coordinate is an error, not a place. A bound also
# keeps every sum of squares of an alignment finite (1e308 made the SVD of its covariance hang).
MAX_COORD_M = 1.0e7
# the int64 nanosecond range every stamp must fit (about 1678..2262)
STAMP_NS_MIN, STAMP_NS_MAX = -(2**63), 2**63 - 1
MAX_FRAME_INDEX = 10**9  # 3 years of frames at 10 Hz


def make_transform(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """Build ``(..., 4, 4)`` transforms from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: ArrayLike) -> FloatArray:
    """Invert rigid transforms ``(..., 4, 4)`` exactly (R^T, -R^T t)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def transform_points(T: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply ``T (4, 4)`` to ``points (N, 3)``; returns ``(N, 3)``."""
    M = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    out: FloatArray = p @ M[:3, :3].T + M[:3, 3]
    return out


def rot_x(a: ArrayLike) -> FloatArray:
    """Rotation about x by ``a`` radians, shape ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(a.shape + (3, 3))


def rot_y(a: ArrayLike) -> FloatArray:
    """Rotation about y by ``a`` radians, shape ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(a.shape + (3, 3))


def rot_z(a: ArrayLike) -> FloatArray:
    """Rotation about z by ``a`` radians, shape ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def is_rotation(R: ArrayLike, tol: float = 1e-6) -> bool:
    """True when ``R (3, 3)`` is orthonormal with determinant +1 within ``tol``."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    return bool(np.abs(R.T @ R - np.eye(3)).max() <= tol and abs(np.linalg.det(R) - 1.0) <= tol)


def quat_to_rot(q: ArrayLike) -> FloatArray:
    """Quaternions ``(..., 4)`` as ``(qx, qy, qz, qw)`` to rotations ``(..., 3, 3)``; normalises first."""
    qa = np.asarray(q, dtype=np.float64)
    qa = qa / np.linalg.norm(qa, axis=-1, keepdims=True)
    x, y, z, w = (qa[..., k] for k in range(4))
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        -1,
    )
    out: FloatArray = R.reshape(qa.shape[:-1] + (3, 3))
    return out


def rot_to_quat(R: ArrayLike) -> FloatArray:
    """Rotations ``(..., 3, 3)`` to unit quaternions ``(..., 4)`` ``(qx, qy, qz, qw)`` with ``qw >= 0``."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Shepperd's method: pick the largest of (w, x, y, z) for numerical stability.
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], -1)
    k = np.argmax(diag, axis=-1)
    for case in range(4):
        sel = k == case
        if not np.any(sel):
            continue
        a = m[sel]
        if case == 0:
            s = np.sqrt(1.0 + tr[sel]) * 2
            q = [(a[:, 2, 1] - a[:, 1, 2]) / s, (a[:, 0, 2] - a[:, 2, 0]) / s, (a[:, 1, 0] - a[:, 0, 1]) / s, s / 4]
        elif case == 1:
            s = np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2]) * 2
            q = [s / 4, (a[:, 0, 1] + a[:, 1, 0]) / s, (a[:, 0, 2] + a[:, 2, 0]) / s, (a[:, 2, 1] - a[:, 1, 2]) / s]
        elif case == 2:
            s = np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2]) * 2
            q = [(a[:, 0, 1] + a[:, 1, 0]) / s, s / 4, (a[:, 1, 2] + a[:, 2, 1]) / s, (a[:, 0, 2] - a[:, 2, 0]) / s]
        else:
            s = np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1]) * 2
            q = [(a[:, 0, 2] + a[:, 2, 0]) / s, (a[:, 1, 2] + a[:, 2, 1]) / s, s / 4, (a[:, 1, 0] - a[:, 0, 1]) / s]
        out[sel] = np.stack(q, -1)
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    out[out[:, 3] < 0] *= -1
    return out.reshape(R.shape[:-2] + (4,))


def slerp_rotations(R0: ArrayLike, R1: ArrayLike, alpha: ArrayLike) -> FloatArray:
    """Spherical interpolation between rotations ``(N, 3, 3)`` with weights ``alpha (N,)`` in [0, 1]."""
    return quat_to_rot(slerp_quats(rot_to_quat(R0), rot_to_quat(R1), alpha))


def slerp_quats(q0: ArrayLike, q1: ArrayLike, alpha: ArrayLike) -> FloatArray:
    """Spherical interpolation between unit quaternions ``(N, 4)`` (xyzw) with weights ``alpha (N,)``."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    alpha = np.asarray(alpha, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-8
    sin_t = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - alpha, np.sin((1.0 - alpha) * theta) / sin_t)
    w1 = np.where(small, alpha, np.sin(alpha * theta) / sin_t)
    out: FloatArray = w0 * q0 + w1 * q1
    return out


@dataclass(frozen=True)
class Trajectory:
    """Timestamped poses ``T_world_frame``.

    Attributes:
        stamps_ns: ``(N,)`` int64 nanoseconds, strictly increasing.
        poses: ``(N, 4, 4)`` float64 transforms.
    """

    stamps_ns: NDArray[np.int64]
    poses: FloatArray
    repeated_rows: int = 0  # exactly repeated rows of the file it was read from, kept once

    def __post_init__(self) -> None:
        if self.stamps_ns.ndim != 1 or self.poses.shape != (len(self.stamps_ns), 4, 4):
            raise ConfigError(
                f"trajectory needs stamps (N,) and poses (N, 4, 4), got {self.stamps_ns.shape} and {self.poses.shape}"
            )

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def positions(self) -> FloatArray:
        """``(N, 3)`` translations."""
        return self.poses[:, :3, 3]

    @functools.cached_property
    def quaternions(self) -> FloatArray:
        """``(N, 4)`` rotations as unit quaternions (xyzw), computed once (interpolation uses them)."""
        return rot_to_quat(self.poses[:, :3, :3])


def interpolate_poses(traj: Trajectory, stamps_ns: ArrayLike, max_gap_ns: int | None = None
                      ) -> tuple[FloatArray, NDArray[np.bool_]]:
    """SE(3) interpolation (slerp + linear) of ``traj`` at ``stamps_ns (M,)``.

    Returns ``(M, 4, 4)`` poses and a validity mask: stamps outside the trajectory, or between two
    poses further apart than ``max_gap_ns``, are invalid (identity). No extrapolation.
    """
    t = np.asarray(stamps_ns, dtype=np.int64)
    out = np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
    n = len(traj)
    if n == 0:
        return out, np.zeros(len(t), bool)
    hi = np.searchsorted(traj.stamps_ns, t, side="left")
    exact = (hi < n) & (traj.stamps_ns[np.minimum(hi, n - 1)] == t)
    valid = exact | ((hi > 0) & (hi < n))
    lo = np.clip(hi - 1, 0, n - 1)
    hi = np.clip(hi, 0, n - 1)
    lo = np.where(exact, hi, lo)
    if max_gap_ns is not None:
        valid &= exact | (traj.stamps_ns[hi] - traj.stamps_ns[lo] <= max_gap_ns)
    if not valid.any():
        return out, valid
    i0, i1, tv = lo[valid], hi[valid], t[valid]
    span = (traj.stamps_ns[i1] - traj.stamps_ns[i0]).astype(np.float64)
    alpha = np.where(span > 0, (tv - traj.stamps_ns[i0]) / np.where(span > 0, span, 1.0), 0.0)
    P0, P1 = traj.poses[i0], traj.poses[i1]
    q = traj.quaternions
    out[valid, :3, :3] = quat_to_rot(slerp_quats(q[i0], q[i1], alpha))
    out[valid, :3, 3] = P0[:, :3, 3] * (1 - alpha[:, None]) + P1[:, :3, 3] * alpha[:, None]
    return out, valid


def write_tum(path: str | os.PathLike[str], stamps_ns: ArrayLike, poses: ArrayLike) -> None:
    """Write poses ``(N, 4, 4)`` at ``stamps_ns (N,)`` as a TUM file, atomically.

    Stamps are printed as seconds with nine decimals (exact for int64 nanoseconds).
    """
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    P = np.asarray(poses, dtype=np.float64)
    q = rot_to_quat(P[:, :3, :3])
    t = P[:, :3, 3]
    lines = []
    for s, ti, qi in zip(stamps.tolist(), t, q):
        lines.append(
            f"{format_stamp(s)} {ti[0]:.9f} {ti[1]:.9f} {ti[2]:.9f} {qi[0]:.9f} {qi[1]:.9f} {qi[2]:.9f} {qi[3]:.9f}\n"
        )
    from thermalbench.fileio import atomic_write_text

    atomic_write_text(Path(path), "".join(lines))


def parse_stamp_ns(text: str) -> int:
    """Parse decimal seconds (plain ``1403715273.262142976`` or exponent ``1.4037e+09``) into int64
    nanoseconds exactly: the text is read as a decimal, never through a float (a float keeps 15-16
    significant digits, so ``1403715273.2621429`` would move by up to a few hundred ns); digits below the
    nanosecond round half to even.

    Raises:
        ValueError: not a finite decimal number.
    """
    t = text.strip()
    shown = repr(t) if len(t) <= 40 else f"{t[:40]!r}... ({len(t)} characters)"
    try:
        d = Decimal(t)
    except InvalidOperation:
        raise ValueError(f"not a timestamp: {shown}") from None
    if not d.is_finite() or t.lower().lstrip("+-").startswith(("nan", "inf", "snan")):
        raise ValueError(f"not a timestamp: {shown}")
    if d.adjusted() > 11:  # the decimal exponent alone (no arithmetic, so "1e999999999" costs nothing)
        raise ValueError(f"timestamp {shown} is outside the int64 nanosecond range (years 1678..2262)")
    ns = int(d.scaleb(9).to_integral_value(rounding=ROUND_HALF_EVEN))
    if not STAMP_NS_MIN <= ns <= STAMP_NS_MAX:
        raise ValueError(f"timestamp {shown} is outside the int64 nanosecond range (years 1678..2262)")
    return ns


def parse_stamp_ns_or_s(text: str) -> int:
    """A stamp that is integer nanoseconds (digits only, ``1600000000100000000``) or decimal seconds
    (``1600000000.1``, ``1.6e9``), as the frame-folder and raw-input formats document it.

    Raises:
        ValueError: not a number, or outside the int64 nanosecond range.
    """
    t = text.strip()
    if t.lstrip("+-").isdigit() and t.isascii():
        if len(t.lstrip("+-").lstrip("0")) > 19:  # beyond int64 (and int() of thousands of digits raises)
            raise ValueError(f"stamp {t[:40]!r}... ({len(t)} digits) ns is outside the int64 range")
        ns = int(t)
        if not STAMP_NS_MIN <= ns <= STAMP_NS_MAX:
            raise ValueError(f"stamp {text!r} ns is outside the int64 range")
        return ns
    return parse_stamp_ns(t)


def format_stamp(stamp_ns: int) -> str:
    """int64 nanoseconds as decimal seconds with nine decimals, exact, negative stamps included
    (``-4_900_000_000`` is ``-4.900000000``)."""
    s = int(stamp_ns)
    sec, ns = divmod(abs(s), 1_000_000_000)
    return f"{'-' if s < 0 else ''}{sec}.{ns:09d}"


def _read_pose_text(path: Path) -> str:
    from thermalbench.fileio import read_text

    return read_text(path, PoseFileError)


def _check_coords(path: Path, lineno: int, xyz: list[float]) -> None:
    big = [v for v in xyz if abs(v) > MAX_COORD_M]
    if big:
        raise PoseFileError(f"{path}:{lineno}: coordinate {big[0]:g} m is outside the physical range "
                            f"±{MAX_COORD_M:g} m")


def _fast_stamp_ns(text: str) -> int | None:
    """Plain ``SECONDS[.FRACTION]`` (ASCII digits, at most 9 decimals) as int64 nanoseconds, exactly, or None
    for any other form (signs, exponents, more decimals: :func:`parse_stamp_ns` reads those)."""
    sec, dot, frac = text.partition(".")
    if not (sec.isascii() and sec.isdigit()) or len(frac) > 9 or (dot and not (frac.isascii() and frac.isdigit())):
        return None
    if len(sec.lstrip("0")) > 11:  # beyond year 5138: out of range, and int() of thousands of digits raises
        return None
    ns = int(sec) * 1_000_000_000 + (int(frac.ljust(9, "0")) if frac else 0)
    return ns if ns <= STAMP_NS_MAX else None


def read_tum(path: str | os.PathLike[str]) -> Trajectory:
    """Read a TUM file (``t tx ty tz qx qy qz qw``; ``#`` comments allowed).

    A well-formed file is read in one vectorised pass; a file that fails any check is read again line by line
    (:func:`_read_tum_lines`), which names the first offending line.

    Raises:
        PoseFileError: naming the file and line on a malformed row, a non-finite value,
            a zero quaternion or non-increasing stamps.
    """
    path = Path(path)
    text = _read_pose_text(path)
    stamps: list[int] = []
    rows: list[list[str]] = []
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        ns = _fast_stamp_ns(parts[0]) if len(parts) == 8 else None
        if ns is None:
            return _read_tum_lines(path, text)
        stamps.append(ns)
        rows.append(parts[1:])
    try:
        arr = np.array(rows, dtype=np.float64).reshape(-1, 7)
    except ValueError:
        return _read_tum_lines(path, text)
    t = np.asarray(stamps, dtype=np.int64)
    q = arr[:, 3:]
    repeat = np.zeros(len(t), bool)
    repeat[1:] = (t[1:] == t[:-1]) & (arr[1:] == arr[:-1]).all(1)  # exactly repeated rows: kept once, as evo does
    kept = t[~repeat]
    with np.errstate(over="ignore"):  # a huge component overflows the norm: the line-by-line reading names it
        bad = (not np.isfinite(arr).all() or (np.abs(arr[:, :3]) > MAX_COORD_M).any()
               or (np.linalg.norm(q, axis=1) < 1e-9).any() or (np.abs(q) > 1e3).any() or (np.diff(kept) <= 0).any())
    if bad:
        return _read_tum_lines(path, text)
    repeated = int(repeat.sum())
    if repeated:
        log.warning("%s: %d exactly repeated rows, each kept once", path, repeated)
    arr = arr[~repeat]
    poses = make_transform(quat_to_rot(arr[:, 3:]) if len(arr) else np.zeros((0, 3, 3)), arr[:, :3])
    return Trajectory(kept, poses, repeated)


def _read_tum_lines(path: Path, text: str) -> Trajectory:
    """:func:`read_tum` line by line: the first offending line raises, naming itself."""
    stamps: list[int] = []
    rows: list[list[float]] = []
    repeated = 0
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise PoseFileError(f"{path}:{lineno}: expected 8 columns (t tx ty tz qx qy qz qw), got {len(parts)}")
        try:
            stamp = parse_stamp_ns(parts[0])
            vals = [float(p) for p in parts[1:]]
        except ValueError as exc:
            raise PoseFileError(f"{path}:{lineno}: not a number: {exc}") from exc
        if not all(np.isfinite(vals)):
            raise PoseFileError(f"{path}:{lineno}: non-finite value")
        _check_coords(path, lineno, vals[:3])
        with np.errstate(over="ignore"):  # a component of 1e300 overflows the norm; the next check names it
            zero = np.linalg.norm(vals[3:]) < 1e-9
        if zero:
            raise PoseFileError(f"{path}:{lineno}: zero quaternion")
        if max(abs(v) for v in vals[3:]) > 1e3:
            raise PoseFileError(f"{path}:{lineno}: quaternion component beyond ±1000 (a unit quaternion's are within ±1)")
        if stamps and stamp == stamps[-1] and vals == rows[-1]:
            repeated += 1  # an exactly repeated row (recorders write them): kept once, as evo does
            continue
        if stamps and stamp <= stamps[-1]:
            raise PoseFileError(f"{path}:{lineno}: timestamp {parts[0]} is not after the previous one")
        stamps.append(stamp)
        rows.append(vals)
    if repeated:
        log.warning("%s: %d exactly repeated rows, each kept once", path, repeated)
    arr = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    poses = make_transform(quat_to_rot(arr[:, 3:]) if len(arr) else np.zeros((0, 3, 3)), arr[:, :3])
    return Trajectory(np.asarray(stamps, dtype=np.int64), poses, repeated)


def read_kitti(path: str | os.PathLike[str], times: str | os.PathLike[str] | None = None
               ) -> tuple[NDArray[np.int64], FloatArray]:
    """Read KITTI poses: 12 floats per line (row-major 3x4 ``T_world_cam``), or 13 with a leading
    frame index (kitti-odom-eval's variant). Returns ``(keys, poses (N, 4, 4))``: the keys are the
    frame indices (the line number without an index column) or, with a ``times`` file (one stamp per
    line, seconds as in KITTI's ``times.txt``), int64 nanoseconds.

    Raises:
        PoseFileError: naming the file and line: wrong column count, non-finite value, repeated or
            decreasing index, a times file of another length.
    """
    path = Path(path)
    text = _read_pose_text(path)
    keys: list[int] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (12, 13):
            raise PoseFileError(f"{path}:{lineno}: expected 12 values (3x4 pose) or 13 (index + pose), got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError as exc:
            raise PoseFileError(f"{path}:{lineno}: not a number: {exc}") from exc
        if not all(np.isfinite(vals)):
            raise PoseFileError(f"{path}:{lineno}: non-finite value")
        if len(vals) == 13:
            if vals[0] != int(vals[0]) or vals[0] < 0 or vals[0] > MAX_FRAME_INDEX:
                raise PoseFileError(f"{path}:{lineno}: frame index {parts[0]} is not an integer in 0..{MAX_FRAME_INDEX}")
            key = int(vals[0])
            vals = vals[1:]
        else:
            key = len(keys)
        _check_coords(path, lineno, [vals[3], vals[7], vals[11]])
        if max(abs(v) for k, v in enumerate(vals) if k % 4 != 3) > 1e3:
            raise PoseFileError(f"{path}:{lineno}: the 3x3 part holds values far from a rotation's")
        if keys and key <= keys[-1]:
            raise PoseFileError(f"{path}:{lineno}: frame index {key} is not after the previous one")
        keys.append(key)
        rows.append(vals)
    poses = np.broadcast_to(np.eye(4), (len(rows), 4, 4)).copy()
    if rows:
        poses[:, :3, :] = np.asarray(rows, np.float64).reshape(-1, 3, 4)
    out_keys = np.asarray(keys, np.int64)
    if times is not None:
        tpath = Path(times)
        try:
            stamps = [parse_stamp_ns(s) for s in _read_pose_text(tpath).split()]
        except ValueError as exc:
            raise PoseFileError(f"{tpath}: not a number: {exc}") from exc
        if out_keys.size and out_keys[-1] >= len(stamps):
            raise PoseFileError(f"{tpath}: {len(stamps)} stamps, but {path} has frame {out_keys[-1]}")
        out_keys = np.asarray(stamps, np.int64)[out_keys]
    return out_keys, poses


POSE_FORMATS = ("auto", "tum", "kitti")


def detect_pose_format(path: str | os.PathLike[str]) -> str:
    """``tum`` or ``kitti`` from the first data line's column count (8: TUM; 12 or 13: KITTI).

    Raises:
        PoseFileError: no data line, or another column count (naming both formats' counts).
    """
    p = Path(path)
    for lineno, line in enumerate(_read_pose_text(p).splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        n = len(s.replace(",", " ").split())
        if n == 8:
            return "tum"
        if n in (12, 13):
            return "kitti"
        raise PoseFileError(f"{p}:{lineno}: {n} columns: neither TUM (8: t tx ty tz qx qy qz qw) nor KITTI (12: a 3x4 "
                            "pose, or 13 with the frame index first)")
    raise PoseFileError(f"{p}: no pose in the file")


def read_pose_file(path: str | os.PathLike[str], fmt: str = "auto", times: str | os.PathLike[str] | None = None
                   ) -> tuple[Trajectory, str]:
    """A TUM or KITTI pose file (``fmt`` ``auto`` detects it by column count) and how its poses are keyed:
    ``stamp`` (TUM, or KITTI with a ``times`` file of stamps) or ``index`` (KITTI: the frame index).

    Raises:
        PoseFileError: an unknown format, or the file's own errors (file and line named).
    """
    if fmt not in POSE_FORMATS:
        raise PoseFileError(f"pose format must be one of {', '.join(POSE_FORMATS)}, got {fmt!r}")
    kind = detect_pose_format(path) if fmt == "auto" else fmt
    if kind == "tum":
        if times is not None:
            raise PoseFileError(f"{path}: a TUM file holds its own stamps; a times file goes with KITTI poses")
        return read_tum(path), "stamp"
    return Trajectory(*read_kitti(path, times)), "stamp" if times is not None else "index"


def rotation_angle(R: ArrayLike) -> FloatArray:
    """Angle (rad) of rotations ``(..., 3, 3)``: ``atan2(sin, cos)`` of the axis-angle, exact near 0
    and pi, unlike ``arccos((tr R - 1) / 2)`` (which it equals mathematically)."""
    M = np.asarray(R, dtype=np.float64)
    c = (M[..., 0, 0] + M[..., 1, 1] + M[..., 2, 2] - 1.0) / 2.0
    v = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1)
    out: FloatArray = np.arctan2(np.linalg.norm(v, axis=-1) / 2.0, c)
    return out


def umeyama(src: ArrayLike, dst: ArrayLike, with_scale: bool) -> tuple[float, FloatArray, FloatArray]:
    """Least-squares similarity (Umeyama 1991) ``dst ~ s R src + t`` of points ``(N, 3)``.

    Returns ``(s, R (3, 3), t (3,))``; ``s = 1`` without ``with_scale``.

    Raises:
        ConfigError: fewer than 3 points, or all ``src`` points equal.
    """
    x = np.asarray(src, dtype=np.float64)
    y = np.asarray(dst, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise ConfigError(f"umeyama needs two (N, 3) point sets, got {x.shape} and {y.shape}")
    if len(x) < 3:
        raise ConfigError(f"alignment needs at least 3 poses, got {len(x)}")
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    var_x = float((xc**2).sum() / len(x))
    if var_x <= 0:
        raise ConfigError("alignment is undefined: all estimated positions are the same")
    cov = yc.T @ xc / len(x)
    U, d, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(d) @ S) / var_x) if with_scale else 1.0
    t = my - s * R @ mx
    return s, R, t


def nearest_stamps(query: ArrayLike, ref: ArrayLike, tol_ns: float) -> NDArray[np.int64]:
    """For each ``query`` stamp (ns), the index of the nearest ``ref`` stamp within ``tol_ns``, or -1."""
    q = np.asarray(query, np.int64)
    r0 = np.asarray(ref, np.int64)
    out = np.full(len(q), -1, np.int64)
    if len(r0) == 0:
        return out
    order = np.argsort(r0, kind="stable")
    r = r0[order]
    pos = np.clip(np.searchsorted(r, q), 1, len(r) - 1) if len(r) > 1 else np.zeros(len(q), np.int64)
    cand = np.stack([pos - 1, pos], 1) if len(r) > 1 else pos[:, None]
    d = np.abs(r[cand] - q[:, None])
    best = cand[np.arange(len(q)), np.argmin(d, 1)]
    ok = np.abs(r[best] - q) <= tol_ns
    out[ok] = order[best[ok]]
    return out
