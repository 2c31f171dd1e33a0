"""DarkSLAM learns from scratch: the cpu-small preset's 300 steps on a tiny synthetic drive lower the
photometric loss clearly and give PoseNet forward motion (the drive goes straight ahead at about 5 m/s).

The slowest test of the suite (about 5 minutes on 2 cores): it is the one that says training works.
Measured when written (2026-12-13): before flips and the auto-mask warm-up, on this drive and seed,
photometric loss 0.163 -> 0.142 and next-frame PoseNet translation [-0.002, 0.003, -0.011] against the
ground truth's [0.001, 0.001, -0.010] in the network's depth units; with them (the preset now), on a 40 s
drive: 0.207 -> 0.188 over 300 steps, tz < 0 for every pair at step 250.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the 'learn' extra) is needed for training")

from baselines.darkslam.models import PoseNet  # noqa: E402
from baselines.darkslam.train import Triplets, resolve_config, train_darkslam  # noqa: E402
from thermalbench.dataset import Dataset  # noqa: E402
from thermalbench.ingest import IngestConfig, ingest  # noqa: E402
from thermalbench.synth import SynthConfig, synthesize  # noqa: E402


def test_cpu_small_lowers_the_photometric_loss_and_learns_forward_motion(tmp_path):
    src = tmp_path / "src"
    synthesize(src, SynthConfig(duration_s=10.0, width=128, height=96, seed=5))
    ingest([src / "recording.bag"], src / "calib.yaml", tmp_path / "ds", "s", IngestConfig(write_rgb=False))
    res = train_darkslam(tmp_path / "ds", "cpu-small", tmp_path / "run",
                         overrides={"val_every": 300, "checkpoint_every": 300, "tensorboard": False})
    assert res.steps == 300
    photo = np.array([float(r["photo"]) for r in csv.DictReader(open(tmp_path / "run" / "log.csv"))])
    first, last = photo[:20].mean(), photo[-20:].mean()
    assert last < 0.95 * first, (first, last)
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    pose = PoseNet(1, eca=True)
    pose.load_state_dict(state["posenet"])
    pose.eval()
    seq = Dataset(tmp_path / "ds").sequence("s")
    frames = Triplets(seq, resolve_config("cpu-small"))
    with torch.no_grad():  # time-ordered pairs (i, i + 1): T_{i+1,i}, whose tz is negative going forward
        t = np.array([pose(torch.from_numpy(frames.image(i))[None], torch.from_numpy(frames.image(i + 1))[None])[0, :3].numpy()
                      for i in frames.targets[::4]])
    mean = t.mean(0)
    assert mean[2] < 0 and abs(mean[2]) > 2 * max(abs(mean[0]), abs(mean[1])), mean
    assert (t[:, 2] < 0).mean() > 0.8, t[:, 2]
