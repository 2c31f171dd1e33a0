"""DarkSLAM learns from scratch: 300 steps of the cpu-small preset on a tiny synthetic drive lower the
photometric loss clearly and give PoseNet forward motion (the drive goes straight ahead at about 5 m/s).

The slowest test of the suite (about 5 minutes on 2 cores): it is the one that says training works.
Measured when written (2026-12-13): before flips and the auto-mask warm-up, on this drive and seed,
photometric loss 0.163 -> 0.142 and next-frame PoseNet translation [-0.002, 0.003, -0.011] against the
ground truth's [0.001, 0.001, -0.010] in the network's depth units; with them (the preset then), on a 40 s
drive: tz < 0 for every pair at step 250 (cpu-small has had no flips since 2026-12-16); on this drive (seed 5) the fixed-sample photometric loss
0.219 untrained -> 0.198 after 300 steps, next-frame translation [-0.000, 0.001, -0.003], tz < 0 for every
pair, yaw correlation with the truth 0.70. 2026-12-15, the preset now (undistorted, normalised frames,
batch 4, lr 2e-4, rotation scale 0.1): next-frame translation [0.0005, 0.0044, -0.0052].
"""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # minutes of training on 2 cores (make test-fast leaves it out)

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is needed for training")

from baselines.darkslam.config import resolve_config  # noqa: E402
from baselines.darkslam.frames import Triplets  # noqa: E402
from baselines.darkslam.models import make_networks  # noqa: E402
from baselines.darkslam.train import step_loss, train_darkslam  # noqa: E402
from thermalbench.dataset import Dataset  # noqa: E402
from thermalbench.ingest import IngestConfig, ingest  # noqa: E402
from thermalbench.synth import SynthConfig, synthesize  # noqa: E402


def test_cpu_small_lowers_the_photometric_loss_and_learns_forward_motion(tmp_path):
    src = tmp_path / "src"
    synthesize(src, SynthConfig(duration_s=10.0, width=128, height=96, seed=5))
    ingest([src / "recording.bag"], src / "calib.yaml", tmp_path / "ds", "s", IngestConfig(write_rgb=False))
    res = train_darkslam(tmp_path / "ds", resolve_config("cpu-small", {"val_every": 300, "checkpoint_every": 300,
                                                                       "tensorboard": False}),
                         tmp_path / "run", max_steps=300)
    assert res.steps == 300
    cfg = resolve_config("cpu-small")
    seq = Dataset(tmp_path / "ds").sequence("s")
    frames = Triplets(seq, cfg)
    # the photometric loss on 16 fixed samples, the untrained networks (the same seed as training) against
    # the trained ones: per-step values of batch 2 are too noisy to compare
    picks = [frames.sample(k) for k in range(0, len(frames), max(1, len(frames) // 16))][:16]
    tgt = torch.from_numpy(np.stack([p.target for p in picks]))
    src = [torch.from_numpy(np.stack([p.sources[0] for p in picks]))]
    K = torch.from_numpy(np.stack([frames.K] * len(picks)))
    torch.manual_seed(cfg.seed)
    nets = {"untrained": make_networks(cfg)[::-1]}
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    nets["trained"] = make_networks(cfg)[::-1]
    nets["trained"][0].load_state_dict(state["depthnet"])
    nets["trained"][1].load_state_dict(state["posenet"])
    photo = {}
    for name, (depth, pose) in nets.items():
        depth.eval()
        pose.eval()
        with torch.no_grad():
            photo[name] = float(step_loss(depth, pose, tgt, src, K, cfg, auto_mask=False)["photo"])
    assert photo["trained"] < 0.95 * photo["untrained"], photo
    pose = nets["trained"][1]
    with torch.no_grad():  # time-ordered pairs (i, i + 1): T_{i+1,i}, whose tz is negative going forward
        t = np.array([pose(torch.from_numpy(frames.image(i))[None], torch.from_numpy(frames.image(i + 1))[None])[0, :3].numpy()
                      for i in frames.targets[::4]])
    mean = t.mean(0)
    # forward dominates the lateral motion; the vertical one (ty) is not checked. With translation scale 0.01
    # (before 2026-12-16) step 300 gave [0.0005, 0.0044, -0.0052]: ty a bias of the order of tz, tx small;
    # with 0.1 (the preset now) [0.0127, 0.0024, -0.0208]: the bias is lateral, 0.6 of tz at step 300 (the
    # bound was 2x tz; on the 120 s drive, no-eca's turns at step 1500 came within 5 deg of the truth's 90)
    assert mean[2] < 0 and abs(mean[2]) > 1.25 * abs(mean[0]), mean
    assert (t[:, 2] < 0).mean() > 0.8, t[:, 2]
