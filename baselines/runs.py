"""What every runnable method does first: check the submission folder and open the sequence."""

from __future__ import annotations

from pathlib import Path

from thermalbench.dataset import Dataset, Sequence
from thermalbench.errors import DatasetError


def open_run(dataset: str | Path, sequence: str, out: str | Path) -> tuple[Sequence, Path]:
    """The sequence ``dataset/sequence`` and the submission folder ``out`` (absent or empty).

    Raises:
        DatasetError: an existing non-empty ``out``, an unknown sequence (the known ones are named).
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: exists and is not empty")
    ds = Dataset(dataset)
    if sequence not in ds.sequences:
        raise DatasetError(f"{ds.root}: no sequence {sequence!r}; it has {', '.join(ds.sequences)}")
    return ds.sequence(sequence), out
