"""Floors: trajectories that use no sensor data, so a method's error can be read against "knowing nothing".

``constant_velocity``: the camera goes straight ahead (its +z axis) at a constant speed, one metre per frame,
without turning. The speed does not matter once the harness aligns with Sim(3) (monocular protocol); what
is left is how far the drive is from a straight line. ``thermalbench run constant-velocity --dataset D
--sequence S --out SUBMISSION`` writes it as a trajectory-only submission for the same harness.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from baselines.runs import open_run
from thermalbench import __version__
from thermalbench.fileio import atomic_write_text
from thermalbench.geometry import write_tum


@dataclass
class FloorResult:
    submission: Path
    frames: int

    def summary(self) -> str:
        return f"wrote {self.submission}: {self.frames} poses (constant velocity, straight ahead)"


def constant_velocity(dataset: str | Path, sequence: str, out: str | Path) -> FloorResult:
    """Write the constant-velocity trajectory of ``dataset/sequence`` as a submission folder ``out``.

    Raises:
        DatasetError: unknown sequence, an existing non-empty ``out``.
    """
    seq, out = open_run(dataset, sequence, out)
    poses = np.broadcast_to(np.eye(4), (len(seq), 4, 4)).copy()
    poses[:, 2, 3] = np.arange(len(seq), dtype=np.float64)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    write_tum(out / "trajectories" / f"{sequence}.tum", seq.stamps_ns, poses)
    meta = {"method": "constant-velocity floor", "version": __version__, "authors": ["thermalbench"],
            "inputs": {"thermal": False, "rgb": False, "lidar": False, "gnss": False, "external_data": False},
            "description": "straight ahead at one metre per frame; uses no sensor data"}
    atomic_write_text(out / "meta.yaml", yaml.safe_dump(meta, sort_keys=True))
    return FloorResult(out, len(seq))


__all__ = ["FloorResult", "constant_velocity"]
