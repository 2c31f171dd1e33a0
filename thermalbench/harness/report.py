"""The score report: one typed record of a scored submission, written as the score JSON
(docs/submission-format.md) and read back by the results database, the leaderboard and the plots.

Per task and sequence it holds the metrics dataclasses of :mod:`thermalbench.metrics`
(:class:`TrajectoryScore` adds the aligned track for plots, :class:`DepthScore` the completeness).
:meth:`ScoreReport.to_json` writes ``"format": "thermalbench-score"`` and ``"format_version"``;
:meth:`ScoreReport.from_json` reads that version and refuses others by name.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, TypeVar

from thermalbench.errors import ConfigError, SubmissionError
from thermalbench.harness.meta import SubmissionMeta
from thermalbench.metrics.depth import DepthMetrics
from thermalbench.metrics.loops import LoopMetrics
from thermalbench.metrics.trajectory import TrajectoryMetrics

SCORE_FORMAT = "thermalbench-score"
SCORE_VERSION = 1
TASKS = ("trajectory", "depth", "loops")


@dataclass
class TrajectoryScore(TrajectoryMetrics):
    """A sequence's trajectory metrics and the aligned track ``{"gt": [[x, y, z]...], "est": ...}`` (thinned)."""

    track: dict[str, list[list[float]]] = field(default_factory=dict)


@dataclass
class UntrackedTrajectory:
    """A sequence whose estimate pairs fewer than 3 poses with the ground truth (a method that never
    initialised, or lost every frame): no ATE or RPE, its completeness, and why. The leaderboard shows "-"."""

    failed: str
    estimated_poses: int
    matched_poses: int
    completeness: float


@dataclass
class DepthScore(DepthMetrics):
    """A sequence's depth metrics and the share of its ground-truth frames that had a prediction."""

    completeness: float = 1.0


@dataclass(frozen=True)
class Efficiency:
    """Speed and memory as the submission's meta says, and what they were measured at."""

    fps: float | None = None
    memory_mb: float | None = None
    hardware: str | None = None
    resolution: str | None = None  # the method's input, "WIDTHxHEIGHT"
    precision: str | None = None  # float32, bfloat16, ...
    source: str = "declared"  # measured (by the run that wrote the submission), declared, reported
    mode: str | None = None

    @classmethod
    def of(cls, meta: SubmissionMeta) -> Efficiency:
        return cls(meta.fps, meta.memory_mb, meta.hardware, meta.resolution, meta.precision,
                   "measured" if meta.efficiency_measured else "declared")


T = TypeVar("T")


def _entry(cls: type[T], data: object, where: str) -> T:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping")
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    try:
        return cls(**{k: v for k, v in data.items() if k in names})
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


@dataclass
class ScoreReport:
    """A scored submission: what was scored with which benchmark config, metric and tool versions, on which
    dataset, and the numbers per task and sequence with their averages."""

    benchmark_config: str
    metric_version: str
    tool_version: str
    dataset: str
    scored_at: str
    meta: SubmissionMeta
    sha256: str
    config: dict[str, Any]
    tasks: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    trajectory: dict[str, TrajectoryScore] = field(default_factory=dict)
    depth: dict[str, DepthScore] = field(default_factory=dict)
    loops: dict[str, LoopMetrics] = field(default_factory=dict)
    average: dict[str, dict[str, float | None]] = field(default_factory=dict)
    efficiency: Efficiency = field(default_factory=Efficiency)
    untracked: dict[str, UntrackedTrajectory] = field(default_factory=dict)

    def per_sequence(self, task: str) -> dict[str, dict[str, Any]]:
        """``task``'s values by sequence, as plain mappings (what tables and the database store); the
        trajectory's include the untracked sequences (``failed``, no ATE)."""
        scores: dict[str, Any] = getattr(self, task)
        out = {s: dataclasses.asdict(m) for s, m in scores.items()}
        if task == "trajectory":
            out |= {s: dataclasses.asdict(u) for s, u in self.untracked.items()}
        return dict(sorted(out.items()))

    def to_json(self) -> dict[str, Any]:
        return {"format": SCORE_FORMAT, "format_version": SCORE_VERSION, "benchmark_config": self.benchmark_config,
                "metric_version": self.metric_version, "tool_version": self.tool_version, "dataset": self.dataset,
                "scored_at": self.scored_at,
                "submission": {"meta": self.meta.to_dict(), "sha256": self.sha256, "tasks": list(self.tasks),
                               "warnings": list(self.warnings)},
                "config": self.config, "efficiency": dataclasses.asdict(self.efficiency),
                **{t: self.per_sequence(t) for t in TASKS}, "average": self.average}

    @classmethod
    def from_json(cls, data: object, where: str) -> ScoreReport:
        """Read a score JSON of this format version.

        Raises:
            ConfigError: not a score JSON, another format version (re-score the submission), a missing key.
        """
        if not isinstance(data, dict) or data.get("format") != SCORE_FORMAT:
            raise ConfigError(f"{where}: not a {SCORE_FORMAT} JSON of format version {SCORE_VERSION} (a score JSON "
                              "from before thermalbench 0.1's format versions? score the submission again)")
        if data.get("format_version") != SCORE_VERSION:
            raise ConfigError(f"{where}: score format version {data.get('format_version')!r}; this thermalbench reads "
                              f"{SCORE_VERSION}")
        try:
            sub = data["submission"]
            meta = SubmissionMeta.from_mapping(sub["meta"], f"{where}: submission.meta")
            return cls(
                str(data["benchmark_config"]), str(data["metric_version"]), str(data["tool_version"]),
                str(data["dataset"]), str(data["scored_at"]), meta, str(sub["sha256"]), dict(data["config"]),
                list(sub.get("tasks", [])), list(sub.get("warnings", [])),
                {s: _entry(TrajectoryScore, v, f"{where}: trajectory.{s}") for s, v in data.get("trajectory", {}).items()
                 if not (isinstance(v, dict) and "failed" in v)},
                {s: _entry(DepthScore, v, f"{where}: depth.{s}") for s, v in data.get("depth", {}).items()},
                {s: _entry(LoopMetrics, v, f"{where}: loops.{s}") for s, v in data.get("loops", {}).items()},
                dict(data.get("average", {})), _entry(Efficiency, data.get("efficiency", {}), f"{where}: efficiency"),
                {s: _entry(UntrackedTrajectory, v, f"{where}: trajectory.{s}") for s, v in data.get("trajectory", {}).items()
                 if isinstance(v, dict) and "failed" in v})
        except (KeyError, TypeError, AttributeError, SubmissionError) as exc:
            raise ConfigError(f"{where}: not a complete score JSON ({type(exc).__name__}: {exc})") from exc


__all__ = ["SCORE_FORMAT", "SCORE_VERSION", "DepthScore", "Efficiency", "ScoreReport", "TrajectoryScore",
           "UntrackedTrajectory"]
