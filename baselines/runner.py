"""Running and training any registered method: ``thermalbench run`` and ``thermalbench train`` call these.

:func:`run_method` opens a :class:`~thermalbench.harness.writer.SubmissionWriter`, calls the method's
``prepare`` once and ``run`` per sequence (timed), and commits ``meta.yaml`` (from the method's declared
inputs, with the measured frames/s and peak RSS) and ``run.json`` (the method, its resolved config, the
weights' sha256, per-sequence frames and seconds, the code versions). :func:`train_method` checks the
options against what the method takes and trains it.
"""

from __future__ import annotations

import dataclasses
import logging
import platform
import resource
import time
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from baselines.method import ExportOptions, ExportReport, Method, TrainOptions, TrainReport
from thermalbench import __version__
from thermalbench.dataset import Dataset, select_sequences
from thermalbench.errors import ConfigError
from thermalbench.fileio import sha256_file
from thermalbench.harness.meta import INPUT_KINDS, SubmissionMeta
from thermalbench.harness.writer import SubmissionWriter
from thermalbench.progress import Progress

log = logging.getLogger(__name__)


@dataclass
class RunReport:
    """What :func:`run_method` wrote."""

    submission: Path
    method: str
    frames: dict[str, int]
    seconds: dict[str, float]
    written: dict[str, list[str]]
    peak_rss_mb: float
    fps: float
    notes: list[str] = field(default_factory=list)
    measured: bool = True  # False: the method's speed means nothing (a floor)

    def summary(self) -> str:
        seqs = ", ".join(f"{k} ({self.frames[k]} frames: {', '.join(self.written[k]) or 'nothing'})" for k in self.frames)
        speed = f"; {self.fps:.1f} frames/s, peak RSS {self.peak_rss_mb:.0f} MiB" if self.measured else ""
        return f"wrote {self.submission}: {self.method} on {seqs}{speed}" + "".join(f"; {n}" for n in self.notes)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def run_method(method: Method, dataset: str | Path | Dataset, out: str | Path, *, sequences: Seq[str] = (),
               split: str | None = None, preset: str | None = None) -> RunReport:
    """Run ``method`` on the chosen sequences of ``dataset`` into the submission folder ``out``.

    Raises:
        DatasetError: unknown sequence or split; SubmissionError: ``out`` exists and is not empty, the method
            wrote a task it did not declare or nothing at all; ConfigError: the method's own errors.
    """
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    names = select_sequences(ds, sequences, split)
    with SubmissionWriter(out, method.tasks) as writer:
        method.prepare()
        frames: dict[str, int] = {}
        seconds: dict[str, float] = {}
        for name in names:
            seq = ds.sequence(name)
            progress = Progress(f"run {method.name} on {name}", len(seq), "frame")
            furthest = [0]

            def on_frame(index: int, progress: Progress = progress, furthest: list[int] = furthest) -> None:
                furthest[0] = max(furthest[0], index + 1)  # frames read ahead or twice count once
                if furthest[0] < progress.total:
                    progress.update(furthest[0])

            seq.watch(on_frame)
            t0 = time.perf_counter()
            method.run(seq, writer.sequence(name, len(seq)))
            seconds[name] = time.perf_counter() - t0
            seq.watch(None)
            progress.update(len(seq))
            frames[name] = len(seq)
            log.info("%s on %s: %d frames in %.1f s", method.name, name, len(seq), seconds[name])
        total_s = sum(seconds.values())
        fps = sum(frames.values()) / total_s if total_s > 0 else 0.0
        rss = _peak_rss_mb()
        measured = method.measures_efficiency and fps > 0
        meta = SubmissionMeta(
            method=method.run_display_name(), version=__version__, authors=("thermalbench",),
            inputs={k: k in method.run_inputs() for k in INPUT_KINDS}, description=method.describe(),
            hardware=method.hardware() if measured else None, fps=round(fps, 3) if measured else None,
            memory_mb=round(rss, 1) if measured else None, efficiency_measured=True if measured else None,
            resolution=method.input_resolution() if measured else None,
            precision=method.precision() if measured else None)
        weights = {str(p): sha256_file(p) for p in method.weight_files()}
        run = {"method": method.name, "preset": preset, "config": dataclasses.asdict(method.config),
               "weights_sha256": weights, "sequences": {n: {"frames": frames[n], "seconds": round(seconds[n], 3)}
                                                        | method.sequence_record(n) for n in names},
               "fps": round(fps, 3), "peak_rss_mb": round(rss, 1), "hardware": method.hardware(),
               "thermalbench": __version__, "python": platform.python_version(), "dataset": str(ds.root)}
        written = {n: sorted(writer.sequences[n].written) for n in names}
        writer.commit(meta, run)
    return RunReport(Path(out), method.name, frames, seconds, written, rss, fps, method.notes(), measured)


def train_method(cls: type[Method], dataset: str | Path | Dataset, run_dir: str | Path, config: Any,
                 options: TrainOptions) -> TrainReport:
    """Train ``cls`` with ``config`` into ``run_dir``.

    Raises:
        ConfigError: the method is not trainable, or ``options.resume`` for one that cannot resume;
            the method's own errors.
    """
    if not cls.trainable():
        raise ConfigError(f"{cls.name} is not trainable")
    if options.resume and not cls.resumable:
        raise ConfigError(f"{cls.name} does not resume an interrupted training (--resume); train it anew")
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    return cls.train(ds, Path(run_dir), config, options)


def export_method(cls: type[Method], weights: str | Path, out: str | Path, options: ExportOptions) -> ExportReport:
    """Export the networks of ``cls``'s training run ``weights`` into the model folder ``out``.

    Raises:
        ConfigError: the method has no networks to export; the method's own errors.
    """
    if not cls.exportable():
        raise ConfigError(f"{cls.name} has no networks to export")
    return cls.export(str(weights), Path(out), options)


__all__ = ["RunReport", "export_method", "run_method", "train_method"]
