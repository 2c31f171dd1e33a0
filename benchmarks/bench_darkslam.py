"""Benchmark: DarkSLAM inference frames/s and peak memory at 640x480, and training iterations/s.

Usage: ``python benchmarks/bench_darkslam.py [--device cpu|cuda] [--frames N] [--train-steps N]``

Each figure runs in its own process, so each peak RSS is that workload's own (CUDA: the peak of
``torch.cuda.max_memory_allocated`` as well). Speed does not depend on the weights: the networks are
randomly initialised, the frames random 640x480 images.

- ``pose``: PoseNet on each consecutive pair (the odometry of ``thermalbench run darkslam``).
- ``pose+loop``: the same plus LoopNet on every 15th frame (the keyframes) and the cosine search.
- ``depth``: DepthNet (ResNet-50, Selective Kernel fusion) on each frame.
- floors measured in the same run: the bare ResNet-18 encoder on a pair (pose) and the bare ResNet-50
  encoder on a frame (depth); each workload's ratio to its floor is printed.
- ``train-cpu-small`` / ``train-paper``: optimiser steps per second of the presets' full loss
  (both directions per source, geometry, smoothness) at their resolution and batch.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from _machine import Meter, describe

H, W = 480, 640
MODES = ("floor-pose", "pose", "pose+loop", "floor-depth", "depth", "train-cpu-small", "train-paper")


def _worker(mode: str, device: str, frames: int, steps: int) -> dict[str, float]:
    import numpy as np
    import torch

    from baselines.darkslam.config import resolve_config
    from baselines.darkslam.models import DepthNet, LoopNet, PoseNet, make_networks
    from baselines.darkslam.train import step_loss
    from baselines.nn.resnet import resnet18, resnet50
    from baselines.slam.loopsearch import LoopDetector, LoopSearchConfig

    torch.manual_seed(0)
    rng = np.random.default_rng(0)

    def frame() -> torch.Tensor:
        return torch.from_numpy(rng.random((1, 1, H, W), dtype=np.float32)).to(device)

    def sync() -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    if mode.startswith("train-"):
        cfg = resolve_config(mode[len("train-"):], {"tensorboard": False})
        pose, depth = make_networks(cfg)
        pose, depth = pose.to(device), depth.to(device)
        opt = torch.optim.Adam(list(depth.parameters()) + list(pose.parameters()), lr=cfg.lr)
        K = torch.tensor([[0.9 * cfg.width, 0, cfg.width / 2], [0, 0.9 * cfg.width, cfg.height / 2], [0, 0, 1]],
                         device=device).expand(cfg.batch, 3, 3)

        def batch() -> torch.Tensor:
            return torch.from_numpy(rng.random((cfg.batch, 1, cfg.height, cfg.width), dtype=np.float32)).to(device)

        def step() -> None:
            loss = step_loss(depth, pose, batch(), [batch() for _ in cfg.sources], K, cfg)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()

        step()  # warm-up: allocator, kernels
        sync()
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        sync()
        dt = time.perf_counter() - t0
        return {"per_s": steps / dt, "seconds": dt, "count": steps, "resolution": f"{cfg.width}x{cfg.height}",
                "batch": cfg.batch}

    pose_net = PoseNet(1).to(device).eval()
    depth_net = DepthNet(1).to(device).eval() if mode in ("depth",) else None
    loop_net = LoopNet(1).to(device).eval() if mode == "pose+loop" else None
    enc18 = resnet18(2).to(device).eval() if mode == "floor-pose" else None
    enc50 = resnet50(1).to(device).eval() if mode == "floor-depth" else None
    detector = LoopDetector(LoopSearchConfig(threshold=0.99))
    imgs = [frame() for _ in range(4)]  # a few frames cycled: reading them is not the workload

    def work(i: int, prev: torch.Tensor, cur: torch.Tensor) -> None:
        if mode == "floor-pose":
            enc18(torch.cat([prev, cur], 1))
        elif mode == "floor-depth":
            enc50(cur)
        elif mode == "depth":
            depth_net(cur)
        else:
            pose_net(prev, cur)
            if loop_net is not None and i % 15 == 0:
                detector.add(i, loop_net(cur)[0].cpu().numpy())

    with torch.no_grad():
        work(0, imgs[0], imgs[1])  # warm-up
        detector = LoopDetector(LoopSearchConfig(threshold=0.99))  # the timed run starts from no keyframes
        sync()
        t0 = time.perf_counter()
        for i in range(frames):
            work(i, imgs[i % 4], imgs[(i + 1) % 4])
        sync()
        dt = time.perf_counter() - t0
    return {"per_s": frames / dt, "seconds": dt, "count": frames, "resolution": f"{W}x{H}", "batch": 1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--frames", type=int, default=30, help="frames per inference workload")
    ap.add_argument("--train-steps", type=int, default=3, help="timed optimiser steps per training preset")
    ap.add_argument("--only", nargs="*", choices=MODES, help="a subset of the workloads")
    ap.add_argument("--worker", choices=MODES, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        import torch

        res = _worker(a.worker, a.device, a.frames, a.train_steps)
        res["rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        if a.device.startswith("cuda"):
            res["cuda_mib"] = torch.cuda.max_memory_allocated() / 2**20
        print(json.dumps(res))
        return
    import torch

    gpu = torch.cuda.get_device_name(0) if a.device.startswith("cuda") else "none"
    print(f"machine: {describe()}; device {a.device} ({gpu}); torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; fp32 eager")
    got: dict[str, dict[str, float]] = {}
    for mode in a.only or MODES:
        with Meter() as m:
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", mode, "--device", a.device,
                                  "--frames", str(a.frames), "--train-steps", str(a.train_steps)],
                                 capture_output=True, text=True, check=False)
        if out.returncode:
            print(f"{mode}: failed\n{out.stderr[-2000:]}")
            continue
        r = got[mode] = json.loads(out.stdout.strip().splitlines()[-1])
        unit = "iterations/s" if mode.startswith("train") else "frames/s"
        floor = {"pose": "floor-pose", "pose+loop": "floor-pose", "depth": "floor-depth"}.get(mode)
        ratio = f", {r['per_s'] / got[floor]['per_s']:.2f}x its floor ({floor})" if floor in got else ""
        cuda = f", CUDA peak {r['cuda_mib']:.0f} MiB" if "cuda_mib" in r else ""
        print(f"{mode:16s} {r['resolution']} batch {r['batch']}: {r['per_s']:.2f} {unit} ({r['count']} in "
              f"{r['seconds']:.1f} s){ratio}; peak RSS {r['rss_mib']:.0f} MiB{cuda} [{m.span}]")


if __name__ == "__main__":
    main()
