"""The SLAM back end: pose-graph optimisation with true loops lowers the ATE of a drifted chain, and a
false loop does not wreck it (robust kernel)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gtsam", reason="gtsam (the 'learn' extra) runs the pose graph")

from baselines.slam.posegraph import PoseGraphConfig, optimize, relative  # noqa: E402
from thermalbench.errors import ConfigError  # noqa: E402
from thermalbench.geometry import Trajectory, make_transform, rot_z  # noqa: E402
from thermalbench.metrics.trajectory import TrajectoryConfig, evaluate_trajectory  # noqa: E402

LAP = 300


def _drifted(n=2 * LAP, seed=0):
    a = 2 * np.pi * np.arange(n) / LAP
    gt = make_transform(rot_z(a + np.pi / 2), np.stack([30 * np.cos(a), 30 * np.sin(a), 0 * a], 1))
    rng = np.random.default_rng(seed)
    chain = [gt[0]]
    for k in range(1, n):  # odometry with a yaw bias and noise: drift grows along the chain
        noise = make_transform(rot_z(rng.normal(0.002, 0.002)), rng.normal(0, 0.02, 3))
        chain.append(chain[-1] @ relative(gt, k - 1, k) @ noise)
    return gt, np.array(chain)


def _ate(gt, est):
    st = np.arange(len(gt)) * 100_000_000
    return evaluate_trajectory(Trajectory(st, gt), Trajectory(st, est), TrajectoryConfig(align="se3")).ate_rmse_m


@pytest.mark.parametrize("mode", ["se3", "sim3"])
def test_true_loops_lower_the_ate_of_a_drifted_graph(mode):
    gt, chain = _drifted()
    loops = [(k - LAP, k, relative(gt, k - LAP, k)) for k in range(LAP, 2 * LAP, 15)]
    before, after = _ate(gt, chain), _ate(gt, optimize(chain, loops, PoseGraphConfig(mode=mode)))
    # measured 2026-12-13: 10.04 m -> 0.18 m (se3), 0.21 m (sim3)
    assert before > 5 and after < 0.1 * before


def test_a_false_loop_does_not_wreck_the_graph():
    gt, chain = _drifted()
    loops = [(k - LAP, k, relative(gt, k - LAP, k)) for k in range(LAP, 2 * LAP, 15)]
    false = [(100, 250 + LAP, np.eye(4))]  # opposite sides of the circle claimed to be the same place
    robust = _ate(gt, optimize(chain, loops + false))  # the default Cauchy kernel
    plain = _ate(gt, optimize(chain, loops + false, PoseGraphConfig(loop_kernel="none")))
    # measured 2026-12-13: Cauchy 0.18 m (as without the false loop), Huber 2.2 m, no kernel 17.9 m
    assert robust < 0.5 and plain > 5


def test_pose_graph_errors():
    _, chain = _drifted(20)
    with pytest.raises(ConfigError, match=r"loop edge \(3, 25\) is outside the chain of 20 poses"):
        optimize(chain, [(3, 25, np.eye(4))])
    with pytest.raises(ConfigError, match="mode must be se3 or sim3"):
        PoseGraphConfig(mode="sl3")
    with pytest.raises(ConfigError, match="loop_kernel must be huber, cauchy"):
        PoseGraphConfig(loop_kernel="tukey")
