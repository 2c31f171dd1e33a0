"""Channel attention modules: ECA (Wang et al. 2020) and Selective Kernel (Li et al. 2019)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def eca_kernel_size(channels: int, gamma: float = 2.0, b: float = 1.0) -> int:
    """ECA's adaptive kernel: the odd number nearest ``|log2(C) / gamma + b / gamma|``, at least 3."""
    t = int(abs(math.log2(channels) / gamma + b / gamma))
    k = t if t % 2 else t + 1
    return max(3, k)


class ECA(nn.Module):
    """Efficient Channel Attention: GAP, a 1-D convolution across channels (kernel from C), sigmoid.

    ``(B, C, H, W) -> (B, C, H, W)``; :attr:`last_weights` keeps the ``(B, C)`` attention of the last call.
    """

    def __init__(self, channels: int, gamma: float = 2.0, b: float = 1.0) -> None:
        super().__init__()
        self.k = eca_kernel_size(channels, gamma, b)
        self.conv = nn.Conv1d(1, 1, self.k, padding=(self.k - 1) // 2, bias=False)
        self.last_weights: Tensor | None = None

    def forward(self, x: Tensor) -> Tensor:
        y = x.mean((2, 3))[:, None, :]  # (B, 1, C)
        w = torch.sigmoid(self.conv(y))[:, 0, :]  # (B, C)
        self.last_weights = w.detach()
        return x * w[:, :, None, None]


class SelectiveKernel(nn.Module):
    """SK unit: a 3x3 and a dilated 3x3 branch (grouped), fused by a softmax over branches per channel.

    ``(B, C, H, W) -> (B, C, H, W)``; :attr:`last_weights` keeps the ``(B, 2, C)`` branch weights
    (they sum to 1 over the branches).
    """

    def __init__(self, channels: int, groups: int = 32, reduction: int = 16, min_dim: int = 32) -> None:
        super().__init__()
        g = math.gcd(groups, channels)
        self.branches = nn.ModuleList([
            nn.Sequential(nn.Conv2d(channels, channels, 3, padding=d, dilation=d, groups=g, bias=False),
                          nn.BatchNorm2d(channels), nn.ReLU(inplace=True)) for d in (1, 2)])
        d = max(channels // reduction, min_dim)
        self.fc = nn.Sequential(nn.Linear(channels, d, bias=False), nn.BatchNorm1d(d), nn.ReLU(inplace=True))
        self.fcs = nn.ModuleList([nn.Linear(d, channels) for _ in self.branches])
        self.last_weights: Tensor | None = None

    def forward(self, x: Tensor) -> Tensor:
        # the branches are summed and weighted one by one, not stacked into a (B, 2, C, H, W) tensor: the same
        # outputs and gradients bit for bit in eager torch, and no stack copy or 5-D reductions in the export:
        # bench_darkslam's 640x480 depth on 2 AVX2 cores, paired runs, openvino int8 1.16 -> 1.31-1.34 frames/s,
        # openvino fp32 1.16-1.17 -> 1.28-1.31, onnxruntime int8 1.13 -> 1.25
        us = [br(x) for br in self.branches]  # each (B, C, H, W)
        total = us[0]
        for u in us[1:]:
            total = total + u
        s = total.mean((2, 3))  # (B, C)
        z = self.fc(s) if s.shape[0] > 1 or not self.training else self.fc[2](self.fc[0](s))
        a = torch.softmax(torch.stack([fc(z) for fc in self.fcs], 1), dim=1)  # (B, 2, C)
        self.last_weights = a.detach()
        out = us[0] * a[:, 0, :, None, None]
        for i in range(1, len(us)):
            out = out + us[i] * a[:, i, :, None, None]
        return out
