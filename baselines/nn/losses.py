"""Self-supervised losses of SC-SfMLearner / DarkSLAM: photometric (L1 + SSIM), geometry consistency,
edge-aware smoothness, auto-mask and self-discovered mask. Images ``(B, C, H, W)``, depth ``(B, 1, H, W)``."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def ssim_map(x: Tensor, y: Tensor, c1: float = 0.01**2, c2: float = 0.03**2) -> Tensor:
    """``clamp((1 - SSIM) / 2, 0, 1)`` per pixel, 3x3 averages with reflection padding; 0 for identical images."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mx, my = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sx = F.avg_pool2d(x * x, 3, 1) - mx**2
    sy = F.avg_pool2d(y * y, 3, 1) - my**2
    sxy = F.avg_pool2d(x * y, 3, 1) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx**2 + my**2 + c1) * (sx + sy + c2))
    return ((1 - s) / 2).clamp(0, 1)


def photometric_map(a: Tensor, b: Tensor, alpha: float = 0.15) -> Tensor:
    """``alpha |a - b|_1 + (1 - alpha) (1 - SSIM) / 2``, averaged over channels: ``(B, 1, H, W)``."""
    l1 = (a - b).abs().clamp(0, 1)
    return (alpha * l1 + (1 - alpha) * ssim_map(a, b)).mean(1, keepdim=True)


def depth_difference(computed: Tensor, sampled: Tensor) -> Tensor:
    """``clamp(|D_comp - D_proj| / (D_comp + D_proj), 0, 1)``: the geometry inconsistency per pixel."""
    return ((computed - sampled).abs() / (computed + sampled).clamp(min=1e-6)).clamp(0, 1)


def smoothness(depth: Tensor, image: Tensor) -> Tensor:
    """Edge-aware first-order smoothness of mean-normalised depth, weighted by ``exp(-mean_c |grad I|)``."""
    d = depth / depth.mean((2, 3), keepdim=True).clamp(min=1e-7)
    gx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    gy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (gx * torch.exp(-ix)).mean() + (gy * torch.exp(-iy)).mean()


def mean_on_mask(x: Tensor, mask: Tensor) -> tuple[Tensor, int]:
    """Mean of ``x`` over ``mask`` and the number of pixels it covered (0 pixels: a zero loss, and the
    count says so, so a caller can log it instead of silently training on nothing)."""
    n = int(mask.sum().item())
    return (x * mask).sum() / max(n, 1), n


def pair_loss(tgt: Tensor, src: Tensor, warped: Tensor, valid: Tensor, computed: Tensor, sampled: Tensor,
              alpha: float = 0.15, auto_mask: bool = True, self_mask: bool = True) -> dict[str, Tensor | int]:
    """Photometric and geometry losses of one (target, source) direction.

    The photometric map is weighted by the self-discovered mask ``1 - D_diff``; the auto-mask keeps the
    pixels where the warped source explains the target better than the unwarped one (static scenes and
    objects moving with the camera are dropped).
    """
    diff = depth_difference(computed, sampled)
    photo = photometric_map(tgt, warped, alpha)
    mask = valid
    if auto_mask:
        identity = photometric_map(tgt, src, alpha)
        mask = mask * (photo < identity).to(photo.dtype)
    if self_mask:
        photo = photo * (1 - diff)
    lp, n = mean_on_mask(photo, mask)
    lg, _ = mean_on_mask(diff, mask)
    return {"photo": lp, "geometry": lg, "pixels": n}


def contrastive_loss(e1: Tensor, e2: Tensor, y: Tensor, margin: float = 1.0) -> Tensor:
    """Hadsell et al. 2006: ``(1 - Y) D^2 / 2 + Y max(0, m - D)^2 / 2`` with ``D = |e1 - e2|``, ``Y = 0``
    for the same place and 1 for different places; mean over the batch."""
    d = (e1 - e2).norm(dim=1)
    y = y.to(d.dtype)
    return ((1 - y) * 0.5 * d**2 + y * 0.5 * (margin - d).clamp(min=0) ** 2).mean()
