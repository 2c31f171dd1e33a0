"""The one way a method writes a submission (format v1, docs/submission-format.md), beside the validator
that reads it back.

A :class:`SubmissionWriter` writes into a hidden folder beside ``out`` and renames it onto ``out`` in
:meth:`~SubmissionWriter.commit`, after ``meta.yaml`` and ``run.json``; a run that fails leaves no
submission behind (the hidden folder is removed). Per sequence a :class:`SubmissionSequence` writes the
trajectory (TUM), depth maps (float32 metres, ``.npy``) and loop detections (``query,match,score``), and
refuses a task the method did not declare, a sequence it was not given, or values the validator would
refuse.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from thermalbench.errors import SubmissionError
from thermalbench.fileio import atomic_write_text
from thermalbench.geometry import write_tum
from thermalbench.harness.meta import TASKS, SubmissionMeta
from thermalbench.layout import SubmissionLayout


class SubmissionSequence:
    """What a method writes for one sequence of ``frames`` frames."""

    def __init__(self, root: Path, name: str, frames: int, tasks: frozenset[str]) -> None:
        self._root, self.name, self.frames, self._tasks = root, name, frames, tasks
        self.written: set[str] = set()
        self.depth_maps = 0

    def _task(self, task: str) -> None:
        if task not in self._tasks:
            raise SubmissionError(f"sequence {self.name}: the method declared the tasks {', '.join(sorted(self._tasks))}, "
                                  f"not {task}")
        self.written.add(task)

    def trajectory(self, stamps_ns: ArrayLike, poses: ArrayLike) -> None:
        """Poses ``T_world_cam (N, 4, 4)`` at frame stamps ``(N,)`` int64 ns, as ``trajectories/<seq>.tum``.

        Raises:
            SubmissionError: shapes that disagree, more poses than frames, non-finite values, a second call.
        """
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        P = np.asarray(poses, dtype=np.float64)
        if P.ndim != 3 or P.shape[1:] != (4, 4) or stamps.shape != (len(P),):
            raise SubmissionError(f"sequence {self.name}: a trajectory is stamps (N,) and poses (N, 4, 4), got "
                                  f"{stamps.shape} and {P.shape}")
        if len(P) > self.frames:
            raise SubmissionError(f"sequence {self.name}: {len(P)} poses for {self.frames} frames")
        if not np.isfinite(P).all():
            raise SubmissionError(f"sequence {self.name}: the trajectory holds NaN or infinite values")
        if "trajectory" in self.written:
            raise SubmissionError(f"sequence {self.name}: the trajectory was written already")
        self._task("trajectory")
        write_tum(self._root / SubmissionLayout.trajectory(self.name), stamps, P)

    def depth(self, index: int, depth_m: NDArray[np.floating[Any]]) -> None:
        """Frame ``index``'s depth ``(H, W)`` in metres (0: no prediction) as ``depth/<seq>/<index:06d>.npy``.

        Raises:
            SubmissionError: an index outside the sequence, not a 2-D array, NaN, infinite or negative values.
        """
        d = np.asarray(depth_m, dtype=np.float32)
        if not 0 <= index < self.frames:
            raise SubmissionError(f"sequence {self.name}: depth for frame {index}, outside 0..{self.frames - 1}")
        if d.ndim != 2:
            raise SubmissionError(f"sequence {self.name}: a depth map is (H, W), got {d.shape}")
        if not np.isfinite(d).all() or (d < 0).any():
            raise SubmissionError(f"sequence {self.name}: frame {index}'s depth holds NaN, infinite or negative values "
                                  "(0 means no prediction)")
        self._task("depth")
        path = self._root / SubmissionLayout.depth(self.name, index, ".npy")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, d)
        self.depth_maps += 1

    def loops(self, detections: Iterable[tuple[int, int, float]]) -> None:
        """Loop detections ``(query, match, score)``, match earlier than query, as ``loops/<seq>.csv``
        (an empty list is written too: the method searched and found none).

        Raises:
            SubmissionError: a frame outside the sequence, a match not before its query, a score not finite.
        """
        rows = ["query,match,score"]
        for q, m, s in detections:
            if not (0 <= m < q < self.frames) or not np.isfinite(s):
                raise SubmissionError(f"sequence {self.name}: loop detection ({q}, {m}, {s}) needs "
                                      f"0 <= match < query < {self.frames} and a finite score")
            rows.append(f"{int(q)},{int(m)},{float(s):.6f}")
        self._task("loops")
        atomic_write_text(self._root / SubmissionLayout.loops(self.name), "\n".join(rows) + "\n")


class SubmissionWriter:
    """A submission folder ``out`` (absent or empty) for a method that writes ``tasks``.

    Use as a context manager: leaving the block by an exception removes what was written.

    Raises:
        SubmissionError: ``out`` exists and is not empty, an unknown task.
    """

    def __init__(self, out: str | Path, tasks: Iterable[str]) -> None:
        self.out = Path(out)
        self.tasks = frozenset(tasks)
        unknown = sorted(self.tasks - set(TASKS))
        if unknown:
            raise SubmissionError(f"unknown task(s) {', '.join(unknown)}; tasks: {', '.join(TASKS)}")
        if self.out.exists() and (not self.out.is_dir() or any(self.out.iterdir())):
            raise SubmissionError(f"{self.out}: exists and is not empty")
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._work = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=self.out.parent))
        self.sequences: dict[str, SubmissionSequence] = {}

    def sequence(self, name: str, frames: int) -> SubmissionSequence:
        """The writer of sequence ``name`` (``frames`` frames); one per sequence.

        Raises:
            SubmissionError: the sequence was opened already.
        """
        if name in self.sequences:
            raise SubmissionError(f"sequence {name}: written already in this submission")
        self.sequences[name] = w = SubmissionSequence(self._work, name, frames, self.tasks)
        return w

    def commit(self, meta: SubmissionMeta, run: Mapping[str, Any]) -> Path:
        """Write ``meta.yaml`` and ``run.json`` (what made the submission) and move the folder onto ``out``.

        Raises:
            SubmissionError: nothing was written.
        """
        if not any(w.written for w in self.sequences.values()):
            raise SubmissionError(f"{self.out}: the method wrote nothing")
        atomic_write_text(self._work / SubmissionLayout.META, yaml.safe_dump(meta.to_dict(), sort_keys=True))
        atomic_write_text(self._work / SubmissionLayout.RUN, json.dumps(run, indent=2, sort_keys=True, default=str) + "\n")
        if self.out.exists():
            self.out.rmdir()  # empty (checked when opened)
        os.replace(self._work, self.out)
        return self.out

    def abort(self) -> None:
        """Remove what was written (nothing reaches ``out``)."""
        shutil.rmtree(self._work, ignore_errors=True)

    def __enter__(self) -> SubmissionWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._work.exists():  # not committed
            self.abort()


__all__ = ["SubmissionSequence", "SubmissionWriter"]
