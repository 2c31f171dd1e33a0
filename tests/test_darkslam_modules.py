"""DarkSLAM building blocks, by category: shapes, correctness, gradcheck, errors (kornia style)."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is needed for the methods")

from baselines.darkslam.models import MAX_DISP, MIN_DISP, DepthNet, LoopNet, PoseNet  # noqa: E402
from baselines.nn.attention import ECA, SelectiveKernel, eca_kernel_size  # noqa: E402
from baselines.nn.losses import (  # noqa: E402
    contrastive_loss,
    pair_loss,
    photometric_map,
    smoothness,
    ssim_map,
)
from baselines.nn.resnet import load_checkpoint, resnet18, resnet50  # noqa: E402
from baselines.nn.warp import euler_to_matrix, inverse_warp, pose_vec_to_mat  # noqa: E402

torch.manual_seed(0)
K = torch.tensor([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])


def _smooth_image(h=48, w=64, b=1):
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    img = 0.5 + 0.25 * torch.sin(u / 5) * torch.cos(v / 7)
    return img.expand(b, 1, h, w).clone()


# ------------------------------------------------------------------ shapes
def test_encoder_and_network_shapes():
    x = torch.rand(2, 1, 64, 96)
    f18 = resnet18(1)(x)
    assert [t.shape[1] for t in f18] == [64, 64, 128, 256, 512] and f18[-1].shape[-2:] == (2, 3)
    assert [t.shape[1] for t in resnet50(1)(x)] == [64, 256, 512, 1024, 2048]
    assert PoseNet()(x, x).shape == (2, 6)
    disps = DepthNet()(x)
    assert [tuple(d.shape) for d in disps] == [(2, 1, 64, 96), (2, 1, 32, 48), (2, 1, 16, 24), (2, 1, 8, 12)]
    assert all(((d > MIN_DISP) & (d < MAX_DISP)).all() for d in disps)  # depth within (0.1, 100) m
    e = LoopNet()(x)
    assert e.shape == (2, 256) and torch.allclose(e.norm(dim=1), torch.ones(2), atol=1e-5)


def test_posenet_output_scales_scale_their_own_half_only():
    torch.manual_seed(0)
    a, b = torch.rand(2, 1, 64, 96), torch.rand(2, 1, 64, 96)
    base = PoseNet(rot_scale=0.01).eval()
    big = PoseNet(rot_scale=0.1).eval()
    far = PoseNet(rot_scale=0.01, trans_scale=0.1).eval()
    big.load_state_dict(base.state_dict())  # the scales are not weights: the same checkpoint loads in all
    far.load_state_dict(base.state_dict())
    with torch.no_grad():
        v, w, u = base(a, b), big(a, b), far(a, b)
    assert torch.allclose(w[:, :3], v[:, :3]) and torch.allclose(w[:, 3:], 10 * v[:, 3:], rtol=1e-4)
    assert torch.allclose(u[:, 3:], v[:, 3:]) and torch.allclose(u[:, :3], 10 * v[:, :3], rtol=1e-4)


def test_eca_kernel_sizes_and_attention():
    # the ECA paper's rule with gamma 2, b 1 (methods.md): C = 64 -> 3, 128..1024 -> 5, 2048 -> 7
    assert [eca_kernel_size(c) for c in (64, 128, 256, 512, 1024, 2048)] == [3, 5, 5, 5, 5, 7]
    m = ECA(256)
    x = torch.rand(2, 256, 5, 7)
    y = m(x)
    assert y.shape == x.shape and m.last_weights.shape == (2, 256)
    assert ((m.last_weights > 0) & (m.last_weights < 1)).all()
    assert torch.allclose(y, x * m.last_weights[:, :, None, None])


def test_selective_kernel_weights_sum_to_one_over_branches():
    m = SelectiveKernel(64).eval()
    x = torch.rand(3, 64, 9, 11)
    y = m(x)
    assert y.shape == x.shape and m.last_weights.shape == (3, 2, 64)
    assert torch.allclose(m.last_weights.sum(1), torch.ones(3, 64), atol=1e-6)


@pytest.mark.parametrize("train", [False, True])
def test_selective_kernel_is_the_softmax_weighted_sum_of_its_stacked_branches(train):
    # Li et al.'s formulation, written out with the (B, 2, C, H, W) stack the module no longer builds (it sums and
    # weights branch by branch, which the CPU backends run faster): the same output bit for bit, and the same grads
    torch.manual_seed(3)
    m = SelectiveKernel(48, groups=8).train(train)
    x = torch.rand(2, 48, 10, 12, requires_grad=True)
    us = torch.stack([br(x) for br in m.branches], 1)
    z = m.fc(us.sum(1).mean((2, 3)))
    a = torch.softmax(torch.stack([fc(z) for fc in m.fcs], 1), dim=1)
    ref = (us * a[:, :, :, None, None]).sum(1)
    (g_ref,) = torch.autograd.grad(ref.square().sum(), x)
    y = m(x)
    (g,) = torch.autograd.grad(y.square().sum(), x)
    assert torch.equal(y, ref) and torch.equal(m.last_weights, a.detach())
    assert torch.equal(g, g_ref)


def test_switches_remove_the_attention_modules():
    assert not any(isinstance(mod, ECA) for mod in PoseNet(eca=False).modules())
    assert sum(isinstance(mod, ECA) for mod in PoseNet(eca=True).modules()) == 2
    assert not any(isinstance(mod, SelectiveKernel) for mod in DepthNet(ska=False).modules())
    assert sum(isinstance(mod, SelectiveKernel) for mod in DepthNet(ska=True).modules()) == 5


# ------------------------------------------------------------- correctness
def test_identity_warp_with_true_depth_reproduces_the_image():
    img = _smooth_image()
    depth = torch.full((1, 1, 48, 64), 7.0, dtype=torch.float64)
    warped, valid, computed, sampled = inverse_warp(img, depth, torch.eye(4, dtype=torch.float64)[None],
                                                    K.double()[None], src_depth=depth)
    assert valid.all() and torch.allclose(warped, img, atol=1e-9)
    assert torch.allclose(computed, depth) and torch.allclose(sampled, depth)


def test_warp_of_a_known_translation_moves_the_pattern():
    # a fronto-parallel plane at 10 m, the source camera 0.25 m to the left (x - 0.25 in its frame):
    # target pixel u sees the source at u + fx * 0.25 / 10 = u + 1 exactly
    img = _smooth_image()
    depth = torch.full((1, 1, 48, 64), 10.0, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 0, 3] = 0.25
    warped, valid, _, _ = inverse_warp(img, depth, T, K.double()[None])
    assert torch.allclose(warped[..., :, :-1], img[..., :, 1:], atol=1e-9)
    assert not valid[..., -1].any() and valid[..., :-1].all()  # the last column projects outside


def test_euler_convention():
    r = torch.tensor([[0.1, -0.2, 0.3]], dtype=torch.float64)
    R = euler_to_matrix(r)[0].numpy()
    cx, sx, cy, sy, cz, sz = (math.cos(0.1), math.sin(0.1), math.cos(-0.2), math.sin(-0.2), math.cos(0.3), math.sin(0.3))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    assert np.allclose(R, Rx @ Ry @ Rz) and np.allclose(R @ R.T, np.eye(3))
    T = pose_vec_to_mat(torch.tensor([[1.0, 2, 3, 0, 0, 0]]))
    assert torch.equal(T[0, :3, 3], torch.tensor([1.0, 2, 3])) and T[0, 3, 3] == 1


def test_losses_are_zero_for_identical_views():
    img = _smooth_image(b=2).float()
    assert ssim_map(img, img).abs().max() < 1e-6 and photometric_map(img, img).abs().max() < 1e-6
    depth = torch.full((2, 1, 48, 64), 5.0)
    ones = torch.ones(2, 1, 48, 64)
    out = pair_loss(img, img, img, ones, depth, depth, auto_mask=False)
    assert out["photo"] == 0 and out["geometry"] == 0 and out["pixels"] == 2 * 48 * 64
    assert smoothness(depth, img) == 0
    e = torch.nn.functional.normalize(torch.rand(4, 8), dim=1)
    assert contrastive_loss(e, e, torch.zeros(4)) == 0  # same place, same embedding
    # different places at distance >= margin cost nothing; nearer ones do
    assert contrastive_loss(e, -e, torch.ones(4), margin=1.0) == 0
    assert contrastive_loss(e, e, torch.ones(4), margin=1.0) == pytest.approx(0.5)


def test_auto_mask_drops_pixels_the_unwarped_source_explains():
    img = _smooth_image().float()
    depth = torch.full((1, 1, 48, 64), 5.0)
    shifted = torch.roll(img, 1, dims=-1)
    # the "warped" image is worse than the unwarped source everywhere: the auto-mask keeps nothing
    out = pair_loss(img, img, shifted, torch.ones_like(depth), depth, depth)
    assert out["pixels"] == 0 and out["photo"] == 0


def test_gradcheck_of_warp_and_losses_on_a_tiny_input():
    img = torch.rand(1, 1, 5, 6, dtype=torch.float64)
    depth = (2 + torch.rand(1, 1, 5, 6, dtype=torch.float64)).requires_grad_()
    pose = torch.tensor([[0.01, -0.02, 0.03, 0.01, 0.02, -0.01]], dtype=torch.float64, requires_grad=True)
    Kt = torch.tensor([[[4.0, 0, 2.5], [0, 4.0, 2.0], [0, 0, 1]]], dtype=torch.float64)

    def f(d, p):
        warped, valid, computed, _ = inverse_warp(img, d, pose_vec_to_mat(p), Kt)
        return (photometric_map(img, warped) * valid).sum() + computed.sum()

    assert torch.autograd.gradcheck(f, (depth, pose), eps=1e-6, atol=1e-4)


# --------------------------------------------------------------- loading
def test_local_checkpoint_loads_with_missing_and_unexpected_keys_reported(tmp_path):
    src = resnet50(3)
    state = {k: v for k, v in src.state_dict().items()}
    state["fc.weight"] = torch.zeros(10, 2048)  # a classifier, dropped
    state["head.extra"] = torch.zeros(1)  # not ours: unexpected
    del state["layer4.2.bn3.running_var"]  # missing
    torch.save({"state_dict": state}, tmp_path / "dino_resnet50.pth")
    enc = resnet50(1)
    missing, unexpected = load_checkpoint(str(tmp_path / "dino_resnet50.pth"), enc)
    assert missing == ["layer4.2.bn3.running_var"] and unexpected == ["head.extra"]
    # a 3-channel conv1 becomes the single-channel mean over RGB
    assert torch.allclose(enc.conv1.weight, src.conv1.weight.mean(1, keepdim=True))
    assert torch.equal(enc.layer3[0].conv2.weight, src.layer3[0].conv2.weight)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"expected \(B, 1, H, W\), got \(1, 3, 32, 32\)"):
        resnet18(1)(torch.rand(1, 3, 32, 32))
    with pytest.raises(ValueError, match="multiples of 32"):
        DepthNet(encoder="resnet18")(torch.rand(1, 1, 40, 64))
    with pytest.raises(ValueError, match=r"pose vectors must be \(B, 6\)"):
        pose_vec_to_mat(torch.zeros(2, 7))
    with pytest.raises(ValueError, match="shapes: src"):
        inverse_warp(torch.rand(1, 1, 8, 8), torch.rand(1, 1, 8, 9), torch.eye(4)[None], K[None])


def test_pair_poses_asks_posenet_once_in_time_order_or_once_per_order():
    from baselines.darkslam.train import pair_poses

    calls = []

    def pose(a, b):
        calls.append((float(a[0, 0]), float(b[0, 0])))
        T = torch.eye(4).repeat(1, 1, 1)
        T[0, 2, 3] = float(b[0, 0]) - float(a[0, 0])  # a "motion" that tells the order
        return T

    tgt, src = torch.full((1, 1), 1.0), torch.full((1, 1), 2.0)
    fwd, back = pair_poses(pose, tgt, src, 1, "time")
    assert calls == [(1.0, 2.0)] and torch.allclose(back, torch.linalg.inv(fwd))  # once; the other its inverse
    calls.clear()
    fwd, back = pair_poses(pose, tgt, src, -1, "time")  # a source before the target: asked as (src, tgt)
    assert calls == [(2.0, 1.0)]
    calls.clear()
    fwd, back = pair_poses(pose, tgt, src, 1, "both")  # SC-SfMLearner: each direction its own output
    assert calls == [(1.0, 2.0), (2.0, 1.0)] and fwd[0, 2, 3] == 1.0 and back[0, 2, 3] == -1.0


def _shifted_pair(shift_px: float, h: int = 48, w: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    """A target view and the source view of a camera moved along x in front of a fronto-parallel plane: the
    pattern moves by ``shift_px`` pixels."""
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")

    def g(uu: torch.Tensor) -> torch.Tensor:
        return (0.5 + 0.25 * torch.sin(uu / 5) * torch.cos(v / 7))[None, None]

    return g(u), g(u + shift_px)


@pytest.mark.parametrize("scales", [1, 3])
def test_multi_scale_loss_is_lowest_at_the_true_motion_on_every_scale(scales):
    # the plane at 5 m, the camera 0.25 m along x: 40 * 0.25 / 5 = 2 px at full resolution, 0.5 px at 1/4; a K left
    # unscaled at the coarse scales would warp by 2 px there and the loss at the true motion would not vanish
    from baselines.darkslam.config import resolve_config
    from baselines.darkslam.train import step_loss

    depth_m, tx = 5.0, 0.25
    tgt, src = _shifted_pair(K[0, 0].item() * tx / depth_m)
    h, w = tgt.shape[-2:]

    def depth_net(x):
        return [torch.full((x.shape[0], 1, h >> s, w >> s), 1.0 / depth_m) for s in range(4)]

    def losses(vec):
        cfg = resolve_config("cpu-small", {"loss_scales": scales})
        return step_loss(depth_net, lambda a, b: torch.tensor([vec]), tgt, [src], K[None], cfg, auto_mask=False)

    factors = (0.5, 0.75, 1.0, 1.25, 1.5)
    photo = [float(losses([-f * tx, 0, 0, 0, 0, 0])["photo"]) for f in factors]
    still = float(losses([0.0] * 6)["photo"])
    assert factors[int(np.argmin(photo))] == 1.0 and photo[2] < 0.5 * still


def test_loss_scales_reach_the_coarse_disparity_heads():
    from baselines.darkslam.config import resolve_config
    from baselines.darkslam.train import step_loss

    torch.manual_seed(0)
    depth, pose = DepthNet(encoder="resnet18", ska=False), PoseNet()
    x = torch.rand(2, 1, 64, 96)
    Kb = K[None].repeat(2, 1, 1)
    for scales, coarse_grad in ((1, False), (3, True)):
        depth.zero_grad()
        step_loss(depth, pose, x, [x.roll(2, -1)], Kb, resolve_config("cpu-small", {"loss_scales": scales}),
                  auto_mask=False)["loss"].backward()
        g = depth.heads[2].weight.grad  # the head of the 1/4 scale (heads run coarse to fine: 1/16 .. 1)
        assert (g is not None and bool(g.abs().sum() > 0)) == coarse_grad


def test_loss_scales_out_of_range_is_a_config_error():
    from baselines.darkslam.config import resolve_config
    from thermalbench.errors import ConfigError

    for bad in (0, 5):
        with pytest.raises(ConfigError, match=f"loss_scales must be 1 to 4 .*got {bad}"):
            resolve_config("cpu-small", {"loss_scales": bad})
