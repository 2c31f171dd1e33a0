"""``thermalbench ingest --plan plan.yaml``: several drives into one dataset with its split.

Plan file (paths relative to the plan file's folder; no other keys)::

    calib: rig/calib.yaml          # default calibration of every drive
    config: topics.yaml            # optional ingestion config of every drive
    drives:
      - sequence: train_01
        recordings: [drive1_part1.bag, drive1_part2.bag]
        split: train
      - sequence: test_01
        recordings: [drive2.mcap]
        calib: rig/calib_v2.yaml   # a drive may override the calibration
        split: test

Each drive is ingested and its loops labelled (where it has ground-truth poses); then ``dataset.json`` is written
once from the finished sequences and the plan's split. The drives run one after another in this process, or with
``ray`` as one Ray task per drive on a cluster (every node must see the plan's files and ``out``). For a batch
scheduler's array jobs, ``only`` ingests one drive (and writes no index), and a last job with ``finish`` writes
``dataset.json`` from the finished drives.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermalbench.dataset import register_sequences
from thermalbench.errors import ConfigError, DatasetError
from thermalbench.fileio import read_yaml
from thermalbench.ingest.config import IngestConfig
from thermalbench.ingest.pipeline import IngestResult, ingest
from thermalbench.layout import sequence_name_problem
from thermalbench.progress import plural

PLAN_KEYS = {"calib", "config", "drives"}
DRIVE_KEYS = {"sequence", "recordings", "calib", "split"}


@dataclass
class PlanResult:
    dataset: Path
    results: list[IngestResult]
    split: dict[str, list[str]]
    loops: dict[str, int]  # same-direction loop events labelled per drive
    indexed: bool = True  # dataset.json written

    def summary(self) -> str:
        if self.indexed:
            head = (f"dataset {self.dataset}: {len(self.results)} sequences ingested, split "
                    + (", ".join(f"{k} {len(v)}" for k, v in self.split.items()) or "none"))
        else:
            head = f"dataset {self.dataset}: {len(self.results)} sequence ingested (dataset.json not written: --finish)"
        lines = [head] + [r.summary() for r in self.results]
        lines += [f"{seq}: {plural(n, 'loop event')} labelled" for seq, n in self.loops.items()]
        return "\n".join(lines)


def load_plan(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The plan, its paths made absolute.

    Raises:
        ConfigError: not a mapping, an unknown key (top level or of a drive), a missing key, a sequence named twice,
            a drive without a calibration, a value of the wrong type; each naming the file and the drive.
    """
    p = Path(path)
    data = read_yaml(p, ConfigError)
    if not isinstance(data, dict) or not isinstance(data.get("drives"), list) or not data["drives"]:
        raise ConfigError(f"{p}: a plan needs a non-empty 'drives' list")
    unknown = sorted(set(data) - PLAN_KEYS)
    if unknown:
        raise ConfigError(f"{p}: unknown key '{unknown[0]}' (a plan has {', '.join(sorted(PLAN_KEYS))})")
    for key in ("calib", "config"):
        if data.get(key) is not None and not isinstance(data[key], str):
            raise ConfigError(f"{p}: '{key}' must be a path, got {data[key]!r}")
    base = p.parent
    names = set()
    for k, d in enumerate(data["drives"]):
        where = f"{p}: drives[{k}]"
        if not isinstance(d, dict):
            raise ConfigError(f"{where} must be a mapping")
        unknown = sorted(set(d) - DRIVE_KEYS)
        if unknown:
            raise ConfigError(f"{where}: unknown key '{unknown[0]}' (a drive has {', '.join(sorted(DRIVE_KEYS))})")
        for key in ("sequence", "recordings"):
            if key not in d:
                raise ConfigError(f"{where}: missing key '{key}'")
        if (why := sequence_name_problem(d["sequence"])) is not None:
            raise ConfigError(f"{where}: 'sequence' {str(d['sequence'])[:40]!r} {why}")
        if d["sequence"] in names:
            raise ConfigError(f"{where}: sequence {d['sequence']!r} appears twice")
        names.add(d["sequence"])
        if not (d.get("calib") or data.get("calib")):
            raise ConfigError(f"{where}: no calib (give one per drive or at the top)")
        recs = d["recordings"] if isinstance(d["recordings"], list) else [d["recordings"]]
        if not recs or not all(isinstance(r, str) for r in recs):
            raise ConfigError(f"{where}: 'recordings' must be a path or a list of paths")
        if d.get("calib") is not None and not isinstance(d["calib"], str):
            raise ConfigError(f"{where}: 'calib' must be a path, got {d['calib']!r}")
        if "split" in d and not isinstance(d["split"], str):
            raise ConfigError(f"{where}: 'split' must be a name (train, val, test), got {d['split']!r}")
        d["recordings"] = [str(base / r) for r in recs]
        d["calib"] = str(base / (d.get("calib") or data["calib"]))
    if data.get("config"):
        data["config"] = str(base / data["config"])
    return data


def ingest_drive(drive: dict[str, Any], out: str, config: dict[str, Any], jobs: int, resume: bool,
                 progress: bool) -> tuple[IngestResult, int]:
    """One drive of a plan: ingested without touching ``dataset.json``, its loops labelled where it has poses.
    Returns the result and the same-direction loop events (-1: no ground-truth poses, not labelled)."""
    from thermalbench.groundtruth.loops import label_sequence

    res = ingest(drive["recordings"], drive["calib"], out, drive["sequence"], IngestConfig.from_dict(config, "plan"),
                 jobs=jobs, resume=resume, progress=progress, register=False)
    events = -1
    if res.gnss.get("valid_poses", 0) > 1:
        events = int(label_sequence(Path(out) / drive["sequence"]).summary()["events_same"])
    return res, events


def finish_plan(plan: dict[str, Any], out: Path) -> dict[str, list[str]]:
    """Write ``out/dataset.json``: its sequences so far, then the plan's, with the plan's split.

    Raises:
        DatasetError: a drive of the plan that is not finished (named).
    """
    missing = [d["sequence"] for d in plan["drives"] if not (out / d["sequence"] / "manifest.json").exists()]
    if missing:
        raise DatasetError(f"{out}: the plan's drives {', '.join(missing)} are not ingested yet (run them with --only)")
    split: dict[str, list[str]] = {}
    for d in plan["drives"]:
        if d.get("split"):
            split.setdefault(str(d["split"]), []).append(d["sequence"])
    return register_sequences(out, [d["sequence"] for d in plan["drives"]], split).split


def ingest_plan(plan_path: str | os.PathLike[str], out: str | os.PathLike[str], *, jobs: int = 1,
                progress: bool = False, only: str | None = None, finish: bool = False,
                ray_address: str | None = None) -> PlanResult:
    """Ingest the plan's drives into ``out`` (see the module docstring). Each drive resumes where an earlier run of
    the plan stopped: a rerun after a failure or a kill goes on, and a finished drive is checked and kept.

    Raises:
        ConfigError: a bad plan, an ``only`` that names no drive of it (its drives listed), ``only`` with ``finish``
            or ``ray``, a Ray address that does not answer, a recording or calibration that does not exist (before
            any drive is ingested); the ingestion's own errors.
    """
    plan = load_plan(plan_path)
    cfg = IngestConfig.load(plan.get("config")).to_dict()
    out = Path(out)
    if only is not None and (finish or ray_address):
        raise ConfigError("--only ingests one drive here; --finish and --ray do not go with it")
    if finish:
        split = finish_plan(plan, out)
        return PlanResult(out, [], split, {})
    drives = plan["drives"]
    if only is not None:
        drives = [d for d in drives if d["sequence"] == only]
        if not drives:
            raise ConfigError(f"--only {only}: not a drive of {plan_path}; its drives: "
                              f"{', '.join(d['sequence'] for d in plan['drives'])}")
    _check_inputs(plan_path, plan, drives)
    # per drive, a rerun goes on where the last one stopped: a finished drive is checked against its inputs (the
    # same recordings, config and calibration) and kept, a half-written one resumed (``resume`` is implied)
    if ray_address:
        done = _ray_drives(drives, str(out), cfg, jobs, True, ray_address)
    else:
        done = [ingest_drive(d, str(out), cfg, jobs, True, progress) for d in drives]
    loops = {r.sequence_dir.name: n for r, n in done if n >= 0}
    if only is not None:
        return PlanResult(out, [r for r, _ in done], {}, loops, indexed=False)
    split = finish_plan(plan, out)
    return PlanResult(out, [r for r, _ in done], split, loops)


def _check_inputs(plan_path: str | os.PathLike[str], plan: dict[str, Any], drives: list[dict[str, Any]]) -> None:
    """Every recording and calibration of ``drives`` exists, before the first drive is ingested.

    Raises:
        ConfigError: naming the plan, the drive and the missing file; nothing was ingested.
    """
    for d in drives:
        k = plan["drives"].index(d)
        for path in [*d["recordings"], d["calib"]]:
            if not Path(path).exists():
                raise ConfigError(f"{plan_path}: drives[{k}] ({d['sequence']}): {path} does not exist; no drive was "
                                  "ingested")


def _ray_drives(drives: list[dict[str, Any]], out: str, cfg: dict[str, Any], jobs: int, resume: bool,
                address: str) -> list[tuple[IngestResult, int]]:
    """One Ray task per drive (``jobs`` CPUs each), in the plan's order."""
    from thermalbench.reproduce.graph import connect_ray

    ray = connect_ray(address)
    try:
        task = ray.remote(ingest_drive).options(num_cpus=jobs, max_retries=0)
        refs = [task.remote(d, out, cfg, jobs, resume, False) for d in drives]
        results: list[tuple[IngestResult, int]] = []
        for d, ref in zip(drives, refs):
            try:
                results.append(ray.get(ref))
            except ray.exceptions.RayTaskError as exc:
                cause = getattr(exc, "cause", None) or exc
                raise DatasetError(f"drive {d['sequence']}: {cause}") from None
        return results
    finally:
        ray.shutdown()
