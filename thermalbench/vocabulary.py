"""ORB bag-of-words vocabularies in DBoW2's text format (the format ORB-SLAM2/3 load as ``ORBvoc.txt``),
built from a dataset's training frames: ``thermalbench build-vocabulary``.

The tree is DBoW2's: hierarchical k-majority clustering (k-medians under the Hamming distance, centres by
bitwise majority, k-means++ seeding) of ORB descriptors, ``levels`` deep with ``k`` children per node; a node
with at most ``k`` descriptors gets one leaf per distinct descriptor. Leaves are the words, weighted by
inverse document frequency ``ln(N / n_i)`` over the training frames (TF-IDF weighting, L1 scoring: the
official vocabulary's ``10 6 0 0`` header).

The text format: a header line ``k L scoring weighting``, then one node per line, parents before children,
``parent_id is_leaf b0 .. b31 weight`` (the 32 descriptor bytes as integers); node ids count from 1 in file
order, 0 is the root. :meth:`Vocabulary.load` checks a file against it and names the line that breaks it
(ORB-SLAM3 itself ends the process on a bad vocabulary).
"""

from __future__ import annotations

import logging
import math
import os
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import ConfigError, ThermalBenchError
from thermalbench.fileio import atomic_path

log = logging.getLogger(__name__)

DESCRIPTOR_BYTES = 32  # ORB: 256 bits
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)
CAMERAS = ("rgb", "thermal")


class VocabularyError(ThermalBenchError):
    """A vocabulary file that is not DBoW2 text, or a vocabulary that cannot be built."""


@dataclass(frozen=True)
class VocabularyConfig:
    """The settings of a vocabulary build (all recorded in the build's result)."""

    k: int = 10  # children per node
    levels: int = 6  # depth of the tree
    features: int = 1000  # ORB features per frame (ORB-SLAM3's usual nFeatures)
    frame_step: int = 5  # every frame_step-th training frame
    max_descriptors: int = 300_000  # a random subset beyond this many (clustering cost grows with it)
    iterations: int = 10  # k-majority iterations per node (fewer when the assignment settles)
    seed: int = 0
    camera: str = "rgb"

    def __post_init__(self) -> None:
        if not 2 <= self.k <= 20:
            raise ConfigError(f"vocabulary: k must be in [2, 20] (DBoW2's range), got {self.k}")
        if not 1 <= self.levels <= 10:
            raise ConfigError(f"vocabulary: levels must be in [1, 10] (DBoW2's range), got {self.levels}")
        if self.features < 1 or self.frame_step < 1 or self.max_descriptors < self.k or self.iterations < 1:
            raise ConfigError("vocabulary: features, frame_step, iterations >= 1 and max_descriptors >= k are required")
        if self.camera not in CAMERAS:
            raise ConfigError(f"vocabulary: camera must be one of {', '.join(CAMERAS)}, got {self.camera!r}")


def hamming(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int64]:
    """Hamming distances ``(N, M)`` between descriptors ``a (N, 32)`` and ``b (M, 32)``."""
    out = np.empty((len(a), len(b)), dtype=np.int64)
    for j in range(len(b)):
        out[:, j] = _POPCOUNT[np.bitwise_xor(a, b[j])].sum(axis=1, dtype=np.int64)
    return out


def majority(d: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The bitwise majority ``(32,)`` of descriptors ``(N, 32)`` (a bit is set when more than half are; DBoW2's
    centre of binary descriptors)."""
    bits = np.unpackbits(d, axis=1)
    return np.packbits(bits.sum(axis=0) * 2 > len(d))


def k_majority(d: NDArray[np.uint8], k: int, iterations: int, rng: np.random.Generator
               ) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Centres ``(k', 32)`` (``k' <= k``, empty clusters dropped) and each descriptor's cluster ``(N,)``."""
    first = int(rng.integers(len(d)))
    centres = [d[first]]
    dmin = hamming(d, d[first:first + 1])[:, 0].astype(np.float64)
    while len(centres) < k:  # k-means++ seeding: the next centre drawn with probability ~ distance^2
        w = dmin ** 2
        if w.sum() == 0:
            break  # fewer distinct descriptors than k
        nxt = int(rng.choice(len(d), p=w / w.sum()))
        centres.append(d[nxt])
        dmin = np.minimum(dmin, hamming(d, d[nxt:nxt + 1])[:, 0])
    c = np.array(centres, dtype=np.uint8)
    assign = np.argmin(hamming(d, c), axis=1)
    for _ in range(iterations):
        alive = [j for j in range(len(c)) if (assign == j).any()]
        c = np.array([majority(d[assign == j]) for j in alive], dtype=np.uint8)
        new = np.argmin(hamming(d, c), axis=1)
        if len(alive) == len(centres) and np.array_equal(new, assign):
            break
        assign, centres = new, list(c)
    keep = np.unique(assign)
    remap = np.full(len(c), -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    return c[keep], remap[assign]


@dataclass
class Vocabulary:
    """A DBoW2 vocabulary tree: node 0 is the root; ``parents``, ``leaf``, ``descriptors``, ``weights`` hold
    nodes ``1..n`` (index ``i`` is node ``i + 1``), in file (breadth-first) order."""

    k: int
    levels: int
    parents: NDArray[np.int64]
    leaf: NDArray[np.bool_]
    descriptors: NDArray[np.uint8]
    weights: NDArray[np.float64]
    scoring: int = 0  # L1 norm
    weighting: int = 0  # TF-IDF

    @property
    def words(self) -> int:
        return int(self.leaf.sum())

    def children(self) -> list[list[int]]:
        """Child node ids of every node id ``0..n``."""
        kids: list[list[int]] = [[] for _ in range(len(self.parents) + 1)]
        for i, p in enumerate(self.parents):
            kids[int(p)].append(i + 1)
        return kids

    def transform(self, d: NDArray[np.uint8]) -> NDArray[np.int64]:
        """The word (leaf node id) of each descriptor ``(N, 32)``: down the tree to the nearest child."""
        kids = self.children()
        node = np.zeros(len(d), dtype=np.int64)
        active = np.ones(len(d), dtype=bool)
        while active.any():
            for n in np.unique(node[active]):
                sel = np.flatnonzero(active & (node == n))
                ch = kids[int(n)]
                if not ch:
                    active[sel] = False
                    continue
                dist = hamming(d[sel], self.descriptors[np.array(ch) - 1])
                node[sel] = np.array(ch)[np.argmin(dist, axis=1)]
        return node

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write DBoW2 text atomically."""
        with atomic_path(Path(path)) as tmp, open(tmp, "w") as f:
            f.write(f"{self.k} {self.levels} {self.scoring} {self.weighting}\n")
            for p, lf, d, w in zip(self.parents, self.leaf, self.descriptors, self.weights):
                f.write(f"{int(p)} {int(lf)} {' '.join(map(str, d.tolist()))} {float(w):.6g}\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Vocabulary:
        """Read and check a DBoW2 text vocabulary.

        Raises:
            VocabularyError: unreadable, or a header or node line that breaks the format (names file and line).
        """
        path = Path(path)
        try:
            f = open(path, encoding="ascii")
        except OSError as exc:
            raise VocabularyError(f"{path}: cannot read the vocabulary: {exc.strerror}") from exc
        with f:
            try:
                header = f.readline().split()
                k, levels, scoring, weighting = cls._header(path, header)
                parents: list[int] = []
                leaf: list[bool] = []
                desc: list[list[int]] = []
                weights: list[float] = []
                for lineno, line in enumerate(f, start=2):
                    p, lf, d, w = cls._node(path, lineno, line.split(), len(parents))
                    parents.append(p)
                    leaf.append(lf)
                    desc.append(d)
                    weights.append(w)
            except UnicodeDecodeError as exc:
                raise VocabularyError(f"{path}: not a DBoW2 text vocabulary (binary content)") from exc
        if not parents:
            raise VocabularyError(f"{path}: not a DBoW2 text vocabulary: no nodes after the header")
        return cls(k, levels, np.array(parents, np.int64), np.array(leaf, bool), np.array(desc, np.uint8),
                   np.array(weights, np.float64), scoring, weighting)

    @staticmethod
    def _header(path: Path, tok: list[str]) -> tuple[int, int, int, int]:
        try:
            k, levels, scoring, weighting = (int(t) for t in tok)
        except ValueError:
            raise VocabularyError(f"{path}:1: not a DBoW2 text vocabulary: the header must be 'k L scoring "
                                  f"weighting', got {' '.join(tok)[:60]!r}") from None
        if not (0 <= k <= 20 and 1 <= levels <= 10 and 0 <= scoring <= 5 and 0 <= weighting <= 3):
            raise VocabularyError(f"{path}:1: header values out of DBoW2's range (k 0-20, L 1-10, scoring 0-5, "
                                  f"weighting 0-3): {' '.join(tok)}")
        return k, levels, scoring, weighting

    @staticmethod
    def _node(path: Path, lineno: int, tok: list[str], n_before: int
              ) -> tuple[int, bool, list[int], float]:
        if len(tok) != DESCRIPTOR_BYTES + 3:
            raise VocabularyError(f"{path}:{lineno}: a node line holds {DESCRIPTOR_BYTES + 3} fields "
                                  f"(parent, is_leaf, {DESCRIPTOR_BYTES} bytes, weight), got {len(tok)}")
        try:
            p, lf = int(tok[0]), int(tok[1])
            d = [int(t) for t in tok[2:-1]]
            w = float(tok[-1])
        except ValueError:
            raise VocabularyError(f"{path}:{lineno}: a field is not a number") from None
        if not 0 <= p <= n_before:
            raise VocabularyError(f"{path}:{lineno}: parent {p} is not a node before this one (ids 0..{n_before})")
        if lf not in (0, 1) or not all(0 <= b <= 255 for b in d) or not math.isfinite(w):
            raise VocabularyError(f"{path}:{lineno}: is_leaf must be 0/1, bytes 0-255, the weight finite")
        return p, bool(lf), d, w


def build(descriptors: Sequence[NDArray[np.uint8]], config: VocabularyConfig) -> Vocabulary:
    """The vocabulary tree of per-frame ORB descriptors (each ``(N_i, 32)`` uint8), with IDF weights over the
    frames.

    Raises:
        VocabularyError: fewer than ``k`` descriptors in all.
    """
    rng = np.random.default_rng(config.seed)
    all_d = np.concatenate([d for d in descriptors if len(d)]) if any(len(d) for d in descriptors) else \
        np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
    if len(all_d) < config.k:
        raise VocabularyError(f"only {len(all_d)} ORB descriptors in the training frames; {config.k} at least")
    if len(all_d) > config.max_descriptors:
        all_d = all_d[np.sort(rng.choice(len(all_d), config.max_descriptors, replace=False))]
    parents: list[int] = []
    centres: list[NDArray[np.uint8]] = []
    level_of: list[int] = []
    queue: deque[tuple[int, NDArray[np.int64], int]] = deque([(0, np.arange(len(all_d)), 0)])
    while queue:  # breadth first: a node's children get consecutive ids, parents come before children
        node, members, level = queue.popleft()
        d = all_d[members]
        if len(np.unique(d, axis=0)) <= config.k:
            groups = [np.flatnonzero((d == u).all(axis=1)) for u in np.unique(d, axis=0)]
            cs = [d[g[0]] for g in groups]
        else:
            c, assign = k_majority(d, config.k, config.iterations, rng)
            groups = [np.flatnonzero(assign == j) for j in range(len(c))]
            cs = list(c)
        for g, c_ in zip(groups, cs):
            parents.append(node)
            centres.append(c_)
            level_of.append(level + 1)
            if level + 1 < config.levels and len(g) > 1:
                queue.append((len(parents), members[g], level + 1))
    par = np.array(parents, np.int64)
    has_child = np.zeros(len(par) + 1, bool)
    has_child[par] = True
    voc = Vocabulary(config.k, config.levels, par, ~has_child[1:], np.array(centres, np.uint8),
                     np.zeros(len(par), np.float64))
    # IDF over the frames: ln(N / n_i), n_i the frames with a descriptor in word i (0 for unseen words)
    n_frames = sum(1 for d in descriptors if len(d))
    seen = np.zeros(len(par) + 1, np.int64)
    for d in descriptors:
        if len(d):
            seen[np.unique(voc.transform(d))] += 1
    idf = np.where(seen[1:] > 0, np.log(n_frames / np.maximum(seen[1:], 1)), 0.0)
    voc.weights = np.where(voc.leaf, idf, 0.0)
    return voc


def orb_descriptors(images: Iterable[NDArray[np.uint8]], features: int) -> list[NDArray[np.uint8]]:
    """ORB descriptors ``(N_i, 32)`` of each grey image (OpenCV's ORB with ORB-SLAM's 8 levels and 1.2 scale)."""
    orb = cv2.ORB.create(nfeatures=features, scaleFactor=1.2, nlevels=8, edgeThreshold=19, fastThreshold=20)
    out: list[NDArray[np.uint8]] = []
    for img in images:
        _, d = orb.detectAndCompute(img, None)
        out.append(np.zeros((0, DESCRIPTOR_BYTES), np.uint8) if d is None else np.asarray(d, dtype=np.uint8))
    return out


@dataclass(frozen=True)
class VocabularyResult:
    path: Path
    frames: int
    descriptors: int
    nodes: int
    words: int
    sequences: list[str]
    config: VocabularyConfig
    seconds: float

    def summary(self) -> str:
        return (f"{self.path}: {self.words} words ({self.nodes} nodes, k={self.config.k}, L={self.config.levels}) "
                f"from {self.descriptors} ORB descriptors of {self.frames} {self.config.camera} frames "
                f"({', '.join(self.sequences)}) in {self.seconds:.1f} s")

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "frames": self.frames, "descriptors": self.descriptors, "nodes": self.nodes,
                "words": self.words, "sequences": self.sequences, "config": asdict(self.config),
                "seconds": self.seconds}


def build_vocabulary(dataset: str | os.PathLike[str], out: str | os.PathLike[str], config: VocabularyConfig,
                     sequences: Sequence[str] = (), split: str | None = "train") -> VocabularyResult:
    """Build a vocabulary from the frames of ``camera`` of the chosen sequences (default: the train split) and
    write it to ``out`` as DBoW2 text.

    Raises:
        DatasetError: unknown sequence or split; VocabularyError: no frames of that camera, too few features.
    """
    import time

    from thermalbench.dataset import Dataset, select_sequences

    t0 = time.perf_counter()
    ds = Dataset(dataset)
    names = select_sequences(ds, sequences, None if sequences else split)
    kind = "rgb" if config.camera == "rgb" else "thermal/enhanced"

    def frames() -> Iterable[NDArray[np.uint8]]:
        for name in names:
            seq = ds.sequence(name)
            have = seq.frames_with(kind)
            if not have:
                raise VocabularyError(f"{seq.root}: no {config.camera} frames ({kind}/) to build a vocabulary from")
            for i in have[::config.frame_step]:
                if config.camera == "rgb":
                    rgb = seq.rgb(i)
                    if rgb is None:
                        raise VocabularyError(f"{seq.root}: rgb frame {i} vanished while reading")
                    yield np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), dtype=np.uint8)
                else:
                    yield seq.thermal_enhanced(i)

    desc = orb_descriptors(frames(), config.features)
    voc = build(desc, config)
    voc.save(out)
    res = VocabularyResult(Path(out), len(desc), int(sum(len(d) for d in desc)), len(voc.parents), voc.words, names,
                           config, time.perf_counter() - t0)
    log.info("%s", res.summary())
    return res


__all__ = ["CAMERAS", "Vocabulary", "VocabularyConfig", "VocabularyError", "VocabularyResult", "build",
           "build_vocabulary", "hamming", "k_majority", "majority", "orb_descriptors"]
