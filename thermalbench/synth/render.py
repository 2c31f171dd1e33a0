"""Frame rendering, in this process or in a pool of worker processes.

Every frame's randomness comes from a generator seeded by (seed, sensor, frame index), so the
output is the same bytes whatever the number of workers. The thermal camera's temporal
noise and drift are applied by the caller in frame order (they are cheap).
"""

from __future__ import annotations

import multiprocessing
import time
from collections import deque
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from thermalbench.synth.config import SynthConfig
from thermalbench.synth.rig import Rig
from thermalbench.synth.route import Route
from thermalbench.synth.scene import Scene
from thermalbench.synth.sensors import Gnss, Lidar, RgbCamera, ThermalCamera

SENSOR_STREAM = {"rgb": 1, "lidar": 2}


class World:
    """The scene, the route and the sensor models of one configuration (deterministic from the seed)."""

    def __init__(self, cfg: SynthConfig) -> None:
        self.cfg = cfg
        # one generator per part: route, scene, thermal, rgb, (unused), gnss, events, clocks, attitude
        seeds = np.random.SeedSequence(cfg.seed).spawn(9)
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.spacing = cfg.spacing_m
        self.route = Route(self.spacing, cfg.duration_s, self.rngs[0], cfg.turns, cfg.blocks, cfg.straight)
        self.scene = Scene(self.spacing, self.rngs[1], cfg.straight, self.route.path_length)
        self.rig = Rig.from_config(cfg)
        self.thermal = ThermalCamera(self.scene, self.route, self.rig.thermal, self.rig.T_body_thermal, cfg, self.rngs[2])
        self.rgb = RgbCamera(self.scene, self.route, self.rig.rgb, self.rig.T_body_rgb, cfg, self.rngs[3])
        self.lidar = Lidar(self.scene, self.route, self.rig.T_body_lidar, cfg)
        self.gnss = Gnss(self.route, self.rig.T_body_gnss, cfg, self.rngs[5])

    @staticmethod
    def route_only(cfg: SynthConfig) -> Route:
        """The drive of ``cfg`` without building the scene (same generator stream as :class:`World`)."""
        seeds = np.random.SeedSequence(cfg.seed).spawn(9)
        return Route(cfg.spacing_m, cfg.duration_s, np.random.default_rng(seeds[0]), cfg.turns, cfg.blocks,
                     cfg.straight)

    def frame_rng(self, sensor: str, index: int) -> np.random.Generator:
        return np.random.default_rng([self.cfg.seed, SENSOR_STREAM[sensor], index])

    def render(self, task: tuple[str, int, float, float]) -> Any:
        """Render one task ``(sensor, index, t, period)``."""
        sensor, index, t, period = task
        if sensor == "thermal":
            return self.thermal.apparent_temperature(t)
        if sensor == "rgb":
            return self.rgb.render(t, self.frame_rng("rgb", index))
        if sensor == "lidar":
            return self.lidar.sweep(t, period, self.frame_rng("lidar", index))[0]
        raise ValueError(f"unknown sensor {sensor!r}")


_WORKER_WORLD: World | None = None


def _init_worker(cfg: SynthConfig) -> None:
    global _WORKER_WORLD
    _WORKER_WORLD = World(cfg)


def _render_in_worker(task: tuple[str, int, float, float]) -> tuple[Any, float]:
    if _WORKER_WORLD is None:  # pragma: no cover - the pool initialiser always runs first
        raise RuntimeError("render worker used before initialisation")
    t0 = time.perf_counter()
    out = _WORKER_WORLD.render(task)
    return out, time.perf_counter() - t0


class Renderer:
    """Renders tasks in order, locally (``jobs == 1``) or with ``jobs`` worker processes.

    :meth:`ordered` keeps at most ``window`` tasks of one stream in flight, so memory stays
    bounded however long the drive. ``seconds`` adds up the rendering time per sensor
    (summed over workers, so it can exceed the wall time).
    """

    def __init__(self, world: World, jobs: int) -> None:
        self.world = world
        self.seconds: dict[str, float] = {"thermal": 0.0, "rgb": 0.0, "lidar": 0.0}
        self.pool = None
        if jobs > 1:
            ctx = multiprocessing.get_context("spawn")
            self.pool = ctx.Pool(jobs, initializer=_init_worker, initargs=(world.cfg,))

    def ordered(self, tasks: Iterable[tuple[str, int, float, float]], window: int = 6) -> Iterator[Any]:
        if self.pool is None:
            for task in tasks:
                t0 = time.perf_counter()
                out = self.world.render(task)
                self.seconds[task[0]] += time.perf_counter() - t0
                yield out
            return
        pending: deque[tuple[str, Any]] = deque()

        def take() -> Any:
            sensor, job = pending.popleft()
            out, dt = job.get()
            self.seconds[sensor] += dt
            return out

        for task in tasks:
            pending.append((task[0], self.pool.apply_async(_render_in_worker, (task,))))
            if len(pending) >= window:
                yield take()
        while pending:
            yield take()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None
