"""Multiply-accumulates of a network's convolutions and linear layers, counted on one forward pass.

What a frame costs in arithmetic, independent of the backend: with a backend's measured throughput
(``benchmarks/bench_darkslam.py``'s ``peak`` workload) it bounds the frames/s that backend can reach.
Only :class:`torch.nn.Conv1d`, :class:`~torch.nn.Conv2d` and :class:`~torch.nn.Linear` are counted (a
``k x k`` convolution with ``C_in / groups`` inputs per output element costs ``C_in / groups * k * k`` MACs per
output element, a linear layer ``in_features``). Left out: normalisation, activations, pooling, resampling and
the attention's elementwise products, each one operation or a few per element of its tensor. Their share is not
measured: it is largest beside thin convolutions (DepthNet's full-resolution Selective Kernel: 18 MACs per output
element), so the count is a lower bound of the work, not all of it.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

_COUNTED = (nn.Conv1d, nn.Conv2d, nn.Linear)


def _per_output(m: nn.Module) -> int:
    if isinstance(m, nn.Linear):
        return int(m.in_features)
    conv: nn.Conv1d | nn.Conv2d = m  # type: ignore[assignment]
    k = 1
    for s in conv.kernel_size:
        k *= int(s)
    return int(conv.in_channels // conv.groups) * k


def count_macs(module: nn.Module, *inputs: Tensor, key: Callable[[str], str] | None = None) -> dict[str, int]:
    """MACs of one forward pass of ``module`` on ``inputs``, summed per ``key(name)`` of each counted layer
    (its dotted module name by default; a layer called twice counts twice).

    Args:
        module: any module; run once under ``torch.no_grad`` in its current mode.
        inputs: its forward's tensors, e.g. ``(B, C, H, W)`` images; the count scales with ``B``.
        key: maps a layer's dotted name (``encoder.layer1.0.conv1``) to the group it is summed in.

    Raises:
        ValueError: ``module`` has no convolution or linear layer that the pass ran.
    """
    group = key or (lambda name: name)
    counts: dict[str, int] = {}
    handles = []

    def hook(name: str) -> Callable[[nn.Module, tuple[Tensor, ...], Tensor], None]:
        def count(m: nn.Module, _: tuple[Tensor, ...], out: Tensor) -> None:
            k = group(name)
            counts[k] = counts.get(k, 0) + out.numel() * _per_output(m)
        return count

    for name, m in module.named_modules():
        if isinstance(m, _COUNTED):
            handles.append(m.register_forward_hook(hook(name)))
    try:
        with torch.no_grad():
            module(*inputs)
    finally:
        for h in handles:
            h.remove()
    if not counts:
        raise ValueError(f"{type(module).__name__}: no convolution or linear layer ran, nothing to count")
    return counts


__all__ = ["count_macs"]
