"""voedisch: CL-SLAM's search on known descriptors, the MobileNetV3-small layout and its checkpoint checks, the
pose graph's information matrices. (Its run on a trained odometry: tests/test_darkslam_train.py.)"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is needed for the methods")

from baselines.nn.mobilenet import DESCRIPTOR_DIM, MobileNetV3Small, global_descriptor, load_torchvision_checkpoint  # noqa: E402
from baselines.slam.loopsearch import detect  # noqa: E402
from baselines.slam.posegraph import PoseGraphConfig  # noqa: E402
from baselines.voedisch import LOOP_INFORMATION_FACTOR, ODOMETRY_INFORMATION, Voedisch, VoedischConfig, search_config  # noqa: E402
from thermalbench.errors import ConfigError  # noqa: E402


def _unit(v):
    return v / np.linalg.norm(v)


def test_the_search_keeps_clslams_window_threshold_and_suspension():
    rng = np.random.default_rng(0)
    frames = np.arange(0, 600, 5)
    emb = np.array([_unit(rng.normal(size=64)) for _ in frames])  # unrelated places: cosine ~0
    place = _unit(rng.normal(size=64))

    def near(x):  # a view of ``place``: cosine x with it
        noise = _unit(rng.normal(size=64) - place * (rng.normal(size=64) @ place))
        return x * place + np.sqrt(1 - x * x) * _unit(noise - (noise @ place) * place)

    k = {int(f): j for j, f in enumerate(frames)}
    emb[k[10]] = place
    emb[k[200]] = near(0.999)  # 190 frames after 10: inside the 250-frame exclusion window
    emb[k[300]] = near(0.995)  # 290 after: a loop (cosine above 0.99)
    emb[k[400]] = near(0.999)  # 100 after the closure at 300: suspended for 150
    emb[k[480]] = near(0.985)  # after the suspension, but below the threshold
    emb[k[500]] = near(0.996)  # a loop again (the best earlier match: frame 10, 200 or 300 outside the window)
    dets = detect(frames, emb, search_config(VoedischConfig()))
    assert [d.query for d in dets] == [300, 500]
    assert dets[0].match == 10 and dets[0].score == pytest.approx(0.995, abs=1e-9)
    assert dets[1].match in (10, 200) and dets[1].score > 0.99


def test_mobilenet_is_torchvisions_layout_and_pools_to_unit_descriptors():
    torch.manual_seed(0)
    net = MobileNetV3Small().eval()
    assert sum(p.numel() for p in net.parameters()) == 927_008  # torchvision's mobilenet_v3_small features
    assert "features.1.block.1.fc1.weight" in net.state_dict() and "features.12.0.weight" in net.state_dict()
    with torch.no_grad():
        assert net(torch.zeros(2, 3, 64, 96)).shape == (2, DESCRIPTOR_DIM, 2, 3)
        d = global_descriptor(net, torch.rand(2, 1, 64, 96))
    assert d.shape == (2, DESCRIPTOR_DIM)
    torch.testing.assert_close(d.norm(dim=1), torch.ones(2))
    with pytest.raises(ConfigError, match=r"takes \(B, 1, H, W\) grey images, got \(2, 3, 64, 96\)"):
        global_descriptor(net, torch.rand(2, 3, 64, 96))


def test_a_checkpoint_loads_by_name_and_another_architecture_is_refused(tmp_path):
    torch.manual_seed(1)
    src = MobileNetV3Small()
    state = dict(src.state_dict()) | {"classifier.0.weight": torch.zeros(1024, 576)}  # torchvision's head: ignored
    good = tmp_path / "mobilenet_v3_small.pth"
    torch.save(state, good)
    torch.manual_seed(2)
    net = MobileNetV3Small()
    load_torchvision_checkpoint(net, good)
    torch.testing.assert_close(net.state_dict()["features.4.block.2.fc2.weight"],
                               src.state_dict()["features.4.block.2.fc2.weight"])
    other = tmp_path / "resnet18.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7), "fc.weight": torch.zeros(1000, 512)}, other)
    with pytest.raises(ConfigError, match=r"resnet18.pth: not a MobileNetV3-small checkpoint \(torchvision layout\): "
                                          r"240 keys missing.*first missing: features.0.0.weight"):
        load_torchvision_checkpoint(MobileNetV3Small(), other)
    wide = dict(state)
    wide["features.12.0.weight"] = torch.zeros(1024, 96, 1, 1)  # mobilenet_v3_large's last conv is not this
    torch.save(wide, tmp_path / "wide.pth")
    with pytest.raises(ConfigError, match="1 of another shape .first of another shape: features.12.0.weight"):
        load_torchvision_checkpoint(MobileNetV3Small(), tmp_path / "wide.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="junk.pth: cannot read the descriptor checkpoint"):
        load_torchvision_checkpoint(MobileNetV3Small(), tmp_path / "junk.pth")
    # through the method: the file is named before any odometry is loaded
    with pytest.raises(ConfigError, match="resnet18.pth: not a MobileNetV3-small checkpoint"):
        Voedisch(VoedischConfig(weights=str(tmp_path), descriptor_checkpoint=str(other))).prepare()


def test_pose_graph_information_is_clslams():
    g = PoseGraphConfig.from_information(ODOMETRY_INFORMATION, LOOP_INFORMATION_FACTOR)
    np.testing.assert_allclose(np.array(g.odom_sigmas) ** -2, [1, 1, 10, 1, 1, 10])  # inv(diag(1, 1, .1, ...))
    np.testing.assert_allclose(np.array(g.loop_sigmas) ** -2, [0.5, 0.5, 5, 0.5, 0.5, 5])  # half as informative
    assert g.mode == "se3" and g.loop_kernel == "none"
    with pytest.raises(ConfigError, match="six positive sigmas"):
        PoseGraphConfig(odom_sigmas=(1.0, 2.0))


def test_config_errors():
    with pytest.raises(ConfigError, match="odometry must be one of sc-sfmlearner, darkslam"):
        VoedischConfig(odometry="orbslam3")
    with pytest.raises(ConfigError, match="threshold is a cosine similarity"):
        VoedischConfig(threshold=1.5)
    with pytest.raises(ConfigError, match="voedisch needs the odometry's weights"):
        Voedisch(VoedischConfig()).prepare()
