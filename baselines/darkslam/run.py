"""``thermalbench run darkslam``: the SLAM system on one dataset sequence, through a submission writer.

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
5. What it writes (``baselines.runner`` makes the submission of it): ``trajectories/<seq>.tum``,
   ``depth/<seq>/*.npy``, ``loops/<seq>.csv``; the map as ``<map>/<seq>.ply``.
"""

from __future__ import annotations

import logging
import pickle
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.darkslam.config import SlamConfig, input_spec, resolve_config
from baselines.darkslam.export import FullDisparity, open_export
from baselines.darkslam.frames import Triplets
from baselines.darkslam.models import DepthNet, LoopNet, make_networks
from baselines.method import InputSpec, check_checkpoint
from baselines.nn.engines import Engine, backend_version, make_engine
from baselines.nn.warp import pose_vec_to_mat
from baselines.slam.loopsearch import LoopDetector, LoopSearchConfig
from baselines.slam.posegraph import PoseGraphConfig, optimize
from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.geometry import invert
from thermalbench.harness.writer import SubmissionSequence

log = logging.getLogger(__name__)
_LOAD_ERRORS = (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError)


def load_networks(weights: str | Path, device: str, method: str = "darkslam"
                  ) -> tuple[torch.nn.Module, DepthNet, Any, tuple[int, int] | None]:
    """PoseNet and DepthNet of a training checkpoint (eval mode), its training config and the frame size
    (width, height) of the training sequences (None for checkpoints that predate it).

    Raises:
        ConfigError: not a readable DarkSLAM checkpoint, or weights of another architecture.
    """
    try:
        state = torch.load(weights, map_location=device, weights_only=False)
    except _LOAD_ERRORS as exc:
        raise ConfigError(f"{weights}: not a readable DarkSLAM checkpoint: {exc}") from exc
    check_checkpoint(state, method, str(weights))
    if not isinstance(state, dict) or "posenet" not in state or "depthnet" not in state:
        raise ConfigError(f"{weights}: not a DarkSLAM checkpoint (no posenet / depthnet weights)")
    # checkpoints from before these keys were trained on distorted frames in [0, 1], translation scaled by 0.01
    cfg = resolve_config("cpu-small", {"undistort": False, "input_mean": 0.0, "input_std": 1.0, "trans_scale": 0.01,
                                       **state["config"]})
    pose, depth = make_networks(cfg)
    pose, depth = pose.to(device), depth.to(device)
    load_weights(depth, state["depthnet"], f"{weights} (depthnet)")
    load_weights(pose, state["posenet"], f"{weights} (posenet)")  # a shared encoder: the same weights again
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


def checkpoint_file(path: str | Path, name: str) -> Path:
    """``path`` itself, or ``path/name`` for a run folder.

    Raises:
        ConfigError: neither exists.
    """
    p = Path(path)
    f = p / name if p.is_dir() else p
    if not f.is_file():
        raise ConfigError(f"{f}: no such file{' (a run folder holds ' + name + ')' if p.is_dir() else ''}")
    return f


def load_loopnet(weights: str | Path, device: str) -> tuple[LoopNet, InputSpec | None]:
    """LoopNet (eval mode) and the input it was trained on (None for a bare state dict, which predates it).

    Raises:
        ConfigError: unreadable, another method's checkpoint, or weights of another architecture.
    """
    try:
        state = torch.load(weights, map_location=device, weights_only=True)
    except _LOAD_ERRORS as exc:
        raise ConfigError(f"{weights}: not readable LoopNet weights: {exc}") from exc
    check_checkpoint(state, "loopnet", str(weights))
    spec = None
    if isinstance(state, dict) and "state_dict" in state:
        spec = InputSpec.from_dict(state.get("input_spec"), str(weights))
        state = state["state_dict"]
    net = LoopNet(1).to(device)
    load_weights(net, state, str(weights))
    return net.eval(), spec


@dataclass
class LoopClosure:
    """What closes loops in a SLAM run: a keyframe embedding of the raw network-input frame ``(1, H, W)`` in
    [0, 1], the search over the embeddings, the pose graph the loop edges go into, and the weight files read."""

    embed: Callable[[np.ndarray], np.ndarray]
    search: LoopSearchConfig
    graph: PoseGraphConfig
    files: list[Path] = field(default_factory=list)


@dataclass
class SlamState:
    """What one sequence's SLAM run accumulates: poses, loop edges and detections, keyframe depth."""

    poses: np.ndarray
    loops: list[tuple[int, int, np.ndarray]] = field(default_factory=list)
    detections: list[tuple[int, int, float]] = field(default_factory=list)
    keyframe_depth: list[tuple[int, np.ndarray]] = field(default_factory=list)


class SlamRunner:
    """DarkSLAM's networks loaded once (:meth:`run` per sequence), configured by a :class:`SlamConfig`.

    The networks run behind :mod:`baselines.nn.engines` (``cfg.backend`` at ``cfg.precision``; the exported
    models of ``cfg.models`` for backends other than torch). While the networks work on frame ``i``, a reader
    thread reads and resamples the next frames; LoopNet embeds each keyframe on a thread of its own, and the
    search takes the embeddings in keyframe order as they come, so the pose chain does not wait for it. The
    relative pose of a detected loop is asked of PoseNet after the chain (the same pair, the same value). The
    depth decoder runs only on the frames whose depth is written or mapped.

    Raises:
        ConfigError: unreadable weights, loop closure without LoopNet weights, LoopNet weights trained on
            another input than DarkSLAM's networks take; an export of other weights or another input spec;
            a backend that is not installed.
    """

    PREFETCH = 3  # frames read ahead of the networks

    def __init__(self, cfg: SlamConfig, method: str = "darkslam", loops: LoopClosure | None = None) -> None:
        """``loops``: another loop closure than LoopNet's (``cfg.loop_closure`` then has no say)."""
        if cfg.weights is None:
            raise ConfigError(f"{method} needs weights (--weights: a `thermalbench train {method}` run folder)")
        if loops is None and cfg.loop_closure and cfg.loop_weights is None:
            raise ConfigError("loop closure needs LoopNet weights (loop_weights); or set loop_closure: false")
        self.cfg, dev = cfg, cfg.device
        self.files = [checkpoint_file(cfg.weights, "checkpoint.pt")]
        self.pose_net, self.depth_net, self.train_cfg, self.trained = load_networks(self.files[0], dev, method)
        own_loopnet = loops is None and cfg.loop_closure and cfg.loop_weights is not None
        loop_file = checkpoint_file(cfg.loop_weights, "loopnet.pt") if own_loopnet and cfg.loop_weights else None
        self.export = None
        if cfg.backend != "torch" and cfg.models is not None:
            self.export = open_export(cfg.models, input_spec(self.train_cfg), self.files[0], loop_file)
        folder = self.export.folder if self.export is not None else None
        self.pose: Engine = make_engine(self.pose_net, "posenet", cfg.backend, cfg.precision, folder, dev)
        self._depth: Engine | None = None
        self.loops = loops
        if loop_file is not None:
            self.loops = self._loopnet(loop_file, cfg, folder)
        if self.loops is not None:
            self.files += self.loops.files
        self.search = self.loops.search if self.loops is not None else LoopSearchConfig.for_benchmark(cfg.threshold)
        self.loops_found = 0
        self.map_points: dict[str, int] = {}

    @property
    def depth(self) -> Engine:
        """DepthNet's engine (full-resolution disparity), made when depth is first asked for."""
        if self._depth is None:
            folder = self.export.folder if self.export is not None else None
            self._depth = make_engine(FullDisparity(self.depth_net), "depthnet", self.cfg.backend, self.cfg.precision,
                                      folder, self.cfg.device)
        return self._depth

    def precision(self) -> str:
        """The arithmetic that ran, after any fallback: ``float32``, ``bfloat16``, ``int8``."""
        engines = [self.pose, *([self._depth] if self._depth is not None else [])]
        names = {"fp32": "float32", "bf16": "bfloat16", "int8": "int8"}
        return "/".join(names[p] for p in sorted({e.precision for e in engines}))

    def hardware(self) -> str:
        """The device and the runtime the networks ran on: ``cpu (onnxruntime 1.32.0)``."""
        return f"{self.cfg.device} ({backend_version(self.cfg.backend)})"

    def _loopnet(self, path: Path, cfg: SlamConfig, folder: Path | None) -> LoopClosure:
        """DarkSLAM's: LoopNet embeddings, the benchmark protocol's search at ``cfg.threshold``, the Sim(3) graph."""
        net, spec = load_loopnet(path, cfg.device)
        own = (self.train_cfg.width, self.train_cfg.height)
        if spec is not None and ((spec.width, spec.height) != own or (spec.mean, spec.std) != (0.0, 1.0)):
            raise ConfigError(f"{path}: LoopNet was trained on {spec.describe()} frames; DarkSLAM's "
                              f"frames are {own[0]}x{own[1]}x1 [0, 1]")
        engine = make_engine(net, "loopnet", cfg.backend, cfg.precision, folder, cfg.device)

        def embed(raw: np.ndarray) -> np.ndarray:
            return engine(raw[None])[0]

        return LoopClosure(embed, LoopSearchConfig.for_benchmark(cfg.threshold), PoseGraphConfig(mode="sim3"), [path])

    def _relative(self, earlier: np.ndarray, later: np.ndarray) -> np.ndarray:
        """``T_earlier_later`` (4, 4) of two normalised frames ``(1, H, W)``: PoseNet is queried in time order,
        as in training."""
        v = self.pose(earlier[None], later[None])
        T_later_earlier = pose_vec_to_mat(torch.from_numpy(v).double())[0].numpy()
        return invert(T_later_earlier)

    def frames(self, seq: Sequence) -> Triplets:
        if len(seq) < self.search.keyframe_every:
            raise DatasetError(f"{seq.root}: {len(seq)} frames, fewer than one keyframe interval "
                               f"({self.search.keyframe_every} frames)")
        cam, cfg = seq.calib.thermal, self.train_cfg
        if self.trained is not None and tuple(self.trained) != (cam.width, cam.height):
            log.warning("%s: frames are %dx%d, the weights were trained on %dx%d frames; both are resized to the "
                        "network's %dx%d input (intrinsics scaled alike)", seq.root.name, cam.width, cam.height,
                        self.trained[0], self.trained[1], cfg.width, cfg.height)
        return Triplets(seq, cfg)

    def _read_ahead(self, frames: Triplets, pool: ThreadPoolExecutor) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Each frame once, in order: the raw network input in [0, 1] (LoopNet's) and it normalised (PoseNet's
        and DepthNet's), ``(1, H, W)`` each, read up to :attr:`PREFETCH` frames ahead on ``pool``."""

        def read(i: int) -> tuple[np.ndarray, np.ndarray]:
            raw = frames.frame(i)
            return raw, frames.normalise(raw)

        n = len(frames.seq)
        ahead: deque[Future[tuple[np.ndarray, np.ndarray]]] = deque(
            pool.submit(read, i) for i in range(min(self.PREFETCH, n)))
        for i in range(n):
            got = ahead.popleft().result()
            if i + self.PREFETCH < n:
                ahead.append(pool.submit(read, i + self.PREFETCH))
            yield got

    def _searched(self, pending: deque[tuple[int, Future[np.ndarray]]], detector: LoopDetector, st: SlamState,
                  wait: bool) -> None:
        """Feed the keyframe embeddings that are ready (all of them when ``wait``) to the search, in order."""
        while pending and (wait or pending[0][1].done()):
            i, fut = pending.popleft()
            det = detector.add(i, fut.result())
            if det is not None:
                st.detections.append((det.query, det.match, det.score))

    def run(self, seq: Sequence, writer: SubmissionSequence) -> None:
        """Odometry, depth and loop search over the frames, the pose graph, then the trajectory, loops and map."""
        frames = self.frames(seq)
        st = SlamState(np.broadcast_to(np.eye(4), (len(seq), 4, 4)).copy())
        detector = LoopDetector(self.search)
        every, k = self.cfg.depth_every, self.search.keyframe_every
        pending: deque[tuple[int, Future[np.ndarray]]] = deque()
        with ThreadPoolExecutor(1, "slam-read") as reader, ThreadPoolExecutor(1, "slam-loops") as embedder:
            prev = None
            for i, (raw, cur) in enumerate(self._read_ahead(frames, reader)):
                if prev is not None:
                    st.poses[i] = st.poses[i - 1] @ self._relative(prev, cur)
                want_map = self.cfg.map is not None and i % k == 0
                if every and i % every == 0 or want_map:
                    d = (1.0 / self.depth(cur[None])[0, 0]).astype(np.float32)  # the network's input grid
                    if every and i % every == 0:
                        writer.depth(i, frames.depth_to_sensor(d))  # the sensor's pixels
                    if want_map:
                        st.keyframe_depth.append((i, d))
                if self.loops is not None and i % k == 0:
                    pending.append((i, embedder.submit(self.loops.embed, raw)))
                self._searched(pending, detector, st, wait=False)
                prev = cur
            self._searched(pending, detector, st, wait=True)
        for query, match, _ in st.detections:  # T_match_query of each loop, PoseNet in time order
            st.loops.append((match, query, self._relative(frames.image(match), frames.image(query))))
        if st.loops and self.loops is not None:
            st.poses = optimize(st.poses, st.loops, self.loops.graph)
        writer.trajectory(seq.stamps_ns, st.poses)
        if self.loops is not None:
            writer.loops(st.detections)
        self.loops_found += len(st.loops)
        if self.cfg.map is not None:
            from baselines.slam.tsdf import fuse

            # the depth of the network's input, seen through its intrinsics (pinhole when undistorted)
            m = fuse(((d, st.poses[i]) for i, d in st.keyframe_depth), frames.K.astype(np.float64))
            m.save_ply(Path(self.cfg.map) / f"{writer.name}.ply")
            self.map_points[writer.name] = len(m.points)


__all__ = ["LoopClosure", "SlamRunner", "checkpoint_file", "load_loopnet", "load_networks", "load_weights"]
