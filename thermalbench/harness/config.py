"""Frozen, versioned benchmark configs, shipped as package data (``thermalbench/configs/<name>.yaml``).

``ltd-v2`` (the default) has ltd-v1's numbers and states the whole loop protocol (ltd-v1 left three of its
settings to the code's defaults, which a ltd-v1 load still fills in with the same values)."""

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
class BenchmarkConfig:
    name: str
    description: str
    trajectory: TrajectoryConfig
    depth: DepthConfig
    loops: LoopProtocol
    submission: SubmissionLimits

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
                               LoopProtocol.from_dict(data["loops"]), SubmissionLimits.from_dict(data["submission"]))
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


__all__ = ["DEFAULT_CONFIG", "BenchmarkConfig", "SubmissionLimits", "available_configs", "load_benchmark_config"]
