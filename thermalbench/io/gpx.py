"""GPX tracks (consumer GNSS loggers) as a GNSS source."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from thermalbench.errors import RecordingError
from thermalbench.io.base import RawMessage, RecordingReader, TopicInfo, in_window

GPX_TOPIC = "/gpx"
GPX_MSGTYPE = "thermalbench/msg/GpxFix"
GPS_EPOCH_NS = 315_964_800_000_000_000  # 1980-01-06T00:00:00Z: no GNSS fix can be older


@dataclass(frozen=True)
class GpxFix:
    stamp_ns: int
    latitude: float
    longitude: float
    altitude: float


def _parse_time(text: str) -> int:
    t = text.strip().replace("Z", "+00:00")
    frac = ""
    if "." in t:  # Python < 3.11 parses at most 6 fraction digits
        head, rest = t.split(".", 1)
        n = 0
        while n < len(rest) and rest[n].isdigit():
            n += 1
        digits, tz = rest[:n], rest[n:]
        frac, t = digits, head + tz
    dt = datetime.fromisoformat(t)
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    whole = int((dt - datetime(1970, 1, 1, tzinfo=timezone.utc)).total_seconds()) * 1_000_000_000
    return whole + int((frac + "000000000")[:9] or 0)


class GpxReader(RecordingReader):
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.paths = [self.path]
        try:
            root = ET.parse(self.path).getroot()
        except (OSError, ET.ParseError) as exc:
            raise RecordingError(f"{self.path}: not a readable GPX file: {exc}") from exc
        ns = root.tag.split("}")[0] + "}" if root.tag.startswith("{") else ""
        self.fixes: list[GpxFix] = []
        for k, pt in enumerate(root.iter(f"{ns}trkpt")):
            time_el = pt.find(f"{ns}time")
            if time_el is None or not (time_el.text or "").strip():
                raise RecordingError(f"{self.path}: track point {k} has no <time>")
            try:
                stamp = _parse_time(time_el.text or "")
                lat, lon = float(pt.attrib["lat"]), float(pt.attrib["lon"])
                ele_el = pt.find(f"{ns}ele")
                ele = float(ele_el.text) if ele_el is not None and ele_el.text else math.nan
            except (KeyError, ValueError) as exc:
                raise RecordingError(f"{self.path}: track point {k}: {exc}") from exc
            if stamp < GPS_EPOCH_NS:
                raise RecordingError(f"{self.path}: track point {k} has time {(time_el.text or '').strip()}, before the "
                                     "GPS epoch (1980-01-06): the file's timestamps are bogus")
            self.fixes.append(GpxFix(stamp, lat, lon, ele))
        if not self.fixes:
            raise RecordingError(f"{self.path}: no track points")
        self.fixes.sort(key=lambda f: f.stamp_ns)

    def topics(self) -> list[TopicInfo]:
        return [TopicInfo(GPX_TOPIC, GPX_MSGTYPE, len(self.fixes))]

    def messages(self, topics: Iterable[str], header_only: Iterable[str] = (), start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[RawMessage]:
        if GPX_TOPIC not in set(topics):
            return
        for f in self.fixes:
            if not in_window(f.stamp_ns, start_ns, stop_ns):
                continue
            yield RawMessage(GPX_TOPIC, GPX_MSGTYPE, f.stamp_ns, f, self.path.name)
