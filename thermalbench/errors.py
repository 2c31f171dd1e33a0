"""Typed errors of thermalbench.

Library code raises these and never prints or exits; the CLI maps every
:class:`ThermalBenchError` to a one-line message and exit code 2.
"""

from __future__ import annotations


class ThermalBenchError(Exception):
    """Base class of every error thermalbench raises on purpose."""


class ConfigError(ThermalBenchError, ValueError):
    """A setting, option or configuration file is invalid."""


class CalibError(ThermalBenchError, ValueError):
    """A calibration file is missing a key or holds an invalid value."""


class SynthError(ThermalBenchError):
    """The synthetic recording generator could not write its output."""


class DatasetError(ThermalBenchError):
    """A dataset on disk is missing files or does not follow the dataset format."""


class RecordingError(ThermalBenchError):
    """A recording (bag, MCAP file, frame folder) cannot be read."""


class SubmissionError(ThermalBenchError, ValueError):
    """A submission that is malformed, unsafe or does not fit the dataset (names the file and line)."""


class OutputError(ThermalBenchError):
    """An output path that must not be written: a folder, a file inside a dataset, or a file of another kind
    that would be replaced (``--overwrite`` insists)."""
