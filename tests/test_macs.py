"""baselines.nn.macs: the multiply-accumulates of convolutions and linear layers, against hand counts."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")
from torch import nn  # noqa: E402

from baselines.darkslam.models import DepthNet  # noqa: E402
from baselines.nn.macs import count_macs  # noqa: E402
from baselines.nn.resnet import resnet18  # noqa: E402


def test_a_convolution_costs_its_inputs_per_group_times_its_kernel_per_output_element() -> None:
    net = nn.Sequential(nn.Conv2d(8, 16, 3, padding=1), nn.ReLU(), nn.Conv2d(16, 32, 3, stride=2, padding=2,
                                                                              dilation=2, groups=4))
    got = count_macs(net, torch.zeros(1, 8, 10, 12))
    # 16 x 10 x 12 outputs of 8 x 9 MACs; 32 x 5 x 6 outputs of (16 / 4) x 9 (dilation changes no count)
    assert got == {"0": 16 * 10 * 12 * 8 * 9, "2": 32 * 5 * 6 * 4 * 9}


def test_linear_and_1d_layers_are_counted_and_the_batch_scales_the_count() -> None:
    net = nn.Sequential(nn.Conv1d(1, 1, 5, padding=2, bias=False), nn.Flatten(), nn.Linear(7, 3))
    one = count_macs(net, torch.zeros(1, 1, 7))
    assert one == {"0": 7 * 5, "2": 3 * 7}
    assert count_macs(net, torch.zeros(4, 1, 7)) == {k: 4 * v for k, v in one.items()}


def test_the_key_groups_layers_and_a_layer_run_twice_counts_twice() -> None:
    class Twice(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.conv = nn.Conv2d(2, 2, 1)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.conv(self.conv(x))

    assert count_macs(Twice(), torch.zeros(1, 2, 3, 3), key=lambda n: "all") == {"all": 2 * 9 * 2 * 2}


def test_the_resnet18_stem_at_224_has_its_textbook_count() -> None:
    got = count_macs(resnet18(3).eval(), torch.zeros(1, 3, 224, 224))
    assert got["conv1"] == 64 * 112 * 112 * 3 * 7 * 7  # 118,013,952: 7x7 stride 2 to 112x112
    assert 1.80e9 < sum(got.values()) < 1.82e9  # ResNet-18 without its classifier: 1.81 GMAC at 224x224


def test_depthnet_counts_the_encoder_and_every_decoder_level() -> None:
    got = count_macs(DepthNet(1, True, "resnet18").eval(), torch.zeros(1, 1, 64, 96), key=lambda n: n.split(".")[0])
    assert set(got) == {"encoder", "up0", "fuse", "up1", "heads"}
    # the heads: one 3x3 convolution to 1 channel at scales 1/8 .. 1 of 16 .. 128 channels' levels
    assert got["heads"] == sum((64 // s) * (96 // s) * c * 9 for s, c in ((1, 16), (2, 32), (4, 64), (8, 128)))


def test_a_module_without_counted_layers_is_refused() -> None:
    with pytest.raises(ValueError, match="ReLU: no convolution or linear layer ran"):
        count_macs(nn.ReLU(), torch.zeros(1, 3))
