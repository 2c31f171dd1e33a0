"""Training LoopNet (Siamese ResNet18 embedding, contrastive loss) on pairs labelled from ground-truth poses.

Pairs (from each training sequence's ``poses.tum``): **positives** are frames at most ``pos_radius_m``
apart (revisits at least ``min_separation_frames`` apart when the sequence has them, else neighbours in
time); **negatives** are at least ``neg_radius_m`` apart. Augmentation as the paper: the second image of a
positive gets a random brightness and contrast change; a negative's second image gets a patch of the first
pasted in, so shared content alone cannot make two places look alike. Loss: Hadsell's contrastive loss
with ``margin`` (``baselines.nn.losses.contrastive_loss``) on L2-normalised embeddings.

Writes ``RUN_DIR/loopnet.pt`` (the state dict with the method's name and its input spec; DarkSLAM's
``loop_weights`` and ``thermalbench run loopnet --weights`` take the folder),
``config.json`` and ``log.csv``.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from baselines.darkslam.config import LoopTrainConfig, TrainConfig
from baselines.darkslam.frames import Triplets
from baselines.darkslam.models import LoopNet
from baselines.method import InputSpec
from baselines.nn.losses import contrastive_loss
from thermalbench.dataset import Dataset, train_sequences
from thermalbench.errors import DatasetError
from thermalbench.progress import Progress


def _pairs(positions: np.ndarray, cfg: LoopTrainConfig) -> tuple[np.ndarray, np.ndarray]:
    tree = cKDTree(positions[:, :2])
    close = tree.query_pairs(cfg.pos_radius_m, output_type="ndarray")
    revisit = close[np.abs(close[:, 1] - close[:, 0]) >= cfg.min_separation_frames]
    pos = revisit if len(revisit) else close[np.abs(close[:, 1] - close[:, 0]) >= 3]
    return pos, positions


@dataclass
class LoopTrainResult:
    run_dir: Path
    steps: int
    first_loss: float
    last_loss: float
    positives: int

    def summary(self) -> str:
        return (f"trained LoopNet {self.steps} steps on {self.positives} positive pairs -> {self.run_dir}/loopnet.pt "
                f"(contrastive loss {self.first_loss:.4f} -> {self.last_loss:.4f})")


def train_loopnet(dataset: str | Path | Dataset, cfg: LoopTrainConfig, out: str | Path, *,
                  max_steps: int | None = None, device: str = "cpu") -> LoopTrainResult:
    """Train LoopNet with ``cfg`` from the dataset's train split (every sequence when it has none).

    Raises:
        DatasetError: no positive pairs, or an existing run.
    """
    out = Path(out)
    if (out / "loopnet.pt").exists():
        raise DatasetError(f"{out}: holds a LoopNet run already; choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    names = train_sequences(ds)
    img_cfg = TrainConfig(height=cfg.height, width=cfg.width, sources=(1,))
    seqs = []
    for n in names:
        seq = ds.sequence(n)
        idx = np.flatnonzero(seq.frames["pose_valid"])
        pos_pairs, positions = _pairs(seq.poses().positions, cfg)
        if len(pos_pairs):
            seqs.append((Triplets(seq, img_cfg), idx, pos_pairs, positions))
    if not seqs:
        raise DatasetError(f"{ds.root}: no positive pairs within {cfg.pos_radius_m} m in {', '.join(names)}")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = LoopNet(1).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    steps = min(cfg.steps, max_steps) if max_steps is not None else cfg.steps
    losses: list[float] = []
    t0 = time.perf_counter()
    progress = Progress("train loopnet", steps, "step")
    with open(out / "log.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "loss", "seconds"])
        for step in range(1, steps + 1):
            a_list, b_list, y = [], [], []
            for k in range(cfg.batch):
                data, idx, pos_pairs, positions = seqs[int(rng.integers(len(seqs)))]
                if k % 2 == 0:  # positive: a revisit, the second view with a brightness / contrast change
                    i, j = pos_pairs[int(rng.integers(len(pos_pairs)))]
                    a, b = data.frame(int(idx[i])), data.frame(int(idx[j]))
                    b = np.clip(b * rng.uniform(0.7, 1.3) + rng.uniform(-0.15, 0.15), 0, 1).astype(np.float32)
                    y.append(0)
                else:  # negative: a distant place, with a patch of the first pasted in
                    i = int(rng.integers(len(idx)))
                    far = np.flatnonzero(np.linalg.norm(positions[:, :2] - positions[i, :2], axis=1) > cfg.neg_radius_m)
                    j = int(far[rng.integers(len(far))]) if len(far) else (i + len(idx) // 2) % len(idx)
                    a, b = data.frame(int(idx[i])), data.frame(int(idx[j])).copy()
                    ph, pw = cfg.height // 4, cfg.width // 4
                    y0, x0 = int(rng.integers(0, cfg.height - ph)), int(rng.integers(0, cfg.width - pw))
                    b[:, y0:y0 + ph, x0:x0 + pw] = a[:, y0:y0 + ph, x0:x0 + pw]
                    y.append(1)
                a_list.append(a)
                b_list.append(b)
            ea = net(torch.from_numpy(np.stack(a_list)).to(device))
            eb = net(torch.from_numpy(np.stack(b_list)).to(device))
            loss = contrastive_loss(ea, eb, torch.tensor(y, device=device), cfg.margin)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            w.writerow([step, f"{losses[-1]:.6f}", f"{time.perf_counter() - t0:.1f}"])
            progress.update(step, loss=losses[-1])
    # what DarkSLAM's SLAM run and ``run loopnet`` check: the method, and the frames it was trained on
    spec = InputSpec(cfg.width, cfg.height, 1, 0.0, 1.0, img_cfg.undistort, {"loopnet": "resnet18", "dim": 256})
    tmp = out / f".loopnet.{os.getpid()}.partial"
    torch.save({"method": "loopnet", "state_dict": net.state_dict(), "input_spec": spec.to_dict(),
                "config": dataclasses.asdict(cfg)}, tmp)
    os.replace(tmp, out / "loopnet.pt")
    (out / "config.json").write_text(json.dumps({"method": "loopnet", "preset": cfg.name, "config": dataclasses.asdict(cfg),
                                                 "torch": torch.__version__}, indent=2, sort_keys=True) + "\n")
    k = max(1, min(20, len(losses) // 4))
    return LoopTrainResult(out, steps, float(np.mean(losses[:k])), float(np.mean(losses[-k:])),
                           int(sum(len(s[2]) for s in seqs)))
