"""DarkSLAM's networks. Shapes: images ``(B, C, H, W)`` with ``C = image_channels`` (1 for thermal),
``H, W`` multiples of 32.

- :class:`PoseNet`: ResNet18 on the concatenated pair (target, source), a decoder on layer4 with ECA after
  each hidden convolution (``eca=False``: SC-SfMLearner's decoder), output ``(B, 6)``
  ``[tx, ty, tz, rx, ry, rz]`` = ``T_src_tgt`` (see ``baselines.nn.warp``), translation and rotation scaled by
  ``trans_scale`` and ``rot_scale`` (0.01 each in SC-SfMLearner).
- :class:`DepthNet`: ResNet50 encoder (loadable from a local DINO / torchvision checkpoint), a
  monodepth2-style decoder (channels 16, 32, 64, 128, 256) whose fusion of upsampled and skip features goes
  through Selective Kernel attention (``ska=False``: plain fusion); disparity ``10 sigmoid(x) + 0.01``, so
  depth ``1 / disparity`` lies in (0.1, 100) m (before the monocular scale).
- :class:`LoopNet`: ResNet18 embedding, global average pool, a linear layer to ``dim``, L2-normalised.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from baselines.darkslam.config import TrainConfig
from baselines.nn.attention import ECA, SelectiveKernel
from baselines.nn.resnet import resnet18, resnet50

MIN_DISP, MAX_DISP = 0.01, 10.01


class PoseNet(nn.Module):
    def __init__(self, image_channels: int = 1, eca: bool = True, rot_scale: float = 0.01,
                 trans_scale: float = 0.01) -> None:
        super().__init__()
        self.rot_scale = rot_scale
        self.trans_scale = trans_scale
        self.encoder = resnet18(2 * image_channels)
        self.squeeze = nn.Conv2d(512, 256, 1)
        self.conv1 = nn.Conv2d(256, 256, 3, padding=1)
        self.conv2 = nn.Conv2d(256, 256, 3, padding=1)
        self.eca1 = ECA(256) if eca else nn.Identity()
        self.eca2 = ECA(256) if eca else nn.Identity()
        self.out = nn.Conv2d(256, 6, 1)

    def forward(self, tgt: Tensor, src: Tensor) -> Tensor:
        """``(B, C, H, W)`` twice -> ``(B, 6)``."""
        f = self.encoder(torch.cat([tgt, src], 1))[-1]
        x = F.relu(self.squeeze(f))
        x = self.eca1(F.relu(self.conv1(x)))
        x = self.eca2(F.relu(self.conv2(x)))
        v = self.out(x).mean((2, 3))
        return torch.cat([self.trans_scale * v[:, :3], self.rot_scale * v[:, 3:]], 1)


class SharedEncoderPoseNet(nn.Module):
    """Shin et al.'s PoseNet: DepthNet's encoder on each frame, the last levels' features of the two frames
    concatenated, then PoseNet's decoder (without ECA). The encoder is DepthNet's own module (shared weights)."""

    def __init__(self, encoder: nn.Module, channels: int, rot_scale: float = 0.01, trans_scale: float = 0.01) -> None:
        super().__init__()
        self.rot_scale = rot_scale
        self.trans_scale = trans_scale
        self.encoder = encoder
        self.squeeze = nn.Conv2d(2 * channels, 256, 1)
        self.conv1 = nn.Conv2d(256, 256, 3, padding=1)
        self.conv2 = nn.Conv2d(256, 256, 3, padding=1)
        self.out = nn.Conv2d(256, 6, 1)

    def forward(self, tgt: Tensor, src: Tensor) -> Tensor:
        """``(B, C, H, W)`` twice -> ``(B, 6)``."""
        f = torch.cat([self.encoder(tgt)[-1], self.encoder(src)[-1]], 1)
        x = F.relu(self.conv2(F.relu(self.conv1(F.relu(self.squeeze(f))))))
        v = self.out(x).mean((2, 3))
        return torch.cat([self.trans_scale * v[:, :3], self.rot_scale * v[:, 3:]], 1)


def make_networks(cfg: TrainConfig) -> tuple[nn.Module, DepthNet]:
    """PoseNet and DepthNet of a training config (``pose_encoder: shared``: PoseNet on DepthNet's encoder)."""
    depth = DepthNet(1, ska=cfg.ska, encoder=cfg.depth_encoder)
    if cfg.pose_encoder == "shared":
        return SharedEncoderPoseNet(depth.encoder, depth.encoder.channels[-1], cfg.rot_scale, cfg.trans_scale), depth
    return PoseNet(1, eca=cfg.eca, rot_scale=cfg.rot_scale, trans_scale=cfg.trans_scale), depth


def parameters(*nets: nn.Module) -> list[nn.Parameter]:
    """The parameters of ``nets``, each once (a shared encoder belongs to two networks)."""
    seen: dict[int, nn.Parameter] = {}
    for net in nets:
        for p in net.parameters():
            seen.setdefault(id(p), p)
    return list(seen.values())


class _ConvELU(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3)
        self.pad = nn.ReflectionPad2d(1)

    def forward(self, x: Tensor) -> Tensor:
        return F.elu(self.conv(self.pad(x)))


class DepthNet(nn.Module):
    def __init__(self, image_channels: int = 1, ska: bool = True, encoder: str = "resnet50") -> None:
        super().__init__()
        self.encoder = resnet50(image_channels) if encoder == "resnet50" else resnet18(image_channels)
        enc = self.encoder.channels
        dec = [16, 32, 64, 128, 256]
        self.up0 = nn.ModuleList()
        self.up1 = nn.ModuleList()
        self.fuse = nn.ModuleList()
        self.heads = nn.ModuleList()
        cin = enc[-1]
        for i in range(4, -1, -1):
            self.up0.append(_ConvELU(cin, dec[i]))
            cat = dec[i] + (enc[i - 1] if i > 0 else 0)
            self.fuse.append(SelectiveKernel(cat, groups=8 if cat % 8 == 0 else 1) if ska else nn.Identity())
            self.up1.append(_ConvELU(cat, dec[i]))
            self.heads.append(nn.Conv2d(dec[i], 1, 3, padding=1, padding_mode="reflect"))
            cin = dec[i]

    def forward(self, image: Tensor) -> list[Tensor]:
        """``(B, C, H, W)`` -> disparities at scales 1, 1/2, 1/4, 1/8, each ``(B, 1, H/s, W/s)``."""
        if image.shape[-1] % 32 or image.shape[-2] % 32:
            raise ValueError(f"DepthNet needs H and W multiples of 32, got {tuple(image.shape[-2:])}")
        feats = self.encoder(image)
        x = feats[-1]
        disps = []
        for k, i in enumerate(range(4, -1, -1)):
            x = F.interpolate(self.up0[k](x), scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, feats[i - 1]], 1)
            x = self.up1[k](self.fuse[k](x))
            if i < 4:
                disps.append(MIN_DISP + (MAX_DISP - MIN_DISP) * torch.sigmoid(self.heads[k](x)))
        return disps[::-1]


class LoopNet(nn.Module):
    def __init__(self, image_channels: int = 1, dim: int = 256) -> None:
        super().__init__()
        self.encoder = resnet18(image_channels)
        self.proj = nn.Linear(512, dim)

    def forward(self, image: Tensor) -> Tensor:
        """``(B, C, H, W)`` -> ``(B, dim)`` unit vectors."""
        f = self.encoder(image)[-1].mean((2, 3))
        return F.normalize(self.proj(f), dim=1)
