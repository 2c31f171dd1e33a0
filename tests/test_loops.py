"""Keyframe loop labels: synthetic truth, real tracks, and the written product."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from thermalbench.cli import main
from thermalbench.errors import ConfigError
from thermalbench.geometry import read_tum
from thermalbench.groundtruth.loops import LoopProtocol, headings_of, label_loops
from thermalbench.ingest import ingest
from thermalbench.synth import SynthConfig, synthesize
from thermalbench.verify import verify

from .helpers import realdata


def _kitti_enu(path):
    P = np.loadtxt(path).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(P), 1, 1))
    T[:, :3, :] = P
    M = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)  # camera (x right, y down, z fwd) to x-y ground
    Tw = T.copy()
    Tw[:, :3, :3] = M @ T[:, :3, :3]
    Tw[:, :3, 3] = T[:, :3, 3] @ M.T
    return Tw


def test_synthetic_revisit_events_are_found_without_false_events(tmp_path):
    """Every true revisit of a 120 s drive (2 same, 1 opposite) and nothing else, from the true poses."""
    from thermalbench.synth.generate import drive_revisits
    from thermalbench.synth.render import World
    from thermalbench.synth.rig import Rig

    cfg = SynthConfig(duration_s=120)
    truth_events = drive_revisits(cfg)
    route = World.route_only(cfg)
    t = np.arange(0, 120, 0.1)
    poses = route.body_poses(t) @ Rig.from_config(cfg).T_body_thermal
    stamps = cfg.start_ns + np.rint(t * 1e9).astype(np.int64)
    labels = label_loops(np.arange(len(t)), stamps, poses[:, :3, 3], headings_of(poses))
    # an event that starts in the drive's last 15 m is cut short by its end, and the truth drops events under 15 m:
    # since the corners were blended the car reaches an opposite pass at 118.5 s (one keyframe, 3 pairs)
    s = route.arc_length(t)
    whole = [e for e in labels.events if s[-1] - s[e.query_first] >= 15.0]
    assert len(whole) == len(truth_events) == 3 and len(labels.events) - len(whole) <= 1
    for ev in truth_events:
        hits = [e for e in whole if e.direction == ev.direction
                and stamps[e.query_first] <= ev.query_end_ns and stamps[e.query_last] >= ev.query_start_ns]
        assert len(hits) == 1, ev
    csv_text = labels.to_csv()
    assert csv_text.splitlines()[0] == "query,match,query_stamp_ns,match_stamp_ns,distance_m,heading_diff_deg,event_id,direction"
    for p in labels.pairs:
        assert p["query"] % 15 == 0 and p["query"] - p["match"] >= 150 and p["distance_m"] <= 10


@pytest.mark.realdata
def test_kitti00_revisits():
    """KITTI 00 ground truth: the four known same-direction revisits of the start and the loops."""
    Tw = _kitti_enu(realdata("evo_kitti00/KITTI_00_gt.txt"))
    n = len(Tw)
    labels = label_loops(np.arange(n), np.arange(n) * 100_000_000, Tw[:, :3, 3], headings_of(Tw))
    same = [(e.query_first, e.query_last) for e in labels.events if e.direction == "same"]
    # measured 2026-12-13 with loops-v1 defaults; documented in docs/ground-truth.md
    assert same == [(1575, 1635), (2445, 2475), (3285, 3840), (4440, 4530)]
    assert sum(e.direction == "opposite" for e in labels.events) == 2
    wider = label_loops(np.arange(n), np.arange(n) * 100_000_000, Tw[:, :3, 3], headings_of(Tw),
                        LoopProtocol(radius_m=20.0))
    assert len(wider.pairs) > len(labels.pairs)  # the radius is sweepable


@pytest.mark.realdata
def test_caltech_and_gpx_tracks():
    tr = read_tum(realdata("caltech_rgbt_gt/NorthField-2022-07-26-10-39-11.txt"))
    v = np.gradient(tr.positions[:, :2], axis=0)  # position-only truth: heading from the track
    lab = label_loops(np.arange(len(tr)), tr.stamps_ns, tr.positions, np.arctan2(v[:, 1], v[:, 0]),
                      LoopProtocol(keyframe_every=30, min_separation_frames=300))  # 20 Hz: the paper's 1.5 s / 15 s
    s = lab.summary()
    assert (s["events_same"], s["events_opposite"]) == (3, 5)
    from thermalbench.geodesy import EnuOrigin, geodetic_to_enu
    from thermalbench.io import open_recording
    from thermalbench.io.decode import decode_fix

    fx = [decode_fix(m) for m in open_recording([realdata("gpx_car_loop/around-visnjan-with-car.gpx")]).messages(["/gpx"])]
    lla = np.array([[f.lat, f.lon, 0.0] for f in fx])
    e = geodetic_to_enu(lla, EnuOrigin(*lla[0]))
    v = np.gradient(e[:, :2], axis=0)
    lab = label_loops(np.arange(len(fx)), np.array([f.stamp_ns for f in fx]), e, np.arctan2(v[:, 1], v[:, 0]),
                      LoopProtocol(keyframe_every=1, min_separation_frames=20, radius_m=30.0))
    assert any(ev.direction == "same" and ev.query_first >= 90 for ev in lab.events)  # the loop closes at the end


@pytest.mark.slow  # a 30 s drive synthesised and ingested (12 s)
def test_loops_cli_writes_product_and_keeps_manifest_valid(tmp_path, capsys):
    src = tmp_path / "src"
    res = synthesize(src, SynthConfig(duration_s=30.0, width=64, height=48, seed=7))
    ingest([res.recording], src / "calib.yaml", tmp_path / "ds", "s")
    assert main(["loops", str(tmp_path / "ds" / "s"), "--min-separation", "100"]) == 0
    out = capsys.readouterr().out
    assert "loop pairs" in out
    rows = list(csv.DictReader(open(tmp_path / "ds" / "s" / "loops.csv")))
    assert rows and all(int(r["query"]) - int(r["match"]) >= 100 for r in rows)
    assert verify(tmp_path / "ds").ok
    import json

    m = json.loads((tmp_path / "ds" / "s" / "manifest.json").read_text())
    assert m["config"]["loops"]["config"]["min_separation_frames"] == 100


def test_loop_config_errors():
    with pytest.raises(ConfigError, match="heading_tol_deg must be in"):
        LoopProtocol(heading_tol_deg=95)
    with pytest.raises(ConfigError, match="keyframe_every >= 1"):
        LoopProtocol(keyframe_every=0)
