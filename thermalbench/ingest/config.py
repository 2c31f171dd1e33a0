"""Ingestion settings: a typed, frozen config with YAML override (``thermalbench dump-config``)."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from thermalbench.config import from_mapping
from thermalbench.errors import ConfigError
from thermalbench.fileio import atomic_write_text, read_yaml

CONFIG_VERSION = 1


@dataclass(frozen=True)
class TopicsConfig:
    """Topic of each sensor; ``None`` auto-detects by message type (an error if ambiguous)."""

    thermal: str | None = None
    rgb: str | None = None
    lidar: str | None = None
    gnss: str | None = None
    # sensor_msgs/Imu with an orientation (vehicle frame in ENU), optional; "none": never one. Auto-detected,
    # it is adopted only when its yaw agrees with the track (gnss.attitude_max_yaw_deg); configured, a
    # disagreement is an error
    attitude: str | None = None


@dataclass(frozen=True)
class TimeConfig:
    """Clock handling. Stamps are header stamps plus the calib offsets; the record time is only checked."""

    use_header_stamp: bool = True
    header_record_warn_ms: float = 500.0  # report topics whose header and record times differ more
    gap_factor: float = 1.5  # a gap: more than gap_factor x the median frame period between frames
    frozen_max_abs_diff: int = 0  # frames equal to the previous one within this many counts are frozen
    rgb_tolerance_ms: float | None = None  # None: half the RGB period
    lidar_tolerance_ms: float = 51.0  # half a 102 ms sweep (Argoverse's camera-LiDAR limit)
    lidar_reference: str = "start"  # which sweep time is matched: "start" (header stamp) or "middle"


@dataclass(frozen=True)
class GnssConfig:
    """GNSS to ground truth: gating, smoothing and interpolation."""

    min_status: int = 0  # NavSatFix status at least this (-1 no fix, 0 fix, 1 SBAS, 2 GBAS/RTK)
    max_horizontal_std_m: float = 0.25  # from the covariance (NMEA: GST's sigmas); fixes without covariance pass
    # an NMEA fix without GST (no accuracy reported) passes only with at least this status: 2 RTK fixed, 1 also RTK
    # float and DGPS, 0 also plain GPS (GGA quality -> status: thermalbench.io.nmea)
    nmea_min_status_without_accuracy: int = 2
    window_s: float = 0.5  # half-width of the local quadratic fit of the position at each thermal stamp
    heading_window_s: float = 0.8  # half-width of the cubic fit that gives heading and yaw rate
    pitch_window_s: float = 2.0  # half-width of the linear fit of height that gives the climb
    max_gap_s: float = 0.5  # no interpolation across gaps between valid fixes longer than this
    edge_margin_s: float = 0.5  # frames closer than this to the first/last fix of a run of valid fixes get no pose
    min_speed_mps: float = 0.5  # below it the derived heading is held, not computed
    origin: list[float] | None = None  # [lat, lon, height]; None = the first valid fix
    # an attitude topic's yaw must agree with the track's heading within this (median over the frames moving at
    # min_speed_mps or more, the whole drive) to be used: a generic IMU's orientation is rarely the vehicle's
    # heading in ENU (the real Husky bag's is 110-180 deg off the direction of travel)
    attitude_max_yaw_deg: float = 10.0
    # "gnss": poses from the fixes alone (the fits above); "lidar-gnss": KISS-ICP odometry and the fixes in one
    # factor graph (the fusion section); None: lidar-gnss where a LiDAR topic with per-point time is written
    fusion: str | None = None

    def __post_init__(self) -> None:
        if self.origin is not None:
            o = self.origin
            if len(o) != 3 or not (-90 <= o[0] <= 90 and -180 <= o[1] <= 180 and -1e4 <= o[2] <= 1e5):
                raise ConfigError(f"gnss.origin must be [lat, lon, height] (degrees within ±90 and ±180, height "
                                  f"-10 km..100 km), got {list(o)}")


@dataclass(frozen=True)
class FusionConfig:
    """The LiDAR-GNSS factor graph (``gnss.fusion: lidar-gnss``; see thermalbench/ingest/fusion.py)."""

    # 1: KISS-ICP deskews with its constant-velocity model (which turns the sweeps wrongly where the yaw rate
    # changes); 2: the sweeps are deskewed again with pass 1's solved trajectory and registered again
    passes: int = 2
    lidar_voxel_m: float = 1.0  # KISS-ICP's map voxel
    lidar_min_range_m: float = 1.0
    lidar_max_range_m: float = 100.0
    # per pair of consecutive sweeps: roll and pitch, and the yaw (KISS-ICP against the truth of synthetic seed 23,
    # median per step: 0.06-0.07 deg about the horizontal axes, 0.01-0.02 deg about the vertical)
    lidar_rot_sigma_deg: float = 0.1
    lidar_yaw_sigma_deg: float = 0.03
    lidar_cross_sigma_m: float = 0.03  # translation across the direction of travel, per pair
    # and up: the road plane holds it (the residuals' median on the synthetic city, seed 22: 8 mm, i.e. 1.2 cm at
    # 1 sigma; a street canyon 4 mm, an open road 5 mm; 2026-12-25). 1.5 cm made one of the city's 396 pairs fail the
    # self-check (chi-square 38)
    lidar_up_sigma_m: float = 0.02
    lidar_along_sigma_m: float = 0.3  # along it (ICP is nearly degenerate there on a street lined with facades)
    lidar_huber_k: float = 3.0
    # degeneracy: a direction along which a sweep pair's planar normals hold less than this share of their largest
    # information gets lidar_degenerate_sigma_m added to the between-factor's translation sigma there: the
    # registration saw no motion. Measured on the synthetic scenes (640x480, seed 22, 1st-95th percentile of the
    # pairs; 2026-12-25): a street canyon 0.0015-0.0024, an open road 0.0004-0.0012, the city 0.44-0.89
    lidar_degenerate_ratio: float = 0.01
    lidar_degenerate_sigma_m: float = 5.0
    # and about an axis its planes' moments leave unseen (thermalbench.ingest.fusion.StructureObs.turns: the vertical
    # over a bare road), this is added to its rotation sigma
    lidar_degenerate_rot_sigma_deg: float = 5.0
    # the heading of those sweeps is then the track's (the GNSS-only poses'), at this 1 sigma
    track_heading_sigma_deg: float = 0.2
    # an increment whose horizontal translation disagrees with the GNSS-only motion between the same sweeps (chi-square
    # of 2 dof above this: p = 0.001; thermalbench.ingest.fusion.gnss_disagreements) gets lidar_degenerate_sigma_m
    # added along the disagreement
    lidar_gnss_chi2: float = 13.82
    # above this the registration failed (a 10-sigma disagreement): the factor says nothing, and the self-check counts
    # the pair as failed
    lidar_gnss_drop_chi2: float = 100.0
    gnss_default_sigma_m: float = 0.05  # fixes without covariance (vertical: 1.5x)
    gnss_huber_k: float = 2.0
    smooth_jerk_mps3: float = 5.0  # the smoothness prior's 1-sigma jerk
    smooth_huber_k: float = 2.0
    structure: bool = True  # wall and road-plane factors (roll and pitch without an IMU)
    structure_voxel_m: float = 0.4
    structure_min_range_m: float = 2.0
    structure_max_range_m: float = 40.0
    ground_below_m: float = 1.0  # road points lie at least this far below the LiDAR
    ground_inlier_m: float = 0.03  # the road plane's points: within this of it (a kerb is 10-20 cm)
    wall_sigma_deg: float = 0.1
    ground_sigma_deg: float = 0.1  # the road plane contains the direction of travel (from the track)
    road_plane_sigma_deg: float = 0.02  # one sweep's road plane (RANSAC; 0.009 deg median error measured)
    road_bend_deg_per_m: float = 0.02  # how fast the road's slope may change along the way (a 2.9 km vertical curve)
    crossfall_sigma_deg: float = 2.0  # weak: facades decide the roll where there are any
    attitude_sigma_deg: float = 0.05  # the adopted attitude topic, on each axis its messages carry no covariance for
    prior_sigma_deg: float = 5.0  # weak prior on the orientation derived from the track
    max_iterations: int = 100
    max_gap_s: float = 0.25  # no pose between two sweeps further apart than this
    max_position_sigma_m: float = 0.05  # a frame's horizontal 1-sigma (from the graph's marginals) at most this
    max_heading_sigma_deg: float = 2.0  # the graph's heading sigma is conservative (0.4 deg where the truth is 0.06 off)
    # the self-check after the solve (thermalbench.ingest.fusion.self_check): a factor of a checked family (the LiDAR's
    # between-factors, the walls, the road planes) whose whitened residual is above the chi-square bound of its dof at
    # check_p / the family's factors (Bonferroni: a drive whose sigmas are right fails a family anywhere with a chance
    # of at most check_p; 36.2 for 400 between-factors of 6 dof, 28.8 for 400 walls of 3) disagrees with the graph; at least
    # check_min_pairs of them, each within check_join_s of the next, make a stretch where the LiDAR is not trusted:
    # its frames, and check_margin_s either side, take the GNSS-only poses. Sweeps swapped for others over 2 s gave two
    # outliers, the jumps in and out (chi-square 157 and 66), and a plausible motion between them, hence the join of
    # 5 s; the unaltered 12 s drive had none (its 99th percentile 5.9), 2026-12-22. A bound of p = 0.001 per factor
    # (22.46 for 6 dof) failed 1 to 8 factors of each 40 s city drive (2026-12-25: chi-square 17.5 to 112)
    check_p: float = 0.001
    # and so does a frame whose fused heading departs from the GNSS track's by more than check_heading_deg, as a
    # running median over check_heading_window_s (the track's own heading: 0.1-0.3 deg median error where moving)
    check_heading_deg: float = 1.0
    check_heading_window_s: float = 1.0
    # a stretch needs this many failures of one kind (or one pair the GNSS test dropped): a glitch of one sweep gave 1
    # to 3 (the 40 s city drive of seed 23: KISS-ICP's roll off by 0.6 deg at 3 pairs within 2 s, the facades of one
    # of them too; the fused truth there 0.047 deg median with the Huber kernel discounting them, 0.050 falling back)
    check_min_pairs: int = 4
    check_join_s: float = 5.0
    check_margin_s: float = 1.0

    def __post_init__(self) -> None:
        positive = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("structure",)}
        bad = [k for k, v in positive.items() if not (isinstance(v, (int, float)) and v > 0)]
        if bad:
            raise ConfigError(f"fusion.{bad[0]} must be a positive number, got {positive[bad[0]]!r}")
        if self.lidar_min_range_m >= self.lidar_max_range_m or self.structure_min_range_m >= self.structure_max_range_m:
            raise ConfigError("fusion: each min_range_m must be below its max_range_m")


@dataclass(frozen=True)
class EnhanceConfig:
    """Thermal enhancement (see docs/ingestion.md): ``darkslam`` or a ``fixed`` counts window."""

    method: str = "darkslam"
    low_percentile: float = 1.0  # stretch bounds from the sequence's histogram (consistent over frames)
    high_percentile: float = 99.0
    window: list[int] | None = None  # [low, high] raw counts for method "fixed"
    out_low: int = 16  # the linear transform maps the stretched range into [out_low, out_high]
    out_high: int = 239
    sigma_px: float = 8.0  # Gaussian that splits background and detail
    background_sigma_px: float = 2.0  # extra smoothing of the background layer
    detail_gain: float = 2.5
    background_gain: float = 1.0

    def __post_init__(self) -> None:
        if not 0 < self.sigma_px <= 1000 or not 0 <= self.background_sigma_px <= 1000:
            raise ConfigError(f"enhance: sigma_px must be in (0, 1000] pixels and background_sigma_px in [0, 1000], "
                              f"got {self.sigma_px!r} and {self.background_sigma_px!r}")
        if not 0 <= self.out_low < self.out_high <= 255:
            raise ConfigError("enhance: out_low and out_high must satisfy 0 <= out_low < out_high <= 255")


@dataclass(frozen=True)
class IngestConfig:
    version: int = CONFIG_VERSION
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    time: TimeConfig = field(default_factory=TimeConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    enhance: EnhanceConfig = field(default_factory=EnhanceConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    write_rgb: bool = True
    write_lidar: bool = True
    depth_gt: bool = True  # run thermalbench depth-gt (default settings) on the new sequence

    def __post_init__(self) -> None:
        if self.version != CONFIG_VERSION:
            raise ConfigError(f"config version {self.version} is not supported (this tool reads {CONFIG_VERSION})")
        if self.enhance.method not in ("darkslam", "fixed"):
            raise ConfigError(f"enhance.method must be darkslam or fixed, got {self.enhance.method!r}")
        if self.enhance.method == "fixed" and (not self.enhance.window or len(self.enhance.window) != 2
                                               or self.enhance.window[0] >= self.enhance.window[1]):
            raise ConfigError("enhance.window must be [low, high] raw counts with low < high for method fixed")
        if not 0 <= self.enhance.low_percentile < self.enhance.high_percentile <= 100:
            raise ConfigError("enhance percentiles must satisfy 0 <= low < high <= 100")
        if self.time.lidar_reference not in ("start", "middle"):
            raise ConfigError("time.lidar_reference must be start or middle")
        if self.gnss.fusion not in (None, "gnss", "lidar-gnss"):
            raise ConfigError(f"gnss.fusion must be gnss or lidar-gnss (or null: lidar-gnss where a LiDAR is written), "
                              f"got {self.gnss.fusion!r}")
        if self.gnss.window_s <= 0 or self.gnss.max_gap_s <= 0:
            raise ConfigError("gnss.window_s and gnss.max_gap_s must be positive")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> IngestConfig:
        """The config of a parsed YAML mapping; every key and value checked (:func:`~thermalbench.config.from_mapping`).

        Raises:
            ConfigError: naming ``source``, the key (``time.gap_factor``) and the type it expects.
        """
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: must be a YAML mapping")
        return from_mapping(cls, data, source)

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None) -> IngestConfig:
        if path is None:
            return cls()
        p = Path(path)
        return cls.from_dict(read_yaml(p, ConfigError) or {}, source=str(p))

    def dump(self, path: str | os.PathLike[str] | None = None) -> str:
        text = "# thermalbench ingestion config (thermalbench dump-config); null = auto / default\n"
        text += yaml.safe_dump(self.to_dict(), sort_keys=False)
        if path is not None:
            atomic_write_text(Path(path), text)
        return text
