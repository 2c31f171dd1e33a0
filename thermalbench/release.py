"""``thermalbench release``: a dataset split into what participants get and what scoring keeps.

The **public** dataset holds every sequence outside the held-out split (``test``) complete, and of each held-out
sequence what a method may use: ``calib.yaml``, the thermal frames (raw and enhanced), the RGB frames, and a
``frames.csv`` without its ground-truth columns (:data:`thermalbench.dataset.GROUND_TRUTH_COLUMNS`). It has no
poses, depth maps or loop labels of those sequences, and no LiDAR sweeps, from which the depth and the fused poses
are derived, unless ``allow`` names ``lidar``. ``thermalbench validate`` works on it.

The **private** bundle holds, for each held-out sequence, what scoring reads: the whole ``frames.csv``,
``calib.yaml``, ``poses.tum``, ``loops.csv`` and ``depth/``. It is itself a dataset of those sequences, each with a
manifest (the sha256 of every file), so ``thermalbench verify GT`` checks it and ``thermalbench score SUBMISSION
--gt GT`` scores against it, with the same numbers as against the whole dataset.

Files are copied, never hard-linked: a file shared by the public and the private part (``calib.yaml``) is two files,
so an in-place write to the public copy cannot change the private bundle or the source. Both outputs are written under temporary names and renamed at the end: a failed release leaves
neither.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from thermalbench import __version__
from thermalbench.dataset import Dataset, FrameTable, Manifest, SequenceWriter, write_dataset_json
from thermalbench.errors import DatasetError, OutputError
from thermalbench.layout import SequenceLayout

log = logging.getLogger(__name__)

RELEASE_KEY = "release"  # manifest config key: {"part": "public" | "private", "split", "from", "withheld"}
ALLOWABLE = ("lidar",)  # what a track may let participants have of the held-out sequences
# of a held-out sequence, the public part: the files whose path starts with one of these
_PUBLIC_PREFIXES = (SequenceLayout.CALIB, "thermal/raw/", "thermal/enhanced/", "rgb/")
_PRIVATE_FILES = (SequenceLayout.FRAMES, SequenceLayout.CALIB, SequenceLayout.POSES, SequenceLayout.LOOPS)
_PRIVATE_PREFIXES = ("depth/",)


@dataclass
class ReleaseResult:
    public: Path
    private: Path
    held_out: list[str]
    complete: list[str]
    files: dict[str, int] = field(default_factory=dict)  # "public" / "private" -> files written

    def summary(self) -> str:
        return (f"released {self.public} ({len(self.complete)} sequences complete, {len(self.held_out)} held out: "
                f"{', '.join(self.held_out)}; {self.files.get('public', 0)} files) and the private ground truth "
                f"{self.private} ({self.files.get('private', 0)} files)")


def release_part(manifest: Manifest) -> str | None:
    """``public`` or ``private`` for a sequence of a release (its manifest says so), None for any other."""
    rec = manifest.config.get(RELEASE_KEY)
    return str(rec.get("part")) if isinstance(rec, dict) else None


def _check_outputs(src: Path, outs: Iterable[Path]) -> None:
    outs = list(outs)
    for out in outs:
        if out.exists():
            raise OutputError(f"{out}: exists; a release is written to a new folder")
        if out.resolve().is_relative_to(src.resolve()) or src.resolve().is_relative_to(out.resolve()):
            raise OutputError(f"{out}: inside the dataset {src} (or holding it); a release goes beside it")
    a, b = (o.resolve() for o in outs)
    if a == b or a.is_relative_to(b) or b.is_relative_to(a):
        raise OutputError(f"{outs[0]} and {outs[1]}: the public dataset and the private ground truth must be two "
                          "separate folders")


def _put(src: Path, dst: Path) -> None:
    """A copy, never a hard link: the public tree, the private bundle and the source are each their own files, so a
    write to one (a participant's edit of the public ``calib.yaml``) cannot change another. ``shutil.copy2`` uses the
    kernel's ``copy_file_range``, which file systems with reflinks (XFS, Btrfs) serve without copying the data."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src, dst)


def _copy_sequence(src: Path, dst: Path, m: Manifest, keep: Any, config: dict[str, Any], enu_origin: Any,
                   frames: FrameTable | None = None) -> int:
    """The files of the manifest ``m`` for which ``keep(rel)`` holds, from ``src`` to ``dst``, ``frames.csv``
    replaced by ``frames`` where given, and a manifest over what was written (the recording it came from kept).
    Returns the file count."""
    listed = m.files
    writer = SequenceWriter(dst, config=config, enu_origin=enu_origin)
    sources = m.data.get("sources")
    writer.source_records = sources if isinstance(sources, list) else []
    for rel, digest in listed.items():
        if keep(rel):
            _put(src / rel, dst / rel)
            writer.hashes[rel] = digest  # the source was verified: the same bytes
    if frames is not None:
        writer.frames(frames)
    return len(writer.finish().files)


def release(dataset: str | os.PathLike[str], public: str | os.PathLike[str], private: str | os.PathLike[str],
            split: str = "test", allow: Iterable[str] = ()) -> ReleaseResult:
    """Write the public dataset to ``public`` and the private ground truth of the ``split`` sequences to
    ``private`` (see the module's docstring).

    Raises:
        DatasetError: the dataset does not verify (every file against its manifest), has no ``split`` or an empty
            one, or is itself a release.
        OutputError: an output exists, lies inside the dataset, or the two are one folder.
        ConfigError: ``allow`` names something a track cannot allow.
    """
    from thermalbench.errors import ConfigError
    from thermalbench.verify import verify

    src = Path(dataset)
    pub, priv = Path(public), Path(private)
    allowed = set(allow)
    if allowed - set(ALLOWABLE):
        raise ConfigError(f"release: cannot allow {', '.join(sorted(allowed - set(ALLOWABLE)))}; a track may allow "
                          f"{', '.join(ALLOWABLE)}")
    ds = Dataset(src)
    if split not in ds.split or not ds.split[split]:
        raise DatasetError(f"{src}: no sequences in a split {split!r} to hold out (splits: "
                           f"{', '.join(f'{k} ({len(v)})' for k, v in ds.split.items()) or 'none'})")
    _check_outputs(src, (pub, priv))
    checked = verify(src)
    if not checked.ok:
        raise DatasetError(f"{src}: does not verify, so it cannot be released: {checked.problems[0]} "
                           f"({len(checked.problems)} problem(s); thermalbench verify {src} lists them)")
    for name in ds.sequences:
        if release_part(ds.sequence(name).manifest) is not None:
            raise DatasetError(f"{src / name}: already part of a release; release the whole dataset it came from")
    held = list(ds.split[split])
    withheld = [k for k in ("lidar",) if k not in allowed]
    tmp_pub, tmp_priv = (p.with_name(f".{p.name}.{os.getpid()}.partial") for p in (pub, priv))
    res = ReleaseResult(pub, priv, held, [n for n in ds.sequences if n not in held], {"public": 0, "private": 0})
    try:
        for name in ds.sequences:
            seq = ds.sequence(name)
            m = seq.manifest
            if name not in held:
                res.files["public"] += _copy_sequence(seq.root, tmp_pub / name, m, lambda rel: True, m.config,
                                                      m.enu_origin)
                continue
            record = {"part": "public", "split": split, "from": src.name, "withheld": withheld,
                      "tool_version": __version__}
            prefixes = _PUBLIC_PREFIXES + (("lidar/",) if "lidar" in allowed else ())
            public_frames = seq.frames.without_ground_truth(drop=() if "lidar" in allowed else ("lidar_stamp_ns",))
            res.files["public"] += _copy_sequence(
                seq.root, tmp_pub / name, m, lambda rel, p=prefixes: rel.startswith(p),
                {RELEASE_KEY: record}, None, public_frames)
            res.files["private"] += _copy_sequence(
                seq.root, tmp_priv / name, m,
                lambda rel: rel in _PRIVATE_FILES or rel.startswith(_PRIVATE_PREFIXES),
                m.config | {RELEASE_KEY: record | {"part": "private"}}, m.enu_origin)
        name = str(ds.meta.get("name") or src.name)
        write_dataset_json(tmp_pub, list(ds.sequences), ds.split, name=name)
        write_dataset_json(tmp_priv, held, {split: held}, name=f"{name}-{split}-ground-truth")
        tmp_priv.rename(priv)
        tmp_pub.rename(pub)
    except BaseException:
        shutil.rmtree(tmp_pub, ignore_errors=True)
        shutil.rmtree(tmp_priv, ignore_errors=True)
        if priv.exists() and not pub.exists():  # renamed one, then failed: leave neither
            shutil.rmtree(priv, ignore_errors=True)
        raise
    log.info("%s", res.summary())
    return res


__all__ = ["ALLOWABLE", "RELEASE_KEY", "ReleaseResult", "release", "release_part"]
