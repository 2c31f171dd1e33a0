"""classical-vo: the relative pose and scale from known geometry, and a run through the CLI."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from baselines.classical_vo import relative_pose, relative_scale, triangulate
from thermalbench.cli import main
from thermalbench.dataset import Dataset
from thermalbench.geometry import make_transform, rot_y


def _project(T_cam_world, X):
    Xc = X @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    return Xc[:, :2] / Xc[:, 2:3]


def test_pose_and_scale_of_a_known_motion_are_recovered_from_normalised_points():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-10, 10, 300), rng.uniform(-3, 3, 300), rng.uniform(5, 40, 300)])  # frame 0
    T1_0 = make_transform(rot_y(0.05), [0.1, 0.0, -1.0])  # 1 m forward, turning: x_1 = T1_0 x_0
    T2_1 = make_transform(rot_y(0.03), [0.05, 0.0, -2.0])  # 2 m forward: twice as fast
    T2_0 = T2_1 @ T1_0
    p0, p1, p2 = _project(np.eye(4), X), _project(T1_0, X), _project(T2_0, X)
    a, inl_a = relative_pose(p0, p1, 1e-4, 20)
    b, inl_b = relative_pose(p1, p2, 1e-4, 20)
    np.testing.assert_allclose(a[:3, :3], T1_0[:3, :3], atol=1e-6)
    np.testing.assert_allclose(a[:3, 3], T1_0[:3, 3] / np.linalg.norm(T1_0[:3, 3]), atol=1e-6)  # unit length
    assert inl_a.all() and inl_b.all()
    s_a = float(np.linalg.norm(T1_0[:3, 3]))  # the first pair sets the scale
    a[:3, 3] *= s_a
    pts_a = {k: x for k, x in enumerate(triangulate(a, p0, p1))}
    np.testing.assert_allclose(np.array(list(pts_a.values())), X, rtol=1e-5)  # metric with that scale
    pts_b = {k: x for k, x in enumerate(triangulate(b, p1, p2))}
    s = relative_scale(pts_a, a, pts_b, 10)
    assert s == pytest.approx(np.linalg.norm(T2_1[:3, 3]), rel=1e-5)  # the second step's metric length
    b[:3, 3] *= s
    np.testing.assert_allclose(b, T2_1, atol=1e-6)  # the second step at the first one's scale
    assert relative_scale(pts_a, a, {}, 10) is None  # nothing in common
    assert relative_pose(p0[:5], p1[:5], 1e-4, 20) is None  # too few points


def test_classical_vo_runs_through_the_cli_and_is_scored(tiny_dataset, tmp_path, capsys):
    ds, seq = tiny_dataset
    sub = tmp_path / "vo"
    assert main(["run", "classical-vo", "--dataset", str(ds), "--sequence", seq, "--out", str(sub)]) == 0
    printed = capsys.readouterr()
    assert "frames kept the previous motion" in printed.out
    n = len(Dataset(ds).sequence(seq))  # the run's progress: frames read, rate, and the time it took
    assert re.search(rf"^run classical-vo on {seq}: frame {n}/{n} \(100%\), [0-9.]+ frames/s, done in \d+s$",
                     printed.err, re.M), printed.err
    assert main(["-q", "run", "classical-vo", "--dataset", str(ds), "--sequence", seq, "--out", str(tmp_path / "q")]) == 0
    assert capsys.readouterr().err == ""  # --quiet: no progress
    assert main(["score", str(sub), "--dataset", str(ds), "--json", str(tmp_path / "r.json")]) == 0
    t = json.loads((tmp_path / "r.json").read_text())["trajectory"][seq]
    assert t["completeness"] == 1.0 and np.isfinite(t["ate_rmse_m"])
    assert main(["run", "classical-vo", "--dataset", str(ds), "--sequence", seq, "--out", str(tmp_path / "x"),
                 "--set", "ransac_px=0"]) == 2
    assert "ransac_px > 0" in capsys.readouterr().err
