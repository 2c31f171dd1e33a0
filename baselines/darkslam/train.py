"""Self-supervised training of DarkSLAM's PoseNet and DepthNet on a thermalbench dataset (no ground truth).

``thermalbench train darkslam --dataset DATASET --preset paper|cpu-small --out RUN_DIR [--max-steps N]``
writes ``RUN_DIR/config.json`` (the resolved config and the code version), ``checkpoint.pt`` (atomically, every
``checkpoint_every`` steps and at the end; ``--resume`` continues from it) and ``log.csv`` (one row per step,
validation rows with the depth metrics of ``thermalbench.metrics`` on held-out frames).

Loss per (target, source) pair in both directions (``baselines.nn.losses``):
``photo + w_geo geometry``, plus ``w_smooth`` edge-aware smoothness of the target depth.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from baselines.darkslam.config import TrainConfig, input_spec
from baselines.darkslam.frames import Triplets, mirror, mirror_K
from baselines.darkslam.models import DepthNet, make_networks, parameters
from baselines.method import check_checkpoint
from baselines.nn.losses import pair_loss, smoothness
from baselines.nn.resnet import load_checkpoint
from baselines.nn.warp import inverse_warp, pose_vec_to_mat
from thermalbench import __version__
from thermalbench.dataset import Dataset, train_sequences
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.progress import Progress

log = logging.getLogger(__name__)


def _sequences(ds: Dataset, cfg: TrainConfig) -> list[str]:
    return train_sequences(ds, cfg.sequences)


# ------------------------------------------------------------ training
@dataclass
class TrainResult:
    run_dir: Path
    steps: int
    first_photo: float
    last_photo: float
    validation: dict[str, float] = field(default_factory=dict)
    elapsed_s: float = 0.0

    def summary(self) -> str:
        v = ", ".join(f"{k} {x:.4f}" for k, x in self.validation.items())
        return (f"trained {self.steps} steps in {self.elapsed_s:.0f} s -> {self.run_dir} (photometric loss "
                f"{self.first_photo:.4f} -> {self.last_photo:.4f}{'; validation ' + v if v else ''})")


def pair_poses(pose: Any, tgt: torch.Tensor, src: torch.Tensor, offset: int, order: str
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """``(T_src_tgt, T_tgt_src)`` ``(B, 4, 4)`` of one (target, source) pair.

    ``order="time"`` (DarkSLAM): PoseNet queried once, in time order (:func:`time_ordered_pose`), the other
    direction its inverse. ``order="both"`` (SC-SfMLearner's ``compute_pose_with_inv``): queried in both
    orders, ``pose(tgt, src) = T_src_tgt`` and ``pose(src, tgt) = T_tgt_src``, each direction its own output.
    """
    if order == "both":
        return pose(tgt, src), pose(src, tgt)
    T_src_tgt = time_ordered_pose(pose, tgt, src, offset)
    return T_src_tgt, torch.linalg.inv(T_src_tgt)


def time_ordered_pose(pose: Any, tgt: torch.Tensor, src: torch.Tensor, offset: int) -> torch.Tensor:
    """``T_src_tgt`` ``(B, 4, 4)`` from PoseNet queried in time order only.

    ``pose(a, b)`` takes the earlier frame ``a`` and the later ``b`` and gives ``T_b_a``; the other direction
    is its inverse. Queried in both orders, a network from random init first settles on one order-blind
    motion for both, which cannot be forward for both (measured: it moved backwards); in time order that
    common part is the vehicle's usual forward motion.
    """
    return pose(tgt, src) if offset > 0 else torch.linalg.inv(pose(src, tgt))


def step_loss(depth_net: Any, pose_net: Any, tgt: torch.Tensor, srcs: list[torch.Tensor], K: torch.Tensor,
               cfg: TrainConfig, auto_mask: bool = True,
               loss_images: tuple[torch.Tensor, list[torch.Tensor]] | None = None) -> dict[str, torch.Tensor]:
    """The step's losses. The networks take ``tgt (B, 1, H, W)`` and ``srcs``; the photometric and smoothness
    terms compare ``loss_images`` (target, sources) of the same shapes when given (Shin et al.), else the inputs."""
    dev = tgt.device.type
    amp = torch.autocast(dev, dtype=torch.bfloat16 if dev == "cpu" else torch.float16, enabled=cfg.amp)

    def depths(x: torch.Tensor) -> list[torch.Tensor]:
        with amp:
            disps = depth_net(x)[: cfg.loss_scales]
        return [1.0 / d.float() for d in disps]  # the warp and the losses stay in float32

    def pose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        with amp:
            v = pose_net(a, b)
        return pose_vec_to_mat(v.float())

    def scaled(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """``x`` area-downsampled to ``like``'s size (SfMLearner's and SC-SfMLearner's multi-scale loss)."""
        return x if x.shape[-2:] == like.shape[-2:] else F.interpolate(x, like.shape[-2:], mode="area")

    l_t, l_srcs = loss_images if loss_images is not None else (tgt, srcs)
    d_t = depths(tgt)
    d_srcs = [depths(src) for src in srcs]
    poses = [pair_poses(pose, tgt, src, offset, cfg.pose_order) for offset, src in zip(cfg.sources, srcs)]
    photo = geo = torch.zeros((), device=tgt.device)
    n = 0
    for s, dt in enumerate(d_t):
        down = tgt.shape[-1] / dt.shape[-1]
        K_s = K.clone()  # the downsampled image's: focal lengths / down, principal point in pixel centres
        K_s[:, 0, 0], K_s[:, 1, 1] = K[:, 0, 0] / down, K[:, 1, 1] / down
        K_s[:, :2, 2] = (K[:, :2, 2] + 0.5) / down - 0.5
        lt = scaled(l_t, dt)
        for l_s, d_s, (T_src_tgt, T_tgt_src) in zip(l_srcs, d_srcs, poses):
            ls, ds = scaled(l_s, dt), d_s[s]
            for a, b, da, db, T in ((lt, ls, dt, ds, T_src_tgt), (ls, lt, ds, dt, T_tgt_src)):
                warped, valid, computed, sampled = inverse_warp(b, da, T, K_s, src_depth=db)
                if sampled is None:  # inverse_warp gives it whenever src_depth is passed
                    raise ConfigError("inverse_warp returned no sampled source depth")
                out = pair_loss(a, b, warped, valid, computed, sampled, auto_mask=auto_mask)
                photo = photo + out["photo"]
                geo = geo + out["geometry"]
                n += 1
    photo, geo = photo / n, geo / n
    smooth = smoothness(d_t[0], l_t)
    return {"loss": photo + cfg.w_geo * geo + cfg.w_smooth * smooth, "photo": photo, "geometry": geo, "smooth": smooth}


def _validate(depth_net: DepthNet, ds: Dataset, names: list[str], cfg: TrainConfig, device: str) -> dict[str, float]:
    """Depth metrics (thermalbench.metrics, median scaling) on up to ``val_frames`` frames with ground truth."""
    from thermalbench.metrics import DepthConfig, evaluate_depth
    from thermalbench.metrics.trajectory import MetricError

    pairs = []
    for name in names:
        seq = ds.sequence(name)
        have = seq.frames_with("depth")
        for i in have[:: max(1, len(have) // max(1, cfg.val_frames))][: cfg.val_frames]:
            pairs.append((seq, i))
    if not pairs:
        return {}
    depth_net.eval()

    loaders = {seq.root: Triplets(seq, cfg) for seq, _ in pairs}  # one frame index per sequence

    def gen():  # type: ignore[no-untyped-def]
        with torch.no_grad():
            for seq, i in pairs:
                x = torch.from_numpy(loaders[seq.root].image(i))[None].to(device)
                d = (1.0 / depth_net(x)[0])[0, 0].cpu().numpy()
                yield loaders[seq.root].depth_to_sensor(d), seq.depth(i)

    try:
        m = evaluate_depth(gen(), DepthConfig())
    except MetricError:
        return {}
    finally:
        depth_net.train()
    return {k: getattr(m, k) for k in ("abs_rel", "sq_rel", "rmse", "a1")}


def _board(path: Path, cfg: TrainConfig) -> Any:
    """A TensorBoard writer, or None with ``tensorboard: false``.

    Raises:
        ConfigError: ``tensorboard: true`` without the tensorboard package.
    """
    if not cfg.tensorboard:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:
        raise ConfigError("tensorboard: true needs the tensorboard package (the 'learn' extra installs it); "
                          "or set tensorboard: false") from exc
    return SummaryWriter(str(path))


@dataclass
class _Distribution:
    """The process group of a ``torchrun`` launch (one process per device), or a single process."""

    world: int
    rank: int
    device: str

    @property
    def lead(self) -> bool:
        return self.rank == 0  # only the first process writes the run folder

    @classmethod
    def start(cls, device: str) -> _Distribution:
        world, rank = int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("RANK", "0"))
        if world > 1:
            import torch.distributed as dist

            if not dist.is_initialized():
                dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
            if device.startswith("cuda"):
                device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        return cls(world, rank, device)

    def wrap(self, net: torch.nn.Module) -> torch.nn.Module:
        """``net`` in DistributedDataParallel across the processes (the same start everywhere, gradients
        averaged in backward). A step runs DepthNet on the target and on each source and PoseNet once per
        source before one backward, and the loss uses only DepthNet's full-resolution head:
        ``find_unused_parameters`` lets DDP wait only for the gradients that come. (``static_graph=True``
        fails at the third step, "Expected to have finished reduction in the prior iteration", measured
        2026-12-16 with torch 2.13 on gloo; this mode gave weights bit-identical to the former hand-rolled
        all-reduce after 4 steps of 2 processes.)"""
        if self.world == 1:
            return net
        from torch.nn.parallel import DistributedDataParallel

        ids = [torch.device(self.device).index] if self.device.startswith("cuda") else None
        return DistributedDataParallel(net, device_ids=ids, find_unused_parameters=True)

    def finish(self) -> None:
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()  # the checkpoint is written before any process returns
            dist.destroy_process_group()


def _checkpoint(path: Path, step: int, depth_net: DepthNet, pose_net: torch.nn.Module, opt: torch.optim.Optimizer,
                cfg: TrainConfig, frame_size: list[int], method: str) -> None:
    """The run's checkpoint, atomically: its method, the step, the weights and optimiser, the config, the
    input spec (what the networks take) and the training frames' size."""
    tmp = path.with_name(f".checkpoint.{os.getpid()}.partial")
    torch.save({"method": method, "step": step, "depthnet": depth_net.state_dict(),
                "posenet": pose_net.state_dict(), "optimizer": opt.state_dict(),
                "config": dataclasses.asdict(cfg), "input_spec": input_spec(cfg).to_dict(), "frame_size": frame_size},
               tmp)
    os.replace(tmp, path)


def _resume(path: Path, depth_net: DepthNet, pose_net: torch.nn.Module, opt: torch.optim.Optimizer, device: str,
            method: str) -> int:
    """Load a run's checkpoint into the networks and optimiser; its step.

    Raises:
        ConfigError: a checkpoint of another method.
    """
    state = torch.load(path, map_location=device, weights_only=False)
    check_checkpoint(state, method, str(path))
    depth_net.load_state_dict(state["depthnet"])
    pose_net.load_state_dict(state["posenet"])
    opt.load_state_dict(state["optimizer"])
    return int(state["step"])


class _Batches:
    """Random training batches over the triplets of the training sequences, flipped at random with K."""

    def __init__(self, data: list[Triplets], cfg: TrainConfig, device: str) -> None:
        self.data, self.cfg, self.device = data, cfg, device
        self.index = [(k, j) for k, d in enumerate(data) for j in range(len(d))]

    def draw(self, rng: np.random.Generator) -> tuple[torch.Tensor, list[torch.Tensor], torch.Tensor,
                                                      tuple[torch.Tensor, list[torch.Tensor]] | None]:
        """``target (B, 1, H, W)``, the sources (one such tensor per offset), ``K (B, 3, 3)``, and the loss
        images (target, sources) when the config's loss compares other images than the inputs."""
        cfg, data = self.cfg, self.data
        picks = [self.index[int(k)] for k in rng.integers(0, len(self.index), cfg.batch)]
        samples = [data[k].sample(j) for k, j in picks]
        Ks = [data[k].K for k, _ in picks]
        if cfg.flip:
            flips = rng.random(len(samples)) < 0.5
            samples = [mirror(smp, f) for smp, f in zip(samples, flips)]
            Ks = [mirror_K(k, cfg.width) if f else k for k, f in zip(Ks, flips)]
        def batch(imgs: list[np.ndarray]) -> torch.Tensor:
            return torch.from_numpy(np.stack(imgs)).to(self.device)

        tgt = batch([s.target for s in samples])
        srcs = [batch([s.sources[m] for s in samples]) for m in range(len(cfg.sources))]
        loss = None
        if all(s.loss is not None for s in samples):
            parts = [s.loss for s in samples if s.loss is not None]
            loss = (batch([p[0] for p in parts]), [batch([p[1][m] for p in parts]) for m in range(len(cfg.sources))])
        return tgt, srcs, torch.from_numpy(np.stack(Ks)).to(self.device), loss


def _prepare_run(out: Path, resume: bool, device: str) -> Path:
    """The checkpoint path of run folder ``out`` (created).

    Raises:
        ConfigError: a CUDA device torch does not see; DatasetError: a run there already without ``resume``.
    """
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("device cuda requested, but torch sees no CUDA device")
    ckpt_path = out / "checkpoint.pt"
    if ckpt_path.exists() and not resume:
        raise DatasetError(f"{out}: holds a run already; pass --resume to continue it or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    return ckpt_path


LOG_FIELDS = ["step", "loss", "photo", "geometry", "smooth", "seconds", "val_abs_rel", "val_a1"]


def train_darkslam(dataset: str | Path | Dataset, cfg: TrainConfig, out: str | Path, *, max_steps: int | None = None,
                   device: str = "cpu", resume: bool = False, method: str = "darkslam") -> TrainResult:
    """Train PoseNet and DepthNet with ``cfg`` (``baselines.darkslam.config.resolve_config`` makes one of a preset); see the module
    docstring for what ``out`` receives; ``method`` (the registered name: darkslam, its ablations,
    sc-sfmlearner) is recorded in the checkpoint and config.json. Under ``torchrun`` each process trains on its own batches and
    DistributedDataParallel averages the gradients; the first process writes the run folder.

    Raises:
        ConfigError: a device torch does not see; DatasetError: no usable training frames, or an existing
            run folder without ``resume``.
    """
    t0 = time.perf_counter()
    out = Path(out)
    ckpt_path = _prepare_run(out, resume, device)
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    names = _sequences(ds, cfg)
    batches = _Batches([Triplets(ds.sequence(n), cfg) for n in names], cfg, device)
    cam = batches.data[0].seq.calib.thermal
    frame_size = [cam.width, cam.height]  # the run records it: a SLAM run on other frames logs the resize
    if not batches.index:
        raise DatasetError(f"{ds.root}: no usable training triplets in {', '.join(names)}")
    dist = _Distribution.start(device)
    batches.device = device = dist.device
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed + 1000 * dist.rank)
    if cfg.pose_encoder == "shared" and dist.world > 1:
        raise ConfigError("pose_encoder: shared (PoseNet on DepthNet's encoder) trains in one process only, not "
                          "under torchrun")
    pose_net, depth_net = make_networks(cfg)
    pose_net, depth_net = pose_net.to(device), depth_net.to(device)
    if cfg.dino_checkpoint:
        missing, unexpected = load_checkpoint(cfg.dino_checkpoint, depth_net.encoder)
        log.warning("DINO checkpoint %s: %d missing keys %s, %d unexpected keys %s", cfg.dino_checkpoint, len(missing),
                    missing[:5], len(unexpected), unexpected[:5])
    opt = torch.optim.Adam(parameters(depth_net, pose_net), lr=cfg.lr, betas=(0.9, 0.999))
    scaler = torch.amp.GradScaler("cuda", enabled=cfg.amp and device.startswith("cuda"))
    step = 0
    if resume and ckpt_path.exists():
        step = _resume(ckpt_path, depth_net, pose_net, opt, device, method)
        rng = np.random.default_rng(cfg.seed + step + 1000 * dist.rank)
    depth_model, pose_model = dist.wrap(depth_net), dist.wrap(pose_net)  # DDP broadcasts rank 0's start
    if dist.lead:
        (out / "config.json").write_text(json.dumps({"method": method, "preset": cfg.name,
                                                     "config": dataclasses.asdict(cfg), "torch": torch.__version__,
                                                     "thermalbench": __version__, "processes": dist.world},
                                                    indent=2, sort_keys=True) + "\n")
    board = _board(out / "tensorboard", cfg) if dist.lead else None
    total = min(cfg.total_steps, max_steps) if max_steps is not None else cfg.total_steps
    new_log = not (out / "log.csv").exists()
    photos: list[float] = []
    validation: dict[str, float] = {}
    # one line per 10 s from the lead process (torchrun's other ranks print nothing)
    progress = Progress(f"train {method}", total, "step", enabled=dist.lead)
    with open(out / "log.csv" if dist.lead else os.devnull, "a", newline="") as fh:
        w = csv.writer(fh)
        if new_log:
            w.writerow(LOG_FIELDS)
        while step < total:
            tgt, srcs, K, loss_imgs = batches.draw(rng)
            auto_mask = cfg.auto_mask_after is not None and step >= cfg.auto_mask_after
            losses = step_loss(depth_model, pose_model, tgt, srcs, K, cfg, auto_mask=auto_mask, loss_images=loss_imgs)
            opt.zero_grad()
            scaler.scale(losses["loss"]).backward()
            scaler.step(opt)
            scaler.update()
            step += 1
            photos.append(float(losses["photo"].detach()))
            row = [step, *(f"{float(losses[k].detach()):.6f}" for k in ("loss", "photo", "geometry", "smooth")),
                   f"{time.perf_counter() - t0:.1f}", "", ""]
            if dist.lead and (step % cfg.val_every == 0 or step == total):
                validation = _validate(depth_net, ds, names, cfg, device)
                row[-2:] = [f"{validation.get('abs_rel', float('nan')):.4f}", f"{validation.get('a1', float('nan')):.4f}"]
            w.writerow(row)
            fh.flush()  # the log follows the run (tail -f)
            _to_board(board, losses, validation if row[-2] else {}, step)
            progress.update(step, loss=float(losses["loss"].detach()), photo=photos[-1],
                            **({"val_abs_rel": validation["abs_rel"]} if row[-2] and "abs_rel" in validation else {}))
            if dist.lead and (step % cfg.checkpoint_every == 0 or step == total):
                _checkpoint(ckpt_path, step, depth_net, pose_net, opt, cfg, frame_size, method)
    if board is not None:
        board.close()
    dist.finish()
    n_mean = max(1, min(20, len(photos) // 4))  # the first and last photometric losses: means of up to 20 steps
    return TrainResult(out, step, float(np.mean(photos[:n_mean])) if photos else float("nan"),
                       float(np.mean(photos[-n_mean:])) if photos else float("nan"), validation,
                       time.perf_counter() - t0)


def _to_board(board: Any, losses: dict[str, torch.Tensor], validation: dict[str, float], step: int) -> None:
    """The step's losses (and validation, when it ran) as TensorBoard scalars."""
    if board is None:
        return
    for k in ("loss", "photo", "geometry", "smooth"):
        board.add_scalar(f"train/{k}", float(losses[k].detach()), step)
    for k, x in validation.items():
        board.add_scalar(f"val/{k}", x, step)


__all__ = ["TrainResult", "pair_poses", "step_loss", "time_ordered_pose", "train_darkslam"]
