"""``thermalbench synth``: write a synthetic drive of the rig as a real recording plus truth."""

from __future__ import annotations

import csv
import heapq
import io
import json
import logging
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from thermalbench import __version__
from thermalbench.dataset import depth_to_png16, write_png
from thermalbench.errors import SynthError
from thermalbench.fileio import atomic_write_json
from thermalbench.geodesy import EnuOrigin, enu_to_geodetic
from thermalbench.geometry import rot_to_quat, rot_x, rot_y, rot_z, write_tum
from thermalbench.progress import plural
from thermalbench.synth.config import (
    FRAME_IDS,
    TOPIC_ATTITUDE,
    TOPIC_GNSS,
    TOPIC_LIDAR,
    TOPIC_RGB,
    TOPIC_THERMAL,
    SynthConfig,
)
from thermalbench.synth.recorder import MSGTYPE_CLOUD, MSGTYPE_FIX, MSGTYPE_IMAGE, MSGTYPE_IMU, Recorder, recording_path
from thermalbench.synth.render import Renderer, World
from thermalbench.synth.route import Route
from thermalbench.synth.truth import RevisitEvent, revisit_events

log = logging.getLogger(__name__)

THERMAL_LATENCY_MS = 18.0
RGB_LATENCY_MS = 12.0
LIDAR_LATENCY_MS = 35.0
GNSS_LATENCY_MS = 45.0


@dataclass(frozen=True)
class TopicSummary:
    topic: str
    msgtype: str
    count: int
    rate_hz: float


@dataclass
class SynthResult:
    """What :func:`synthesize` wrote."""

    out_dir: Path
    recording: Path
    format: str
    duration_s: float
    topics: list[TopicSummary]
    size_bytes: int
    elapsed_s: float
    sensor_seconds: dict[str, float]
    revisits: dict[str, int]
    truth_depth_frames: int
    settings: dict[str, Any] = field(repr=False, default_factory=dict)

    def summary(self) -> str:
        """A human-readable table of what was written."""
        lines = [f"wrote {self.recording} ({self.format}, {self.duration_s:.1f} s, {self.size_bytes / 1e6:.1f} MB)"]
        lines.append(f"  {'topic':<26} {'type':<28} {'count':>7} {'rate Hz':>8}")
        for t in self.topics:
            lines.append(f"  {t.topic:<26} {t.msgtype:<28} {t.count:>7} {t.rate_hz:>8.2f}")
        revisits = ", ".join(f"{n} {k}-direction" for k, n in self.revisits.items())
        lines.append(f"  truth: {plural(self.truth_depth_frames, 'depth map')}, "
                     f"{plural(sum(self.revisits.values()), 'revisit event')} ({revisits})")
        cost = ", ".join(f"{k} {v:.1f} s" for k, v in self.sensor_seconds.items())
        lines.append(f"  took {self.elapsed_s:.1f} s wall; work per sensor, summed over workers: {cost}")
        return "\n".join(lines)


class _Clock:
    """Header stamps (capture + constant delay + jitter) and bag record times (+ latency)."""

    def __init__(self, start_ns: int, delay_ns: int, jitter_ms: float, latency_ms: float, rng: np.random.Generator) -> None:
        self.start_ns, self.delay_ns, self.jitter_ms, self.latency_ms, self.rng = start_ns, delay_ns, jitter_ms, latency_ms, rng
        self._last_record = -1

    def stamps(self, t: float) -> tuple[int, int, int]:
        capture = self.start_ns + int(round(t * 1e9))
        header = capture + self.delay_ns + int(round(self.rng.normal(0.0, self.jitter_ms) * 1e6))
        record = header + int(round((self.latency_ms + self.rng.exponential(2.0)) * 1e6))
        record = max(record, self._last_record + 1)
        self._last_record = record
        return capture, header, record


def _schedule(duration: float, phase: float, period: float) -> np.ndarray:
    return np.arange(phase, duration, period)


@dataclass
class _Sink:
    """What every sensor stream shares: the settings, the recorder, the renderer, the clock noise and the cost
    ledger (per-sensor seconds outside rendering: noise, truth files, message building)."""

    cfg: SynthConfig
    world: World
    rec: Recorder
    renderer: Renderer
    clock_rng: np.random.Generator
    cost: dict[str, float]

    def clock(self, sensor: str, jitter_ms: float, latency_ms: float) -> _Clock:
        return _Clock(self.cfg.start_ns, -self.world.rig.time_offsets_ns[sensor], jitter_ms, latency_ms, self.clock_rng)


Message = tuple[int, int, str, Any]  # (record time, sensor rank for ties, topic, message)


class _ThermalStream:
    """The thermal camera: 10 Hz (with the clock's ppm error), flat-field corrections that freeze frames,
    dropped and duplicated messages; depth truth of every ``truth_depth_every``-th frame."""

    def __init__(self, sink: _Sink, events_rng: np.random.Generator, truth_tmp: Path) -> None:
        cfg = sink.cfg
        self.sink, self.truth_tmp = sink, truth_tmp
        self.period = (1.0 / cfg.thermal_rate_hz) * (1.0 + cfg.thermal_period_ppm * 1e-6)
        self.caps = _schedule(cfg.duration_s, 0.0131, self.period)
        self.ffc: list[tuple[float, int]] = []
        t_next = events_rng.uniform(0.2, 0.6) * min(cfg.ffc_interval_s[0], cfg.duration_s)  # short drives get one too
        while t_next < cfg.duration_s:
            self.ffc.append((float(t_next), int(events_rng.integers(cfg.ffc_freeze_frames[0], cfg.ffc_freeze_frames[1] + 1))))
            t_next += events_rng.uniform(*cfg.ffc_interval_s)
        self.frozen = np.zeros(len(self.caps), bool)
        for tf, nf in self.ffc:
            k0 = int(np.searchsorted(self.caps, tf))
            self.frozen[k0:k0 + nf] = True
        self.frozen[0] = False
        self.drop = events_rng.random(len(self.caps)) < cfg.thermal_drop_prob
        self.dup = (events_rng.random(len(self.caps)) < cfg.duplicate_prob) & ~self.drop
        self.rows: list[dict[str, Any]] = []
        self.clock = sink.clock("thermal", cfg.header_jitter_ms, THERMAL_LATENCY_MS)
        self.true_poses = sink.world.route.body_poses(self.caps) @ sink.world.rig.T_body_thermal
        self.need_depth = np.arange(len(self.caps)) % cfg.truth_depth_every == 0

    def _frame(self, k: int, t: float, rendered: Iterator[Any], state: dict[str, Any]) -> tuple[NDArray[np.uint16], int, int]:
        """Frame ``k``'s image (the last one while frozen) and its header and record stamps."""
        capture, header, record = self.clock.stamps(t)
        if any(tf <= t < tf + 0.001 + nf * self.period for tf, nf in self.ffc):
            state["last_ffc"] = max(tf for tf, _ in self.ffc if tf <= t)
        if not self.frozen[k] or self.need_depth[k]:
            c_wait = time.perf_counter()
            t_app, depth = next(rendered)
            state["wait"] += time.perf_counter() - c_wait
            if self.need_depth[k]:
                write_png(self.truth_tmp / "depth" / f"{capture}.png", depth_to_png16(depth))
            if not self.frozen[k]:
                state["img"] = self.sink.world.thermal.counts(t_app, t, t - state["last_ffc"])
        if state["img"] is None:  # the first frame is never frozen (freezes follow a flat-field correction)
            raise SynthError(f"thermal frame {k}: frozen before any frame was rendered")
        published = 0 if self.drop[k] else (2 if self.dup[k] else 1)
        self.rows.append({"index": k, "capture_ns": capture, "header_ns": header if published else "",
                          "published": published, "frozen": int(self.frozen[k]), "truth_depth": int(self.need_depth[k])})
        return state["img"], header, record

    def messages(self) -> Iterator[Message]:
        rec = self.sink.rec
        to_render = [k for k in range(len(self.caps)) if not self.frozen[k] or self.need_depth[k]]
        rendered = self.sink.renderer.ordered(("thermal", k, float(self.caps[k]), self.period) for k in to_render)
        state: dict[str, Any] = {"img": None, "last_ffc": 0.0, "wait": 0.0}
        for k, t in enumerate(self.caps):
            c0 = time.perf_counter()
            state["wait"] = 0.0
            img, header, record = self._frame(k, float(t), rendered, state)
            self.sink.cost["thermal"] += time.perf_counter() - c0 - state["wait"]
            for d in range(self.rows[-1]["published"]):
                msg = rec.image(TOPIC_THERMAL, header, FRAME_IDS["thermal"], img, "mono16")
                yield (record + d * 1_000_000, 0, TOPIC_THERMAL, msg)


class _RgbStream:
    """The RGB camera: 30 Hz with dropped frames, rendered at half resolution."""

    def __init__(self, sink: _Sink, events_rng: np.random.Generator) -> None:
        cfg = sink.cfg
        self.sink = sink
        self.period = 1.0 / cfg.rgb_rate_hz
        self.caps = _schedule(cfg.duration_s, 0.0072, self.period)
        self.drop = events_rng.random(len(self.caps)) < cfg.rgb_drop_prob
        self.clock = sink.clock("rgb", cfg.header_jitter_ms * 3, RGB_LATENCY_MS)

    def messages(self) -> Iterator[Message]:
        kept = [k for k in range(len(self.caps)) if not self.drop[k]]
        rendered = self.sink.renderer.ordered(("rgb", k, float(self.caps[k]), self.period) for k in kept)
        for k in kept:
            c0 = time.perf_counter()
            _, header, record = self.clock.stamps(float(self.caps[k]))
            c_wait = time.perf_counter()
            img = next(rendered)
            c0 += time.perf_counter() - c_wait
            self.sink.cost["rgb"] += time.perf_counter() - c0
            yield (record, 1, TOPIC_RGB, self.sink.rec.image(TOPIC_RGB, header, FRAME_IDS["rgb"], img, "rgb8"))


class _LidarStream:
    """The LiDAR: one sweep per period, published after the sweep, points stamped on its own clock."""

    def __init__(self, sink: _Sink) -> None:
        cfg = sink.cfg
        self.sink = sink
        self.period = 1.0 / cfg.lidar_rate_hz
        self.starts = _schedule(cfg.duration_s - self.period, 0.0213, self.period)
        self.clock = sink.clock("lidar", 0.0, LIDAR_LATENCY_MS)

    def messages(self) -> Iterator[Message]:
        rendered = self.sink.renderer.ordered(("lidar", k, float(t), self.period) for k, t in enumerate(self.starts))
        for t in self.starts:
            c0 = time.perf_counter()
            capture, header, _ = self.clock.stamps(float(t))
            record = header + int(round((self.period * 1e3 + LIDAR_LATENCY_MS) * 1e6))  # published after the sweep
            c_wait = time.perf_counter()
            cloud = next(rendered)
            c0 += time.perf_counter() - c_wait
            cloud["timestamp"] += header / 1e9  # absolute, on the LiDAR's clock
            self.sink.cost["lidar"] += time.perf_counter() - c0
            yield (record, 2, TOPIC_LIDAR, self.sink.rec.cloud(TOPIC_LIDAR, header, FRAME_IDS["lidar"], cloud))


class _GnssStream:
    """The GNSS receiver's fixes (degraded, outage), and with ``cfg.attitude`` its noisy attitude."""

    def __init__(self, sink: _Sink, origin: EnuOrigin) -> None:
        cfg = sink.cfg
        self.sink = sink
        self.epochs = sink.world.gnss.epochs(0.0)
        self.lla = enu_to_geodetic(np.array([e.enu for e in self.epochs]), origin)
        self.clock = sink.clock("gnss", 0.0, GNSS_LATENCY_MS)
        self.att_rng = sink.world.rngs[8]
        self.att_std = np.radians([cfg.attitude_noise_deg[0], cfg.attitude_noise_deg[0], cfg.attitude_noise_deg[1]])
        self.att_R = (sink.world.route.body_poses(np.array([e.t for e in self.epochs]))[:, :3, :3] if self.epochs
                      else np.zeros((0, 3, 3)))
        self.att_clock = sink.clock("gnss", 0.0, GNSS_LATENCY_MS + 1.0)

    def messages(self) -> Iterator[Message]:
        rec = self.sink.rec
        for e, lla in zip(self.epochs, self.lla):
            capture, header, record = self.clock.stamps(e.t)
            if not e.published:
                continue
            yield (record, 3, TOPIC_GNSS, rec.navsatfix(TOPIC_GNSS, header, FRAME_IDS["gnss"], e.status, lla, e.std))

    def attitudes(self) -> Iterator[Message]:
        if not self.sink.cfg.attitude:
            return
        for e, R in zip(self.epochs, self.att_R):
            _, header, record = self.att_clock.stamps(e.t)
            if e.status < 0:  # the receiver lost its fix: no attitude either
                continue
            n = self.att_rng.standard_normal(3) * self.att_std
            Rn = R @ rot_z(n[2]) @ rot_y(n[1]) @ rot_x(n[0])
            yield (record, 4, TOPIC_ATTITUDE, self.sink.rec.attitude(TOPIC_ATTITUDE, header, FRAME_IDS["attitude"],
                                                                     rot_to_quat(Rn), self.att_std))


def _check_out(out: Path, overwrite: bool) -> None:
    """Check ``out`` is writable and holds no recording (unless ``overwrite``).

    Raises:
        SynthError: not writable, or a recording there already.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SynthError(f"cannot write to {out}: {exc.strerror or exc}") from exc
    existing = [p for p in (recording_path(out, f) for f in ("ros1", "ros2", "mcap")) if p.exists()]
    if existing and not overwrite:
        raise SynthError(f"{out} already holds a recording ({existing[0].name}); pass --overwrite to replace it")


def _write_messages(rec: Recorder, streams: list[Iterator[Message]], cost: dict[str, float], total: int,
                    progress: bool) -> None:
    """Every stream's messages, merged in record-time order, into the recording."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="msg", desc="synth", leave=False, disable=None)  # off when not a tty
    for record, _, topic, msg in heapq.merge(*streams, key=lambda item: (item[0], item[1])):
        c0 = time.perf_counter()
        rec.write(topic, record, msg)
        cost["write"] += time.perf_counter() - c0
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()


def _write_truth(truth_tmp: Path, out: Path, world: World, origin: EnuOrigin, thermal: _ThermalStream,
                 gnss: _GnssStream) -> tuple[dict[str, Any], dict[str, int]]:
    """``truth/`` (poses, thermal frames, GNSS epochs, revisits, settings) and ``calib.yaml``; the truth
    folder replaces an earlier one. Returns the settings and the revisit counts."""
    cfg, route, rig = world.cfg, world.route, world.rig
    write_tum(truth_tmp / "poses.tum", cfg.start_ns + np.rint(thermal.caps * 1e9).astype(np.int64), thermal.true_poses)
    _write_csv(truth_tmp / "thermal_frames.csv", thermal.rows)
    _write_csv(truth_tmp / "gnss.csv", [
        {"epoch_ns": cfg.start_ns + int(round(e.t * 1e9)), "published": int(e.published), "status": e.status,
         "true_e": f"{e.true_enu[0]:.6f}", "true_n": f"{e.true_enu[1]:.6f}", "true_u": f"{e.true_enu[2]:.6f}"}
        for e in gnss.epochs])
    events = drive_revisits(cfg, route)
    _write_csv(truth_tmp / "revisits.csv", [e.__dict__ for e in events], fields=[
        "event_id", "direction", "query_start_ns", "query_end_ns", "match_start_ns", "match_end_ns",
        "min_distance_m", "length_m"])
    revisits = {"same": sum(e.direction == "same" for e in events),
                "opposite": sum(e.direction == "opposite" for e in events)}
    if not events and cfg.scene == "city":
        log.warning("the drive of %.1f s contains no revisit (drives of 25 s or more do)", cfg.duration_s)
    g = world.gnss
    settings = {
        "generator": "thermalbench.synth", "thermalbench_version": __version__, "config": cfg.to_dict(),
        "start_ns": cfg.start_ns, "enu_origin": origin.to_dict(), "block_spacing_m": world.spacing,
        "path_length_m": float(route.arc_length(np.array([cfg.duration_s]))[0]),
        "time_offsets_ns": rig.time_offsets_ns,
        "latency_ms": {"thermal": THERMAL_LATENCY_MS, "rgb": RGB_LATENCY_MS, "lidar": LIDAR_LATENCY_MS,
                       "gnss": GNSS_LATENCY_MS},
        "thermal_period_s": thermal.period, "ffc_events": [{"t_s": tf, "frozen_frames": nf} for tf, nf in thermal.ffc],
        "gnss_degraded_s": list(g.degraded), "gnss_outage_s": list(g.outage),
        "gnss_outage_silent_s": [g.outage[0], 0.5 * (g.outage[0] + g.outage[1])],
        "T_body_thermal": rig.T_body_thermal.tolist(), "T_body_lidar": rig.T_body_lidar.tolist(),
        "T_body_gnss": rig.T_body_gnss.tolist(), "T_body_rgb": rig.T_body_rgb.tolist(),
        "rgb_render_scale": 0.5, "revisits": revisits,
    }
    atomic_write_json(truth_tmp / "settings.json", settings)
    rig.calib().save(out / "calib.yaml")
    truth_final = out / "truth"
    if truth_final.exists():
        shutil.rmtree(truth_final)
    truth_tmp.replace(truth_final)
    return settings, revisits


def synthesize(out: str | Path, cfg: SynthConfig, *, overwrite: bool = False, progress: bool = False,
               jobs: int = 1) -> SynthResult:
    """Generate a drive and write ``out/recording.*``, ``out/calib.yaml`` and ``out/truth/``: one stream per
    sensor (thermal, RGB, LiDAR, GNSS, attitude), merged in record-time order into the recording.

    Args:
        out: output folder (created).
        cfg: generator settings.
        overwrite: replace an earlier output in ``out``.
        progress: show a progress bar on stderr.
        jobs: worker processes that render frames (the bytes written do not depend on it).

    Raises:
        SynthError: when ``out`` cannot be written or already holds a recording.
    """
    t_begin = time.perf_counter()
    if jobs < 1:
        raise SynthError(f"jobs must be >= 1, got {jobs}")
    out = Path(out)
    _check_out(out, overwrite)
    world = World(cfg)
    origin = EnuOrigin(cfg.origin_lat_deg, cfg.origin_lon_deg, cfg.origin_height_m)
    truth_tmp = out / ".truth.partial"
    if truth_tmp.exists():
        shutil.rmtree(truth_tmp)
    (truth_tmp / "depth").mkdir(parents=True)
    cost = {"thermal": 0.0, "rgb": 0.0, "lidar": 0.0, "gnss": 0.0, "write": 0.0}  # rendering added at the end
    rec: Recorder | None = None
    renderer: Renderer | None = None
    try:
        renderer = Renderer(world, jobs)
        rec = Recorder(cfg.format, recording_path(out, cfg.format))
        for topic, msgtype, on in ((TOPIC_THERMAL, MSGTYPE_IMAGE, True), (TOPIC_RGB, MSGTYPE_IMAGE, cfg.rgb),
                                   (TOPIC_LIDAR, MSGTYPE_CLOUD, cfg.lidar), (TOPIC_GNSS, MSGTYPE_FIX, True)):
            if on:
                rec.add_topic(topic, msgtype)
        if cfg.attitude:
            rec.add_topic(TOPIC_ATTITUDE, MSGTYPE_IMU)
        sink = _Sink(cfg, world, rec, renderer, world.rngs[7], cost)
        events_rng = world.rngs[6]  # the streams draw from it in this order: thermal, then RGB
        thermal, rgb, lidar, gnss = (_ThermalStream(sink, events_rng, truth_tmp), _RgbStream(sink, events_rng),
                                     _LidarStream(sink), _GnssStream(sink, origin))
        # a sensor that is off still draws its events (the other streams stay those of the same seed with it on)
        streams = [thermal.messages(), *([rgb.messages()] if cfg.rgb else []),
                   *([lidar.messages()] if cfg.lidar else []), gnss.messages(), gnss.attitudes()]
        total = int(thermal.caps.size * (1 - cfg.thermal_drop_prob) + rgb.caps.size * cfg.rgb
                    + lidar.starts.size * cfg.lidar + len(gnss.epochs))
        _write_messages(rec, streams, cost, total, progress)
        settings, revisits = _write_truth(truth_tmp, out, world, origin, thermal, gnss)
        for sensor, seconds in renderer.seconds.items():
            cost[sensor] += seconds
        renderer.close()
        c0 = time.perf_counter()
        final = rec.finish()
        cost["write"] += time.perf_counter() - c0
    except BaseException as exc:
        if renderer is not None:
            renderer.close()
        if rec is not None:
            rec.abort()
        shutil.rmtree(truth_tmp, ignore_errors=True)
        if isinstance(exc, OSError):
            raise SynthError(f"cannot write the recording in {out}: {exc.strerror or exc}") from exc
        raise
    size = sum(p.stat().st_size for p in ([final] if final.is_file() else final.rglob("*")) if p.is_file())
    topics = [TopicSummary(t, rec.connections[t].msgtype, rec.counts[t], _rate(rec.counts[t], cfg.duration_s))
              for t in (TOPIC_THERMAL, TOPIC_RGB, TOPIC_LIDAR, TOPIC_GNSS, TOPIC_ATTITUDE) if t in rec.connections]
    result = SynthResult(out, final, cfg.format, cfg.duration_s, topics, size, time.perf_counter() - t_begin,
                         cost, revisits, int(sum(r["truth_depth"] for r in thermal.rows)), settings)
    log.info("%s", result.summary())
    return result


def drive_revisits(cfg: SynthConfig, route: Route | None = None) -> list[RevisitEvent]:
    """The true revisit events of the drive ``cfg`` describes (no rendering needed)."""
    if route is None:
        route = World.route_only(cfg)
    t_dense = np.arange(0.0, cfg.duration_s, 0.1)
    body = route.body_poses(t_dense)
    return revisit_events(cfg.start_ns + np.rint(t_dense * 1e9).astype(np.int64), body[:, :3, 3],
                          np.arctan2(body[:, 1, 0], body[:, 0, 0]), route.arc_length(t_dense), cfg.revisit_radius_m)


def _rate(count: int, duration: float) -> float:
    return count / duration if duration > 0 else 0.0


def _write_csv(path: Path, rows: list[dict[str, Any]], fields: list[str] | None = None) -> None:
    buf = io.StringIO()
    names = fields or (list(rows[0].keys()) if rows else [])
    w = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    path.write_text(buf.getvalue())


def settings_of(out: str | Path) -> dict[str, Any]:
    """Read ``truth/settings.json`` of a synthetic output folder."""
    settings: dict[str, Any] = json.loads((Path(out) / "truth" / "settings.json").read_text())
    return settings
