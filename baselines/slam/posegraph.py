"""Pose-graph optimisation with gtsam: odometry edges between consecutive poses, loop edges with a
robust (Huber) kernel, in SE(3) or Sim(3) (``Similarity3``: absorbs the monocular scale drift).

Poses are ``T_world_frame`` ``(N, 4, 4)``; an edge ``(i, j, T_i_j)`` says ``T_world_j = T_world_i @ T_i_j``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import ConfigError


@dataclass(frozen=True)
class PoseGraphConfig:
    mode: str = "se3"  # se3 | sim3
    odom_sigma_rot: float = 0.01  # rad
    odom_sigma_trans: float = 0.05  # m
    loop_sigma_rot: float = 0.02
    loop_sigma_trans: float = 0.10
    loop_kernel: str = "cauchy"  # robust kernel of loop edges (huber | cauchy | geman_mcclure | none)
    loop_kernel_width: float = 1.0  # in sigmas
    max_iterations: int = 100
    # per-axis sigmas in gtsam's Pose3 tangent order (rx ry rz tx ty tz), replacing the scalar ones when given
    odom_sigmas: tuple[float, ...] = ()
    loop_sigmas: tuple[float, ...] = ()

    @classmethod
    def from_information(cls, odom_information: tuple[float, ...], loop_factor: float, mode: str = "se3",
                         loop_kernel: str = "none") -> PoseGraphConfig:
        """Sigmas from a diagonal odometry information matrix (rx ry rz tx ty tz) and loops ``loop_factor``
        times as informative (CL-SLAM: odometry ``inv(diag(1, 1, 0.1, 1, 1, 0.1))``, loops half of it)."""
        odom = tuple(float(1.0 / np.sqrt(v)) for v in odom_information)
        return cls(mode=mode, loop_kernel=loop_kernel, odom_sigmas=odom,
                   loop_sigmas=tuple(float(x / np.sqrt(loop_factor)) for x in odom))

    def __post_init__(self) -> None:
        for name in ("odom_sigmas", "loop_sigmas"):
            v = getattr(self, name)
            if v and (len(v) != 6 or not all(x > 0 for x in v)):
                raise ConfigError(f"pose graph {name}: six positive sigmas (rx ry rz tx ty tz), got {v}")
        if self.mode not in ("se3", "sim3"):
            raise ConfigError(f"pose graph mode must be se3 or sim3, got {self.mode!r}")
        if self.loop_kernel not in ("huber", "cauchy", "geman_mcclure", "none"):
            raise ConfigError(f"loop_kernel must be huber, cauchy, geman_mcclure or none, got {self.loop_kernel!r}")


def relative(poses: NDArray[np.float64], i: int, j: int) -> NDArray[np.float64]:
    """``T_i_j = inv(T_world_i) @ T_world_j``."""
    return np.linalg.inv(poses[i]) @ poses[j]


def optimize(poses: NDArray[np.float64], loops: list[tuple[int, int, NDArray[np.float64]]],
             cfg: PoseGraphConfig | None = None) -> NDArray[np.float64]:
    """Optimise a chain of ``poses`` (their consecutive relative poses are the odometry edges) with
    ``loops``; the first pose is held fixed. Returns the optimised ``(N, 4, 4)`` poses (Sim(3): the
    rotation and translation of each optimised similarity, its scale folded into later relative poses).

    Raises:
        ConfigError: a loop index outside the chain.
    """
    import gtsam

    cfg = cfg or PoseGraphConfig()
    n = len(poses)
    for i, j, _ in loops:
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise ConfigError(f"loop edge ({i}, {j}) is outside the chain of {n} poses")
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    sim = cfg.mode == "sim3"
    odom = list(cfg.odom_sigmas) or [cfg.odom_sigma_rot] * 3 + [cfg.odom_sigma_trans] * 3
    loop = list(cfg.loop_sigmas) or [cfg.loop_sigma_rot] * 3 + [cfg.loop_sigma_trans] * 3
    if sim:  # Similarity3 tangent: [rotation, translation, log scale]
        odom_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(odom + [0.01]))
        loop_base = gtsam.noiseModel.Diagonal.Sigmas(np.array(loop + [0.05]))
        prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.full(7, 1e-6))
    else:  # Pose3 tangent: [rotation, translation]
        odom_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(odom))
        loop_base = gtsam.noiseModel.Diagonal.Sigmas(np.array(loop))
        prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-6))
    kernels = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
               "geman_mcclure": gtsam.noiseModel.mEstimator.GemanMcClure}
    loop_noise = (loop_base if cfg.loop_kernel == "none" else
                  gtsam.noiseModel.Robust.Create(kernels[cfg.loop_kernel].Create(cfg.loop_kernel_width),  # type: ignore[attr-defined]
                                                 loop_base))

    def pose(T: NDArray[np.float64]):  # type: ignore[no-untyped-def]
        if sim:
            return gtsam.Similarity3(gtsam.Rot3(T[:3, :3]), T[:3, 3], 1.0)
        return gtsam.Pose3(gtsam.Rot3(T[:3, :3]), T[:3, 3])

    Between = gtsam.BetweenFactorSimilarity3 if sim else gtsam.BetweenFactorPose3
    Prior = gtsam.PriorFactorSimilarity3 if sim else gtsam.PriorFactorPose3
    graph.add(Prior(0, pose(poses[0]), prior_noise))
    for k in range(n):
        values.insert(k, pose(poses[k]))
        if k > 0:
            graph.add(Between(k - 1, k, pose(relative(poses, k - 1, k)), odom_noise))
    for i, j, T in loops:
        graph.add(Between(i, j, pose(T), loop_noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cfg.max_iterations)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for k in range(n):
        if sim:
            s = result.atSimilarity3(k)
            out[k, :3, :3] = s.rotation().matrix()
            out[k, :3, 3] = s.translation()
        else:
            p = result.atPose3(k)
            out[k, :3, :3] = p.rotation().matrix()
            out[k, :3, 3] = p.translation()
    return out
