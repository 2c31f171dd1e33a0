"""``thermalbench score`` and ``thermalbench eval-traj``: submissions and pose files to metrics.

The score JSON (keys stable, documented in docs/submission-format.md)::

    {"benchmark_config": "ltd-v2", "metric_version": "...", "tool_version": "...", "dataset": NAME,
     "scored_at": ISO-8601, "submission": {"meta": {...}, "sha256": ...},
     "trajectory": {SEQ: {ate_rmse_m, ate_mean_m, ..., t_rel_pct, r_rel_deg_per_100m, scale, completeness}
                    or, under 3 poses matched, {failed, estimated_poses, matched_poses, completeness}},
     "depth": {SEQ: {abs_rel, sq_rel, sq_rel_kitti, rmse, rmse_log, a1, a2, a3, images, completeness, ...}},
     "loops": {SEQ: {gt_events, detected_events, false_detections, precision, recall, max_recall_at_100p, auc, max_f1}},
     "average": {"trajectory": {...}, "depth": {...}, "loops": {...}}}

``average`` is the mean over sequences of each number (loop counts: the sum).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench import __version__
from thermalbench.concurrency import prefetched
from thermalbench.dataset import Dataset, Sequence
from thermalbench.errors import ConfigError, DatasetError, SubmissionError
from thermalbench.fileio import atomic_write_json, guard_output, json_with_keys, sha256_tree
from thermalbench.geometry import Trajectory, read_pose_file
from thermalbench.harness.config import DEFAULT_CONFIG, BenchmarkConfig, load_benchmark_config
from thermalbench.harness.report import DepthScore, Efficiency, ScoreReport, TrajectoryScore, UntrackedTrajectory
from thermalbench.harness.submission import Submission, open_submission, read_depth, validate_submission
from thermalbench.layout import SequenceLayout
from thermalbench.metrics import METRIC_VERSION, evaluate_depth, evaluate_loops, evaluate_trajectory
from thermalbench.metrics.depth import DepthConfig
from thermalbench.metrics.loops import LoopProtocol
from thermalbench.metrics.trajectory import MetricError, TooFewPosesError, TrajectoryConfig, aligned_track

log = logging.getLogger(__name__)
SUM_KEYS = {"gt_events", "detected_events", "false_detections", "detections", "gt_queries", "images", "pairs",
            "rpe_pairs", "rpe_gap_pairs", "kitti_segments", "repeated_rows", "estimated_poses", "matched_poses"}


@dataclass
class ScoreResult:
    report: ScoreReport
    submission_id: int | None
    recorded: str | None = None  # added, replaced or kept (already recorded: nothing added)

    @property
    def result(self) -> dict[str, Any]:
        """The score JSON (:meth:`ScoreReport.to_json`)."""
        return self.report.to_json()

    def summary(self) -> str:
        r = self.report
        lines = [f"{r.meta.method} {r.meta.version} on {r.dataset} ({r.benchmark_config}, metrics {r.metric_version})"]
        for seq, t in r.trajectory.items():
            gaps = f", {t.rpe_gap_pairs} RPE pairs across gaps left out" if t.rpe_gap_pairs else ""
            lines.append(f"  trajectory {seq}: ATE {t.ate_rmse_m:.3f} m, RPE {t.rpe_trans_m_rmse:.3f} m / "
                         f"{t.rpe_rot_deg_rmse:.3f} deg, scale {t.scale:.3f}, completeness {t.completeness:.3f}{gaps}")
        for seq, u in r.untracked.items():
            lines.append(f"  trajectory {seq}: untracked ({u.matched_poses} of {u.estimated_poses} estimated poses "
                         f"matched), completeness {u.completeness:.3f}")
        for seq, d in r.depth.items():
            lines.append(f"  depth {seq}: AbsRel {d.abs_rel:.4f}, SqRel {d.sq_rel:.4f}, RMSE {d.rmse:.3f}, "
                         f"a1 {d.a1:.4f} ({d.images} images)")
        for seq, lm in r.loops.items():
            lines.append(f"  loops {seq}: {lm.detected_events}/{lm.gt_events} events, {lm.false_detections} false, "
                         f"precision {lm.precision:.3f}, recall {lm.recall:.3f}")
        if self.submission_id is not None and self.recorded == "kept":
            lines.append(f"  already recorded as submission {self.submission_id} (the same submission, config and "
                         "metric version): nothing added; --replace replaces it")
        elif self.submission_id is not None:
            lines.append(f"  recorded as submission {self.submission_id}"
                         + (" (replacing the earlier row)" if self.recorded == "replaced" else ""))
        return "\n".join(lines)


def _gt_trajectory(dataset: Dataset, name: str) -> Trajectory:
    return dataset.sequence(name).poses()


def loop_labels(seq: Sequence, protocol: LoopProtocol, config_name: str) -> list[dict[str, Any]]:
    """The sequence's ground-truth loop pairs under ``protocol``: its ``loops.csv`` when the manifest says it
    was labelled with that protocol, otherwise labelled now from ``poses.tum`` (the same function).

    Raises:
        DatasetError: ``loops.csv`` was labelled with another protocol (the differing settings are named).
    """
    from thermalbench.groundtruth.loops import headings_of, label_loops

    want = protocol.labelling()
    recorded = seq.manifest.config.get("loops", {}).get("config") if (seq.root / SequenceLayout.LOOPS).is_file() else None
    if isinstance(recorded, dict):
        diff = [f"{k} {recorded.get(k)!r} (needs {v!r})" for k, v in want.items() if recorded.get(k) != v]
        if diff:
            raise DatasetError(f"{seq.root / 'loops.csv'}: labelled with another loop protocol than {config_name}'s: "
                               f"{', '.join(diff)}; run `thermalbench loops {seq.root} --config {config_name}`")
        return [{"query": int(r["query"]), "match": int(r["match"]), "event_id": int(r["event_id"]),
                 "direction": r["direction"]} for r in seq.loops()]
    log.info("%s: no loops.csv labelled with a recorded protocol; labelling from poses.tum", seq.root)
    gt = seq.poses()
    idx = np.flatnonzero(seq.frames["pose_valid"])
    return label_loops(idx, gt.stamps_ns, gt.positions, headings_of(gt.poses), protocol).pairs


def _average(per_seq: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    keys = sorted({k for m in per_seq.values() for k, v in m.items() if isinstance(v, (int, float)) and not isinstance(v, bool)})
    out: dict[str, float | None] = {}
    for k in keys:
        vals = [m[k] for m in per_seq.values() if isinstance(m.get(k), (int, float))]
        out[k] = (float(np.sum(vals)) if k in SUM_KEYS else float(np.mean(vals))) if vals else None
    return out


def held_out(dataset: Dataset, names: Iterable[str]) -> list[str]:
    """Which of ``names`` are held-out sequences: of the dataset's ``test`` split, or a release's private ground
    truth (whose aligned track is the test set's ground truth)."""
    from thermalbench.release import release_part

    test = set(dataset.split.get("test", []))
    return sorted(n for n in names if n in test or release_part(dataset.sequence(n).manifest) == "private")


def score_parsed(sub: Submission, dataset: Dataset, cfg: BenchmarkConfig, track: bool = True) -> dict[str, Any]:
    """Metrics of a validated submission per task and sequence (``trajectory``: :class:`TrajectoryScore`,
    ``depth``: :class:`DepthScore`, ``loops``: :class:`LoopMetrics`) and their ``average``; no I/O besides
    reading its depth maps and the ground truth. ``track``: keep each trajectory's aligned track (for plots)."""
    out: dict[str, Any] = {"trajectory": {}, "depth": {}, "loops": {}, "untracked": {}}
    for name, traj in sorted(sub.trajectories.items()):
        gt = _gt_trajectory(dataset, name)
        try:
            m = evaluate_trajectory(gt, traj, cfg.trajectory)
        except TooFewPosesError as exc:  # scored as untracked: completeness, no ATE (the leaderboard's "-")
            log.warning("trajectories/%s: %s: scored as untracked", name, exc)
            out["untracked"][name] = UntrackedTrajectory(str(exc), len(traj), exc.matched, exc.matched / len(gt))
            continue
        except MetricError as exc:
            raise SubmissionError(f"trajectories/{name}: {exc}") from exc
        out["trajectory"][name] = TrajectoryScore(**m.to_dict(),
                                                  track=aligned_track(gt, traj, cfg.trajectory) if track else {})
    metric = bool(sub.meta.get("depth_is_metric", False))
    dcfg = DepthConfig(cfg.depth.min_depth_m, cfg.depth.max_depth_m, "none" if metric else cfg.depth.scaling,
                       cfg.depth.range_bins_m)
    for name, parts in sorted(sub.sequences.items()):
        if not parts.depth:
            continue
        seq = dataset.sequence(name)
        shape = (seq.calib.thermal.height, seq.calib.thermal.width)
        gt_frames = seq.frames_with("depth")
        scored = [i for i in gt_frames if i in parts.depth]
        if not scored:
            raise SubmissionError(f"depth/{name}: none of its {len(parts.depth)} maps is of a frame with ground-truth depth")

        def pairs(seq: Any = seq, parts: Any = parts, scored: list[int] = scored, shape: tuple[int, int] = shape
                  ) -> Iterator[tuple[NDArray[np.float32], NDArray[np.float32]]]:
            for i in scored:
                yield read_depth(parts.depth[i], shape, cfg.submission), seq.depth(i)

        try:  # the next PNGs decode on a thread (cv2 releases the GIL) while the kernels score this one
            d = evaluate_depth(prefetched(pairs(), ahead=2, name="depth-decode"), dcfg)
        except MetricError as exc:
            raise SubmissionError(f"depth/{name}: {exc}") from exc
        out["depth"][name] = DepthScore(**d.to_dict(), completeness=len(scored) / len(gt_frames))
    for name, (q, mt, s) in sorted(sub.loops.items()):
        seq = dataset.sequence(name)
        gt = seq.poses()
        positions = np.full((len(seq), 3), np.nan)
        positions[np.flatnonzero(seq.frames["pose_valid"])] = gt.positions
        lm = evaluate_loops(q, mt, s, positions, loop_labels(seq, cfg.loops, cfg.name), cfg.loops)
        out["loops"][name] = lm
    every = {"trajectory": {**out["trajectory"], **out["untracked"]}, "depth": out["depth"], "loops": out["loops"]}
    out["average"] = {task: _average({k: dataclasses.asdict(v) for k, v in every[task].items()})
                      for task in ("trajectory", "depth", "loops") if every[task]}
    return out


def score_submission(submission: str | Path, dataset_root: str | Path, config: str = DEFAULT_CONFIG, *,
                     db: str | Path | None = None, json_out: str | Path | None = None,
                     overwrite: bool = False, replace: bool = False, track: bool = True) -> ScoreResult:
    """Validate and score a submission (folder or ``.zip``) against a dataset; optionally record it in
    the results database and write the JSON. ``track``: keep each trajectory's aligned track, with the ground truth's
    positions, for plots (``--no-track``: without it); a JSON or database that keeps that of a held-out sequence is
    said in one warning, for it is that sequence's ground truth.

    ``json_out`` is refused (before scoring) when it is a folder, inside a dataset, or an existing file that is
    not a score JSON, unless ``overwrite``; ``db`` when it is a file that is not a results database.

    Raises:
        SubmissionError, DatasetError, ConfigError, ResultsDbError, OutputError: one line naming the file;
            nothing is recorded and no JSON is written then.
    """
    if json_out is not None:
        guard_output(json_out, "score JSON", json_with_keys("benchmark_config", "metric_version"), overwrite)
    if db is not None:
        from thermalbench.harness.db import check_results_db

        check_results_db(db)
    cfg = load_benchmark_config(config)
    dataset = Dataset(dataset_root, verified=True)  # ground truth checked against the manifests
    with open_submission(submission, cfg.submission) as root:
        sub = validate_submission(root, dataset, cfg.submission)
        metrics = score_parsed(sub, dataset, cfg, track)
    secret = held_out(dataset, metrics["trajectory"]) if track and (json_out is not None or db is not None) else []
    if secret:
        log.warning("the score's %s holds the aligned ground-truth track of held-out sequence(s) %s: keep it private "
                    "(--no-track leaves it out)", "JSON and database" if json_out is not None and db is not None else
                    "JSON" if json_out is not None else "database (and the boards built from it)", ", ".join(secret))
    report = ScoreReport(
        cfg.name, METRIC_VERSION, __version__, dataset.root.name,
        _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), sub.meta, sha256_tree(Path(submission)),
        cfg.to_dict(), sub.tasks, sub.warnings, metrics["trajectory"], metrics["depth"], metrics["loops"],
        metrics["average"], Efficiency.of(sub.meta), metrics["untracked"])
    sid, status = None, None
    if db is not None:
        from thermalbench.harness.db import record

        rec = record(db, report, replace=replace)
        sid, status = rec.id, rec.status
    if json_out is not None:
        atomic_write_json(Path(json_out), report.to_json())
    return ScoreResult(report, sid, status)


@dataclass
class EvalTrajResult:
    metrics: dict[str, Any]

    def summary(self) -> str:
        m = self.metrics
        t = f", t_rel {m['t_rel_pct']:.3f} %, r_rel {m['r_rel_deg_per_100m']:.3f} deg/100 m" if m["t_rel_pct"] is not None else ""
        return (f"ATE ({m['align']}) rmse {m['ate_rmse_m']:.6f} m, mean {m['ate_mean_m']:.6f}, median {m['ate_median_m']:.6f}, "
                f"max {m['ate_max_m']:.6f}; RPE {m['rpe_trans_m_rmse']:.6f} m / {m['rpe_rot_deg_rmse']:.6f} deg (rmse){t}; "
                f"scale {m['scale']:.6f}; {m['pairs']} pairs, completeness {m['completeness']:.4f}"
                + (f"; {m['rpe_gap_pairs']} RPE pairs across a gap left out" if m["rpe_gap_pairs"] else "")
                + (f"; {m['repeated_rows']} repeated rows kept once" if m["repeated_rows"] else ""))


def eval_traj(gt_path: str | Path, est_path: str | Path, *, align: str = "sim3", fmt: str = "auto",
              max_time_diff_ms: float = 10.0, json_out: str | Path | None = None, overwrite: bool = False,
              gt_format: str | None = None, est_format: str | None = None, gt_times: str | Path | None = None,
              est_times: str | Path | None = None) -> EvalTrajResult:
    """``thermalbench eval-traj``: any two pose files, like ``evo_ape`` (the keys of ``trajectory.<seq>``).

    Each file is TUM (8 columns) or KITTI (12, or 13 with the frame index first): ``gt_format`` / ``est_format``
    (default ``fmt``, whose default ``auto`` detects each by its column count). TUM poses pair by nearest stamp
    within ``max_time_diff_ms``; KITTI poses by frame index, or by stamp with a ``times`` file (KITTI's
    ``times.txt``), which lets a KITTI file pair with a TUM one.

    Raises:
        PoseFileError, MetricError, ConfigError: naming the file and line or the problem (a KITTI file without
            times paired with a TUM file, say).
    """
    if not (isinstance(max_time_diff_ms, (int, float)) and 0 <= max_time_diff_ms <= 1e9):  # NaN fails too
        raise ConfigError(f"--max-time-diff-ms {max_time_diff_ms!r}: the stamp tolerance is a number of milliseconds, "
                          "0 to 1e9")
    if json_out is not None:
        guard_output(json_out, "metrics JSON", json_with_keys("ate_rmse_m", "metric_version"), overwrite)
    gt, gt_key = read_pose_file(gt_path, gt_format or fmt, gt_times)
    est, est_key = read_pose_file(est_path, est_format or fmt, est_times)
    if gt_key != est_key:
        kitti = gt_path if gt_key == "index" else est_path
        raise ConfigError(f"{kitti}: KITTI poses are keyed by frame index and the other file by stamp; give the KITTI "
                          f"file's times (--{'gt' if gt_key == 'index' else 'est'}-times times.txt) to pair them by stamp")
    cfg = TrajectoryConfig(align=align, max_time_diff_ns=int(max_time_diff_ms * 1e6) if gt_key == "stamp" else 0)
    m = evaluate_trajectory(gt, est, cfg).to_dict()
    m["metric_version"] = METRIC_VERSION
    if json_out is not None:
        atomic_write_json(Path(json_out), m)
    return EvalTrajResult(m)


__all__ = ["EvalTrajResult", "ScoreResult", "eval_traj", "held_out", "score_parsed", "score_submission"]
