"""Ground truth derived from a sequence: keyframe loop-closure labels and LiDAR depth."""

from thermalbench.groundtruth.loops import LoopLabels, label_loops, label_sequence
from thermalbench.metrics.loops import LoopProtocol

__all__ = ["LoopLabels", "LoopProtocol", "label_loops", "label_sequence"]
