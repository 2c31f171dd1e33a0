"""``thermalbench ingest --plan plan.yaml``: several drives into one dataset with its split.

Plan file (paths relative to the plan file's folder)::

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
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermalbench.dataset import read_dataset_json, write_dataset_json
from thermalbench.errors import ConfigError
from thermalbench.fileio import read_yaml
from thermalbench.ingest.config import IngestConfig
from thermalbench.ingest.pipeline import IngestResult, ingest


@dataclass
class PlanResult:
    dataset: Path
    results: list[IngestResult]
    split: dict[str, list[str]]

    def summary(self) -> str:
        lines = [f"dataset {self.dataset}: {len(self.results)} sequences, split "
                 + ", ".join(f"{k} {len(v)}" for k, v in self.split.items())]
        lines += [r.summary() for r in self.results]
        return "\n".join(lines)


def load_plan(path: str | os.PathLike[str]) -> dict[str, Any]:
    p = Path(path)
    data = read_yaml(p, ConfigError)
    if not isinstance(data, dict) or not isinstance(data.get("drives"), list) or not data["drives"]:
        raise ConfigError(f"{p}: a plan needs a non-empty 'drives' list")
    base = p.parent
    names = set()
    for k, d in enumerate(data["drives"]):
        where = f"{p}: drives[{k}]"
        if not isinstance(d, dict):
            raise ConfigError(f"{where} must be a mapping")
        for key in ("sequence", "recordings"):
            if key not in d:
                raise ConfigError(f"{where}: missing key '{key}'")
        if d["sequence"] in names:
            raise ConfigError(f"{where}: sequence {d['sequence']!r} appears twice")
        names.add(d["sequence"])
        if not (d.get("calib") or data.get("calib")):
            raise ConfigError(f"{where}: no calib (give one per drive or at the top)")
        recs = d["recordings"] if isinstance(d["recordings"], list) else [d["recordings"]]
        d["recordings"] = [str(base / r) for r in recs]
        d["calib"] = str(base / (d.get("calib") or data["calib"]))
    if data.get("config"):
        data["config"] = str(base / data["config"])
    return data


def ingest_plan(plan_path: str | os.PathLike[str], out: str | os.PathLike[str], *, jobs: int = 1,
                resume: bool = False, progress: bool = False) -> PlanResult:
    plan = load_plan(plan_path)
    cfg = IngestConfig.load(plan.get("config"))
    out = Path(out)
    results = []
    split: dict[str, list[str]] = {}
    for d in plan["drives"]:
        results.append(ingest(d["recordings"], d["calib"], out, d["sequence"], cfg, jobs=jobs, resume=resume,
                              progress=progress))
        if d.get("split"):
            split.setdefault(str(d["split"]), []).append(d["sequence"])
    info = read_dataset_json(out)
    write_dataset_json(out, info.sequences, {**info.split, **split})
    return PlanResult(out, results, split)
