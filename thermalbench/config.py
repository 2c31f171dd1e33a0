"""Typed configs from plain mappings (YAML): one parser for every setting read from a file, with errors
that name the file, the key and the type it expects."""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from thermalbench.errors import ConfigError

T = TypeVar("T")
INT64 = 2**63


def describe(hint: Any) -> str:
    """A type annotation in words: ``float | None`` is "a number or null"."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe(a) for a in args)
    if origin in (list, tuple):
        return f"a list of {describe(args[0]).removeprefix('a ').removeprefix('an ')}s" if args else "a list"
    if origin in (dict, Mapping):
        return "a mapping"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if dataclasses.is_dataclass(hint):
        return "a mapping"
    return {bool: "true or false", int: "an integer", float: "a number", str: "text", type(None): "null",
            Any: "any value"}.get(hint, getattr(hint, "__name__", str(hint)))


def conforms(value: Any, hint: Any) -> bool:
    """Whether a parsed YAML ``value`` is of type ``hint`` (a field annotation). Numbers are finite and
    integers fit int64; an integer is a number, a bool is neither; lists stand for tuples."""
    if hint is Any:
        return True
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(conforms(value, a) for a in args)
    if origin is typing.Literal:
        return value in args
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(conforms(v, a) for v, a in zip(value, args))
        return not args or all(conforms(v, args[0]) for v in value)
    if origin in (dict, Mapping):
        return isinstance(value, Mapping) and (not args or all(conforms(k, args[0]) and conforms(v, args[1])
                                                               for k, v in value.items()))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool) and -INT64 <= value < INT64
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if hint is str:
        return isinstance(value, str)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return isinstance(value, (Mapping, hint))
    return isinstance(value, hint) if isinstance(hint, type) else True


@functools.cache
def _hints(cls: type[Any]) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except (NameError, TypeError):  # an annotation naming a type only imported for type checking: unchecked
        return {}


def from_mapping(cls: type[T], data: Mapping[str, Any], what: str, convert: Mapping[str, Any] | None = None,
                 prefix: str = "") -> T:
    """``cls(**data)`` for a frozen dataclass, each value checked against its field's annotation first
    (nested dataclass fields parsed the same way), then ``convert[key](value)`` on the keys that need it
    (YAML lists to tuples, say).

    Raises:
        ConfigError: ``data`` is not a mapping, has unknown keys, a value of another type than its field's
            (naming ``what``, the key, the type expected and the value), or a value ``cls`` rejects. Keys
            of nested mappings are named ``prefix`` + key (``time.gap_factor``).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{what}: {prefix.rstrip('.') + ' ' if prefix else ''}expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(str(k) for k in set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{what}: unknown keys {', '.join(prefix + u for u in unknown)} "
                          f"(known: {', '.join(sorted(fields))})")
    hints = _hints(cls)  # type: ignore[arg-type]
    values = {}
    for k, v in data.items():
        hint = hints.get(k, Any)
        if isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(v, Mapping):
            v = from_mapping(hint, v, what, None, f"{prefix}{k}.")
        elif not conforms(v, hint):
            shown = repr(v)
            raise ConfigError(f"{what}: {prefix}{k} must be {describe(hint)}, got {shown[:60]}{'...' if len(shown) > 60 else ''}")
        values[k] = convert[k](v) if convert and k in convert else v
    try:
        return cls(**values)
    except (TypeError, ValueError, OverflowError) as exc:
        if isinstance(exc, ConfigError):
            if str(exc).startswith(what):
                raise
            raise ConfigError(f"{what}: {exc}") from exc
        raise ConfigError(f"{what}: {prefix}{exc}") from exc
