"""Floors: trajectories that use no sensor data, so a method's error can be read against "knowing nothing".

:class:`ConstantVelocity`: the camera goes straight ahead (its +z axis) at a constant speed, ``step_m``
metres per frame, without turning. The speed does not matter once the harness aligns with Sim(3)
(monocular protocol); what is left is how far the drive is from a straight line.
``thermalbench run constant-velocity --dataset D --sequence S --out SUBMISSION`` writes it as a
trajectory-only submission for the same harness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baselines.method import Method, Preset
from thermalbench.dataset import Sequence
from thermalbench.errors import ConfigError
from thermalbench.harness.writer import SubmissionSequence


@dataclass(frozen=True)
class FloorConfig:
    step_m: float = 1.0  # metres per frame along the camera's +z axis

    def __post_init__(self) -> None:
        if not self.step_m > 0:
            raise ConfigError(f"step_m must be positive, got {self.step_m}")


def constant_velocity_poses(frames: int, step_m: float = 1.0) -> np.ndarray:
    """``T_world_cam (frames, 4, 4)``: identity rotations, ``step_m`` metres along +z per frame."""
    poses = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
    poses[:, 2, 3] = step_m * np.arange(frames, dtype=np.float64)
    return poses


class ConstantVelocity(Method):
    name = "constant-velocity"
    display_name = "constant-velocity floor"
    summary = "straight ahead at one metre per frame; uses no sensor data"
    inputs = frozenset()
    tasks = frozenset({"trajectory"})
    Config = FloorConfig
    presets = {"default": Preset(FloorConfig(), None, "the floor every method should beat")}
    measures_efficiency = False  # it reads nothing: its speed says nothing

    def run(self, sequence: Sequence, writer: SubmissionSequence) -> None:
        writer.trajectory(sequence.stamps_ns, constant_velocity_poses(len(sequence), self.config.step_m))

    def describe(self) -> str:
        return f"straight ahead at {self.config.step_m:g} m per frame; uses no sensor data"


__all__ = ["ConstantVelocity", "FloorConfig", "constant_velocity_poses"]
