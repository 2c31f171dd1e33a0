"""The benchmark's metrics: one implementation each, used by official scoring and by training
validation alike. Definitions: docs/metrics.md and each module's docstring.

``METRIC_VERSION`` changes whenever a definition or its code changes a number; every result records it.
"""

from thermalbench.metrics.depth import DepthConfig, DepthMetrics, evaluate_depth
from thermalbench.metrics.loops import LoopMetricConfig, LoopMetrics, evaluate_loops
from thermalbench.metrics.trajectory import MetricError, TrajectoryConfig, TrajectoryMetrics, evaluate_trajectory

METRIC_VERSION = "1.0.0"

__all__ = ["METRIC_VERSION", "DepthConfig", "DepthMetrics", "LoopMetricConfig", "LoopMetrics", "MetricError",
           "TrajectoryConfig", "TrajectoryMetrics", "evaluate_depth", "evaluate_loops", "evaluate_trajectory"]
