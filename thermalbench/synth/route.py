"""The drive: a tour over a grid of roads, smoothed corners, a speed profile, and body motion.

World frame: local ENU (x east, y north, z up), metres. Vehicle body frame: x forward,
y left, z up, origin on the road surface below the rear axle.

The tour (grid nodes, one block = one cell), ``turns="left"`` (the default), repeats five laps:
two counter-clockwise around block A, two around block B south of it (each ends along A's first
edge in the opposite direction), and one around block C west of A that leads back into A without
a U-turn. Driven on the right-hand lane, 120 s at about 10 m/s contain two same-direction
revisits (laps 2 and 4) and an opposite-direction pass (lap 3); every corner is a left turn.
``turns="both"`` repeats four laps: two counter-clockwise around A (left turns), then two
clockwise around block D south-west of A (right turns), each pair a same-direction revisit; each
lap flows into the next straight or with a turn, never a U-turn, and left and right turns are as
many. ``turns="blocks"`` drives round ``blocks`` blocks in a row, one after the other (cells (2k, 0), one block
apart): each counter-clockwise once and along its first edge again, which is one same-direction revisit per
block and no opposite pass, then a staircase of new roads for as long as the drive lasts (:meth:`Route.tour_end_s`
says when the last revisit is over). The
block spacing shrinks for short drives so that even they contain one revisit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from thermalbench.errors import SynthError
from thermalbench.geometry import make_transform, rot_x, rot_y, rot_z

LANE_OFFSET_M = 2.0  # right-hand lane centre from the road centre line
WHEELBASE_M = 2.7  # the body frame's origin is below the rear axle; the front wheels are this far ahead
CORNER_RADIUS_M = 10.0
# The lines and arcs are blended over a Gaussian of this standard deviation (arc length): a driver turns the
# wheel over a second or so, so the yaw rate ramps into a corner (0.8 s from 10 to 90 % of the corner's rate, at
# most 39 deg/s^2) rather than stepping to 29 deg/s within a sweep, which no vehicle does
TRANSITION_SIGMA_M = 2.0
_BLEND_TAPS = 121  # 5 cm apart over +-3 sigma
_TABLE_STEP_M = 0.05
V_MIN, V_MAX = 5.0, 15.0
A_LAT_MAX = 2.5
A_LON_MAX = 2.0

# Tour over grid nodes (i, j) -> position (i*S, j*S); A = cell (0,0)-(1,1), B = (0,-1)-(1,0).
_LAP_A = [(0, 0), (1, 0), (1, 1), (0, 1)]
_LAP_B = [(0, 0), (0, -1), (1, -1), (1, 0)]
_LAP_C = [(0, 0), (-1, 0), (-1, 1), (0, 1)]
_LAP_D = [(0, 0), (0, -1), (-1, -1), (-1, 0)]  # clockwise around D = (-1,-1)-(0,0)
TOURS = {"left": _LAP_A + _LAP_A + _LAP_B + _LAP_B + _LAP_C, "both": _LAP_A + _LAP_A + _LAP_D + _LAP_D,
         "blocks": []}  # built per drive: _blocks_nodes
MAX_BLOCKS = 20


def _logcosh(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out: NDArray[np.float64] = np.logaddexp(a, -a) - np.log(2.0)
    return out


@dataclass(frozen=True)
class StraightRoad:
    """A straight road along +x (east) from the origin, and how the car drives it.

    The car weaves about the right-hand lane's centre (``y = -LANE_OFFSET_M``) by ``weave_m`` with a period of
    ``weave_period_m`` of road; the road's grade (rise per metre along x) is ``grades[k][1]`` from
    ``x = grades[k][0]`` on, each change blended over ``grade_blend_m`` (a tanh of that width: a vertical curve).
    ``sides`` names what lines the road (:mod:`thermalbench.synth.scene`): ``"walls"`` (two unbroken flat
    facades), ``"none"`` (the ground alone), ``"sparse"`` (a pole, a tree or a shed now and then) or
    ``"street"`` (buildings with gaps, trees and poles, as a city street).
    """

    sides: str
    weave_m: float = 2.0
    weave_period_m: float = 120.0
    grades: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    grade_blend_m: float = 12.0

    def grade(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The road's rise per metre along x at ``x (N,)``."""
        x = np.asarray(x, np.float64)
        g = np.full(x.shape, self.grades[0][1])
        for (_, g0), (x1, g1) in zip(self.grades, self.grades[1:]):
            g = g + (g1 - g0) * 0.5 * (1.0 + np.tanh((x - x1) / self.grade_blend_m))
        return g

    def height(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The road's height (m) at ``x (N,)``, zero at ``x = 0``: the integral of :meth:`grade`."""
        x = np.asarray(x, np.float64)
        w = self.grade_blend_m
        z = self.grades[0][1] * x
        for (_, g0), (x1, g1) in zip(self.grades, self.grades[1:]):
            z = z + (g1 - g0) * 0.5 * (x + w * (_logcosh((x - x1) / w) - _logcosh(np.asarray(-x1 / w))))
        return z

    def lateral(self, x: NDArray[np.float64], phase: float) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                                      NDArray[np.float64]]:
        """The car's lateral position y(x), dy/dx and d2y/dx2 at ``x (N,)``."""
        k = 2 * np.pi / self.weave_period_m
        a = k * np.asarray(x, np.float64) + phase
        return (-LANE_OFFSET_M + self.weave_m * np.sin(a), self.weave_m * k * np.cos(a),
                -self.weave_m * k * k * np.sin(a))


# The hill: level for 30 m, up at 6 % to x = 170 m (6.9 m up), down at 8 % to x = 300 m, then level; each change of
# grade a vertical curve of about 100 m (HILL_BLEND_M: the tanh's width; at its sharpest 4.3 m per % of grade)
HILL_GRADES = ((0.0, 0.0), (30.0, 0.06), (170.0, -0.08), (300.0, 0.0))
HILL_BLEND_M = 30.0
SIDES = ("walls", "none", "sparse", "street")


def _blocks_nodes(blocks: int, runout_edges: int) -> list[tuple[int, int]]:
    """The ``blocks`` tour: round each block of the row and along its first edge again, then ``runout_edges`` edges
    of a staircase to the north-east (east, north, east, ...: new roads, turning right and left), and back to the
    start along the road one block south of the row (so that the path closes; no drive lasts that long)."""
    out: list[tuple[int, int]] = []
    for k in range(blocks):
        x = 2 * k
        out += [(x, 0), (x + 1, 0), (x + 1, 1), (x, 1), (x, 0), (x + 1, 0)]
    x, y = 2 * blocks, 0
    out.append((x, y))
    for e in range(runout_edges):
        x, y = (x + 1, y) if e % 2 == 0 else (x, y + 1)
        out.append((x, y))
    return out + [(x + 1, y), (x + 1, -1), (0, -1)]


def block_spacing(duration_s: float) -> float:
    """Grid spacing (metres) for a drive of ``duration_s``: 60 m from 120 s on, down to 30 m.

    About 7.5 m/s on average (corners are slow), so 120 s cover about 15 block edges: the
    first three laps and the start of the fourth.
    """
    distance = 7.5 * duration_s
    return float(np.clip(distance / 15.0, 30.0, 60.0))


@dataclass(frozen=True)
class _Piece:
    """A line (``radius == 0``) or circular arc of the path, parametrised by arc length."""

    s0: float
    length: float
    start: NDArray[np.float64]  # (2,)
    heading0: float  # radians, direction of travel at the start
    curvature: float  # 1/m, positive = left turn


class Route:
    """The vehicle's true motion as a smooth function of time.

    Args:
        spacing: grid spacing in metres.
        duration_s: how long the drive lasts.
        rng: random generator for the speed profile and suspension phases.
        turns: the tour, ``"left"`` or ``"both"`` (see the module docstring).
        straight: a straight road instead of the grid (the tour and its spacing then do not apply).

    Raises:
        SynthError: an unknown tour.
    """

    def __init__(self, spacing: float, duration_s: float, rng: np.random.Generator, turns: str = "left",
                 blocks: int = 1, straight: StraightRoad | None = None) -> None:
        if turns not in TOURS:
            raise SynthError(f"unknown tour {turns!r} (choose one of: {', '.join(TOURS)})")
        if not 1 <= blocks <= MAX_BLOCKS:
            raise SynthError(f"blocks must be 1 to {MAX_BLOCKS}, got {blocks}")
        if straight is not None and straight.sides not in SIDES:
            raise SynthError(f"unknown road sides {straight.sides!r} (choose one of: {', '.join(SIDES)})")
        self.spacing = spacing
        self.duration_s = duration_s
        self.turns = turns
        self.blocks = blocks
        self.straight = straight
        if straight is None:
            self._pieces = self._build_path(self._tour_nodes())
            self.path_length = self._pieces[-1].s0 + self._pieces[-1].length
        self._phase = rng.uniform(0, 2 * np.pi, size=8)
        if straight is None:
            self._build_table()
        else:
            self._build_straight_table(straight)
        self._build_timing(rng)

    # ----------------------------------------------------------------- path
    def _tour_nodes(self) -> list[tuple[int, int]]:
        if self.turns == "blocks":  # straight on after the last block for longer than the drive can last
            return _blocks_nodes(self.blocks, int(np.ceil(self.duration_s * V_MAX / self.spacing)) + 1)
        pattern = TOURS[self.turns]
        pattern_length = self.spacing * len(pattern)  # one block edge per node
        repeats = int(np.ceil(self.duration_s * V_MAX / pattern_length)) + 1
        return pattern * repeats

    def _build_path(self, nodes: list[tuple[int, int]]) -> list[_Piece]:
        S = self.spacing
        pts = np.array(nodes, dtype=np.float64) * S
        # start mid-way along the first edge; close with the first node repeated
        pts = np.vstack([(pts[0] + pts[1]) / 2, pts[1:], pts[0], (pts[0] + pts[1]) / 2])
        # lane offset: right of each segment's direction
        seg = np.diff(pts, axis=0)
        dirs = seg / np.linalg.norm(seg, axis=1, keepdims=True)
        right = np.stack([dirs[:, 1], -dirs[:, 0]], -1)
        lane = [pts[0] + LANE_OFFSET_M * right[0]]
        for k in range(1, len(pts) - 1):
            n_in, n_out = right[k - 1], right[k]
            if np.allclose(n_in, n_out):
                lane.append(pts[k] + LANE_OFFSET_M * n_in)
            else:  # 90 degree corner: intersection of both offset lines
                lane.append(pts[k] + LANE_OFFSET_M * (n_in + n_out))
        lane.append(pts[-1] + LANE_OFFSET_M * right[-1])
        lane_pts = np.array(lane)
        pieces: list[_Piece] = []
        s = 0.0
        cur = lane_pts[0]
        R = min(CORNER_RADIUS_M, 0.45 * (S - 2 * LANE_OFFSET_M))
        for k in range(1, len(lane_pts)):
            a, b = lane_pts[k - 1], lane_pts[k]
            d = (b - a) / np.linalg.norm(b - a)
            heading = float(np.arctan2(d[1], d[0]))
            if k < len(lane_pts) - 1:
                d2 = lane_pts[k + 1] - b
                d2 = d2 / np.linalg.norm(d2)
                cross = d[0] * d2[1] - d[1] * d2[0]
                turn = float(np.arctan2(cross, np.dot(d, d2)))
            else:
                turn = 0.0
            cut = R * np.tan(abs(turn) / 2) if abs(turn) > 1e-9 else 0.0
            end_line = b - d * cut
            L = float(np.linalg.norm(end_line - cur))
            pieces.append(_Piece(s, L, cur.copy(), heading, 0.0))
            s += L
            if cut > 0:
                arc_len = R * abs(turn)
                pieces.append(_Piece(s, arc_len, end_line.copy(), heading, np.sign(turn) / R))
                s += arc_len
                cur = b + d2 * cut
            else:
                cur = end_line
        return pieces

    def _eval_path(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Positions ``(N, 2)``, headings ``(N,)`` and curvatures ``(N,)`` at arc lengths ``s`` of the blended
        path (:meth:`_blend`), interpolated linearly in its table of ``_TABLE_STEP_M``."""
        s = np.asarray(s, np.float64)
        x = (s - self._table_s0) / _TABLE_STEP_M
        i = np.clip(np.floor(x).astype(np.int64), 0, len(self._table_h) - 2)
        f = (x - i)[..., None]
        pos = self._table_p[i] * (1 - f) + self._table_p[i + 1] * f
        f = f[..., 0]
        heading = self._table_h[i] * (1 - f) + self._table_h[i + 1] * f
        curvature = self._table_k[i] * (1 - f) + self._table_k[i + 1] * f
        return pos, heading, curvature

    def _build_table(self) -> None:
        margin = 10.0 * TRANSITION_SIGMA_M
        self._table_s0 = -margin
        grid = np.arange(-margin, self.path_length + margin, _TABLE_STEP_M)
        parts = [self._blend(grid[a:a + 4096]) for a in range(0, len(grid), 4096)]
        self._table_p = np.concatenate([p[0] for p in parts])
        self._table_h = np.unwrap(np.concatenate([p[1] for p in parts]))
        self._table_k = np.concatenate([p[2] for p in parts])

    def _build_straight_table(self, road: StraightRoad) -> None:
        """The table of :meth:`_eval_path` for a straight road: the weave resampled at equal arc lengths."""
        self.path_length = self.duration_s * V_MAX + 50.0
        margin = 10.0 * TRANSITION_SIGMA_M
        x = np.arange(-2 * margin, 1.2 * self.path_length + 2 * margin, _TABLE_STEP_M / 4)
        y, dy, d2y = road.lateral(x, float(self._phase[7]))
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
        arc -= np.interp(0.0, x, arc)
        self._table_s0 = -margin
        grid = np.arange(-margin, self.path_length + margin, _TABLE_STEP_M)
        xs = np.interp(grid, arc, x)
        ys, dys, d2ys = road.lateral(xs, float(self._phase[7]))
        self._table_p = np.stack([xs, ys], -1)
        self._table_h = np.arctan(dys)
        self._table_k = d2ys / (1.0 + dys**2) ** 1.5

    def _blend(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The lines and arcs averaged over a Gaussian window of ``TRANSITION_SIGMA_M`` at ``s (N,)``: a straight
        stays where it was; a corner's curvature and the yaw rate ramp in and out, and it is cut by about 0.2 m."""
        u = np.linspace(-3.0, 3.0, _BLEND_TAPS) * TRANSITION_SIGMA_M
        w = np.exp(-0.5 * (u / TRANSITION_SIGMA_M) ** 2)
        w /= w.sum()
        p, h, k = self._eval_pieces((s[..., None] + u).ravel())
        shape = s.shape + (_BLEND_TAPS,)
        p, h, k = p.reshape(shape + (2,)), h.reshape(shape), k.reshape(shape)
        pos = np.einsum("...j,...jc->...c", w * np.ones(shape), p)
        c, sn = np.cos(h), np.sin(h)
        d1 = np.stack([c @ w, sn @ w], -1)  # first derivative of the position in s
        d2 = np.stack([(-k * sn) @ w, (k * c) @ w], -1)
        speed = np.linalg.norm(d1, axis=-1)
        heading = np.arctan2(d1[..., 1], d1[..., 0])
        # keep the heading continuous with the pieces' (unwrapped) heading at the window's centre
        centre = h[..., _BLEND_TAPS // 2]
        heading = centre + np.angle(np.exp(1j * (heading - centre)))
        curvature = (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / speed**3
        return pos, heading, curvature

    def _eval_pieces(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Positions ``(N, 2)``, headings ``(N,)`` and curvatures ``(N,)`` of the lines and arcs at ``s``."""
        s0 = np.array([p.s0 for p in self._pieces])
        idx = np.clip(np.searchsorted(s0, s, side="right") - 1, 0, len(self._pieces) - 1)
        ds = s - s0[idx]
        start = np.array([p.start for p in self._pieces])[idx]
        h0 = np.array([p.heading0 for p in self._pieces])[idx]
        k = np.array([p.curvature for p in self._pieces])[idx]
        straight = np.abs(k) < 1e-12
        safe_k = np.where(straight, 1.0, k)
        heading = h0 + k * ds
        dx = np.where(straight, ds * np.cos(h0), (np.sin(heading) - np.sin(h0)) / safe_k)
        dy = np.where(straight, ds * np.sin(h0), (np.cos(h0) - np.cos(heading)) / safe_k)
        return start + np.stack([dx, dy], -1), heading, k

    # --------------------------------------------------------------- timing
    def _build_timing(self, rng: np.random.Generator) -> None:
        ds = 0.25
        s = np.arange(0.0, self.path_length, ds)
        _, _, k = self._eval_path(s)
        base = 10.5 + 3.5 * np.sin(2 * np.pi * s / 350.0 + self._phase[0]) * np.cos(2 * np.pi * s / 910.0 + self._phase[1])
        v = np.minimum(base, np.sqrt(A_LAT_MAX / np.maximum(np.abs(k), 1e-6)))
        v = np.clip(v, V_MIN, V_MAX)
        # longitudinal acceleration limit: forward and backward passes
        for i in range(1, len(v)):
            v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * A_LON_MAX * ds))
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * A_LON_MAX * ds))
        v = np.clip(v, V_MIN, V_MAX)
        dt = 2 * ds / (v[1:] + v[:-1])
        t = np.concatenate([[0.0], np.cumsum(dt)])
        self._t_table, self._s_table, self._v_table = t, s, v
        if t[-1] < self.duration_s:
            raise SynthError(f"the tour lasts {t[-1]:.1f} s, shorter than the {self.duration_s:.1f} s drive")

    def tour_end_s(self) -> float:
        """When the ``blocks`` tour is done, in seconds from the start: half an edge past the last block, its
        revisit over (the drive may last longer, straight on). Raises: SynthError for another tour."""
        if self.straight is not None:
            raise SynthError("a straight road has no tour to end; only the blocks tour has an end")
        if self.turns != "blocks":
            raise SynthError(f"the {self.turns!r} tour has no end; only the blocks tour has")
        s = np.arange(0.0, self.path_length, 0.25)
        xy, _, _ = self._eval_path(s)
        past = np.flatnonzero(xy[:, 0] > (2 * self.blocks + 0.5) * self.spacing)  # the first point past it
        return float(np.interp(s[past[0]], self._s_table, self._t_table))

    def arc_length(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance travelled (m) at times ``t`` (s from the start), linear in the 0.25 m table."""
        out: NDArray[np.float64] = np.interp(t, self._t_table, self._s_table)
        return out

    def speed(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Speed (m/s) at times ``t``."""
        out: NDArray[np.float64] = np.interp(t, self._t_table, self._v_table)
        return out

    def body_poses(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """True ``T_world_body`` at times ``t`` (seconds from the start), shape ``(N, 4, 4)``.

        Includes small suspension roll, pitch and heave so the camera's motion is not planar.
        """
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s = self.arc_length(t)
        xy, heading, _ = self._eval_path(s)
        ph = self._phase
        roll = np.radians(0.4) * np.sin(2 * np.pi * 0.37 * t + ph[2]) + np.radians(0.15) * np.sin(2 * np.pi * 1.3 * t + ph[3])
        pitch = np.radians(0.35) * np.sin(2 * np.pi * 0.29 * t + ph[4]) + np.radians(0.1) * np.sin(2 * np.pi * 1.7 * t + ph[5])
        heave = 0.01 * np.sin(2 * np.pi * 1.1 * t + ph[6])
        R = self._road_frame(xy, heading) @ rot_y(pitch) @ rot_x(roll)
        ground = np.zeros(len(t)) if self.straight is None else self.straight.height(xy[:, 0])
        p = np.concatenate([xy, (ground + heave)[:, None]], -1)
        return make_transform(R, p)

    def _road_frame(self, xy: NDArray[np.float64], heading: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(N, 3, 3)``: the car standing on the road at ``xy`` facing ``heading``: x the heading's direction, tilted
        as the chord from the rear wheels to the front ones (``WHEELBASE_M`` ahead) climbs; z normal to the road
        there (on level ground, a turn about z)."""
        if self.straight is None:
            out: NDArray[np.float64] = rot_z(heading)
            return out
        run = WHEELBASE_M * np.cos(heading)
        g = (self.straight.height(xy[:, 0] + run) - self.straight.height(xy[:, 0])) / run
        z = np.stack([-g, np.zeros_like(g), np.ones_like(g)], -1)
        z /= np.linalg.norm(z, axis=-1, keepdims=True)
        h = np.stack([np.cos(heading), np.sin(heading), np.zeros_like(g)], -1)
        x = h - np.einsum("ij,ij->i", h, z)[:, None] * z
        x /= np.linalg.norm(x, axis=-1, keepdims=True)
        return np.stack([x, np.cross(z, x), z], -1)
