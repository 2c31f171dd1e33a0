"""The truth beside a synthetic recording is geometrically and photometrically right."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from thermalbench.calib import Calib
from thermalbench.errors import ConfigError, SynthError
from thermalbench.geometry import invert, read_tum
from thermalbench.synth import SynthConfig
from thermalbench.synth.config import TOPIC_THERMAL
from thermalbench.synth.generate import drive_revisits, settings_of
from thermalbench.synth.render import World
from thermalbench.synth.route import TRANSITION_SIGMA_M, V_MAX, V_MIN, Route


def _frames(out):
    return list(csv.DictReader(open(out / "truth" / "thermal_frames.csv")))


def _thermal_images(recording):
    imgs = {}
    with AnyReader([recording], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC_THERMAL]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            imgs[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = (
                np.frombuffer(m.data, "<u2").reshape(m.height, m.width).astype(np.float32))
    return imgs


def _pixel_rays(cam):
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    xn = cam.undistort(np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy], -1).reshape(-1, 2))
    return np.concatenate([xn, np.ones((len(xn), 1))], 1)


def test_truth_depth_matches_ground_plane_and_raycast(warp_drive):
    out = warp_drive.out_dir
    cam = Calib.load(out / "calib.yaml").thermal
    traj = read_tum(out / "truth" / "poses.tum")
    frames = _frames(out)
    assert len(traj) == len(frames)
    settings = settings_of(out)
    world = World(SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in settings["config"].items()}))
    rays = _pixel_rays(cam)
    checked = 0
    for row in frames:
        if row["truth_depth"] != "1":
            continue
        k = int(row["index"])
        png = cv2.imread(str(out / "truth" / "depth" / f"{row['capture_ns']}.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == (cam.height, cam.width)
        depth = png.astype(np.float64) / 256.0
        T = traj.poses[k]
        d_world = rays @ T[:3, :3].T
        # (a) independent geometry: the road in front of the car is the plane z = 0 (markings 1 cm above)
        t_ground = -T[2, 3] / d_world[:, 2]
        rows = np.zeros((cam.height, cam.width), bool)
        rows[int(0.85 * cam.height):, int(0.3 * cam.width):int(0.7 * cam.width)] = True
        sel = rows.reshape(-1) & (d_world[:, 2] < 0)
        err = np.abs(depth.reshape(-1)[sel] - t_ground[sel])
        assert np.median(err) < 0.01 and np.mean(err < 0.05) > 0.95
        # (b) the scene's geometry cast at the true capture time reproduces the PNG to its quantum
        t_rel = (traj.stamps_ns[k] - settings["start_ns"]) / 1e9
        hits = world.scene.cast(np.broadcast_to(T[:3, 3], d_world.shape), d_world, t_rel)
        expect = np.where(np.isfinite(hits.t_hit) & (hits.t_hit < 255.99), np.rint(hits.t_hit * 256) / 256, 0)
        same = np.abs(expect - depth.reshape(-1)) <= 1.01 / 256
        assert same.mean() > 0.999
        # the sky is invalid (0), not a huge depth (these views hold 0.6 % of sky since the corners were blended:
        # the car reaches them a little later, facing a facade; it was 5 %)
        sky = ~np.isfinite(hits.t_hit)
        assert sky.sum() > 100 and (depth.reshape(-1)[sky] == 0).all()
        checked += 1
    assert checked >= 2


def test_warping_with_true_depth_and_pose_explains_the_next_frame(warp_drive):
    """Brightness constancy: world-anchored texture keeps its value from a nearby pose."""
    out = warp_drive.out_dir
    cam = Calib.load(out / "calib.yaml").thermal
    traj = read_tum(out / "truth" / "poses.tum")
    frames = _frames(out)
    imgs = _thermal_images(warp_drive.recording)
    rays = _pixel_rays(cam)
    results = []
    for k in range(len(frames) - 1):
        a, b = frames[k], frames[k + 1]
        if a["truth_depth"] != "1" or "1" in (a["frozen"], b["frozen"]) or "" in (a["header_ns"], b["header_ns"]):
            continue
        depth = cv2.imread(str(out / "truth" / "depth" / f"{a['capture_ns']}.png"), cv2.IMREAD_UNCHANGED) / 256.0
        I_a, I_b = imgs[int(a["header_ns"])], imgs[int(b["header_ns"])]
        P = rays * depth.reshape(-1, 1)
        T_b_a = invert(traj.poses[k + 1]) @ traj.poses[k]
        Pb = P @ T_b_a[:3, :3].T + T_b_a[:3, 3]
        uv, z = cam.project(Pb)
        valid = (depth.reshape(-1) > 0) & (z > 0.5) & (uv[:, 0] > 1) & (uv[:, 0] < cam.width - 2) \
            & (uv[:, 1] > 1) & (uv[:, 1] < cam.height - 2)
        warped = cv2.remap(I_b, uv[:, 0].reshape(cam.height, cam.width).astype(np.float32),
                           uv[:, 1].reshape(cam.height, cam.width).astype(np.float32), cv2.INTER_LINEAR)
        mae_warp = np.abs(warped.reshape(-1) - I_a.reshape(-1))[valid].mean()
        mae_none = np.abs(I_b.reshape(-1) - I_a.reshape(-1))[valid].mean()
        results.append((mae_warp, mae_none))
    assert len(results) >= 2
    for mae_warp, mae_none in results:
        # noise (3 counts) and fixed pattern (about 7) do not warp; texture and edges do
        assert mae_warp < 0.5 * mae_none, results


def test_drive_has_the_promised_revisits_and_speeds():
    ev = drive_revisits(SynthConfig(duration_s=120))
    assert sum(e.direction == "same" for e in ev) >= 2
    assert sum(e.direction == "opposite" for e in ev) >= 1
    for d in (25, 30, 60):
        assert any(e.direction == "same" for e in drive_revisits(SynthConfig(duration_s=d))), d
    route = World.route_only(SynthConfig(duration_s=120))
    assert route.spacing == 60.0 and World.route_only(SynthConfig(duration_s=40)).spacing == 30.0
    # a short drive in the long one's city (training drives for a 120 s test drive): its blocks, its revisits
    short = World.route_only(SynthConfig(duration_s=40, block_spacing_m=60.0))
    assert short.spacing == 60.0 and np.allclose(short.body_poses(np.array([5.0]))[0, :2, 3],
                                                 route.body_poses(np.array([5.0]))[0, :2, 3], atol=5.0)
    v = route.speed(np.arange(0, 120, 0.05))
    assert v.min() >= V_MIN - 1e-9 and v.max() <= V_MAX + 1e-9


def test_the_yaw_rate_ramps_into_the_corners_and_the_straights_stay_put():
    """A vehicle cannot step its yaw rate: the corners' curvature is blended in over about a second. Before the
    blend, the yaw rate jumped from 0 to 29 deg/s between two 10 ms samples at every corner."""
    route = Route(60.0, 60.0, np.random.default_rng(0))
    t = np.arange(0.0, 60.0, 0.01)
    R = route.body_poses(t)[:, :3, :3]
    # the heading of the path (the body's yaw less the suspension's few hundredths of a degree)
    _, heading, _ = route._eval_path(route.arc_length(t))
    rate = np.degrees(np.diff(heading)) / 0.01
    assert np.abs(rate).max() > 25.0  # the corners are still taken at about 29 deg/s
    assert np.abs(np.diff(rate)).max() < 1.0, np.abs(np.diff(rate)).max()  # at most 100 deg/s^2 (measured 0.68; 28.2 before)
    yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    assert np.abs(np.degrees(yaw) - np.degrees(heading)).max() < 0.05
    # away from the corners the path is the lines' own: the lane 2 m right of the road's centre line
    s = np.linspace(0.0, route.path_length, 4000)
    p_blend, h_blend, k_blend = route._eval_path(s)
    p_lines, h_lines, k_lines = route._eval_pieces(s)
    arcs = [(q.s0, q.s0 + q.length) for q in route._pieces if q.curvature != 0.0]
    gap = np.min([np.maximum(np.maximum(a - s, s - b), 0.0) for a, b in arcs], axis=0)
    far = gap > 3 * TRANSITION_SIGMA_M + 0.1  # beyond the blend's reach (and the table's step)
    assert far.sum() > 1000, far.sum()
    assert np.abs(p_blend[far] - p_lines[far]).max() < 1e-6 and np.abs(k_blend[far]).max() < 1e-6
    # the corners: cut by at most a few decimetres, still a quarter turn each
    assert np.abs(p_blend - p_lines).max() < 0.3
    lines_turn = np.unwrap(h_lines)
    assert abs((h_blend[-1] - h_blend[0]) - (lines_turn[-1] - lines_turn[0])) < 1e-6


def test_revisit_truth_file_matches_the_summary(small_drives):
    res = small_drives["ros1"]
    rows = list(csv.DictReader(open(res.out_dir / "truth" / "revisits.csv")))
    assert len(rows) == sum(res.revisits.values())
    assert (res.out_dir / "truth" / "gnss.csv").exists()


def test_truth_poses_are_thermal_camera_poses(warp_drive):
    """poses.tum holds T_world_thermal: the optical axis looks along the direction of travel."""
    traj = read_tum(warp_drive.out_dir / "truth" / "poses.tum")
    fwd = traj.poses[:, :3, 2]  # optical z axis in the world
    motion = np.diff(traj.positions, axis=0)
    cos = np.sum(fwd[:-1] * motion, 1) / np.linalg.norm(motion, axis=1)
    assert np.median(cos) > 0.98
    assert np.all(np.diff(traj.stamps_ns) > 0)
    assert traj.positions[:, 2].mean() == pytest.approx(1.55, abs=0.05)  # camera height


def test_the_both_tour_turns_left_and_right_and_still_revisits():
    t = np.arange(0.0, 120.0, 0.1)

    def turn_totals(cfg):  # degrees turned left and right over the drive
        R = World.route_only(cfg).body_poses(t)[:, :3, :3]
        d = np.degrees(np.diff(np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))))
        return float(d[d > 0].sum()), float(-d[d < 0].sum())

    left_l, left_r = turn_totals(SynthConfig(duration_s=120))
    both_l, both_r = turn_totals(SynthConfig(duration_s=120, turns="both"))
    assert left_l > 900 and left_r < 5  # "left": every corner a left turn (the suspension adds a little yaw)
    assert both_l > 500 and both_r > 350, (both_l, both_r)  # "both": laps of either sense
    ev = drive_revisits(SynthConfig(duration_s=120, turns="both"))
    assert sum(e.direction == "same" for e in ev) >= 2
    assert World.route_only(SynthConfig(duration_s=40, turns="both")).body_poses(np.array([0.0]))[0, 2, 3] == \
        World.route_only(SynthConfig(duration_s=40)).body_poses(np.array([0.0]))[0, 2, 3]  # the same start
    with pytest.raises(ConfigError, match=r"unknown tour 'x' \(choose left, both or blocks\)"):
        SynthConfig(turns="x")
    with pytest.raises(SynthError, match=r"unknown tour 'x'"):
        Route(60.0, 10.0, np.random.default_rng(0), turns="x")


@pytest.mark.parametrize("blocks", [1, 2, pytest.param(4, marks=pytest.mark.slow)])  # 4 blocks: an 18 s drive
def test_the_blocks_tour_has_one_same_direction_revisit_per_block(blocks):
    """The tour of the reproduction's test trajectories: their loop counts (2 / 1 / 4 / 1 / 3) are its blocks."""
    from thermalbench.groundtruth.loops import label_loops
    from thermalbench.harness.config import DEFAULT_CONFIG, load_benchmark_config

    protocol = load_benchmark_config(DEFAULT_CONFIG).loops
    for spacing, seed in ((30.0, 0), (60.0, 3)):
        cfg = SynthConfig(duration_s=70.0 * blocks * spacing / 30.0 + 60.0, turns="blocks", blocks=blocks,
                          block_spacing_m=spacing, seed=seed)
        route = World.route_only(cfg)
        end = route.tour_end_s()
        assert 20.0 * blocks < end < cfg.duration_s - 30.0
        t = np.arange(0.0, cfg.duration_s, 0.1)  # past the end: the staircase of new roads adds no revisit
        P = route.body_poses(t)
        labels = label_loops(np.arange(len(t)), (t * 1e9).astype(np.int64), P[:, :3, 3],
                             np.arctan2(P[:, 1, 0], P[:, 0, 0]), protocol)
        assert [e.direction for e in labels.events] == ["same"] * blocks, (spacing, labels.events)
        assert all(e.query_last <= end * 10 for e in labels.events)
    with pytest.raises(SynthError, match="only the blocks tour has"):
        World.route_only(SynthConfig(duration_s=30.0)).tour_end_s()
    with pytest.raises(ConfigError, match="blocks must be an integer from 1 to 20, got 0"):
        SynthConfig(turns="blocks", blocks=0)
    with pytest.raises(ConfigError, match=r"gnss_outage_start must be a fraction of the drive in \[0, 1\], got 1.5"):
        SynthConfig(gnss_outage_start=1.5)


def test_a_rig_without_lidar_or_rgb_keeps_the_other_streams(tmp_path):
    """Switching sensors off drops their topics: the thermal frames and fixes of the same seed stay (their header
    jitter is drawn from one clock generator in record order, so their stamps move by that jitter, under 1 ms)."""
    from thermalbench.synth import synthesize

    small = dict(duration_s=2.0, width=64, height=48, seed=4, gnss_degraded_start=0.2, gnss_outage_start=0.6)
    full = synthesize(tmp_path / "full", SynthConfig(**small))
    bare = synthesize(tmp_path / "bare", SynthConfig(**small, lidar=False, rgb=False))
    assert {t.topic for t in full.topics} - {t.topic for t in bare.topics} == {"/rslidar_points", "/camera/color/image_raw"}

    def messages(res, topic):
        with AnyReader([res.recording]) as rd:
            out = []
            for c, _, raw in rd.messages([c for c in rd.connections if c.topic == topic]):
                msg = rd.deserialize(raw, c.msgtype)
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                body = bytes(msg.data) if hasattr(msg, "data") else (msg.latitude, msg.longitude, msg.altitude) \
                    if hasattr(msg, "latitude") else tuple(msg.orientation.__dict__.values())
                out.append((stamp, body))
            return out

    for topic in ("/magnity/image_raw", "/gnss/fix", "/gnss/attitude"):
        a, b = messages(full, topic), messages(bare, topic)
        assert len(a) == len(b) > 10 and [x[1] for x in a] == [x[1] for x in b], topic
        assert max(abs(x[0] - y[0]) for x, y in zip(a, b)) < 1_000_000, topic
