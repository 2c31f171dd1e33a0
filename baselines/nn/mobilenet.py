"""MobileNetV3-small's feature extractor (Howard et al. 2019), laid out as torchvision's ``mobilenet_v3_small``
so that a torchvision state dict loads by name (torchvision itself does not work with the pinned torch).

``features`` maps ``(B, 3, H, W)`` ImageNet-normalised images to ``(B, 576, H/32, W/32)``; :func:`global_descriptor`
pools and L2-normalises them to ``(B, 576)``, CL-SLAM's loop-closure descriptor.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import torch
from torch import nn

from thermalbench.errors import ConfigError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DESCRIPTOR_DIM = 576
# torchvision's mobilenet_v3_small: (in, kernel, expanded, out, squeeze-excite, hard-swish, stride)
_BLOCKS = ((16, 3, 16, 16, True, False, 2), (16, 3, 72, 24, False, False, 2), (24, 3, 88, 24, False, False, 1),
           (24, 5, 96, 40, True, True, 2), (40, 5, 240, 40, True, True, 1), (40, 5, 240, 40, True, True, 1),
           (40, 5, 120, 48, True, True, 1), (48, 5, 144, 48, True, True, 1), (48, 5, 288, 96, True, True, 2),
           (96, 5, 576, 96, True, True, 1), (96, 5, 576, 96, True, True, 1))


def _divisible(v: float, divisor: int = 8) -> int:
    """torchvision's ``_make_divisible``: the nearest multiple of ``divisor``, never 10 % below ``v``."""
    new = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return new + divisor if new < 0.9 * v else new


def _conv_bn(cin: int, cout: int, k: int, stride: int = 1, groups: int = 1, act: type[nn.Module] | None = None
             ) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride, (k - 1) // 2, groups=groups, bias=False),
                               nn.BatchNorm2d(cout, eps=0.001, momentum=0.01)]
    if act is not None:
        layers.append(act(inplace=True))
    return nn.Sequential(*layers)


class SqueezeExcitation(nn.Module):
    def __init__(self, channels: int, squeeze: int) -> None:
        super().__init__()
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc1 = nn.Conv2d(channels, squeeze, 1)
        self.fc2 = nn.Conv2d(squeeze, channels, 1)
        self.activation = nn.ReLU()
        self.scale_activation = nn.Hardsigmoid()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale_activation(self.fc2(self.activation(self.fc1(self.avgpool(x)))))


class InvertedResidual(nn.Module):
    def __init__(self, cin: int, k: int, exp: int, cout: int, se: bool, hs: bool, stride: int) -> None:
        super().__init__()
        act = nn.Hardswish if hs else nn.ReLU
        layers: list[nn.Module] = []
        if exp != cin:
            layers.append(_conv_bn(cin, exp, 1, act=act))
        layers.append(_conv_bn(exp, exp, k, stride, groups=exp, act=act))
        if se:
            layers.append(SqueezeExcitation(exp, _divisible(exp // 4)))
        layers.append(_conv_bn(exp, cout, 1))
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        return x + y if self.residual else y


class MobileNetV3Small(nn.Module):
    """``features``: ``(B, 3, H, W)`` -> ``(B, 576, ceil(H/32), ceil(W/32))``."""

    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = [_conv_bn(3, 16, 3, 2, act=nn.Hardswish)]
        layers += [InvertedResidual(*b) for b in _BLOCKS]
        layers.append(_conv_bn(96, DESCRIPTOR_DIM, 1, act=nn.Hardswish))
        self.features = nn.Sequential(*layers)
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3:
            raise ConfigError(f"MobileNetV3-small takes (B, 3, H, W) images, got {tuple(x.shape)}")
        return self.features(x)


def global_descriptor(net: MobileNetV3Small, gray: torch.Tensor) -> torch.Tensor:
    """``(B, 576)`` L2-normalised descriptors of grey images ``(B, 1, H, W)`` in [0, 1] (the channel repeated
    to RGB, ImageNet-normalised, features average-pooled)."""
    if gray.ndim != 4 or gray.shape[1] != 1:
        raise ConfigError(f"global_descriptor takes (B, 1, H, W) grey images, got {tuple(gray.shape)}")
    mean = torch.tensor(IMAGENET_MEAN, dtype=gray.dtype, device=gray.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=gray.dtype, device=gray.device).view(1, 3, 1, 1)
    f = net((gray.expand(-1, 3, -1, -1) - mean) / std).mean(dim=(2, 3))
    return nn.functional.normalize(f, dim=1)


def load_torchvision_checkpoint(net: MobileNetV3Small, path: str | Path) -> None:
    """Load a torchvision ``mobilenet_v3_small`` state dict (its classifier is ignored).

    Raises:
        ConfigError: unreadable, or a checkpoint of another architecture (names the file and a key).
    """
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError, EOFError, pickle.UnpicklingError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"{path}: cannot read the descriptor checkpoint: {first}") from exc
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ConfigError(f"{path}: not a state dict")
    feats = {k: v for k, v in state.items() if isinstance(k, str) and k.startswith("features.")}
    own = net.state_dict()
    missing = [k for k in own if k not in feats]
    extra = [k for k in feats if k not in own]
    shape = [k for k in own if k in feats and tuple(feats[k].shape) != tuple(own[k].shape)]
    if missing or extra or shape:
        key = (missing or extra or shape)[0]
        what = "missing" if missing else "unexpected" if extra else "of another shape"
        raise ConfigError(f"{path}: not a MobileNetV3-small checkpoint (torchvision layout): "
                          f"{len(missing)} keys missing, {len(extra)} unexpected, {len(shape)} of another shape "
                          f"(first {what}: {key})")
    net.load_state_dict(feats)


__all__ = ["DESCRIPTOR_DIM", "MobileNetV3Small", "global_descriptor", "load_torchvision_checkpoint"]
