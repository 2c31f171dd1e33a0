"""orbslam3 through the pyorbslam3 wheel: the settings file, the segments of a tracking record, a vocabulary
built here loaded by the wheel, initialisation and tracking on a textured planar drive scored against its
truth, and the bad-input errors (no RGB frames, a vocabulary that is not DBoW2 text, none set)."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from baselines.orbslam3 import ORBSLAM3, ORBSLAM3Config, segments, settings_yaml
from thermalbench.camera import CameraModel
from thermalbench.cli import main
from thermalbench.dataset import FrameTable, SequenceWriter, write_dataset_json
from thermalbench.errors import ConfigError
from thermalbench.geometry import make_transform
from thermalbench.synth import SynthConfig
from thermalbench.synth.rig import Rig
from thermalbench.vocabulary import VocabularyConfig, VocabularyError, build, orb_descriptors

CAM = CameraModel(320, 240, 250.0, 250.0, 160.0, 120.0)
STEP_M = 0.03  # sideways per frame
PLANE_M = 8.0  # the textured wall's distance
HEIGHT_M = 1.5  # the camera above the floor


def _texture(seed: int, size: int = 2048) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.zeros((size, size), np.float32)
    for s in (4, 16, 64):  # blobs at three scales: corners at every pyramid level
        t += cv2.resize(rng.random((size // s, size // s)).astype(np.float32), (size, size),
                        interpolation=cv2.INTER_CUBIC)
    return ((t - t.min()) / (t.max() - t.min()) * 255).astype(np.uint8)


def _render(wall: np.ndarray, floor: np.ndarray, x_m: float, half_m: float = 8.0) -> np.ndarray:
    """The camera at ``x_m`` (sideways), ``HEIGHT_M`` above a textured floor that meets a textured wall
    PLANE_M ahead; both textures span [-half_m, half_m] metres (floor: X and depth Z)."""
    s = wall.shape[0] / (2 * half_m)  # texture pixels per metre
    to_tex = np.array([[s, 0, s * half_m], [0, s, s * half_m], [0, 0, 1]])
    # wall point (X, Y) seen at pixel: X = (u - cx) Z / fx + x, Y = (v - cy) Z / fy with Z = PLANE_M
    W = to_tex @ np.array([[PLANE_M / CAM.fx, 0, x_m - PLANE_M * CAM.cx / CAM.fx],
                           [0, PLANE_M / CAM.fy, -PLANE_M * CAM.cy / CAM.fy], [0, 0, 1]])
    # floor point (X, Z) at pixel (u, v > cy): Z = fy h / (v - cy), X = (u - cx) Z / fx + x
    g = HEIGHT_M * CAM.fy / CAM.fx
    F = to_tex @ np.array([[g, x_m, -g * CAM.cx - x_m * CAM.cy], [0, 0, CAM.fy * HEIGHT_M], [0, 1, -CAM.cy]])
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    img = cv2.warpPerspective(wall, W, (CAM.width, CAM.height), flags=flags)
    ground = cv2.warpPerspective(floor, F, (CAM.width, CAM.height), flags=flags)
    horizon = int(np.ceil(CAM.cy + CAM.fy * HEIGHT_M / PLANE_M))  # where the floor meets the wall
    img[horizon:] = ground[horizon:]
    return img


@pytest.fixture(scope="module")
def plane_drive(tmp_path_factory):
    """A dataset of one sequence ``s``: 60 RGB frames of a camera sliding along a textured wall and floor (truth:
    ``STEP_M`` per frame along the camera's x), and a DBoW2 vocabulary built from other frames of the wall."""
    root = tmp_path_factory.mktemp("plane_ds")
    wall, floor = _texture(0), _texture(1)
    n = 60
    stamps = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    calib = dataclasses.replace(Rig.from_config(SynthConfig(width=CAM.width, height=CAM.height)).calib(),
                                rgb=CAM, T_thermal_rgb=np.eye(4))
    w = SequenceWriter(root / "s")
    w.frames(FrameTable.from_records({"index": i, "thermal_stamp_ns": int(stamps[i]),
                                      "rgb_stamp_ns": int(stamps[i]) - 5_000_000, "pose_valid": True}
                                     for i in range(n)))
    w.calib(calib)
    frames = [_render(wall, floor, STEP_M * i) for i in range(n)]
    for i, f in enumerate(frames):
        w.rgb(i, np.repeat(f[:, :, None], 3, axis=2))
    w.poses(stamps, make_transform(np.broadcast_to(np.eye(3), (n, 3, 3)),
                                   np.column_stack([STEP_M * np.arange(n), np.zeros(n), np.zeros(n)])))
    w.finish()
    write_dataset_json(root, ["s"], {"train": ["s"], "test": ["s"]})
    voc = root.parent / "plane_voc.txt"
    build(orb_descriptors([_render(wall, floor, 0.5 * k - 1.5) for k in range(8)], 1000),
          VocabularyConfig(k=10, levels=3)).save(voc)
    return root, voc


def test_settings_write_reals_where_orbslam3_wants_reals():
    text = settings_yaml(CameraModel(640, 480, 400, 400, 320, 240, "plumb_bob", (0.1, -0.2, 0.0, 0.0, 0.0)), 10.0,
                         ORBSLAM3Config())
    lines = dict(ln.split(": ", 1) for ln in text.splitlines()[3:])
    assert text.startswith("%YAML:1.0\n")
    assert lines["Camera1.fx"] == "400.0" and lines["Camera1.k2"] == "-0.2" and lines["Camera1.p1"] == "0.0"
    assert lines["Camera.width"] == "640" and lines["Camera.fps"] == "10" and lines["ORBextractor.nFeatures"] == "1000"
    assert lines["Viewer.ViewpointF"] == "500.0" and lines["ORBextractor.nLevels"] == "8"
    small = settings_yaml(CameraModel(128, 96, 77, 77, 64, 48), 10.0, ORBSLAM3Config())
    assert "ORBextractor.nLevels: 5\n" in small  # 96 / 1.2^4 = 46 px >= 40 px; a sixth level would be 39 px


def test_segments_split_at_states_without_a_map():
    st = ["NOT_INITIALIZED", "OK", "OK", "RECENTLY_LOST", "OK", "LOST", "NOT_INITIALIZED", "OK", "OK"]
    valid = np.array([0, 1, 1, 1, 1, 0, 0, 1, 1], bool)
    assert segments(st, valid) == [(1, 4), (7, 8)]  # recently lost stays in its map; lost starts a new one
    assert segments(["NOT_INITIALIZED"] * 3, np.zeros(3, bool)) == []


def test_config_and_prepare_errors(tmp_path):
    with pytest.raises(ConfigError, match="camera must be one of rgb, thermal"):
        ORBSLAM3Config(camera="lidar")
    with pytest.raises(ConfigError, match="0 < min_fast <= ini_fast"):
        ORBSLAM3Config(min_fast=30)
    with pytest.raises(ConfigError, match="orbslam3 needs a vocabulary: build one with `thermalbench build-vocabulary"):
        ORBSLAM3(ORBSLAM3Config()).prepare()
    pytest.importorskip("pyorbslam3")
    bad = tmp_path / "ORBvoc.txt"
    bad.write_text("not a vocabulary\n")
    with pytest.raises(VocabularyError, match=r"ORBvoc.txt:1: not a DBoW2 text vocabulary"):
        ORBSLAM3(ORBSLAM3Config(vocabulary=str(bad))).prepare()


def test_a_sequence_without_rgb_frames_is_refused_by_name(tiny_dataset, plane_drive, tmp_path, capsys):
    pytest.importorskip("pyorbslam3")
    ds, seq = tiny_dataset
    _, voc = plane_drive
    assert main(["run", "orbslam3", "--dataset", str(ds), "--sequence", seq, "--set", f"vocabulary={voc}",
                 "--out", str(tmp_path / "sub")]) == 2
    err = capsys.readouterr().err
    assert f"{ds / seq}: no rgb frames (rgb/): orbslam3 with camera rgb needs them" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "sub").exists()


def test_orbslam3_initialises_tracks_and_is_scored_on_a_textured_drive(plane_drive, tmp_path, capsys):
    pytest.importorskip("pyorbslam3")
    ds, voc = plane_drive
    sub = tmp_path / "orb"
    assert main(["run", "orbslam3", "--dataset", str(ds), "--sequence", "s", "--set", f"vocabulary={voc}",
                 "--out", str(sub)]) == 0
    run = json.loads((sub / "run.json").read_text())["sequences"]["s"]
    assert run["maps"] == 1 and run["states"]["OK"] >= 45, run  # it initialised within a few frames, then tracked
    assert run["segments"][0]["first_frame"] <= 10 and run["frames_in_trajectory"] >= 45
    assert main(["score", str(sub), "--dataset", str(ds), "--json", str(tmp_path / "r.json")]) == 0
    t = json.loads((tmp_path / "r.json").read_text())["trajectory"]["s"]
    assert t["completeness"] >= 0.75
    # After Sim(3) on the 1.77 m slide. ORB-SLAM3's local mapping runs on its own thread, so runs differ: 40 runs
    # on the 2-core VM gave 0.038-0.120 m (median 0.054) and one 0.183 m; CI once failed the old 0.1 m bound at
    # 0.103 m. The bound is half the ATE of a track that stands still (the slide's RMS spread about its centroid,
    # 0.52 m): a track that goes the wrong way or stalls reaches that, jitter does not.
    still = STEP_M * np.arange(60).std()
    assert t["ate_rmse_m"] < 0.5 * still, (t["ate_rmse_m"], still)
