"""``thermalbench calibrate-loops``: the paper's "dynamic threshold adjustment" as a reproducible step.

A loop detector (a method with ``embed_keyframes(sequence) -> (keyframes (K,), embeddings (K, D))``) embeds
the keyframes of calibration sequences; :func:`baselines.slam.loopsearch.calibrate_threshold` finds the
lowest cosine threshold at which no sequence yields a false loop against its ground-truth positions. The
threshold is then frozen for the test sequences (``--out`` writes ``threshold: T`` as a config file that
``thermalbench run --config`` takes). Calibration reads ground truth, so a sequence of the dataset's test
split is refused.
"""

from __future__ import annotations

from collections.abc import Sequence as Seq
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from baselines.method import Method
from thermalbench import __version__
from thermalbench.dataset import Dataset, Sequence
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.fileio import atomic_write_text
from thermalbench.harness.config import DEFAULT_CONFIG, load_benchmark_config


@runtime_checkable
class LoopEmbedder(Protocol):
    """A method whose keyframe embeddings a loop threshold can be calibrated on."""

    def embed_keyframes(self, sequence: Sequence) -> tuple[NDArray[np.int64], NDArray[np.float64]]: ...


@dataclass
class LoopCalibration:
    method: str
    threshold: float
    true_loops: int
    sequences: list[str]

    def summary(self) -> str:
        return (f"loop threshold {self.threshold:.4f} for {self.method} (on {', '.join(self.sequences)}: "
                f"{self.true_loops} true loops, no false one)")

    def write(self, path: Path) -> None:
        """``threshold: T`` with a comment saying where it came from, atomically."""
        atomic_write_text(path, f"# calibrated by thermalbench {__version__} calibrate-loops {self.method} on "
                                f"{', '.join(self.sequences)}: {self.true_loops} true loops, no false one\n"
                                f"threshold: {self.threshold!r}\n")


def ground_truth_positions(seq: Sequence) -> NDArray[np.float64]:
    """Every frame's ground-truth position ``(N, 3)``, NaN where there is none (GNSS outages)."""
    pos = np.full((len(seq), 3), np.nan)
    pos[np.flatnonzero(seq.frames["pose_valid"])] = seq.poses().positions
    return pos


def calibrate_loops(method: Method, dataset: str | Path | Dataset, sequences: Seq[str]) -> LoopCalibration:
    """Calibrate ``method``'s loop threshold on ``sequences`` of ``dataset``.

    Raises:
        ConfigError: the method embeds no keyframes; DatasetError: an unknown sequence, or one of the test split.
    """
    from baselines.slam.loopsearch import LoopSearchConfig, calibrate_threshold

    if not isinstance(method, LoopEmbedder):
        raise ConfigError(f"{method.name} detects no loops from keyframe embeddings; calibrate-loops needs one that does")
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    test = set(ds.split.get("test", []))
    for name in sequences:
        if name not in ds.sequences:
            raise DatasetError(f"{ds.root}: no sequence {name!r}; it has {', '.join(ds.sequences)}")
        if name in test:
            raise DatasetError(f"{ds.root}: {name} is a test sequence; calibration reads ground truth, so it "
                               "takes training or validation sequences only")
    method.prepare()
    data = []
    for name in sequences:
        seq = ds.sequence(name)
        keys, emb = method.embed_keyframes(seq)
        data.append((keys, emb, ground_truth_positions(seq)))
    protocol = load_benchmark_config(DEFAULT_CONFIG).loops  # what the benchmark counts as a true loop
    threshold, found = calibrate_threshold(data, LoopSearchConfig.from_protocol(protocol), protocol)
    return LoopCalibration(method.name, threshold, found, list(sequences))


__all__ = ["LoopCalibration", "LoopEmbedder", "calibrate_loops", "ground_truth_positions"]
