"""ResNet backbones with torchvision's parameter names (``conv1``, ``bn1``, ``layer1.0.conv1`` ...), so
torchvision-layout checkpoints (ImageNet, DINO ResNet-50) load into them; no torchvision needed.

``forward`` returns the five feature maps of the encoder: conv1 (1/2), layer1 (1/4), layer2 (1/8),
layer3 (1/16), layer4 (1/32). Channels: ResNet18 [64, 64, 128, 256, 512], ResNet50 [64, 256, 512, 1024, 2048].
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))
                           if stride != 1 or cin != planes else None)

    def forward(self, x: Tensor) -> Tensor:
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + idt)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        out_ch = planes * 4
        self.conv1 = nn.Conv2d(cin, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)  # stride on the 3x3, as torchvision
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, out_ch, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch))
                           if stride != 1 or cin != out_ch else None)

    def forward(self, x: Tensor) -> Tensor:
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        return self.relu(self.bn3(self.conv3(out)) + idt)


class ResNetEncoder(nn.Module):
    """A ResNet without its classifier, for ``in_channels``-channel input.

    Input ``(B, in_channels, H, W)``; output: a list of 5 feature maps (see the module docstring).
    """

    def __init__(self, block: type[BasicBlock] | type[Bottleneck], layers: list[int], in_channels: int = 3) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1: nn.Sequential  # set below by name (torchvision's keys: layer1.0.conv1 ...)
        self.layer2: nn.Sequential
        self.layer3: nn.Sequential
        self.layer4: nn.Sequential
        cin = 64
        for i, (planes, n) in enumerate(zip((64, 128, 256, 512), layers)):
            blocks = []
            for k in range(n):
                blocks.append(block(cin, planes, 2 if (k == 0 and i > 0) else 1))
                cin = planes * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
        self.channels = [64] + [p * block.expansion for p in (64, 128, 256, 512)]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: Tensor) -> list[Tensor]:
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"expected (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        return [f0, f1, f2, f3, self.layer4(f3)]

    def load_torchvision_state(self, state: Mapping[str, Tensor]) -> tuple[list[str], list[str]]:
        """Load a torchvision-layout state dict with ``strict=False`` (the classifier is dropped, a 3-channel
        conv1 is adapted to ``in_channels`` by averaging over RGB and repeating). Returns the missing
        and unexpected keys, which the caller reports."""
        state = {k.removeprefix("module.").removeprefix("backbone."): v for k, v in state.items()}
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        w = state.get("conv1.weight")
        if w is not None and w.shape[1] == 3 and self.in_channels != 3:
            mean = w.mean(1, keepdim=True)
            state["conv1.weight"] = mean.repeat(1, self.in_channels, 1, 1) * (1.0 if self.in_channels == 1 else 3.0 / self.in_channels)
        res = self.load_state_dict(state, strict=False)
        return list(res.missing_keys), list(res.unexpected_keys)


def resnet18(in_channels: int = 3) -> ResNetEncoder:
    return ResNetEncoder(BasicBlock, [2, 2, 2, 2], in_channels)


def resnet50(in_channels: int = 3) -> ResNetEncoder:
    return ResNetEncoder(Bottleneck, [3, 4, 6, 3], in_channels)


def load_checkpoint(path: str, encoder: ResNetEncoder) -> tuple[list[str], list[str]]:
    """A local checkpoint (a state dict, or a dict holding one under ``state_dict`` / ``model`` /
    ``teacher``) into ``encoder``; never downloads. Returns (missing, unexpected) keys."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("state_dict", "model", "teacher"):
        if isinstance(ckpt, dict) and key in ckpt and isinstance(ckpt[key], dict):
            ckpt = ckpt[key]
    return encoder.load_torchvision_state(ckpt)
