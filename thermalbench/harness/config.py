"""Frozen, versioned benchmark configs, shipped as package data (``thermalbench/configs/<name>.yaml``).

``ltd-v2`` (the default) has ltd-v1's numbers and states the whole loop protocol (ltd-v1 left three of its
settings to the code's defaults, which a ltd-v1 load still fills in with the same values). ``ltd-v3`` has ltd-v2's
numbers and adds the evaluation server's policy (its ``server`` section, :class:`ServerPolicy`): what the server
accepts of an upload and which of its scores it shows; the server serves only a config that has one."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from thermalbench.config import from_mapping
from thermalbench.errors import ConfigError
from thermalbench.fileio import read_yaml
from thermalbench.metrics import DepthConfig, LoopProtocol, TrajectoryConfig

DEFAULT_CONFIG = "ltd-v2"


@dataclass(frozen=True)
class SubmissionLimits:
    """What a submission may be: stamp tolerance, archive limits, value ranges."""

    stamp_tolerance_ns: int = 1_000_000
    max_files: int = 200_000
    max_total_bytes: int = 20_000_000_000
    max_compression_ratio: float = 200.0
    max_quaternion_norm_error: float = 1e-3
    max_depth_m: float = 1000.0

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SubmissionLimits:
        return from_mapping(cls, d, "submission limits")


@dataclass(frozen=True)
class ServerPolicy:
    """What the evaluation server accepts of an upload, checked from the zip's central directory before anything
    is unpacked (:func:`thermalbench.server.public.entry_budget`), and after validation:

    - ``min_coverage``: the share of a sequence's frames that its trajectory (poses) or its depth (maps) must
      cover, so that no score of a few frames exists (a score of 3 poses locates their ground truth);
    - ``max_compression_ratio``: the archive's unpacked bytes over its compressed bytes (the CLI's limit, per
      entry, is looser);
    - ``max_meta_bytes``: ``meta.yaml`` and ``run.json`` each; ``max_pose_line_bytes``: per frame of a trajectory
      file; ``max_loop_bytes_per_frame``: per frame of a loops CSV; ``max_depth_overhead_bytes``: a depth map's
      bytes beyond its pixels (2 bytes each in a PNG, up to 8 in a ``.npy``: float64): the limits add up to the benchmark's
      expected size, so an upload can unpack no more than a full submission of the served sequences.
    """

    min_coverage: float
    max_compression_ratio: float
    max_meta_bytes: int
    max_pose_line_bytes: int
    max_loop_bytes_per_frame: int
    max_depth_overhead_bytes: int

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ServerPolicy:
        pol = from_mapping(cls, d, "server policy")
        if not 0.0 < pol.min_coverage <= 1.0:
            raise ConfigError(f"server policy: min_coverage {pol.min_coverage!r} is not in (0, 1]")
        return pol


@dataclass(frozen=True)
class BenchmarkConfig:
    name: str
    description: str
    trajectory: TrajectoryConfig
    depth: DepthConfig
    loops: LoopProtocol
    submission: SubmissionLimits
    server: ServerPolicy | None = None  # ltd-v1 and ltd-v2 have none: the evaluation server does not serve them

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def available_configs() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("thermalbench.configs").iterdir() if p.name.endswith(".yaml"))


def load_benchmark_config(name_or_path: str) -> BenchmarkConfig:
    """A shipped config by name (``ltd-v2``) or a YAML file.

    Raises:
        ConfigError: unknown name (the shipped ones are listed), bad file, unknown or missing keys.
    """
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        data = read_yaml(p, ConfigError)
        where = str(p)
    else:
        if name_or_path not in available_configs():
            raise ConfigError(f"unknown benchmark config {name_or_path!r}; shipped: {', '.join(available_configs())}")
        res = resources.files("thermalbench.configs") / f"{name_or_path}.yaml"
        import yaml

        data = yaml.safe_load(res.read_text())
        where = name_or_path
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: a benchmark config must be a mapping")
    missing = {"name", "trajectory", "depth", "loops", "submission"} - set(data)
    if missing:
        raise ConfigError(f"{where}: missing keys {', '.join(sorted(missing))}")
    try:
        return BenchmarkConfig(str(data["name"]), str(data.get("description", "")),
                               TrajectoryConfig.from_dict(data["trajectory"]), DepthConfig.from_dict(data["depth"]),
                               LoopProtocol.from_dict(data["loops"]), SubmissionLimits.from_dict(data["submission"]),
                               ServerPolicy.from_dict(data["server"]) if "server" in data else None)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


__all__ = ["DEFAULT_CONFIG", "BenchmarkConfig", "ServerPolicy", "SubmissionLimits", "available_configs", "load_benchmark_config"]
