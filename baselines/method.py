"""The method interface: what every method scored by thermalbench declares and does (docs/methods.md).

A method is a :class:`Method` subclass, registered by name in :mod:`baselines.registry`. It declares

- ``name`` (the CLI's), ``display_name`` (``meta.yaml``'s ``method``), ``summary``;
- ``inputs``: the sensors and data it reads (some of :data:`~thermalbench.harness.meta.INPUT_KINDS`);
- ``tasks``: what it may write (some of ``trajectory``, ``depth``, ``loops``);
- ``Config``: a frozen dataclass of its run settings, with named ``presets`` (:class:`Preset`, each
  saying which row of the paper it stands for, if any); the first preset is the default.

It is made from one config (``Method(config)``: cheap, no file read), :meth:`~Method.prepare` loads what it
needs once (weights; not timed), and :meth:`~Method.run` turns one dataset sequence into what a
:class:`~thermalbench.harness.writer.SubmissionSequence` takes. :func:`baselines.runner.run_method` does the rest
(the submission folder, ``meta.yaml`` from the declarations, ``run.json``, the timing and peak RSS).

A trainable method also declares ``TrainConfig`` and ``train_presets`` and implements the class method
:meth:`~Method.train`; ``resumable`` says whether it continues an interrupted run. Its checkpoints record
the method's name and the input they were trained on (:class:`InputSpec`), so a checkpoint of another
method or another input is refused by name.

This module imports no torch: listing methods, checking options and resolving configs work without it.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

from thermalbench.dataset import Dataset, Sequence
from thermalbench.errors import ConfigError
from thermalbench.harness.meta import INPUT_KINDS, TASKS
from thermalbench.harness.writer import SubmissionSequence


@dataclass(frozen=True)
class Preset:
    """A named config of a method, and the row of the paper's tables it stands for (None: none)."""

    config: Any
    paper_row: str | None = None
    description: str = ""


@dataclass(frozen=True)
class TrainOptions:
    """How to train (not what: that is the config): a step cap, the device, whether to continue a run."""

    max_steps: int | None = None
    device: str = "cpu"
    resume: bool = False

    def __post_init__(self) -> None:
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {self.max_steps}")


@dataclass(frozen=True)
class ExportOptions:
    """What an export takes beyond the weights: a second network's weights (LoopNet for DarkSLAM), the dataset
    whose train split calibrates int8, and how many of its frames."""

    loop_weights: str | None = None
    dataset: str | None = None
    calibration_frames: int = 32  # checked by the method's export, which a library caller reaches directly


class ExportReport(Protocol):
    """What an export returns: its model folder and a one-line summary."""

    out: Path

    def summary(self) -> str: ...


@dataclass(frozen=True)
class InputSpec:
    """What a network was trained on, recorded in its checkpoint: ``width x height`` frames of ``channels``
    channels, normalised as ``(x - mean) / std`` from [0, 1], undistorted or not, and its architecture."""

    width: int
    height: int
    channels: int = 1
    mean: float = 0.0
    std: float = 1.0
    undistort: bool = False
    architecture: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {"architecture": dict(self.architecture)}

    @classmethod
    def from_dict(cls, data: object, where: str) -> InputSpec:
        """Raises: ConfigError naming ``where`` when ``data`` is not an input spec."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: the checkpoint's input_spec is not a mapping")
        from thermalbench.config import from_mapping

        return from_mapping(cls, data, f"{where}: input_spec")

    def describe(self) -> str:
        norm = f"(x - {self.mean:g}) / {self.std:g}" if (self.mean, self.std) != (0.0, 1.0) else "[0, 1]"
        return f"{self.width}x{self.height}x{self.channels} {norm}{', undistorted' if self.undistort else ''}"


BACKENDS = ("torch", "onnxruntime", "openvino")  # how a method's networks run (baselines.nn.engines)
PRECISIONS = ("fp32", "bf16", "int8")


def check_backend(backend: str, precision: str) -> None:
    """Refuse an unknown inference backend or precision, and int8 on torch.

    Raises:
        ConfigError: naming the choices.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if backend == "torch" and precision == "int8":
        raise ConfigError("precision int8 runs on backend onnxruntime or openvino (thermalbench export writes the "
                          "calibrated model), not on torch")


def check_checkpoint(state: object, method: str, where: str) -> None:
    """Refuse a checkpoint written by another method (checkpoints that predate the ``method`` key pass).

    Raises:
        ConfigError: ``state`` records another method's name.
    """
    other = state.get("method") if isinstance(state, Mapping) else None
    if other is not None and other != method:
        raise ConfigError(f"{where}: a checkpoint of {other}, not of {method}")


class TrainReport(Protocol):
    """What training returns: its run folder and a one-paragraph summary."""

    run_dir: Path

    def summary(self) -> str: ...


class Method(ABC):
    """A method scored by thermalbench; see the module docstring."""

    name: ClassVar[str]
    display_name: ClassVar[str]
    summary: ClassVar[str]
    inputs: ClassVar[frozenset[str]]
    tasks: ClassVar[frozenset[str]]
    Config: ClassVar[type[Any]]
    presets: ClassVar[Mapping[str, Preset]]
    # False for floors and other runs whose speed means nothing (meta.yaml then carries no fps)
    measures_efficiency: ClassVar[bool] = True
    # trainable methods
    TrainConfig: ClassVar[type[Any] | None] = None
    train_presets: ClassVar[Mapping[str, Preset]] = {}
    resumable: ClassVar[bool] = False

    def __init__(self, config: Any) -> None:
        if not isinstance(config, self.Config):
            raise ConfigError(f"{self.name}: expected a {self.Config.__name__}, got {type(config).__name__}")
        self.config = config

    @classmethod
    def trainable(cls) -> bool:
        return cls.TrainConfig is not None

    def prepare(self) -> None:  # noqa: B027 - a method without weights has nothing to load
        """Load what :meth:`run` needs (weights), once, before any sequence; not timed."""

    @abstractmethod
    def run(self, sequence: Sequence, writer: SubmissionSequence) -> None:
        """Write what the method makes of ``sequence`` (one pass, in frame order) through ``writer``."""

    def weight_files(self) -> list[Path]:
        """The files of weights :meth:`prepare` read (their digests go into ``run.json``)."""
        return []

    def hardware(self) -> str:
        return "cpu"

    def input_resolution(self) -> str | None:
        """``WIDTHxHEIGHT`` of what the method computes on (after :meth:`prepare`), for the efficiency row."""
        return None

    def precision(self) -> str | None:
        """The arithmetic the method runs in (``float32``, ``bfloat16`` ...), for the efficiency row."""
        return None

    def run_display_name(self) -> str:
        """``meta.yaml``'s method name of this run (the leaderboard's row): :attr:`display_name` unless the config
        makes it another row (``orbslam3`` on RGB or thermal frames)."""
        return self.display_name

    def run_inputs(self) -> frozenset[str]:
        """The inputs this run reads (``meta.yaml``'s): :attr:`inputs` unless the config picks some of them."""
        return self.inputs

    def sequence_record(self, name: str) -> dict[str, Any]:
        """What ``run.json`` records of sequence ``name`` after it ran, beyond its frames and seconds."""
        return {}

    def notes(self) -> list[str]:
        """What the run's summary adds after the sequences ran ("2 loop closures", say)."""
        return []

    def describe(self) -> str:
        """``meta.yaml``'s description of this run."""
        return self.summary

    @classmethod
    def train(cls, dataset: Dataset, run_dir: Path, config: Any, options: TrainOptions) -> TrainReport:
        """Train into ``run_dir`` (config.json, checkpoints, logs) from the dataset's train split only."""
        raise ConfigError(f"{cls.name} is not trainable")

    @classmethod
    def exportable(cls) -> bool:
        return cls.export.__func__ is not Method.export.__func__  # type: ignore[attr-defined]

    @classmethod
    def export(cls, weights: str, out: Path, options: ExportOptions) -> ExportReport:
        """Write the networks of a training run as ONNX models into ``out`` (``thermalbench export``)."""
        raise ConfigError(f"{cls.name} has no networks to export")


# ------------------------------------------------------------------ configs
def _coerce(current: Any, value: Any, key: str, what: str) -> Any:
    """``value`` as the type of the preset's ``current`` value (YAML lists as tuples, ints as floats)."""
    if current is None or value is None:
        return value
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{what}: {key} must be true or false, got {value!r}")
        return value
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(current, tuple) and isinstance(value, (list, tuple)):
        return tuple(value)
    if isinstance(current, (int, float, str)) and (not isinstance(value, type(current)) or isinstance(value, bool)):
        raise ConfigError(f"{what}: {key} must be a {type(current).__name__}, got {value!r}")
    return value


def resolve(config_type: type[Any], presets: Mapping[str, Preset], preset: str | None,
            overrides: Mapping[str, Any] | None, what: str) -> Any:
    """The preset ``preset`` (default: the first) with ``overrides`` applied, checked key by key.

    Raises:
        ConfigError: an unknown preset (the known ones are listed), an unknown key (the config's keys are
            listed), a value of the wrong type or one the config rejects.
    """
    from thermalbench.config import from_mapping

    name = preset if preset is not None else next(iter(presets))
    if name not in presets:
        raise ConfigError(f"{what}: unknown preset {name!r}; presets: {', '.join(presets)}")
    base = dataclasses.asdict(presets[name].config)
    over = dict(overrides or {})
    unknown = sorted(set(over) - set(base))
    if unknown:
        raise ConfigError(f"{what}: unknown keys {', '.join(unknown)}; its keys: {', '.join(base)}")
    for k, v in over.items():
        base[k] = _coerce(base[k], v, k, what)
    return from_mapping(config_type, base, f"{what} preset {name}")


def describe_method(cls: type[Method]) -> dict[str, Any]:
    """What ``thermalbench methods --json`` says of a method."""

    def presets(table: Mapping[str, Preset]) -> list[dict[str, Any]]:
        return [{"name": k, "paper_row": p.paper_row, "description": p.description} for k, p in table.items()]

    return {"name": cls.name, "display_name": cls.display_name, "summary": cls.summary,
            "inputs": sorted(cls.inputs), "tasks": sorted(cls.tasks), "trainable": cls.trainable(),
            "resumable": cls.resumable, "run_presets": presets(cls.presets), "train_presets": presets(cls.train_presets),
            "run_keys": [f.name for f in dataclasses.fields(cls.Config)],
            "train_keys": [f.name for f in dataclasses.fields(cls.TrainConfig)] if cls.TrainConfig else []}


def check_declaration(cls: type[Method]) -> None:
    """Check what a method class declares (the registry does, for every method it hands out).

    Raises:
        ConfigError: a missing declaration, unknown inputs or tasks, a preset of another config type.
    """
    for attr in ("name", "display_name", "summary", "inputs", "tasks", "Config", "presets"):
        if not hasattr(cls, attr):
            raise ConfigError(f"method class {cls.__name__} does not declare {attr}")
    if not dataclasses.is_dataclass(cls.Config):
        raise ConfigError(f"method {cls.name}: Config must be a dataclass")
    bad = sorted(set(cls.inputs) - set(INPUT_KINDS)) + sorted(set(cls.tasks) - set(TASKS))
    if bad or not cls.tasks:
        raise ConfigError(f"method {cls.name}: unknown inputs or tasks {', '.join(bad) or '(no tasks)'}; inputs: "
                          f"{', '.join(INPUT_KINDS)}; tasks: {', '.join(TASKS)}")
    tables = [(cls.Config, cls.presets)] + ([(cls.TrainConfig, cls.train_presets)] if cls.TrainConfig else [])
    for config_type, table in tables:
        if not table:
            raise ConfigError(f"method {cls.name}: no presets of {config_type.__name__}")
        for k, p in table.items():
            if not isinstance(p.config, config_type):
                raise ConfigError(f"method {cls.name}: preset {k} is not a {config_type.__name__}")


__all__ = ["BACKENDS", "PRECISIONS", "ExportOptions", "ExportReport", "InputSpec", "Method", "Preset", "TrainOptions", "TrainReport", "check_backend", "check_checkpoint", "check_declaration",
           "describe_method", "resolve"]
