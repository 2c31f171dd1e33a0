"""shin2022: the rearrangement and CLAHE of the loss image on known histograms, the raw input and loss images
of the frames, PoseNet on the shared depth encoder, and the missing-raw-frames error. (Its training and run:
tests/test_darkslam_train.py.)"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is needed for the methods")

from baselines.darkslam.config import resolve_config  # noqa: E402
from baselines.darkslam.frames import Triplets, mirror  # noqa: E402
from baselines.darkslam.models import SharedEncoderPoseNet, make_networks, parameters  # noqa: E402
from baselines.nn.thermal_image import clahe, group_minmax, loss_images, rearrange  # noqa: E402
from thermalbench.cli import main  # noqa: E402
from thermalbench.dataset import Dataset  # noqa: E402
from thermalbench.errors import ConfigError, DatasetError  # noqa: E402


def test_rearrangement_gives_each_bin_the_width_of_its_pixel_fraction():
    # a snippet of two frames: half the pixels at 0.05 (bin 1 of 30), half spread evenly over bins 15..29
    a = np.full((9, 10), 0.05)
    b = (15 + (np.arange(90).reshape(6, 15) % 15) + 0.5) / 30  # bin centres 15.5/30 .. 29.5/30, 6 pixels each
    ra, rb = rearrange([a, b], bins=30)
    # bin 1 holds half of all pixels: its interval [1/30, 2/30) becomes [0, 0.5); 0.05 is half-way through it
    np.testing.assert_allclose(ra, 0.25)
    # each of bins 15..29 holds 6 of the 180 pixels: an interval 1/30 wide, as before, from 0.5 on
    p = 6 / 180
    expect = 0.5 + (np.floor(b * 30) - 15) * p + 0.5 * p  # half-way through each bin's new interval
    np.testing.assert_allclose(rb, expect, atol=1e-12)
    assert rb.max() < 1.0 and ra.min() >= 0.0
    x = np.linspace(0, 1, 101)
    assert np.all(np.diff(rearrange([x], bins=30)[0]) >= 0)  # monotonic
    with pytest.raises(ConfigError, match=r"frames in \[0, 1\]"):
        rearrange([x * 2])
    with pytest.raises(ConfigError, match="at least 2 bins"):
        rearrange([x], bins=1)


def test_group_minmax_scales_the_snippet_by_its_mean_window():
    lo, hi = np.full((4, 4), 7000.0), np.full((4, 4), 8000.0)
    hi[0, 0], lo[0, 0] = 9000.0, 6000.0
    a, b = group_minmax([lo, hi])
    # window: mean of the minima (6000, 8000) = 7000 to mean of the maxima (7000, 9000) = 8000 (Shin et al.'s
    # local window); 6000 and 9000 fall outside it and are clipped
    assert a[0, 0] == 0.0 and a[1, 1] == 0.0 and b[1, 1] == 1.0 and b[0, 0] == 1.0
    mid, _ = group_minmax([np.array([[7000.0, 7250.0, 8000.0]]), np.array([[7000.0, 8000.0]])])
    np.testing.assert_allclose(mid, [[0.0, 0.25, 1.0]])


def test_clahe_stretches_a_low_contrast_frame_and_keeps_a_flat_one():
    rng = np.random.default_rng(0)
    low = 0.5 + 0.02 * rng.standard_normal((64, 64))
    out = clahe(np.clip(low, 0, 1), clip=2.0, tiles=8)
    assert out.dtype == np.float32 and 0.0 <= out.min() and out.max() <= 1.0
    assert out.std() > 3 * low.std()
    flat = clahe(np.full((64, 64), 0.5), clip=2.0, tiles=8)
    assert np.ptp(flat) == 0


def test_loss_images_keep_one_value_for_one_temperature_across_the_snippet():
    rng = np.random.default_rng(1)
    scene = 7000 + 2000 * rng.random((32, 48))
    moved = np.roll(scene, 3, axis=1)  # the same temperatures, seen 3 pixels further on
    la, lb = loss_images([scene, moved], bins=30, clip=2.0, tiles=1)  # one tile: CLAHE is then one global map
    np.testing.assert_array_equal(np.roll(la, 3, axis=1), lb)


def test_triplets_take_raw_frames_and_carry_loss_images(tiny_dataset):
    ds, name = tiny_dataset
    seq = Dataset(ds).sequence(name)
    cfg = resolve_config("shin2022-cpu-small", {"sources": [-1, 1], "width": 96, "height": 64, "undistort": False})
    t = Triplets(seq, cfg)
    f = t.frame(5)
    import cv2

    expect = cv2.resize(seq.thermal_raw(5), (96, 64), interpolation=cv2.INTER_AREA).astype(np.float32) / 16384
    np.testing.assert_allclose(f[0], expect, rtol=1e-6)
    s = t.sample(0)
    assert s.loss is not None and s.loss[0].shape == (1, 64, 96) and len(s.loss[1]) == 2
    assert not np.allclose(s.loss[0], s.target)  # a different image
    # normalised as the input: CLAHE's [0, 1] becomes [-0.45 / 0.225, 0.55 / 0.225] = [-2, 2.44]
    raws = [cv2.resize(seq.thermal_raw(i), (96, 64), interpolation=cv2.INTER_AREA).astype(np.float64)
            for i in (t.targets[0], t.targets[0] - 1, t.targets[0] + 1)]
    np.testing.assert_allclose(s.loss[0][0], (loss_images(raws)[0] - 0.45) / 0.225, atol=1e-5)
    assert s.loss[0].min() >= -2.0 - 1e-6 and s.loss[0].max() > 1.0
    m = mirror(s, True)
    np.testing.assert_array_equal(m.loss[0], s.loss[0][..., ::-1])
    plain = Triplets(seq, resolve_config("cpu-small")).sample(0)
    assert plain.loss is None


def test_missing_raw_frames_are_one_line_errors_naming_the_sequence(tiny_dataset, tmp_path, capsys):
    ds, name = tiny_dataset
    copy = tmp_path / "ds"
    shutil.copytree(ds, copy)
    shutil.rmtree(copy / name / "thermal" / "raw")
    with pytest.raises(DatasetError, match=rf"sequence {copy / name}: no raw thermal frames \(thermal/raw/\)"):
        Triplets(Dataset(copy).sequence(name), resolve_config("shin2022-cpu-small"))
    assert main(["train", "shin2022", "--dataset", str(copy), "--out", str(tmp_path / "run"), "--max-steps", "1"]) == 2
    err = capsys.readouterr().err
    assert "no raw thermal frames (thermal/raw/)" in err and err.count("\n") == 1


def test_posenet_on_the_shared_encoder_trains_it_with_depthnet():
    torch.manual_seed(0)
    pose, depth = make_networks(resolve_config("shin2022-cpu-small"))
    assert isinstance(pose, SharedEncoderPoseNet) and pose.encoder is depth.encoder
    n_depth, n_pose = len(list(depth.parameters())), len(list(pose.parameters()))
    n_enc = len(list(depth.encoder.parameters()))
    assert len(parameters(depth, pose)) == n_depth + n_pose - n_enc  # the encoder once
    x, y = torch.rand(2, 1, 64, 96), torch.rand(2, 1, 64, 96)
    v = pose(x, y)
    assert v.shape == (2, 6)
    v.sum().backward()
    assert depth.encoder.conv1.weight.grad is not None  # PoseNet's loss reaches DepthNet's encoder
    own, _ = make_networks(resolve_config("cpu-small"))
    assert not isinstance(own, SharedEncoderPoseNet)


def test_config_choices_are_checked():
    with pytest.raises(ConfigError, match="train: input must be enhanced or raw"):
        resolve_config("cpu-small", {"input": "rgb"})
    with pytest.raises(ConfigError, match="train: loss_image must be input or shin"):
        resolve_config("cpu-small", {"loss_image": "jet"})
    with pytest.raises(ConfigError, match="train: pose_encoder must be own or shared"):
        resolve_config("cpu-small", {"pose_encoder": "x"})
    with pytest.raises(ConfigError, match="train: auto_mask_after must be >= 0 or null"):
        resolve_config("cpu-small", {"auto_mask_after": -1})
    for bad in ("x", True):  # the typed config parser names the type first (2026-12-17)
        with pytest.raises(ConfigError, match="train preset cpu-small: auto_mask_after must be an integer or null"):
            resolve_config("cpu-small", {"auto_mask_after": bad})
    assert resolve_config("cpu-small").auto_mask_after is None and resolve_config("paper").auto_mask_after == 0
