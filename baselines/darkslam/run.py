"""``thermalbench run darkslam``: the SLAM system on one dataset sequence, writing a submission.

1. PoseNet chains consecutive frames: ``T_world_i = T_world_{i-1} @ T_{i-1,i}``, with ``T_{i-1,i}`` the
   inverse of the network's ``T_{i,i-1}`` for the time-ordered pair (``i - 1``, ``i``), as in training.
2. DepthNet predicts every ``depth_every``-th frame's depth on the network's (undistorted) input, resampled
   onto the sensor's pixels (written as ``.npy`` metres; monocular scale).
3. Loop closure (unless ``--no-loop-closure``): keyframes every 15 frames, LoopNet embeddings, cosine
   search against earlier keyframes (``baselines.slam.loopsearch``: exclusion, 150-frame suspension, the
   threshold frozen from calibration); a loop edge is PoseNet's relative pose between the loop frame and
   the current one; the pose graph (``baselines.slam.posegraph``, Sim(3), Cauchy kernel on loops) is
   optimised once at the end.
4. Optionally a dense map: TSDF fusion of the keyframes' predicted depth (the network's input grid and
   intrinsics) with the optimised poses (PLY).
5. The submission: ``meta.yaml`` (measured frames/s and peak RSS), ``trajectories/<seq>.tum``,
   ``depth/<seq>/*.npy``, ``loops/<seq>.csv``.
"""

from __future__ import annotations

import logging
import pickle
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from baselines.darkslam.models import DepthNet, LoopNet, PoseNet
from baselines.darkslam.train import Triplets, resolve_config
from baselines.nn.warp import pose_vec_to_mat
from baselines.runs import open_run
from baselines.slam.loopsearch import LoopDetector, LoopSearchConfig
from baselines.slam.posegraph import PoseGraphConfig, optimize
from thermalbench import __version__
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.fileio import atomic_write_text
from thermalbench.geometry import invert, write_tum

log = logging.getLogger(__name__)
_LOAD_ERRORS = (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError)


@dataclass
class RunResult:
    submission: Path
    frames: int
    loops: int
    fps: float
    peak_rss_mb: float
    map_points: int | None

    def summary(self) -> str:
        m = f", map {self.map_points} points" if self.map_points is not None else ""
        return (f"wrote {self.submission}: {self.frames} poses, {self.loops} loop closures, {self.fps:.1f} frames/s, "
                f"peak RSS {self.peak_rss_mb:.0f} MiB{m}")


def load_networks(weights: str | Path, device: str) -> tuple[PoseNet, DepthNet, Any, tuple[int, int] | None]:
    """PoseNet and DepthNet of a training checkpoint (eval mode), its training config and the frame size
    (width, height) of the training sequences (None for checkpoints that predate it).

    Raises:
        ConfigError: not a readable DarkSLAM checkpoint, or weights of another architecture.
    """
    try:
        state = torch.load(weights, map_location=device, weights_only=False)
    except _LOAD_ERRORS as exc:
        raise ConfigError(f"{weights}: not a readable DarkSLAM checkpoint: {exc}") from exc
    if not isinstance(state, dict) or "posenet" not in state or "depthnet" not in state:
        raise ConfigError(f"{weights}: not a DarkSLAM checkpoint (no posenet / depthnet weights)")
    # checkpoints from before these keys were trained on distorted frames in [0, 1]
    cfg = resolve_config("cpu-small", {"undistort": False, "input_mean": 0.0, "input_std": 1.0, **state["config"]})
    pose = PoseNet(1, eca=cfg.eca, rot_scale=cfg.rot_scale).to(device)
    depth = DepthNet(1, ska=cfg.ska, encoder=cfg.depth_encoder).to(device)
    load_weights(pose, state["posenet"], f"{weights} (posenet)")
    load_weights(depth, state["depthnet"], f"{weights} (depthnet)")
    size = state.get("frame_size")
    return pose.eval(), depth.eval(), cfg, (int(size[0]), int(size[1])) if size else None


def load_weights(net: torch.nn.Module, weights: object, what: str) -> None:
    """Load a state dict strictly; a mismatch raises :class:`ConfigError` naming the keys.

    Raises:
        ConfigError: not a state dict, or missing, unexpected or differently shaped keys (the first
            five of each are named).
    """
    if not isinstance(weights, dict):
        raise ConfigError(f"{what}: not a state dict")
    own = net.state_dict()
    missing = [k for k in own if k not in weights]
    unexpected = [k for k in weights if k not in own]
    shapes = [f"{k} {tuple(weights[k].shape)} != {tuple(v.shape)}" for k, v in own.items()
              if k in weights and hasattr(weights[k], "shape") and tuple(weights[k].shape) != tuple(v.shape)]
    if missing or unexpected or shapes:
        parts = [f"{label} {len(keys)}: {', '.join(keys[:5])}{', ...' if len(keys) > 5 else ''}"
                 for label, keys in (("missing keys", missing), ("unexpected keys", unexpected),
                                     ("shape mismatches", shapes)) if keys]
        raise ConfigError(f"{what}: weights of another architecture than {type(net).__name__} "
                          f"({'; '.join(parts)})")
    net.load_state_dict(weights)


def run_darkslam(dataset: str | Path, sequence: str, weights: str | Path, out: str | Path, *,
                 loop_weights: str | Path | None = None, loop_closure: bool = True, threshold: float = 0.9,
                 depth_every: int = 1, map_path: str | Path | None = None, device: str = "cpu") -> RunResult:
    """Run DarkSLAM on ``dataset/sequence`` and write a submission folder ``out``.

    Raises:
        ConfigError: unreadable weights, loop closure without LoopNet weights, bad options;
            DatasetError: unknown sequence, an existing non-empty ``out``.
    """
    if depth_every < 0:
        raise ConfigError(f"depth_every must be >= 0 (0: no depth), got {depth_every}")
    if loop_closure and loop_weights is None:
        raise ConfigError("loop closure needs LoopNet weights (--loop-weights); or pass --no-loop-closure")
    seq, out = open_run(dataset, sequence, out)
    pose_net, depth_net, cfg, trained = load_networks(weights, device)
    loop_net = None
    if loop_closure:
        loop_net = LoopNet(1).to(device)
        try:
            loop_state = torch.load(loop_weights, map_location=device, weights_only=True)
        except _LOAD_ERRORS as exc:
            raise ConfigError(f"{loop_weights}: not readable LoopNet weights: {exc}") from exc
        load_weights(loop_net, loop_state, str(loop_weights))
        loop_net.eval()
    search = LoopSearchConfig(threshold=threshold)
    if len(seq) < search.keyframe_every:
        raise DatasetError(f"{seq.root}: {len(seq)} frames, fewer than one keyframe interval "
                           f"({search.keyframe_every} frames)")
    frames = Triplets(seq, cfg)
    cam = seq.calib.thermal
    if trained is not None and tuple(trained) != (cam.width, cam.height):
        log.warning("%s: frames are %dx%d, the weights were trained on %dx%d frames; both are resized to the "
                    "network's %dx%d input (intrinsics scaled alike)", sequence, cam.width, cam.height,
                    trained[0], trained[1], cfg.width, cfg.height)
    detector = LoopDetector(search)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    depth_dir = out / "depth" / sequence
    if depth_every:
        depth_dir.mkdir(parents=True, exist_ok=True)
    poses = np.broadcast_to(np.eye(4), (len(seq), 4, 4)).copy()
    loops: list[tuple[int, int, np.ndarray]] = []
    rows = ["query,match,score"]
    keyframe_depth: list[tuple[int, np.ndarray]] = []
    t0 = time.perf_counter()

    def tensor(i: int) -> torch.Tensor:
        return torch.from_numpy(frames.image(i))[None].to(device)

    def relative(earlier: torch.Tensor, later: torch.Tensor) -> np.ndarray:
        """``T_earlier_later`` (4, 4): PoseNet is queried in time order, as in training."""
        T_later_earlier = pose_vec_to_mat(pose_net(earlier, later).double())[0].cpu().numpy()
        return invert(T_later_earlier)

    with torch.no_grad():
        prev = None
        for i in range(len(seq)):
            raw = frames.frame(i)  # read and resampled once: LoopNet takes it as is, the others normalised
            cur = torch.from_numpy(frames.normalise(raw))[None].to(device)
            if prev is not None:
                poses[i] = poses[i - 1] @ relative(prev, cur)
            if depth_every and i % depth_every == 0 or (map_path and i % search.keyframe_every == 0):
                d = (1.0 / depth_net(cur)[0][0, 0].cpu().numpy()).astype(np.float32)  # the network's input grid
                if depth_every and i % depth_every == 0:
                    np.save(depth_dir / f"{i:06d}.npy", frames.depth_to_sensor(d))  # the sensor's pixels
                if map_path and i % search.keyframe_every == 0:
                    keyframe_depth.append((i, d))
            if loop_net is not None and i % search.keyframe_every == 0:
                det = detector.add(i, loop_net(torch.from_numpy(raw)[None].to(device))[0].cpu().numpy())
                if det is not None:
                    T = relative(tensor(det.match), cur)  # T_match_query
                    loops.append((det.match, det.query, T))
                    rows.append(f"{det.query},{det.match},{det.score:.6f}")
            prev = cur
    elapsed = time.perf_counter() - t0
    if loops:
        poses = optimize(poses, loops, PoseGraphConfig(mode="sim3"))
    write_tum(out / "trajectories" / f"{sequence}.tum", seq.stamps_ns, poses)
    if loop_net is not None:
        (out / "loops").mkdir(exist_ok=True)
        atomic_write_text(out / "loops" / f"{sequence}.csv", "\n".join(rows) + "\n")
    map_points = None
    if map_path:
        from baselines.slam.tsdf import fuse

        # the depth of the network's input, seen through its intrinsics (pinhole when undistorted)
        m = fuse(((d, poses[i]) for i, d in keyframe_depth), frames.K.astype(np.float64))
        m.save_ply(Path(map_path))
        map_points = len(m.points)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    fps = len(seq) / elapsed if elapsed > 0 else 0.0
    meta = {"method": "DarkSLAM", "version": __version__, "authors": ["thermalbench"],
            "inputs": {"thermal": True, "rgb": False, "lidar": False, "gnss": False, "external_data": False},
            "hardware": f"{device} (torch {torch.__version__})", "fps": round(fps, 3), "memory_mb": round(rss, 1),
            "efficiency_measured": True,
            "description": f"loop closure {'on' if loop_net is not None else 'off'}; preset {cfg.name}"}
    atomic_write_text(out / "meta.yaml", yaml.safe_dump(meta, sort_keys=True))
    return RunResult(out, len(seq), len(loops), fps, rss, map_points)


__all__ = ["RunResult", "load_networks", "run_darkslam"]
