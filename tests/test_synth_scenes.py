"""The synthetic generator's straight-road scenes (thermalbench.synth.config.SCENES): where a LiDAR's odometry is
weak. Their geometry (walls, bare ground, a hill), the car's motion on them, and the settings' errors."""

from __future__ import annotations

import numpy as np
import pytest

from thermalbench.errors import ConfigError, SynthError
from thermalbench.synth.config import SCENES, SynthConfig
from thermalbench.synth.render import World
from thermalbench.synth.route import HILL_GRADES, LANE_OFFSET_M, WHEELBASE_M, Route, StraightRoad
from thermalbench.synth.scene import Scene, _StraightLayout


def _cast(scene: Scene, origin: list[float], direction: list[float]) -> float:
    hits = scene.cast(np.array([origin], float), np.array([direction], float), 0.0)
    return float(hits.t_hit[0])


@pytest.fixture(scope="module")
def scenes() -> dict[str, World]:
    return {name: World(SynthConfig(scene=name, duration_s=20.0, width=64, height=48)) for name in SCENES if name != "city"}


def test_the_canyon_is_two_unbroken_flat_walls_and_the_open_road_has_nothing_beside_it(scenes):
    wall = _StraightLayout.WALL_Y
    canyon, open_road = scenes["canyon"].scene, scenes["open_road"].scene
    for x in np.linspace(0.0, 250.0, 26):  # the walls stand all along the road, on the same line
        for side in (1.0, -1.0):
            assert _cast(canyon, [x, 0.0, 1.5], [0.0, side, 0.0]) == pytest.approx(wall, abs=1e-3)
    assert np.isinf(_cast(open_road, [100.0, 0.0, 1.5], [0.0, 1.0, 0.0]))  # nothing beside an open road
    assert _cast(open_road, [100.0, 0.0, 1.5], [0.0, 0.0, -1.0]) == pytest.approx(1.5, abs=1e-4)  # but the ground


def test_the_sparse_road_has_structure_now_and_then():
    scene = Scene(60.0, np.random.default_rng(1), SCENES["sparse"], 300.0)
    beside = [np.isfinite(_cast(scene, [x, 0.0, 1.0], [0.0, s, 0.0])) for x in np.arange(0.0, 300.0, 0.5) for s in (1, -1)]
    assert 0 < np.mean(beside) < 0.2  # a pole, a tree or a shed now and then; most of the road has nothing beside it


def test_the_hill_road_climbs_at_6_percent_and_falls_at_8_and_the_car_stands_on_it(scenes):
    road = SCENES["hill"]
    assert road is not None and road.grades == HILL_GRADES
    x = np.array([100.0, 235.0, 400.0])
    assert road.grade(x) == pytest.approx([0.058, -0.077, 0.0], abs=1e-3)  # the grades, blended over 30 m
    xs = np.linspace(-50.0, 400.0, 4501)
    assert road.height(np.array([0.0]))[0] == pytest.approx(0.0)
    assert np.gradient(road.height(xs), xs)[1:-1] == pytest.approx(road.grade(xs)[1:-1], abs=1e-4)  # its integral
    world = scenes["hill"]
    for xq in (60.0, 150.0, 200.0):  # the ground under the road is at the road's height
        assert _cast(world.scene, [xq, -2.0, 30.0], [0.0, 0.0, -1.0]) == pytest.approx(30.0 - road.height(np.array([xq]))[0], abs=0.02)
    t = np.arange(0.0, 20.0, 0.1)
    P = world.route.body_poses(t)
    ground = road.height(P[:, 0, 3])
    assert np.abs(P[:, 2, 3] - ground).max() < 0.011  # on the road, give or take the 1 cm heave
    normal = np.c_[-road.grade(P[:, 0, 3] + WHEELBASE_M / 2), np.zeros(len(t)), np.ones(len(t))]  # mid-wheelbase
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tilt = np.degrees(np.arccos(np.einsum("ni,ni->n", P[:, :3, 2], normal)))
    assert tilt.max() < 0.8  # the body's up is the road's normal, but for the suspension's roll and pitch (< 0.55 deg)
    climb = np.degrees(np.arcsin(P[:, 2, 0]))  # the forward axis's elevation
    assert climb.max() > 2.9 and climb.min() < -0.5  # up at 5.8 % (3.3 deg), and over the top (x = 170 m) by 20 s


def test_the_car_weaves_about_its_lane_down_the_straight_road(scenes):
    route = scenes["canyon"].route
    t = np.arange(0.0, 20.0, 0.05)
    P = route.body_poses(t)
    y = P[:, 1, 3]
    assert y.min() >= -LANE_OFFSET_M - 2.0 - 1e-6 and y.max() <= -LANE_OFFSET_M + 2.0 + 1e-6
    assert y.max() - y.min() > 2.0  # it does weave
    heading = np.arctan2(P[:, 1, 0], P[:, 0, 0])
    v = np.diff(P[:, :2, 3], axis=0)
    track = np.arctan2(v[:, 1], v[:, 0])
    assert np.degrees(np.abs(heading[:-1] - track)).max() < 0.5  # it faces the way it goes
    assert np.all(np.diff(P[:, 0, 3]) > 0)  # east all the way


def test_a_straight_scene_has_no_tour_and_says_so():
    with pytest.raises(ConfigError, match="unknown scene 'moon'"):
        SynthConfig(scene="moon")
    with pytest.raises(ConfigError, match="the tour .*'both'.* is the city's; the 'canyon' scene is one straight road"):
        SynthConfig(scene="canyon", turns="both")
    route = World.route_only(SynthConfig(scene="canyon", duration_s=10.0))
    with pytest.raises(SynthError, match="a straight road has no tour to end"):
        route.tour_end_s()
    with pytest.raises(SynthError, match="unknown road sides 'trees'"):
        Route(60.0, 10.0, np.random.default_rng(0), straight=StraightRoad("trees"))
