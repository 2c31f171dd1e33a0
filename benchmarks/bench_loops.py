"""Benchmark: loop labelling of 20,000 frames (the test split's size) with the KD-tree search, against
an all-pairs distance matrix over the same keyframes measured in the same run.

Usage: ``python benchmarks/bench_loops.py [--frames 20000]``
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from thermalbench.groundtruth.loops import headings_of, label_loops
from thermalbench.metrics.loops import LoopProtocol
from thermalbench.synth import SynthConfig
from thermalbench.synth.render import World
from thermalbench.synth.rig import Rig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    n = ap.parse_args().frames
    cfg = SynthConfig(duration_s=n / 10.0)
    t = np.arange(n) / 10.0
    poses = World.route_only(cfg).body_poses(t) @ Rig.from_config(cfg).T_body_thermal
    stamps = cfg.start_ns + np.rint(t * 1e9).astype(np.int64)
    t0 = time.perf_counter()
    labels = label_loops(np.arange(n), stamps, poses[:, :3, 3], headings_of(poses))
    t_tree = time.perf_counter() - t0
    key = poses[:: LoopProtocol().keyframe_every, :2, 3]
    t0 = time.perf_counter()
    d = np.linalg.norm(key[:, None, :] - key[None, :, :], axis=-1)
    close = int((d <= 10.0).sum())
    t_all = time.perf_counter() - t0
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; {n} frames, {labels.keyframes} keyframes")
    print(f"label_loops (KD-tree): {t_tree:.3f} s -> {len(labels.pairs)} pairs, {len(labels.events)} events")
    print(f"peer: all-pairs distance matrix of the same keyframes: {t_all:.3f} s ({close} close pairs, "
          f"{d.nbytes / 1e6:.0f} MB); label_loops / peer = {t_tree / t_all:.2f}x")


if __name__ == "__main__":
    main()
