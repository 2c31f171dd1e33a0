"""Ground truth derived from a sequence: keyframe loop-closure labels (and, later, LiDAR depth)."""

from thermalbench.groundtruth.loops import LoopConfig, LoopLabels, label_loops, label_sequence

__all__ = ["LoopConfig", "LoopLabels", "label_loops", "label_sequence"]
