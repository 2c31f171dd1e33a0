"""The evaluation server's policy (a benchmark config's ``server`` section, :class:`ServerPolicy`), enforced in two
places: what an upload may be, and what of its score leaves the server.

**Admission.** :func:`entry_budget` checks an archive's central directory (names, sizes, compression ratios) before
anything is unpacked: each entry must be a file of the submission layout for a served sequence, no larger than its
kind needs (a trajectory: ``max_pose_line_bytes`` per frame; a depth map: its pixels at 2 bytes in a PNG, up to 8 in a
``.npy``, plus ``max_depth_overhead_bytes``; ...). So a refused upload costs its body and no unpacked byte, and an
accepted one unpacks to at most the size of a full submission. :func:`check_coverage` then refuses a trajectory or
depth upload that covers under ``min_coverage`` of a sequence's frames (counted against the public frame table,
so the refusal says nothing about the ground truth): no score of a few poses exists.

**Disclosure.** :func:`public_scores` is all of a score that the server returns or shows: aggregate metrics only.
Not the aligned track (its alignment puts the estimate onto the ground truth: 3 poses give their ground-truth
centroid), and none of the counts that depend on which frames have ground truth (matched poses, pairs,
completeness, depth images), so a sequence of uploads cannot map per-frame validity.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

from thermalbench.dataset import Dataset
from thermalbench.errors import SubmissionError
from thermalbench.harness.config import ServerPolicy
from thermalbench.harness.submission import Submission
from thermalbench.layout import SubmissionLayout

# what of each task's per-sequence metrics the server shows (nested mappings lose their count keys too)
PUBLIC_KEYS: dict[str, frozenset[str]] = {
    "trajectory": frozenset({"ate_rmse_m", "ate_mean_m", "ate_median_m", "ate_max_m", "rpe_trans_m_rmse",
                             "rpe_rot_deg_rmse", "rpe_trans_m_mean", "rpe_rot_deg_mean", "t_rel_pct",
                             "r_rel_deg_per_100m", "scale", "align", "rpe_by_distance", "repeated_rows", "failed"}),
    "depth": frozenset({"abs_rel", "sq_rel", "sq_rel_kitti", "rmse", "rmse_log", "a1", "a2", "a3",
                        "scale_ratio_median", "scale_ratio_std", "scaling", "by_range"}),
    "loops": frozenset({"gt_events", "detected_events", "false_detections", "detections", "precision", "recall",
                        "max_recall_at_100p", "auc", "max_f1", "gt_queries", "pr_curve"}),
}
_COUNT_KEYS = frozenset({"pairs", "images"})  # inside rpe_by_distance and by_range
UNTRACKED = "fewer than 3 of its poses pair with a ground-truth pose: untracked"
# entries a zip tool adds of its own (macOS Finder); validation refuses them, so the budget does too
_SMALL_ENTRY_BYTES = 4096


def public_metrics(task: str, m: dict[str, Any]) -> dict[str, Any]:
    """One sequence's ``task`` metrics as the server shows them (:data:`PUBLIC_KEYS`); an untracked trajectory
    keeps only that it is untracked (not how many of its poses matched)."""
    if task == "trajectory" and "failed" in m:
        return {"failed": UNTRACKED}
    keep = PUBLIC_KEYS[task]
    out: dict[str, Any] = {}
    for k, v in m.items():
        if k not in keep:
            continue
        if isinstance(v, dict) and k in ("rpe_by_distance", "by_range"):
            v = {b: {kk: vv for kk, vv in d.items() if kk not in _COUNT_KEYS} if isinstance(d, dict) else d
                 for b, d in v.items()}
        out[k] = v
    return out


def public_scores(doc: dict[str, Any]) -> dict[str, Any]:
    """What the server returns of a score JSON: its config and metric version, and per task the public metrics of
    each sequence and their averages (:func:`public_metrics`)."""
    out: dict[str, Any] = {"benchmark_config": doc.get("benchmark_config"), "metric_version": doc.get("metric_version")}
    for task in ("trajectory", "depth", "loops"):
        out[task] = {s: public_metrics(task, m) for s, m in (doc.get(task) or {}).items() if isinstance(m, dict)}
    avg = doc.get("average") or {}
    out["average"] = {t: {k: v for k, v in a.items() if k in PUBLIC_KEYS[t] and k != "failed"}
                      for t, a in avg.items() if t in PUBLIC_KEYS and isinstance(a, dict)}
    return out


# ------------------------------------------------------------------------------------------------ admission
@dataclass(frozen=True)
class _Seq:
    frames: int
    pixels: int


def entry_budget(dataset: Dataset, policy: ServerPolicy) -> Callable[[str, list[zipfile.ZipInfo]], None]:
    """A check of an archive's entries (``check(archive_name, infos)``) against what a submission of ``dataset``'s
    sequences can hold under ``policy``; it reads only the zip's central directory.

    Raises (from the check):
        SubmissionError: an entry outside the submission layout, of an unknown sequence or frame, larger than its
            kind allows, or compressed more than ``max_compression_ratio``; naming the archive and the entry.
    """
    seqs: dict[str, _Seq] = {}
    for name in dataset.sequences:
        seq = dataset.sequence(name)
        seqs[name] = _Seq(len(seq), seq.calib.thermal.width * seq.calib.thermal.height)

    def limit_of(rel: PurePosixPath) -> tuple[int, str] | str:
        """``(bytes allowed, sequence)`` of a layout file, or why it is not one."""
        parts = rel.parts
        if len(parts) == 1 and parts[0] in (SubmissionLayout.META, SubmissionLayout.RUN):
            return policy.max_meta_bytes, ""
        if len(parts) == 2 and parts[0] == SubmissionLayout.TRAJECTORIES and rel.suffix in SubmissionLayout.TRAJECTORY_EXTS:
            seq = rel.stem
            return (seqs[seq].frames * policy.max_pose_line_bytes + _SMALL_ENTRY_BYTES, seq) if seq in seqs else seq
        if len(parts) == 3 and parts[0] == SubmissionLayout.DEPTH and rel.suffix in SubmissionLayout.DEPTH_EXTS:
            seq = parts[1]
            if seq not in seqs:
                return seq
            if not (rel.stem.isascii() and rel.stem.isdigit()) or int(rel.stem) >= seqs[seq].frames:
                return f"{seq}: a frame index of 0..{seqs[seq].frames - 1}"
            per_px = 2 if rel.suffix == ".png" else 8
            return seqs[seq].pixels * per_px + policy.max_depth_overhead_bytes, seq
        if len(parts) == 2 and parts[0] == SubmissionLayout.LOOPS and rel.suffix == ".csv":
            seq = rel.stem
            return ((seqs[seq].frames + 1) * policy.max_loop_bytes_per_frame, seq) if seq in seqs else seq
        return "layout"

    def check(archive: str, infos: list[zipfile.ZipInfo]) -> None:
        names = [PurePosixPath(i.filename.replace("\\", "/")) for i in infos]
        tops = {p.parts[0] for p in names if p.parts}
        strip = 0
        if len(tops) == 1 and PurePosixPath(*tops, SubmissionLayout.META) in names:
            strip = 1  # an archive of the folder itself: one top-level folder
        unknown: set[str] = set()
        for info, path in zip(infos, names):
            rel = PurePosixPath(*path.parts[strip:]) if len(path.parts) > strip else PurePosixPath(".")
            if info.is_dir():
                if rel.parts and not _layout_folder(rel, seqs):
                    raise SubmissionError(f"{archive}: entry {info.filename!r} is not a folder of a submission "
                                          f"({_LAYOUT})")
                continue
            got = limit_of(rel)
            if got == "layout":
                raise SubmissionError(f"{archive}: entry {info.filename!r} is not a file of a submission ({_LAYOUT})")
            if isinstance(got, str):
                if ":" in got:
                    raise SubmissionError(f"{archive}: entry {info.filename!r}: depth maps are named by {got}")
                unknown.add(got)
                continue
            allowed, seq = got
            if info.file_size > allowed:
                what = f"sequence {seq}'s" if seq else "the"
                raise SubmissionError(f"{archive}: entry {info.filename!r} unpacks to {info.file_size} bytes, more "
                                      f"than {what} {rel.parts[0]} may need ({allowed} bytes; refused before unpacking)")
        if unknown:
            raise SubmissionError(f"{archive}: unknown sequence(s) {', '.join(sorted(unknown))}; the dataset has "
                                  f"{', '.join(sorted(seqs))}")
        unpacked, packed = sum(i.file_size for i in infos), sum(i.compress_size for i in infos)
        if unpacked > policy.max_compression_ratio * max(packed, 1):
            raise SubmissionError(f"{archive}: unpacks to {unpacked} bytes, {unpacked / max(packed, 1):.0f}x its "
                                  f"compressed {packed}, above the server's limit of {policy.max_compression_ratio:g}x")

    return check


_LAYOUT = "meta.yaml, run.json, trajectories/SEQ.tum|.txt, depth/SEQ/FRAME.png|.npy, loops/SEQ.csv"


def _layout_folder(rel: PurePosixPath, seqs: dict[str, _Seq]) -> bool:
    p = rel.parts
    if len(p) == 1:
        return p[0] in (SubmissionLayout.TRAJECTORIES, SubmissionLayout.DEPTH, SubmissionLayout.LOOPS)
    return len(p) == 2 and p[0] == SubmissionLayout.DEPTH and p[1] in seqs


def check_coverage(sub: Submission, dataset: Dataset, policy: ServerPolicy, config_name: str) -> None:
    """Refuse a validated submission whose trajectory or depth
    of a sequence covers under ``policy.min_coverage`` of its frames.

    Raises:
        SubmissionError: naming the file or folder, how much it covers and the share needed.
    """
    need = policy.min_coverage
    for name, parts in sorted(sub.sequences.items()):
        n = len(dataset.sequence(name))
        have = [(SubmissionLayout.trajectory(name, parts.trajectory.suffix), len(sub.trajectories[name]), "poses",
                 "trajectory")] if parts.trajectory is not None else []
        if parts.depth:
            have.append((f"{SubmissionLayout.DEPTH}/{name}/", len(parts.depth), "depth maps", "depth"))
        for where, k, noun, task in have:
            if k < need * n:
                raise SubmissionError(f"{where}: {k} {noun} cover {100 * k / n:.1f} % of the sequence's {n} frames; "
                                      f"the server scores a sequence's {task} only where it covers at least "
                                      f"{100 * need:g} % of its frames ({config_name}'s server.min_coverage)")


__all__ = ["PUBLIC_KEYS", "UNTRACKED", "check_coverage", "entry_budget", "public_metrics", "public_scores"]
