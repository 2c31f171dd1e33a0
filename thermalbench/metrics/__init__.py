"""The benchmark's metrics: one implementation each, used by official scoring and by training
validation alike. Definitions: docs/metrics.md and each module's docstring.

``METRIC_VERSION`` changes whenever a definition or its code changes a number; every result records it.
"""

from thermalbench.metrics.depth import DepthConfig, DepthMetrics, evaluate_depth
from thermalbench.metrics.loops import LoopMetrics, LoopProtocol, evaluate_loops
from thermalbench.metrics.trajectory import MetricError, TrajectoryConfig, TrajectoryMetrics, evaluate_trajectory

# 1.1.0 (2026-12-16): RPE pairs frames a frame delta apart by stamp and drops pairs across gaps (1.0.0 paired
# consecutive valid ground-truth poses, so a pair across a GNSS outage counted as one step)
METRIC_VERSION = "1.1.0"

__all__ = ["METRIC_VERSION", "DepthConfig", "DepthMetrics", "LoopProtocol", "LoopMetrics", "MetricError",
           "TrajectoryConfig", "TrajectoryMetrics", "evaluate_depth", "evaluate_loops", "evaluate_trajectory"]
