"""Transforms, quaternions, TUM files, the camera model and geodesy."""

from __future__ import annotations

import numpy as np
import pytest

from thermalbench.camera import CameraModel
from thermalbench.errors import CalibError
from thermalbench.geodesy import EnuOrigin, enu_to_geodetic, geodetic_to_enu
from thermalbench.geometry import (
    PoseFileError,
    invert,
    is_rotation,
    make_transform,
    parse_stamp_ns,
    quat_to_rot,
    read_kitti,
    read_tum,
    rot_to_quat,
    rot_x,
    rot_y,
    rot_z,
    slerp_rotations,
    transform_points,
    write_tum,
)

from .helpers import realdata


def _random_rotations(n, seed=0):
    q = np.random.default_rng(seed).standard_normal((n, 4))
    return quat_to_rot(q)


def test_quaternion_round_trip_and_convention():
    R = _random_rotations(500)
    assert all(is_rotation(r) for r in R)
    q = rot_to_quat(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(quat_to_rot(q), R, atol=1e-12)
    # 90 deg about z: (qx, qy, qz, qw) = (0, 0, sin 45, cos 45), TUM order, w last
    np.testing.assert_allclose(rot_to_quat(rot_z(np.pi / 2)), [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(rot_x(0.3) @ [0, 1, 0], [0, np.cos(0.3), np.sin(0.3)], atol=1e-12)
    np.testing.assert_allclose(rot_y(0.3) @ [0, 0, 1], [np.sin(0.3), 0, np.cos(0.3)], atol=1e-12)


def test_invert_and_naming_convention():
    T_a_b = make_transform(rot_z(0.4) @ rot_x(0.1), [1.0, -2.0, 0.5])
    p_b = np.array([[0.3, 0.2, 5.0]])
    p_a = transform_points(T_a_b, p_b)
    np.testing.assert_allclose(transform_points(invert(T_a_b), p_a), p_b, atol=1e-12)
    np.testing.assert_allclose(invert(T_a_b) @ T_a_b, np.eye(4), atol=1e-12)


def test_slerp_midpoint():
    R = slerp_rotations(np.eye(3)[None], rot_z(1.0)[None], np.array([0.5]))[0]
    np.testing.assert_allclose(R, rot_z(0.5), atol=1e-12)


def test_tum_round_trip_keeps_every_nanosecond(tmp_path):
    stamps = np.array([1_684_036_800_013_100_001, 1_684_036_800_113_085_999], np.int64)
    poses = make_transform(_random_rotations(2, 1), [[1, 2, 3], [4, 5, 6]])
    write_tum(tmp_path / "p.tum", stamps, poses)
    tr = read_tum(tmp_path / "p.tum")
    assert tr.stamps_ns.tolist() == stamps.tolist()
    np.testing.assert_allclose(tr.poses, poses, atol=1e-8)
    assert parse_stamp_ns("12.5") == 12_500_000_000
    assert parse_stamp_ns("1e-9") == 1


def test_stamps_parse_as_exact_decimals_in_plain_and_exponent_notation():
    assert parse_stamp_ns("1.403715273262142976e+09") == 1_403_715_273_262_142_976
    assert parse_stamp_ns("1403715273.262142976") == 1_403_715_273_262_142_976
    assert parse_stamp_ns("1.4037E+09") == 1_403_700_000_000_000_000
    assert parse_stamp_ns("-0.5") == -500_000_000 and parse_stamp_ns("+3") == 3_000_000_000
    assert parse_stamp_ns("0.0000000015") == 2 and parse_stamp_ns("0.0000000025") == 2  # half to even
    # through a float64, as before, this one moved by 247 ns (the most of 200,000 random stamps of 2014-2023,
    # measured 2026-12-16; a float's spacing at 1.4e9 s is 238 ns)
    assert parse_stamp_ns("1.470006356793405175e+09") == 1_470_006_356_793_405_175
    assert int(round(float("1.470006356793405175e+09") * 1e9)) == 1_470_006_356_793_405_175 - 247
    for bad in ("nan", "inf", "1e", "", "1.2.3", "0x10"):
        with pytest.raises(ValueError, match="not a timestamp"):
            parse_stamp_ns(bad)


@pytest.mark.realdata
def test_real_kitti_times_in_exponent_notation_parse_exactly():
    """evo's KITTI 00 times file writes every stamp as ``1.037359e-01``."""
    from decimal import Decimal

    path = realdata("evo_kitti00/KITTI_00_gt_times.txt")
    texts = path.read_text().split()
    assert all("e" in t for t in texts)
    keys, _ = read_kitti(realdata("evo_kitti00/KITTI_00_gt.txt"), path)
    assert keys.tolist() == [int(Decimal(t) * 10**9) for t in texts]  # every stamp has at most 9 decimals


@pytest.mark.realdata
def test_exactly_repeated_tum_rows_are_kept_once_and_counted(tmp_path, caplog):
    """A real TUM ground truth (Caltech aerial RGB-T) with rows repeated, as recorders write them."""
    lines = realdata("caltech_rgbt_gt/NorthField-2022-07-26-10-39-11.txt").read_text().splitlines()
    original = read_tum(realdata("caltech_rgbt_gt/NorthField-2022-07-26-10-39-11.txt"))
    doubled = lines[:10] + [lines[9], lines[9]] + lines[10:500] + [lines[499]] + lines[500:]
    (tmp_path / "p.tum").write_text("\n".join(doubled) + "\n")
    with caplog.at_level("WARNING"):
        tr = read_tum(tmp_path / "p.tum")
    assert tr.repeated_rows == 3 and "3 exactly repeated rows" in caplog.text
    assert tr.stamps_ns.tolist() == original.stamps_ns.tolist()
    np.testing.assert_array_equal(tr.poses, original.poses)


@pytest.mark.parametrize("text, match", [
    ("1 2 3\n", r"p\.tum:1: expected 8 columns"),
    ("1 0 0 0 0 0 0 1\n1 0 0 1 0 0 0 1\n", r"p\.tum:2: timestamp .* not after"),  # same stamp, other pose
    ("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", r"p\.tum:2: timestamp .* not after"),
    ("1 0 0 nan 0 0 0 1\n", r"p\.tum:1: non-finite"),
    ("1 0 0 0 0 0 0 0\n", r"p\.tum:1: zero quaternion"),
    ("x 0 0 0 0 0 0 1\n", r"p\.tum:1: not a number"),
])
def test_tum_errors_name_file_and_line(tmp_path, text, match):
    (tmp_path / "p.tum").write_text(text)
    with pytest.raises(PoseFileError, match=match):
        read_tum(tmp_path / "p.tum")


def test_tum_missing_file(tmp_path):
    with pytest.raises(PoseFileError, match="cannot read"):
        read_tum(tmp_path / "none.tum")


@pytest.mark.realdata
def test_real_tum_file_reads(tmp_path):
    """A real thermal dataset's TUM ground truth (Caltech aerial RGB-T, 20 Hz, identity quaternions)."""
    path = realdata("caltech_rgbt_gt/NorthField-2022-07-26-10-39-11.txt")
    tr = read_tum(path)
    assert len(tr) > 1000
    dt = np.diff(tr.stamps_ns) / 1e9
    assert np.median(dt) == pytest.approx(0.05, rel=0.05)
    np.testing.assert_allclose(tr.poses[:, :3, :3], np.broadcast_to(np.eye(3), (len(tr), 3, 3)), atol=1e-9)


CAM = CameraModel(640, 480, 686.2, 686.2, 321.8, 237.5, "plumb_bob", (-0.16, 0.055, 0.0004, -0.0006, 0.0))


def test_distortion_inverts_and_rays_project_to_pixel_centres():
    xy = np.random.default_rng(0).uniform(-0.45, 0.45, (1000, 2))
    np.testing.assert_allclose(CAM.undistort(CAM.distort(xy)), xy, atol=1e-9)
    rays = CAM.pixel_rays()
    uv, z = CAM.project(rays.reshape(-1, 3) * 7.0)
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    np.testing.assert_allclose(uv[:, 0], u.reshape(-1), atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], v.reshape(-1), atol=1e-6)
    np.testing.assert_allclose(z, 7.0)
    uv, _ = CAM.project(np.array([[0.0, 0.0, -1.0]]))
    assert np.isnan(uv).all()


def _ray_image(cam):
    """An image that is a smooth function of the viewing ray, seen by ``cam`` (H, W) float32."""
    r = cam.pixel_rays()
    return (np.sin(6 * r[..., 0]) * np.cos(5 * r[..., 1]) + 2).astype(np.float32)


def test_undistort_map_gives_the_pinhole_image_and_to_pinhole_map_brings_it_back():
    import cv2

    # the map sampled where a sensor pixel's ray (found by the iterative undistort) meets the pinhole image
    # gives that sensor pixel back
    mx, my = CAM.undistort_map()
    rays = CAM.pixel_rays()[100:380:40, 100:540:40].reshape(-1, 3)
    pu, pv = CAM.fx * rays[:, 0] + CAM.cx, CAM.fy * rays[:, 1] + CAM.cy
    v, u = np.mgrid[100:380:40, 100:540:40]
    got = np.stack([cv2.remap(m, pu.astype(np.float32)[None], pv.astype(np.float32)[None], cv2.INTER_LINEAR)[0]
                    for m in (mx, my)], -1)
    np.testing.assert_allclose(got, np.stack([u.ravel(), v.ravel()], -1), atol=0.01)
    # an image of the world, undistorted, is what a pinhole camera sees (inside the frame, by bilinear remap)
    seen = _ray_image(CAM)
    undist = cv2.remap(seen, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(undist[20:-20, 20:-20], _ray_image(CAM.pinhole)[20:-20, 20:-20], atol=2e-3)
    assert np.abs(seen - _ray_image(CAM.pinhole))[20:-20, 20:-20].max() > 0.05  # the distortion is visible (0.072)
    # and a low-resolution pinhole image goes back onto the full-resolution sensor
    small = CAM.scaled(160, 120).pinhole
    back = cv2.remap(_ray_image(small), *CAM.to_pinhole_map(small), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(back[20:-20, 20:-20], seen[20:-20, 20:-20], atol=0.02)
    with pytest.raises(CalibError, match="must have no distortion"):
        CAM.to_pinhole_map(CAM)


@pytest.mark.parametrize("kwargs, match", [
    (dict(width=0), "size must be positive"),
    (dict(fx=-1.0), "focal lengths"),
    (dict(distortion_model="fisheye"), "unknown distortion model"),
    (dict(distortion=(0.1,)), "needs 5 coefficients"),
])
def test_camera_model_errors(kwargs, match):
    base = dict(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0, distortion_model="plumb_bob",
                distortion=(0.0,) * 5)
    with pytest.raises(CalibError, match=match):
        CameraModel(**{**base, **kwargs})


def test_enu_round_trip_and_scale():
    origin = EnuOrigin(28.22, 112.99, 45.0)
    enu = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [12.3, -45.6, 7.8]])
    lla = enu_to_geodetic(enu, origin)
    np.testing.assert_allclose(lla[0], [28.22, 112.99, 45.0], atol=1e-9)
    np.testing.assert_allclose(geodetic_to_enu(lla, origin), enu, atol=1e-6)
    # one degree of latitude is about 110.8 km at 28 deg N
    north = geodetic_to_enu(np.array([[29.22, 112.99, 45.0]]), origin)[0]
    assert north[1] == pytest.approx(110_800, rel=0.002) and abs(north[0]) < 1e-6


def test_closed_form_geodetic_to_ecef_equals_pyproj():
    # the forward conversion is the closed-form WGS84 formula; PROJ (EPSG:4979 -> EPSG:4978) is the reference
    from pyproj import Transformer

    from thermalbench.geodesy import geodetic_to_ecef

    rng = np.random.default_rng(0)
    lla = np.c_[rng.uniform(-90, 90, 2000), rng.uniform(-180, 180, 2000), rng.uniform(-500, 9000, 2000)]
    lla[:4] = [[90.0, 0.0, 0.0], [-90.0, 10.0, 100.0], [0.0, 180.0, -100.0], [28.22, 112.99, 45.0]]
    to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    ref = np.stack(to_ecef.transform(lla[:, 1], lla[:, 0], lla[:, 2]), -1)
    np.testing.assert_allclose(geodetic_to_ecef(lla), ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef([0.0, 0.0, 0.0]), [[6378137.0, 0.0, 0.0]], atol=1e-9)


def test_nearest_stamps_within_tolerance_and_unsorted_reference():
    from thermalbench.geometry import nearest_stamps

    ref = np.array([300, 100, 200], np.int64)  # unsorted: indices refer to the input order
    assert nearest_stamps([95, 149, 260, 420], ref, 20).tolist() == [1, -1, -1, -1]
    assert nearest_stamps([95, 149, 260, 420], ref, 60).tolist() == [1, 1, 0, -1]
    assert nearest_stamps([5], np.zeros(0, np.int64), 10).tolist() == [-1]
