"""What a trained PoseNet says about a drive's motion, against the ground truth: for every third usable
next-frame pair (``i``, ``i + 1``) of a sequence, the network's ``T_{i+1,i}`` beside the true one.

Usage: ``python tools/posenet_motion.py CHECKPOINT DATASET [--sequence s]``. Prints the mean 6-vector
``[tx, ty, tz, rx, ry, rz]`` (network depth units, radians), the share of pairs moving forward (tz < 0),
and the yaw: the correlation of the network's ``ry`` with the true yaw, both means and both standard
deviations (the true ones in radians per frame), and the correlation of the lateral translation ``tx`` with the true yaw
(the truth's own is printed beside it: the camera sits ahead of the rear axle, so turning moves it sideways).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from baselines.darkslam.frames import Triplets
from baselines.darkslam.run import load_networks
from thermalbench.dataset import Dataset
from thermalbench.geometry import invert


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("dataset")
    ap.add_argument("--sequence", default="s")
    a = ap.parse_args()
    pose, _, cfg, _ = load_networks(a.checkpoint, "cpu")
    seq = Dataset(a.dataset).sequence(a.sequence)
    frames = Triplets(seq, cfg)
    truth = seq.poses()
    at = {int(x): k for k, x in enumerate(np.flatnonzero(seq.frames["pose_valid"]))}
    pred, true = [], []
    with torch.no_grad():
        for i in frames.targets[::3]:
            if i in at and i + 1 in at:
                v = pose(torch.from_numpy(frames.image(i))[None], torch.from_numpy(frames.image(i + 1))[None])
                pred.append(v[0].numpy())
                T = invert(truth.poses[at[i + 1]]) @ truth.poses[at[i]]  # T_{i+1,i}
                true.append((np.arctan2(T[0, 2], T[2, 2]), T[0, 3]))
    p, t = np.array(pred), np.array(true)
    mean = [round(float(x), 4) for x in p.mean(0)]
    print(f"{len(p)} pairs; mean {mean}; forward (tz < 0) {100 * (p[:, 2] < 0).mean():.0f} %")
    print(f"yaw: correlation {np.corrcoef(p[:, 4], t[:, 0])[0, 1]:+.3f}, mean {p[:, 4].mean():+.4f} (truth "
          f"{t[:, 0].mean():+.4f}), std {p[:, 4].std():.4f} (truth {t[:, 0].std():.4f})")
    print(f"lateral: tx vs true yaw {np.corrcoef(p[:, 0], t[:, 0])[0, 1]:+.3f} (truth {np.corrcoef(t[:, 1], t[:, 0])[0, 1]:+.3f})")


if __name__ == "__main__":
    main()
