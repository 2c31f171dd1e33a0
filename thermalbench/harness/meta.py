"""``meta.yaml`` of a submission: one typed record, read by the validator and written by
:class:`~thermalbench.harness.writer.SubmissionWriter` (docs/submission-format.md).

Required keys: ``method``, ``version``, ``authors`` (a name or a list), ``inputs`` (some of
:data:`INPUT_KINDS` mapped to true/false). Optional: ``hardware``, ``fps``, ``memory_mb``,
``efficiency_measured``, ``resolution`` (the method's input, ``WIDTHxHEIGHT``), ``precision`` (``float32``...),
``depth_is_metric``, ``description``, ``url``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from thermalbench.errors import SubmissionError

INPUT_KINDS = ("thermal", "rgb", "lidar", "gnss", "external_data")
TASKS = ("trajectory", "depth", "loops")
META_REQUIRED = ("method", "version", "authors", "inputs")
META_OPTIONAL = ("hardware", "fps", "memory_mb", "efficiency_measured", "resolution", "precision", "depth_is_metric",
                 "description", "url")


MAX_NAME_CHARS = 120  # method, version, an author, hardware, precision, url: one table cell
MAX_DESCRIPTION_CHARS = 4000
MAX_EFFICIENCY = {"fps": 1e6, "memory_mb": 1e9}


def _line(text: str, key: str, where: str, limit: int) -> str:
    """``text`` as one line of a table: no control characters, at most ``limit`` characters."""
    if any(ord(c) < 32 or 0x7F <= ord(c) < 0xA0 or c in "\u2028\u2029" for c in text):
        raise SubmissionError(f"{where}: {key} holds a control character (a newline, tab or escape); one line of text")
    if len(text) > limit:
        raise SubmissionError(f"{where}: {key} is {len(text)} characters, more than {limit}")
    return text


@dataclass(frozen=True)
class SubmissionMeta:
    """What ``meta.yaml`` says of a submission; :meth:`to_dict` leaves out the optional keys that are None."""

    method: str
    version: str
    authors: tuple[str, ...]
    inputs: Mapping[str, bool] = field(default_factory=dict)
    hardware: str | None = None
    fps: float | None = None
    memory_mb: float | None = None
    efficiency_measured: bool | None = None
    resolution: str | None = None
    precision: str | None = None
    depth_is_metric: bool | None = None
    description: str | None = None
    url: str | None = None

    def __post_init__(self) -> None:
        # every input kind, absent ones false (as a parsed file has them)
        object.__setattr__(self, "inputs", {k: bool(self.inputs.get(k, False)) for k in INPUT_KINDS})
        object.__setattr__(self, "authors", tuple(self.authors))

    def to_dict(self) -> dict[str, Any]:
        """The mapping written to ``meta.yaml`` (and recorded in the score JSON)."""
        out: dict[str, Any] = {"method": self.method, "version": self.version, "authors": list(self.authors),
                               "inputs": {k: bool(self.inputs.get(k, False)) for k in INPUT_KINDS}}
        for k in META_OPTIONAL:
            v = getattr(self, k)
            if v is not None:
                out[k] = v
        return out

    def get(self, key: str, default: Any = None) -> Any:
        """``meta.yaml``'s value of ``key`` (None-valued optional keys read as ``default``)."""
        v = getattr(self, key, None) if key in META_REQUIRED + META_OPTIONAL else None
        return default if v is None else v

    @classmethod
    def from_mapping(cls, meta: object, where: str) -> SubmissionMeta:
        """Check a parsed ``meta.yaml``; every error names ``where`` (the file).

        Raises:
            SubmissionError: not a mapping, a missing or unknown key, or a value of the wrong kind.
        """
        if not isinstance(meta, dict):
            raise SubmissionError(f"{where}: must be a mapping of keys to values")
        missing = [k for k in META_REQUIRED if k not in meta]
        if missing:
            raise SubmissionError(f"{where}: missing key(s) {', '.join(missing)}")
        unknown = sorted(str(k) for k in set(meta) - set(META_REQUIRED) - set(META_OPTIONAL))
        if unknown:
            raise SubmissionError(f"{where}: unknown key(s) {', '.join(unknown)}")
        values: dict[str, Any] = {}
        for k in ("method", "version"):
            if not isinstance(meta[k], (str, int, float)) or isinstance(meta[k], bool) or not str(meta[k]).strip():
                raise SubmissionError(f"{where}: {k} must be a non-empty string")
            values[k] = _line(str(meta[k]), k, where, MAX_NAME_CHARS)
            if "(reported)" in values[k].lower().replace(" ", ""):
                raise SubmissionError(f"{where}: {k} may not contain '(reported)': that label marks the figures "
                                      "copied from papers (leaderboard/reported), which a submission is not")
        authors = [meta["authors"]] if isinstance(meta["authors"], str) else meta["authors"]
        if not isinstance(authors, list) or not authors or len(authors) > 200 or not all(isinstance(a, str) for a in authors):
            raise SubmissionError(f"{where}: authors must be a name or a list of up to 200 names")
        values["authors"] = tuple(_line(a, "authors", where, MAX_NAME_CHARS) for a in authors)
        inputs = meta["inputs"]
        if (not isinstance(inputs, dict) or set(inputs) - set(INPUT_KINDS)
                or not all(isinstance(v, bool) for v in inputs.values())):
            raise SubmissionError(f"{where}: inputs must map some of {', '.join(INPUT_KINDS)} to true/false")
        values["inputs"] = {k: bool(inputs.get(k, False)) for k in INPUT_KINDS}
        for k in ("fps", "memory_mb"):
            v = meta.get(k)
            if v is not None and (not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v)
                                  or not 0 < v <= MAX_EFFICIENCY[k]):
                raise SubmissionError(f"{where}: {k} must be a positive number up to {MAX_EFFICIENCY[k]:g}")
        for k in ("depth_is_metric", "efficiency_measured"):
            if k in meta and not isinstance(meta[k], bool):
                raise SubmissionError(f"{where}: {k} must be true or false")
        res = meta.get("resolution")
        if res is not None and not (isinstance(res, str) and len(p := res.split("x")) == 2
                                    and all(x.isdigit() and x.isascii() and 0 < len(x) <= 5 for x in p)):
            raise SubmissionError(f"{where}: resolution must be WIDTHxHEIGHT (e.g. 640x480), got {str(res)[:40]!r}")
        for k in ("hardware", "precision", "description", "url"):
            if meta.get(k) is not None and not isinstance(meta[k], str):
                raise SubmissionError(f"{where}: {k} must be text")
            if meta.get(k) is not None:
                limit = MAX_DESCRIPTION_CHARS if k == "description" else MAX_NAME_CHARS
                if len(meta[k]) > limit:
                    raise SubmissionError(f"{where}: {k} is {len(meta[k])} characters, more than {limit}")
        for k in META_OPTIONAL:
            if k in meta:
                values[k] = meta[k]
        return cls(**values)

    def replace(self, **changes: Any) -> SubmissionMeta:
        """A copy with ``changes`` applied (checked like a parsed file)."""
        return SubmissionMeta.from_mapping({**self.to_dict(), **changes}, "meta")


__all__ = ["INPUT_KINDS", "META_OPTIONAL", "META_REQUIRED", "TASKS", "SubmissionMeta"]
