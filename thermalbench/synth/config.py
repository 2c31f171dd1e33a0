"""Settings of the synthetic rig: one frozen dataclass, validated on construction."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from thermalbench.errors import ConfigError
from thermalbench.synth.route import HILL_BLEND_M, HILL_GRADES, MAX_BLOCKS, StraightRoad, block_spacing

FORMATS = ("ros1", "ros2", "mcap")
# The scenes: the city's road grid, or one straight road where a LiDAR's odometry is weak (the car weaves +-2 m
# about its lane on each): between two flat walls, through open land, past sparse structure, over a 6 % / 8 % hill
SCENES: dict[str, StraightRoad | None] = {
    "city": None,
    "canyon": StraightRoad("walls"),
    "open_road": StraightRoad("none"),
    "sparse": StraightRoad("sparse"),
    "hill": StraightRoad("street", grades=HILL_GRADES, grade_blend_m=HILL_BLEND_M),
}
TIMES_OF_DAY = ("day", "night")

# Topic names and frame ids of the rig's drivers.
TOPIC_THERMAL = "/magnity/image_raw"
TOPIC_RGB = "/camera/color/image_raw"
TOPIC_LIDAR = "/rslidar_points"
TOPIC_GNSS = "/gnss/fix"
TOPIC_ATTITUDE = "/gnss/attitude"  # dual-antenna attitude, sensor_msgs/Imu with orientation only

FRAME_IDS = {"thermal": "magnity", "rgb": "camera_color_optical_frame", "lidar": "rslidar", "gnss": "gnss",
             "attitude": "base_link"}

# UTC start of the drive: 2023-05-14 12:00 (day) and 21:30 (night) China Standard Time.
START_NS = {"day": 1_684_036_800_000_000_000, "night": 1_684_071_000_000_000_000}
GPS_MINUS_UTC_NS = 18_000_000_000


@dataclass(frozen=True)
class SynthConfig:
    """Every setting of ``thermalbench synth``; all are written to ``truth/settings.json``.

    Raises:
        ConfigError: on construction, naming the setting that is out of range.
    """

    format: str = "ros1"
    duration_s: float = 120.0
    seed: int = 0
    time_of_day: str = "day"
    # road grid spacing in metres; None: from the duration (thermalbench.synth.route.block_spacing: 30 m for
    # drives up to 60 s, 60 m from 120 s on). Training drives for a test drive take the test drive's spacing
    block_spacing_m: float | None = None
    width: int = 640
    height: int = 480
    # sensor rates
    thermal_rate_hz: float = 10.0
    rgb_rate_hz: float = 30.0
    lidar_rate_hz: float = 10.0
    gnss_rate_hz: float = 10.0
    # clocks
    gps_time: bool = False
    thermal_header_delay_ms: float = 12.3
    rgb_header_delay_ms: float = 8.7
    lidar_header_delay_ms: float = 1.5
    header_jitter_ms: float = 0.1
    thermal_period_ppm: float = -150.0
    thermal_drop_prob: float = 0.004
    rgb_drop_prob: float = 0.004
    duplicate_prob: float = 0.002
    # thermal camera
    ffc_interval_s: tuple[float, float] = (25.0, 45.0)
    ffc_freeze_frames: tuple[int, int] = (1, 3)
    thermal_noise_counts: float = 3.0
    thermal_fpn_counts: float = 6.0
    thermal_vignetting_counts: float = 60.0
    thermal_drift_counts: float = 40.0
    # lidar
    lidar_range_noise_m: float = 0.02
    lidar_dropout_prob: float = 0.01
    # gnss
    gnss_rtk_noise_m: float = 0.02
    gnss_degraded_noise_m: float = 1.0
    # where the degraded stretch and the outage start, as fractions of the drive (1.0: not in the drive)
    gnss_degraded_start: float = 0.45
    gnss_outage_start: float = 0.75
    attitude: bool = True  # publish the receiver's dual-antenna attitude (vehicle frame in ENU)
    attitude_noise_deg: tuple[float, float] = (0.03, 0.1)  # roll/pitch, yaw (1 sigma)
    # the tour: "left" (five laps whose every corner is a left turn, with an opposite-direction pass), "both"
    # (two laps turning left, two turning right) or "blocks" (``blocks`` blocks in a row, one same-direction revisit
    # each, then straight on; thermalbench.synth.route)
    turns: str = "left"
    blocks: int = 1
    # the scene (SCENES): "city" (the road grid and its tour) or a straight road ("canyon", "open_road", "sparse",
    # "hill"), where the tour does not apply
    scene: str = "city"
    # which sensors publish: a drive without LiDAR or RGB (a thermal + GNSS rig) has no such topic
    lidar: bool = True
    rgb: bool = True
    # truth
    truth_depth_every: int = 10
    revisit_radius_m: float = 10.0
    origin_lat_deg: float = 28.2200
    origin_lon_deg: float = 112.9900
    origin_height_m: float = 45.0

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise ConfigError(f"unknown format {self.format!r} (choose one of: {', '.join(FORMATS)})")
        if self.time_of_day not in TIMES_OF_DAY:
            raise ConfigError(f"unknown time of day {self.time_of_day!r} (choose day or night)")
        if not (self.duration_s > 0) or self.duration_s > 3600:
            raise ConfigError(f"duration must be in (0, 3600] seconds, got {self.duration_s}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 32 or v > 4096:
                raise ConfigError(f"{name} must be an integer in [32, 4096], got {v!r}")
            if v % 2:
                raise ConfigError(f"{name} must be even, got {v}")
        for name in ("thermal_rate_hz", "rgb_rate_hz", "lidar_rate_hz", "gnss_rate_hz"):
            if not (0 < getattr(self, name) <= 100):
                raise ConfigError(f"{name} must be in (0, 100], got {getattr(self, name)}")
        for name in ("thermal_drop_prob", "rgb_drop_prob", "duplicate_prob", "lidar_dropout_prob"):
            if not (0 <= getattr(self, name) < 0.5):
                raise ConfigError(f"{name} must be in [0, 0.5), got {getattr(self, name)}")
        if self.block_spacing_m is not None and not (30.0 <= self.block_spacing_m <= 200.0):
            raise ConfigError(f"block_spacing_m must be in [30, 200] metres (or unset), got {self.block_spacing_m}")
        if self.turns not in ("left", "both", "blocks"):
            raise ConfigError(f"unknown tour {self.turns!r} (choose left, both or blocks)")
        if isinstance(self.blocks, bool) or not isinstance(self.blocks, int) or not 1 <= self.blocks <= MAX_BLOCKS:
            raise ConfigError(f"blocks must be an integer from 1 to {MAX_BLOCKS}, got {self.blocks!r}")
        if self.scene not in SCENES:
            raise ConfigError(f"unknown scene {self.scene!r} (choose one of: {', '.join(SCENES)})")
        if self.scene != "city" and (self.turns, self.blocks) != ("left", 1):
            raise ConfigError(f"the tour (turns {self.turns!r}, blocks {self.blocks}) is the city's; the "
                              f"{self.scene!r} scene is one straight road")
        for name in ("gnss_degraded_start", "gnss_outage_start"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be a fraction of the drive in [0, 1], got {getattr(self, name)}")
        if self.truth_depth_every < 1:
            raise ConfigError(f"truth_depth_every must be >= 1, got {self.truth_depth_every}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")

    @property
    def start_ns(self) -> int:
        """UTC start time of the drive in nanoseconds."""
        return START_NS[self.time_of_day]

    @property
    def spacing_m(self) -> float:
        """The road grid spacing of the drive in metres (``block_spacing_m``, or the duration's default)."""
        return self.block_spacing_m if self.block_spacing_m is not None else block_spacing(self.duration_s)

    @property
    def straight(self) -> StraightRoad | None:
        """The scene's straight road, or None for the city."""
        return SCENES[self.scene]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> SynthConfig:
        return dataclasses.replace(self, **changes)
