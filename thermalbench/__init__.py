"""thermalbench: dataset toolkit and benchmark suite for monocular thermal SLAM.

Importing this package never imports torch; the learned methods live in ``baselines``.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from thermalbench.errors import ThermalBenchError

try:
    __version__ = version("thermalbench")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["ThermalBenchError", "__version__"]
