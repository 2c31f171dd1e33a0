"""How a trained PoseNet takes the turns of a sequence with ground truth (a training-split drive, never a test one).

Usage: ``python tools/posenet_turns.py WEIGHTS METHOD DATASET [--sequence s] [--pairs 40]``

Prints, for ``METHOD``'s checkpoint ``WEIGHTS`` (a run folder or ``checkpoint.pt``):

- the yaw PoseNet gives each labelled turn, summed over the turn (frames whose true yaw rate exceeds
  1 deg/frame, from 0.5 s before to 4.5 s after its start), beside the truth's sum;
- the mean yaw output on up to ``--pairs`` turning pairs and on the same pairs mirrored left-right. A network
  that sees a turn's direction gives them opposite signs; one that gives both the same sign sees only that there
  is a turn (docs/darkslam.md);
- the mean yaw output on the same pairs given in reverse order (later frame first), as a fraction of the
  inverse of the forward output: 1 for a network that sees the pair's order, 0 for one that gives both orders
  one motion (what a PoseNet asked in both orders can settle on, docs/baselines.md).

Yaw is the rotation about the camera's y axis (down): negative turns left.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from baselines.darkslam.frames import Triplets
from baselines.darkslam.run import checkpoint_file, load_networks
from baselines.nn.warp import pose_vec_to_mat
from thermalbench.dataset import Dataset
from thermalbench.geometry import invert


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("weights", type=Path)
    ap.add_argument("method")
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--sequence", default="s")
    ap.add_argument("--pairs", type=int, default=40)
    a = ap.parse_args()
    seq = Dataset(a.dataset).sequence(a.sequence)
    gt = seq.poses()  # T_world_thermal at the stamps of frames with a valid pose
    index = {int(s): i for i, s in enumerate(seq.stamps_ns)}
    # consecutive frames with ground truth at both: (frame i, true yaw from i to i + 1 in deg, stamp of i + 1 in s)
    steps = [(index[int(s0)], float(np.degrees(Rotation.from_matrix((invert(p) @ q)[:3, :3]).as_rotvec()[1])), s1 / 1e9)
             for s0, s1, p, q in zip(gt.stamps_ns[:-1], gt.stamps_ns[1:], gt.poses[:-1], gt.poses[1:])
             if int(s0) in index and index.get(int(s1)) == index[int(s0)] + 1]
    frame, true_yaw, t = (np.array(c) for c in zip(*steps))
    pose, _, cfg, _ = load_networks(checkpoint_file(a.weights, "checkpoint.pt"), "cpu", a.method)
    frames = Triplets(seq, cfg)

    def image(i: int) -> torch.Tensor:
        return torch.from_numpy(frames.image(int(i)))[None]

    with torch.no_grad():
        yaw = np.array([np.degrees(Rotation.from_matrix(invert(pose_vec_to_mat(pose(image(i), image(i + 1)).double())[0]
                                                               .numpy())[:3, :3]).as_rotvec()[1]) for i in frame])
        turning = frame[np.abs(true_yaw) > 1.0][::3][: a.pairs]
        orig = [float(pose(image(i), image(i + 1))[0, 4]) for i in turning]
        mirrored = [float(pose(torch.flip(image(i), [-1]), torch.flip(image(i + 1), [-1]))[0, 4]) for i in turning]
        backwards = [float(pose(image(i + 1), image(i))[0, 4]) for i in turning]
    starts = np.flatnonzero(np.diff((np.abs(true_yaw) > 1.0).astype(int)) == 1) + 1
    sums = [(round(float(yaw[w].sum())), round(float(true_yaw[w].sum())))
            for w in ((t > t[i] - 0.5) & (t < t[i] + 4.5) for i in starts)]
    print(f"{a.weights} on {a.dataset}/{a.sequence}: turns (PoseNet, truth) in deg: {sums}")
    print(f"mean yaw output on {len(turning)} turning pairs {np.mean(orig):+.4f}, on them mirrored {np.mean(mirrored):+.4f}"
          f" ({'opposite signs: it sees the direction' if np.mean(orig) * np.mean(mirrored) < 0 else 'the same sign: blind to the direction'})")
    ratio = -np.mean(backwards) / np.mean(orig) if np.mean(orig) else float("nan")
    print(f"mean yaw output on them in reverse order {np.mean(backwards):+.4f}: {ratio:+.2f} of the inverse"
          " (1: the pair's order seen; 0 or below: blind to it)")


if __name__ == "__main__":
    main()
