"""Procedural urban scene: road grid, sidewalks, buildings, trees, poles, parked and moving cars; or one straight
road (:class:`thermalbench.synth.route.StraightRoad`) between flat walls, through open land, past sparse
structure or over a hill.

Everything is a triangle mesh ray-cast with open3d's ``RaycastingScene``. Each triangle
carries a material id (see :data:`MATERIALS`); surface appearance (thermal and visible) is a
function of the material and of the world-anchored hit point only, so a surface point keeps
its value when seen from another pose, the property self-supervised photometric learning
relies on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thermalbench._open3d import open3d
from thermalbench.synth import _kernels
from thermalbench.synth.route import StraightRoad

ROAD_HALF_WIDTH = 5.0
SIDEWALK_WIDTH = 3.0
CURB_HEIGHT = 0.15
TEXEL_M = 0.04
TEX_SIZE = 512


@dataclass(frozen=True)
class Material:
    """Surface properties: temperatures (deg C), emissivity, visible albedo, LiDAR reflectivity."""

    name: str
    temp_day_c: float
    temp_night_c: float
    emissivity: float
    albedo: tuple[int, int, int]
    reflectivity: float
    texture_k: float  # temperature texture amplitude (K, 1 sigma)
    sun_gain_k: float = 0.0  # extra warming of sun-facing surfaces by day


MATERIALS: tuple[Material, ...] = (
    Material("sky", -15.0, -25.0, 1.0, (150, 190, 235), 0.0, 0.0),
    Material("asphalt", 38.0, 14.0, 0.95, (62, 62, 66), 10.0, 1.4),
    Material("marking", 33.0, 12.0, 0.92, (225, 225, 215), 80.0, 0.6),
    Material("concrete", 32.0, 13.0, 0.93, (170, 165, 155), 35.0, 1.0, 3.0),
    Material("wall_plaster", 26.0, 16.0, 0.92, (195, 185, 165), 40.0, 0.8, 6.0),
    Material("wall_brick", 28.0, 17.0, 0.93, (150, 82, 62), 30.0, 1.0, 6.0),
    Material("wall_glass", 21.0, 15.0, 0.55, (110, 130, 150), 20.0, 0.5, 3.0),
    Material("roof", 40.0, 10.0, 0.90, (100, 92, 90), 25.0, 1.0),
    Material("window", 18.0, 21.0, 0.85, (60, 80, 100), 5.0, 0.3),
    Material("foliage", 24.0, 9.0, 0.98, (52, 108, 42), 45.0, 1.6, 2.0),
    Material("trunk", 25.0, 11.0, 0.95, (90, 62, 42), 30.0, 0.8, 2.0),
    Material("metal_pole", 30.0, 8.0, 0.30, (150, 150, 156), 60.0, 0.4, 4.0),
    Material("car_body", 34.0, 10.0, 0.60, (128, 30, 32), 50.0, 0.6, 5.0),
    Material("car_glass", 22.0, 8.0, 0.85, (32, 40, 52), 10.0, 0.3),
    Material("car_engine", 58.0, 52.0, 0.90, (128, 30, 32), 50.0, 1.5),
)
MATERIAL_ID = {m.name: i for i, m in enumerate(MATERIALS)}
WALLS = (MATERIAL_ID["wall_plaster"], MATERIAL_ID["wall_brick"], MATERIAL_ID["wall_glass"])
_IS_WALL = np.zeros(256, bool)
_IS_WALL[list(WALLS)] = True


def _box(lo: NDArray[np.float64], hi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int32], NDArray[np.bool_]]:
    """Axis-aligned box: vertices (8, 3), outward triangles (10, 3), and which triangles are the top."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=np.float64)
    # no bottom faces: every box stands on the ground or on another surface
    f = np.array([[4, 5, 6], [4, 6, 7],  # top
                  [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                  [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.int32)
    top = np.zeros(10, bool)
    top[0:2] = True
    return v, f, top


def _crown() -> tuple[NDArray[np.float64], NDArray[np.int32]]:
    """A tree crown: an octahedron (8 outward triangles) of unit radius, turned 22.5 deg."""
    c, s = np.cos(np.pi / 8), np.sin(np.pi / 8)
    v = np.array([[c, s, 0], [-s, c, 0], [-c, -s, 0], [s, -c, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [1, 0, 5], [2, 1, 5], [3, 2, 5], [0, 3, 5]],
                 dtype=np.int32)
    return v, f


class _MeshBuilder:
    def __init__(self) -> None:
        self.verts: list[NDArray[np.float64]] = []
        self.faces: list[NDArray[np.int32]] = []
        self.mats: list[NDArray[np.uint8]] = []
        self.n = 0

    def add(self, v: NDArray[np.float64], f: NDArray[np.int32], mat: int | NDArray[np.uint8]) -> None:
        self.verts.append(v)
        self.faces.append(f + self.n)
        self.mats.append(np.broadcast_to(np.asarray(mat, np.uint8), (len(f),)).copy())
        self.n += len(v)

    def add_quad(self, lo: list[float], hi: list[float], z: float, mat: int) -> None:
        """Horizontal rectangle at height ``z`` facing up."""
        v = np.array([[lo[0], lo[1], z], [hi[0], lo[1], z], [hi[0], hi[1], z], [lo[0], hi[1], z]], float)
        self.add(v, np.array([[0, 1, 2], [0, 2, 3]], np.int32), mat)

    def add_box(self, lo: list[float], hi: list[float], mat: int, top_mat: int | None = None) -> None:
        v, f, top = _box(np.asarray(lo, float), np.asarray(hi, float))
        m = np.full(len(f), mat, np.uint8)
        if top_mat is not None:
            m[top] = top_mat
        self.add(v, f, m)

    def arrays(self) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.uint8]]:
        if not self.verts:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8)
        return (np.concatenate(self.verts).astype(np.float32), np.concatenate(self.faces).astype(np.int32),
                np.concatenate(self.mats))


@dataclass(frozen=True)
class MovingCar:
    """A car driving along a straight road at constant speed, wrapping at the road's ends."""

    axis: int  # 0: drives along x, 1: along y
    line: float  # the road's centre-line coordinate on the other axis
    lane: float  # signed lateral offset of the lane from the centre line
    start: float  # along-road coordinate at t = 0
    speed: float  # m/s, signed
    lo: float
    hi: float  # the road's extent along its axis


def _car_parts(length: float = 4.5, width: float = 1.8, parked: bool = False) -> list[tuple[list[float], list[float], str]]:
    """Car boxes in the car's own frame (x forward, centred), with materials; parked cars have a cold engine."""
    hl, hw = length / 2, width / 2
    if parked:
        return [([-hl, -hw, 0.3], [hl, hw, 1.05], "car_body"),
                ([-hl * 0.6, -hw * 0.9, 1.05], [hl * 0.35, hw * 0.9, 1.5], "car_glass")]
    return [
        ([-hl, -hw, 0.3], [hl * 0.55, hw, 1.05], "car_body"),
        ([hl * 0.55, -hw, 0.3], [hl, hw, 1.0], "car_engine"),
        ([-hl * 0.6, -hw * 0.9, 1.05], [hl * 0.35, hw * 0.9, 1.5], "car_glass"),
    ]


class Scene:
    """The static city plus moving cars, and a ray caster over both.

    Args:
        spacing: road grid spacing in metres (see :func:`thermalbench.synth.route.block_spacing`).
        rng: generator for the layout (same seed, same city).
        straight: one straight road instead of the grid (``length_m`` of it, from x = 0 east), lined as its
            ``sides`` say; no moving cars.
    """

    def __init__(self, spacing: float, rng: np.random.Generator, straight: StraightRoad | None = None,
                 length_m: float = 0.0) -> None:
        o3d = open3d()
        self.spacing = S = spacing
        self.nodes_i = np.arange(-3, 5)
        self.nodes_j = np.arange(-3, 4)
        b = _MeshBuilder()
        if straight is None:
            xmin, xmax = self.nodes_i[0] * S - S, self.nodes_i[-1] * S + S
            ymin, ymax = self.nodes_j[0] * S - S, self.nodes_j[-1] * S + S
            pad = 400.0
            ground_v = np.array([[xmin - pad, ymin - pad, 0], [xmax + pad, ymin - pad, 0],
                                 [xmax + pad, ymax + pad, 0], [xmin - pad, ymax + pad, 0]], float)
            b.add(ground_v, np.array([[0, 1, 2], [0, 2, 3]], np.int32), MATERIAL_ID["asphalt"])
            self._markings(b)
            for i in range(int(self.nodes_i[0]) - 1, int(self.nodes_i[-1]) + 1):
                for j in range(int(self.nodes_j[0]) - 1, int(self.nodes_j[-1]) + 1):
                    self._block(b, i * S, j * S, rng)
        else:
            _StraightLayout(b, straight, length_m, rng).build()
        self.vertices, self.triangles, self.tri_material = b.arrays()
        self._material_lut = np.append(self.tri_material, np.uint8(0))
        self._static = o3d.t.geometry.RaycastingScene()
        self._static.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.triangles.astype(np.uint32)))
        self.moving_cars = self._moving_cars(rng) if straight is None else []
        parts = _car_parts()
        self._car_local = []
        for lo, hi, mat in parts:
            v, f, _ = _box(np.asarray(lo, float), np.asarray(hi, float))
            self._car_local.append((v, f, MATERIAL_ID[mat]))
        self.textures = _make_textures(rng)
        self.tex_offset = rng.uniform(0, TEX_SIZE * TEXEL_M, size=(len(MATERIALS), 2)).astype(np.float32)

    # -------------------------------------------------------------- layout
    def _markings(self, b: _MeshBuilder) -> None:
        S = self.spacing
        mat = MATERIAL_ID["marking"]
        z = 0.01
        dash, gap, w = 3.0, 5.0, 0.15
        xs = self.nodes_i * S
        ys = self.nodes_j * S
        for axis, lines, lo, hi in ((0, ys, xs[0], xs[-1]), (1, xs, ys[0], ys[-1])):
            for c in lines:
                u = lo
                while u + dash < hi:
                    a0, a1 = u, u + dash
                    # skip dashes inside intersections
                    rel = (a0 - lo) % S
                    if ROAD_HALF_WIDTH + 1 < rel < S - ROAD_HALF_WIDTH - dash - 1:
                        if axis == 0:
                            b.add_quad([a0, c - w / 2], [a1, c + w / 2], z, mat)
                        else:
                            b.add_quad([c - w / 2, a0], [c + w / 2, a1], z, mat)
                    u += dash + gap
        # zebra crossings on every approach of every intersection
        for x in xs:
            for y in ys:
                for k in range(-3, 4):
                    o = k * 1.2
                    d0, d1 = ROAD_HALF_WIDTH + 0.8, ROAD_HALF_WIDTH + 3.8
                    for sgn in (-1, 1):
                        a0, a1 = (d0, d1) if sgn > 0 else (-d1, -d0)
                        b.add_quad([x + a0, y + o - 0.25], [x + a1, y + o + 0.25], z, mat)
                        b.add_quad([x + o - 0.25, y + a0], [x + o + 0.25, y + a1], z, mat)

    def _block(self, b: _MeshBuilder, x0: float, y0: float, rng: np.random.Generator) -> None:
        """One city block between grid nodes (x0, y0) and (x0 + S, y0 + S)."""
        S = self.spacing
        r = ROAD_HALF_WIDTH
        b.add_box([x0 + r, y0 + r, 0], [x0 + S - r, y0 + S - r, CURB_HEIGHT], MATERIAL_ID["concrete"])
        inner0, inner1 = r + SIDEWALK_WIDTH + 0.5, S - r - SIDEWALK_WIDTH - 0.5
        span = inner1 - inner0
        n = max(1, int(span // 16))
        lot = span / n
        for a in range(n):
            for c in range(n):
                if rng.random() < 0.12:
                    continue
                lx0 = x0 + inner0 + a * lot + rng.uniform(0.3, 2.0)
                ly0 = y0 + inner0 + c * lot + rng.uniform(0.3, 2.0)
                lx1 = x0 + inner0 + (a + 1) * lot - rng.uniform(0.3, 2.0)
                ly1 = y0 + inner0 + (c + 1) * lot - rng.uniform(0.3, 2.0)
                h = float(rng.choice([rng.uniform(6, 14), rng.uniform(14, 40)], p=[0.6, 0.4]))
                wall = int(rng.choice(WALLS, p=[0.5, 0.3, 0.2]))
                b.add_box([lx0, ly0, CURB_HEIGHT], [lx1, ly1, h], wall, top_mat=MATERIAL_ID["roof"])
        # trees and poles along the four sidewalks
        tree_v, tree_f = _crown()
        d_curb = r + 1.3
        for side in range(4):
            u = r + rng.uniform(2, 6)
            while u < S - r - 2:
                if side == 0:
                    px, py = x0 + u, y0 + d_curb
                elif side == 1:
                    px, py = x0 + S - d_curb, y0 + u
                elif side == 2:
                    px, py = x0 + u, y0 + S - d_curb
                else:
                    px, py = x0 + d_curb, y0 + u
                if rng.random() < 0.75:
                    th = rng.uniform(2.2, 3.2)
                    b.add_box([px - 0.17, py - 0.17, CURB_HEIGHT], [px + 0.17, py + 0.17, th + 0.5], MATERIAL_ID["trunk"])
                    rad = rng.uniform(1.6, 2.6)
                    scale = np.array([rad, rad, rad * rng.uniform(0.8, 1.1)])
                    b.add(tree_v * scale + [px, py, th + rad * 0.8], tree_f, MATERIAL_ID["foliage"])
                u += rng.uniform(9, 15)
            # one street light per side
            u = rng.uniform(r + 3, S - r - 3)
            pc = {0: (x0 + u, y0 + r + 0.4), 1: (x0 + S - r - 0.4, y0 + u),
                  2: (x0 + u, y0 + S - r - 0.4), 3: (x0 + r + 0.4, y0 + u)}[side]
            b.add_box([pc[0] - 0.1, pc[1] - 0.1, CURB_HEIGHT], [pc[0] + 0.1, pc[1] + 0.1, 7.0], MATERIAL_ID["metal_pole"])
        # parked cars on the kerb lane of some sides
        for side in range(4):
            if rng.random() < 0.7:
                continue
            u = r + rng.uniform(6, 12)
            while u < S - r - 6:
                if rng.random() < 0.6:
                    off = r - 1.0
                    if side == 0:
                        cx, cy, yaw = x0 + u, y0 + off, 0.0
                    elif side == 1:
                        cx, cy, yaw = x0 + S - off, y0 + u, np.pi / 2
                    elif side == 2:
                        cx, cy, yaw = x0 + u, y0 + S - off, np.pi
                    else:
                        cx, cy, yaw = x0 + off, y0 + u, -np.pi / 2
                    for lo, hi, mat in _car_parts(width=1.7, parked=True):
                        v, f, _ = _box(np.asarray(lo, float), np.asarray(hi, float))
                        c, s = np.cos(yaw), np.sin(yaw)
                        v = v @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [cx, cy, 0]
                        b.add(v, f, MATERIAL_ID[mat])
                u += rng.uniform(6, 9)

    def _moving_cars(self, rng: np.random.Generator) -> list[MovingCar]:
        """Four cars on the roads that bound the tour area (x = -2S, 2S; y = -2S, 2S)."""
        S = self.spacing
        cars = []
        lo_x, hi_x = float(self.nodes_i[0] * S), float(self.nodes_i[-1] * S)
        lo_y, hi_y = float(self.nodes_j[0] * S), float(self.nodes_j[-1] * S)
        for axis, line in ((1, 2 * S), (1, -2 * S), (0, 2 * S), (0, -2 * S)):
            lo, hi = (lo_x, hi_x) if axis == 0 else (lo_y, hi_y)
            direction = 1.0 if rng.random() < 0.5 else -1.0
            # right-hand traffic: the lane is on the right of the direction of travel
            lane = -2.0 * direction if axis == 0 else 2.0 * direction
            cars.append(MovingCar(axis, line, lane, float(rng.uniform(lo, hi)), direction * float(rng.uniform(8, 13)), lo, hi))
        return cars

    # ---------------------------------------------------------- ray casting
    def moving_car_triangles(self, t: float) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.uint8]]:
        """World triangles of the moving cars at time ``t`` (seconds from the start)."""
        b = _MeshBuilder()
        for car in self.moving_cars:
            L = car.hi - car.lo
            u = car.lo + (car.start - car.lo + car.speed * t) % L
            yaw = (0.0 if car.speed > 0 else np.pi) + (0.0 if car.axis == 0 else np.pi / 2)
            if car.axis == 0:
                cx, cy = u, car.line + car.lane
            else:
                cx, cy = car.line - car.lane, u
            c, s = np.cos(yaw), np.sin(yaw)
            R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
            for v, f, m in self._car_local:
                b.add(v @ R + [cx, cy, 0], f, m)
        return b.arrays()

    def cast(self, origins: NDArray[np.float64], dirs: NDArray[np.float64], t: float,
             car_rays: NDArray[np.int64] | None = None, texture: int | None = None) -> Hits:
        """Cast rays ``origins (N, 3)``, ``dirs (N, 3)`` (world frame) at time ``t``; see :meth:`cast_rays`."""
        buf = np.empty((len(dirs), 6), np.float32)
        buf[:, :3] = origins
        buf[:, 3:] = dirs
        return self.cast_rays(buf, t, car_rays, texture)

    def cast_rays(self, rays: NDArray[np.float32], t: float, car_rays: NDArray[np.int64] | None = None,
                  texture: int | None = None) -> Hits:
        """Cast world rays ``(N, 6)`` float32 ``[origin, direction]`` at time ``t`` (s from the start).

        ``t_hit`` is in units of ``|direction|``: with camera rays of z = 1 it is the z-depth.
        ``car_rays`` optionally lists the only rays that can reach a moving car (a camera
        knows them from the cars' image footprint); by default every ray is tested.
        ``texture`` selects a texture map (0 thermal, 1 visible) to evaluate at the hits.
        """
        o3d = open3d()
        st = self._static.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t_hit = st["t_hit"].numpy()
        prim = st["primitive_ids"].numpy()
        normals = st["primitive_normals"].numpy()
        # misses carry an invalid primitive id: clamp it onto the sky entry at the table's end
        material = self._material_lut[np.minimum(prim, len(self.tri_material))]
        cv, cf, cm = self.moving_car_triangles(t)
        sel = self._rays_near_cars(rays, t) if car_rays is None else car_rays
        if len(cf) and sel.size:
            dyn = o3d.t.geometry.RaycastingScene()
            dyn.add_triangles(o3d.core.Tensor(cv), o3d.core.Tensor(cf.astype(np.uint32)))
            dr = dyn.cast_rays(o3d.core.Tensor(rays[sel]))
            dt = dr["t_hit"].numpy()
            closer = dt < t_hit[sel]
            if np.any(closer):
                idx = sel[closer]
                t_hit = t_hit.copy()
                t_hit[idx] = dt[closer]
                material[idx] = cm[dr["primitive_ids"].numpy()[closer]]
                normals = normals.copy()
                normals[idx] = dr["primitive_normals"].numpy()[closer]
        which = 0 if texture is None else texture
        texval = _kernels.surface(rays, t_hit, material, normals, self.textures[which], self.tex_offset,
                                  np.float32(1.0 / TEXEL_M), _IS_WALL, np.uint8(MATERIAL_ID["window"]),
                                  texture is not None)
        return Hits(t_hit, material, normals, texval)

    def car_centres(self, t: float) -> NDArray[np.float64]:
        """``(n_cars, 3)`` centres of the moving cars' bounding spheres at time ``t``."""
        out = []
        for car in self.moving_cars:
            u = car.lo + (car.start - car.lo + car.speed * t) % (car.hi - car.lo)
            out.append([u, car.line + car.lane, 0.9] if car.axis == 0 else [car.line - car.lane, u, 0.9])
        return np.array(out)

    def _rays_near_cars(self, rays: NDArray[np.float32], t: float) -> NDArray[np.int64]:
        """Indices of the rays that pass within a moving car's bounding sphere (radius 3 m)."""
        if not self.moving_cars:
            return np.zeros(0, np.int64)
        o = np.ascontiguousarray(rays[:, :3])
        d = np.ascontiguousarray(rays[:, 3:])
        dn = np.linalg.norm(d, axis=1)
        hit = np.zeros(len(d), bool)
        for c in self.car_centres(t).astype(np.float32):
            w = c - o
            along = np.einsum("ij,ij->i", w, d) / dn
            perp2 = np.einsum("ij,ij->i", w, w) - along * along
            hit |= (along > -3.0) & (perp2 < 9.0)
        return np.flatnonzero(hit)


class _StraightLayout:
    """The static mesh along one straight road (x from 0 to ``length``, road centre y = 0): the ground follows the
    road's height across all y; markings; sidewalks with curbs where the road is lined (``walls``, ``street``);
    and the sides' structure. Anything standing on the ground reaches 1 m below it, so a slope leaves no gap."""

    PAD_M = 400.0  # ground beyond the road's ends and sides
    STEP_M = 2.0  # the ground's tessellation along x
    WALL_Y = ROAD_HALF_WIDTH + SIDEWALK_WIDTH + 0.5  # the facades' line (as the city's: behind the sidewalk)

    def __init__(self, b: _MeshBuilder, road: StraightRoad, length: float, rng: np.random.Generator) -> None:
        self.b, self.road, self.rng = b, road, rng
        self.x0, self.x1 = -120.0, length + 120.0  # where the sides' structure stands

    def z(self, x: float | NDArray[np.float64]) -> NDArray[np.float64]:
        return self.road.height(np.asarray(x, np.float64))

    def build(self) -> None:
        lined = self.road.sides in ("walls", "street")
        edge = ROAD_HALF_WIDTH if lined else self.PAD_M
        xs = np.arange(self.x0 - self.PAD_M, self.x1 + self.PAD_M + self.STEP_M, self.STEP_M)
        self.strip(xs, -edge, edge, 0.0, MATERIAL_ID["asphalt"])
        if lined:
            for sign in (-1.0, 1.0):  # the curb's face, and the sidewalk on to the ground behind the facades
                self.curb(xs, sign * ROAD_HALF_WIDTH, sign)
                self.strip(xs, min(sign * ROAD_HALF_WIDTH, sign * self.PAD_M), max(sign * ROAD_HALF_WIDTH, sign * self.PAD_M),
                           CURB_HEIGHT, MATERIAL_ID["concrete"])
        self.markings()
        if self.road.sides == "walls":
            self.walls()
        elif self.road.sides == "sparse":
            self.sparse()
        elif self.road.sides == "street":
            self.street()

    # ------------------------------------------------------------ surfaces
    def strip(self, xs: NDArray[np.float64], y0: float, y1: float, dz: float, mat: int) -> None:
        """The ground between ``y0 < y1`` at ``dz`` above the road's height, one quad per step of ``xs``."""
        z = self.z(xs) + dz
        n = len(xs)
        v = np.concatenate([np.stack([xs, np.full(n, y0), z], -1), np.stack([xs, np.full(n, y1), z], -1)])
        k = np.arange(n - 1, dtype=np.int32)
        f = np.concatenate([np.stack([k, k + 1, n + k + 1], -1), np.stack([k, n + k + 1, n + k], -1)])
        self.b.add(v, f, mat)

    def curb(self, xs: NDArray[np.float64], y: float, sign: float) -> None:
        """The curb's vertical face at ``y``, from the road up to the sidewalk, facing the road (-``sign`` y)."""
        z = self.z(xs)
        n = len(xs)
        v = np.concatenate([np.stack([xs, np.full(n, y), z], -1), np.stack([xs, np.full(n, y), z + CURB_HEIGHT], -1)])
        k = np.arange(n - 1, dtype=np.int32)
        f = np.concatenate([np.stack([k, k + 1, n + k + 1], -1), np.stack([k, n + k + 1, n + k], -1)])
        if sign < 0:  # the winding decides the normal: as built towards -y (the left curb's), so turn the right one's
            f = f[:, ::-1]
        self.b.add(v, np.ascontiguousarray(f), MATERIAL_ID["concrete"])

    def flat_quad(self, xa: float, xb: float, ya: float, yb: float, dz: float, mat: int) -> None:
        """A rectangle lying on the road (each corner at the road's height there, plus ``dz``)."""
        za, zb = self.z(np.array([xa, xb])) + dz
        v = np.array([[xa, ya, za], [xb, ya, zb], [xb, yb, zb], [xa, yb, za]], float)
        self.b.add(v, np.array([[0, 1, 2], [0, 2, 3]], np.int32), mat)

    def markings(self) -> None:
        mat = MATERIAL_ID["marking"]
        u = self.x0
        while u < self.x1:  # centre line dashes and both edge lines, in 6 m pieces
            self.flat_quad(u, u + 3.0, -0.075, 0.075, 0.01, mat)
            for y in (-(ROAD_HALF_WIDTH - 0.3), ROAD_HALF_WIDTH - 0.3):
                self.flat_quad(u, u + 8.0, y - 0.075, y + 0.075, 0.01, mat)
            u += 8.0

    def standing_box(self, lo: list[float], hi: list[float], height: float, mat: int, top_mat: int | None = None) -> None:
        """A box over the ground footprint ``lo``..``hi`` (x, y), its top ``height`` above the footprint's highest
        ground, its bottom 1 m below the lowest."""
        zs = self.z(np.array([lo[0], hi[0]]))
        self.b.add_box([lo[0], lo[1], float(zs.min()) - 1.0], [hi[0], hi[1], float(zs.max()) + height], mat, top_mat)

    # ----------------------------------------------------------- the sides
    def walls(self) -> None:
        """Two unbroken flat facades on the facades' line, in buildings of 20-60 m and 10-30 m height."""
        for sign in (-1.0, 1.0):
            u = self.x0
            while u < self.x1:
                w = float(self.rng.uniform(20, 60))
                h = float(self.rng.uniform(10, 30))
                wall = int(self.rng.choice(WALLS, p=[0.5, 0.3, 0.2]))
                y_in, y_out = sign * self.WALL_Y, sign * (self.WALL_Y + 15.0)
                self.standing_box([u, min(y_in, y_out)], [u + w, max(y_in, y_out)], h, wall, MATERIAL_ID["roof"])
                u += w

    def sparse(self) -> None:
        """A pole, a tree or a shed now and then: one thing every 25-60 m, on alternating sides."""
        u, sign = self.x0, 1.0
        while u < self.x1:
            kind = self.rng.choice(3, p=[0.4, 0.4, 0.2])
            if kind == 0:
                y = sign * (ROAD_HALF_WIDTH + 0.6)
                self.standing_box([u - 0.1, y - 0.1], [u + 0.1, y + 0.1], 7.0, MATERIAL_ID["metal_pole"])
            elif kind == 1:
                self.tree(u, sign * (ROAD_HALF_WIDTH + float(self.rng.uniform(1.5, 4.0))))
            else:
                y = sign * float(self.rng.uniform(12, 25))
                d, w = float(self.rng.uniform(5, 10)), float(self.rng.uniform(6, 12))
                self.standing_box([u, min(y, y + sign * d)], [u + w, max(y, y + sign * d)],
                                  float(self.rng.uniform(3, 6)), MATERIAL_ID["wall_brick"], MATERIAL_ID["roof"])
            u += float(self.rng.uniform(25, 60))
            sign = -sign

    def street(self) -> None:
        """A city street: buildings of 10-25 m with gaps of 3-15 m behind each sidewalk, trees and poles on it."""
        for sign in (-1.0, 1.0):
            u = self.x0
            while u < self.x1:
                w = float(self.rng.uniform(10, 25))
                h = float(self.rng.choice([self.rng.uniform(6, 14), self.rng.uniform(14, 40)], p=[0.6, 0.4]))
                wall = int(self.rng.choice(WALLS, p=[0.5, 0.3, 0.2]))
                y_in, y_out = sign * (self.WALL_Y + float(self.rng.uniform(0.0, 2.0))), sign * (self.WALL_Y + 14.0)
                self.standing_box([u, min(y_in, y_out)], [u + w, max(y_in, y_out)], h, wall, MATERIAL_ID["roof"])
                u += w + float(self.rng.uniform(3, 15))
            u = self.x0 + float(self.rng.uniform(2, 6))
            while u < self.x1:
                if self.rng.random() < 0.75:
                    self.tree(u, sign * (ROAD_HALF_WIDTH + 1.3))
                else:
                    y = sign * (ROAD_HALF_WIDTH + 0.4)
                    self.standing_box([u - 0.1, y - 0.1], [u + 0.1, y + 0.1], 7.0, MATERIAL_ID["metal_pole"])
                u += float(self.rng.uniform(9, 15))

    def tree(self, x: float, y: float) -> None:
        th = float(self.rng.uniform(2.2, 3.2))
        self.standing_box([x - 0.17, y - 0.17], [x + 0.17, y + 0.17], th + 0.5, MATERIAL_ID["trunk"])
        rad = float(self.rng.uniform(1.6, 2.6))
        v, f = _crown()
        scale = np.array([rad, rad, rad * float(self.rng.uniform(0.8, 1.1))])
        self.b.add(v * scale + [x, y, float(self.z(x)) + th + rad * 0.8], f, MATERIAL_ID["foliage"])


@dataclass(frozen=True)
class Hits:
    """Ray-cast result: ``t_hit (N,)`` (inf on a miss), ``material (N,)`` (0 = sky, windows
    resolved), ``normal (N, 3)`` and the texture value ``texval (N,)`` (zero mean, unit std)."""

    t_hit: NDArray[np.float32]
    material: NDArray[np.uint8]
    normal: NDArray[np.float32]
    texval: NDArray[np.float32]


def _make_textures(rng: np.random.Generator, count: int = 2) -> list[NDArray[np.float32]]:
    """Periodic multi-scale noise maps (``TEX_SIZE`` squared), zero mean and unit std."""
    k = np.fft.fftfreq(TEX_SIZE)
    kk = k[:, None] ** 2 + k[None, :] ** 2
    out = []
    for _ in range(count):
        white = np.fft.fft2(rng.standard_normal((TEX_SIZE, TEX_SIZE)))
        spec = np.zeros_like(kk)
        for sigma, weight in ((2.0, 0.35), (6.0, 0.6), (20.0, 0.8)):
            spec += weight * np.exp(-2 * (np.pi * sigma) ** 2 * kk) * sigma
        field = np.real(np.fft.ifft2(white * spec))
        field = (field - field.mean()) / field.std()
        out.append(field.astype(np.float32))
    return out
