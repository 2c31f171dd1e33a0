"""``thermalbench verify``: re-check a dataset's checksums and internal consistency."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from thermalbench.dataset import FRAME_COLUMNS, GROUND_TRUTH_COLUMNS, Dataset, Sequence
from thermalbench.errors import ThermalBenchError
from thermalbench.fileio import sha256_file
from thermalbench.layout import SequenceLayout
from thermalbench.progress import plural
from thermalbench.release import release_part


@dataclass
class VerifyResult:
    """Problems found, each naming the file and what is wrong (empty: the dataset is sound)."""

    root: Path
    sequences: list[str]
    problems: list[str] = field(default_factory=list)
    files_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        head = (f"{self.root}: OK ({plural(len(self.sequences), 'sequence')}, {plural(self.files_checked, 'file')} "
                "checked)" if self.ok else f"{self.root}: {plural(len(self.problems), 'problem')}")
        return "\n".join([head] + [f"  {p}" for p in self.problems[:200]])


def verify(root: str | os.PathLike[str]) -> VerifyResult:
    """Check every sequence: manifest present, every listed file present with its sha256, no
    unlisted files and no temporary files of an interrupted write, a thermal frame pair for
    every row, poses for exactly the valid rows."""
    ds = Dataset(root)
    res = VerifyResult(Path(root), list(ds.sequences))
    for name in ds.sequences:
        try:
            _verify_sequence(ds.sequence(name), res)
        except ThermalBenchError as exc:
            res.problems.append(f"{name}: {exc}")
    return res


def _verify_sequence(seq: Sequence, res: VerifyResult) -> None:
    manifest = seq.manifest  # raises when missing: the sequence is incomplete
    listed = manifest.files
    for rel, digest in listed.items():
        path = seq.root / rel
        if not path.is_file():
            res.problems.append(f"{path}: listed in the manifest but missing")
        elif sha256_file(path) != digest:
            res.problems.append(f"{path}: checksum differs from the manifest")
        res.files_checked += 1
    for path in seq.root.rglob("*"):
        rel = path.relative_to(seq.root).as_posix()
        if not path.is_file():
            continue
        if path.name.endswith(".partial"):
            res.problems.append(f"{path}: temporary file of an interrupted write (resume the ingest or delete it)")
        elif rel != SequenceLayout.MANIFEST and not path.name.startswith(".") and rel not in listed:
            res.problems.append(f"{path}: not listed in the manifest")
    part = release_part(manifest)  # a release's held-out sequence: public (no ground truth) or private (no frames)
    n = len(seq)
    for i in range(n if part != "private" else 0):
        for kind in SequenceLayout.THERMAL:
            if SequenceLayout.rel(kind, i) not in listed:
                res.problems.append(f"{SequenceLayout.path(seq.root, kind, i)}: frame {i} has no file")
    if part == "public":
        _ = seq.calib
        return
    if seq.frames.public:  # no ground-truth column, yet the manifest says it is no public release's sequence
        res.problems.append(f"{seq.root / SequenceLayout.FRAMES}: missing column(s) "
                            f"{', '.join(c for c in FRAME_COLUMNS if c in GROUND_TRUTH_COLUMNS)}; only a public "
                            "release's held-out sequence lacks them, and this sequence's manifest records no release")
        return
    valid = seq.frames["pose_valid"]
    traj = seq.poses()
    if len(traj) != int(valid.sum()):
        res.problems.append(f"{seq.root / 'poses.tum'}: {len(traj)} poses for {int(valid.sum())} valid frames")
    elif len(traj) and (traj.stamps_ns != seq.stamps_ns[valid]).any():
        res.problems.append(f"{seq.root / 'poses.tum'}: stamps differ from the valid frames' thermal_stamp_ns")
    _ = seq.calib
