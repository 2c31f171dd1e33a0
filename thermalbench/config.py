"""Typed configs from plain mappings (YAML), with errors that name the config and the key."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

from thermalbench.errors import ConfigError

T = TypeVar("T")


def from_mapping(cls: type[T], data: Mapping[str, Any], what: str, convert: Mapping[str, Any] | None = None) -> T:
    """``cls(**data)`` for a frozen dataclass, after ``convert[key](value)`` on the keys that need it
    (YAML lists to tuples, say).

    Raises:
        ConfigError: ``data`` is not a mapping, has unknown keys, or a value ``cls`` rejects.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{what}: expected a mapping, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{what}: unknown keys {', '.join(sorted(unknown))}")
    values = {k: (convert[k](v) if convert and k in convert else v) for k, v in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{what}: {exc}") from exc
