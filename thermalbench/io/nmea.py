"""NMEA 0183 as a GNSS source: receiver log files, and ``nmea_msgs/Sentence`` topics in bags.

Sentences are parsed by pynmea2 (checksums checked). What is read:

- **GGA**: position; the fix quality for the gate, as a ``NavSatFix`` status: 4 (RTK fixed) -> 2, 2 (DGPS)
  and 5 (RTK float) -> 1, 1 (GPS) and 3 (PPS) -> 0, anything else (0 invalid, 6 dead reckoning, 7 manual,
  8 simulator) -> -1; the height above the WGS84 ellipsoid is the antenna altitude plus the geoid separation
  (the altitude alone when the separation is empty). HDOP, satellites and the age of the corrections are kept.
- **GST**: the receiver's 1-sigma latitude, longitude and height errors (m) of the GGA of the same epoch (the same
  UTC time of day), which become that fix's covariance (:func:`thermalbench.io.decode.decode_fix`), so the
  covariance gate (``gnss.max_horizontal_std_m``) treats an NMEA fix as a NavSatFix. A GGA without a GST has no
  known accuracy: its quality alone decides (``gnss.nmea_min_status_without_accuracy``, RTK fixed by default).
- **RMC** and **ZDA**: the date of the sentences that follow (GGA has the time of day only).
- **HDT** and **THS** (mode ``A`` only): a dual-antenna receiver's true heading, an attitude source of
  heading only (roll and pitch come from the track).

Time rules. In a log file the receiver's UTC is the only clock: a sentence's stamp is its date (the last RMC
or ZDA before it; the first one's for sentences before any) plus its time of day, a day later where the time
of day falls back by more than 12 h (midnight). A heading sentence has no time: it takes the time of the
timed sentence before it (the same epoch). In a bag each sentence takes its message's header stamp, the host
clock the other sensors are stamped with (the calib's GNSS time offset applies as to NavSatFix).

Bad sentences are counted, never fatal (:class:`NmeaCounts`): a bad checksum, an empty field where a value
is needed, no date yet, an unparsable sentence, a heading marked invalid. Other sentence types are skipped.
"""

from __future__ import annotations

import datetime as dt
import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pynmea2

from thermalbench.errors import RecordingError
from thermalbench.io.base import DecodeReport, RawMessage, RecordingReader, TopicInfo, in_window

SENTENCE = "nmea_msgs/msg/Sentence"
SENTENCE_DEF = "std_msgs/Header header\nstring sentence\n"
NMEA_FIX = "thermalbench/msg/NmeaFix"
NMEA_HEADING = "thermalbench/msg/NmeaHeading"
LOG_SUFFIXES = (".nmea", ".log")
_QUALITY_TO_STATUS = {1: 0, 2: 1, 3: 0, 4: 2, 5: 1}  # GGA fix quality -> NavSatFix status (else -1)
_DAY_NS = 86_400_000_000_000


class THS(pynmea2.TalkerSentence):  # type: ignore[misc]  # pynmea2 registers sentence types by class name
    """True heading and status (``$--THS,heading,mode``), which pynmea2 does not define."""

    fields = (("Heading", "heading", float), ("Mode", "mode"))


@dataclass(frozen=True)
class NmeaFix:
    """A GGA position: stamp (ns), degrees, height above the ellipsoid (m), the GGA quality and its status."""

    stamp_ns: int
    latitude: float
    longitude: float
    altitude: float
    quality: int
    status: int
    hdop: float
    satellites: int
    age_s: float
    std_m: tuple[float, float, float] = (float("nan"),) * 3  # GST's latitude, longitude, height 1-sigma (NaN: none)
    utc_ns: int = -1  # the sentence's own UTC time of day (ns), which pairs it with its epoch's GST


@dataclass(frozen=True)
class NmeaAccuracy:
    """A GST sentence: the UTC time of day (ns) of the fix it is about and its 1-sigma errors (m)."""

    utc_ns: int
    std_m: tuple[float, float, float]


@dataclass(frozen=True)
class NmeaHeading:
    """A true heading (deg, clockwise from north) of a dual-antenna receiver, from HDT or THS."""

    stamp_ns: int
    heading_deg: float


@dataclass
class NmeaCounts:
    """Sentences read and skipped, by reason."""

    sentences: int = 0
    fixes: int = 0
    headings: int = 0
    bad_checksum: int = 0
    empty_field: int = 0
    no_date: int = 0
    unparsable: int = 0
    invalid_heading: int = 0
    untimed_heading: int = 0
    accuracies: int = 0  # GST sentences paired with their epoch's GGA
    unpaired_accuracy: int = 0  # GST sentences without a GGA of the same time of day next to them

    def to_dict(self) -> dict[str, int]:
        return dict(vars(self))

    def report(self) -> DecodeReport:
        """The counts as a reader's :class:`~thermalbench.io.base.DecodeReport`."""
        d = self.to_dict()
        kept = {"fixes": d.pop("fixes"), "headings": d.pop("headings")}
        if (acc := d.pop("accuracies")) > 0:  # the fixes given their GST accuracy
            kept["accuracies"] = acc
        read = d.pop("sentences")
        return DecodeReport("NMEA sentences", read, kept, {k: v for k, v in d.items() if v})


def _float(x: Any) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _int(x: Any) -> int:
    try:
        return int(x)
    except (TypeError, ValueError):
        return -1


@dataclass
class NmeaDecoder:
    """Sentences in, fixes and headings out, in order (:meth:`feed`); ``header_ns`` stamps (bags) or the
    sentences' own UTC (log files)."""

    counts: NmeaCounts = field(default_factory=NmeaCounts)
    _date: dt.date | None = None
    _last_tod_ns: int | None = None
    _day_shift: int = 0
    _last_stamp: int | None = None
    _pending: list[tuple[pynmea2.NMEASentence, int | None]] = field(default_factory=list)

    def feed(self, text: str, header_ns: int | None = None) -> list[NmeaFix | NmeaHeading | NmeaAccuracy]:
        """Decode one sentence. Log files (``header_ns`` None): sentences before the first date are held and
        come out with it."""
        self.counts.sentences += 1
        try:
            s = pynmea2.parse(text.strip(), check=True)
        except pynmea2.ChecksumError:
            self.counts.bad_checksum += 1
            return []
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            self.counts.unparsable += 1
            return []
        if header_ns is None and isinstance(s, (pynmea2.types.RMC, pynmea2.types.ZDA)):
            date = self._date_of(s)
            if date is not None:
                first = self._date is None
                if not first and date != self._date:
                    self._day_shift, self._last_tod_ns = 0, None  # a dated sentence resets the rollover count
                self._date = date
                if first:
                    held, self._pending = self._pending, []
                    return [r for p, h in held for r in self._decode(p, h)] + self._decode(s, header_ns)
        if header_ns is None and self._date is None:
            self._pending.append((s, header_ns))
            return []
        return self._decode(s, header_ns)

    def finish(self) -> None:
        """The end of the input: sentences still waiting for a date are counted as undated."""
        self.counts.no_date += sum(1 for p, _ in self._pending if isinstance(p, (pynmea2.types.GGA,)))
        self._pending = []

    @staticmethod
    def _date_of(s: Any) -> dt.date | None:
        try:
            if isinstance(s, pynmea2.types.RMC):
                d = s.datestamp
                return d if isinstance(d, dt.date) else None
            return dt.date(int(s.year), int(s.month), int(s.day))
        except (TypeError, ValueError, AttributeError):
            return None

    def _stamp(self, s: Any, header_ns: int | None) -> int | None:
        """The sentence's stamp (ns), or None when it has no usable time."""
        if header_ns is not None:
            return header_ns
        t = getattr(s, "timestamp", None)
        if not isinstance(t, dt.time) or self._date is None:
            return None
        tod = _tod_ns(t)
        if self._last_tod_ns is not None and tod < self._last_tod_ns - _DAY_NS // 2:
            self._day_shift += 1  # past midnight since the last dated sentence
        self._last_tod_ns = tod
        day = dt.datetime(self._date.year, self._date.month, self._date.day, tzinfo=dt.timezone.utc)
        return int(day.timestamp()) * 1_000_000_000 + self._day_shift * _DAY_NS + tod

    def _decode(self, s: Any, header_ns: int | None) -> list[NmeaFix | NmeaHeading | NmeaAccuracy]:
        if isinstance(s, pynmea2.types.GST):
            t = getattr(s, "timestamp", None)
            std = (_float(s.std_dev_latitude), _float(s.std_dev_longitude), _float(s.std_dev_altitude))
            if not isinstance(t, dt.time) or not (std[0] > 0 and std[1] > 0):  # NaN fails too
                self.counts.empty_field += 1
                return []
            return [NmeaAccuracy(_tod_ns(t), std)]
        if isinstance(s, (pynmea2.types.HDT, THS)):
            heading = _float(s.heading)
            if isinstance(s, THS) and s.mode != "A":
                self.counts.invalid_heading += 1
                return []
            if heading != heading:
                self.counts.empty_field += 1
                return []
            stamp = header_ns if header_ns is not None else self._last_stamp
            if stamp is None:
                self.counts.untimed_heading += 1
                return []
            self.counts.headings += 1
            return [NmeaHeading(stamp, heading)]
        if getattr(s, "timestamp", None) is not None and not isinstance(s, pynmea2.types.GGA):
            stamp = self._stamp(s, header_ns)  # a timed sentence of the epoch: the time a heading takes
            if stamp is not None:
                self._last_stamp = stamp
            return []
        if not isinstance(s, pynmea2.types.GGA):
            return []
        if not (s.lat and s.lon and s.lat_dir and s.lon_dir and isinstance(s.timestamp, dt.time)) \
                or s.gps_qual is None:
            self.counts.empty_field += 1
            return []
        stamp = self._stamp(s, header_ns)
        if stamp is None:
            self.counts.no_date += 1
            return []
        self._last_stamp = stamp
        try:
            lat, lon = float(s.latitude), float(s.longitude)
        except (TypeError, ValueError):
            self.counts.empty_field += 1
            return []
        alt, sep = _float(s.altitude), _float(s.geo_sep)
        quality = _int(s.gps_qual)
        self.counts.fixes += 1
        return [NmeaFix(stamp, lat, lon, alt + sep if sep == sep else alt, quality, _QUALITY_TO_STATUS.get(quality, -1),
                        _float(s.horizontal_dil), _int(s.num_sats), _float(s.age_gps_data), utc_ns=_tod_ns(s.timestamp))]


def _tod_ns(t: dt.time) -> int:
    return ((t.hour * 60 + t.minute) * 60 + t.second) * 1_000_000_000 + t.microsecond * 1000


_PAIR_WINDOW = 8  # sentences either side: an epoch's GGA and GST are a few sentences apart


def with_accuracy(records: list[Any], counts: NmeaCounts) -> list[Any]:
    """``records`` in order, each GST (:class:`NmeaAccuracy`) given to the GGA of the same UTC time of day nearest
    to it within a few records (before or after: receivers send GST after GGA, some before), and dropped."""
    out = list(records)
    for k, r in enumerate(records):
        if not isinstance(r, NmeaAccuracy):
            continue
        near = [j for j in range(max(0, k - _PAIR_WINDOW), min(len(out), k + _PAIR_WINDOW + 1))
                if isinstance(out[j], NmeaFix) and out[j].utc_ns == r.utc_ns]
        if near:
            j = min(near, key=lambda j: abs(j - k))
            out[j] = replace(out[j], std_m=r.std_m)
            counts.accuracies += 1
        else:
            counts.unpaired_accuracy += 1
    return [r for r in out if not isinstance(r, NmeaAccuracy)]


def decode_sentences(lines: Iterable[tuple[str, int | None]]) -> tuple[list[NmeaFix], list[NmeaHeading], NmeaCounts]:
    """All fixes and headings of ``(sentence, header_ns)`` pairs, each list sorted by stamp."""
    dec = NmeaDecoder()
    out: list[NmeaFix | NmeaHeading | NmeaAccuracy] = []
    for text, header in lines:
        out.extend(dec.feed(text, header))
    dec.finish()
    out = with_accuracy(out, dec.counts)
    fixes = sorted((r for r in out if isinstance(r, NmeaFix)), key=lambda r: r.stamp_ns)
    heads = sorted((r for r in out if isinstance(r, NmeaHeading)), key=lambda r: r.stamp_ns)
    return fixes, heads, dec.counts


def read_log(path: Path) -> tuple[list[NmeaFix], list[NmeaHeading], NmeaCounts]:
    """A receiver's NMEA log: the lines starting with ``$`` (others, such as comments, are skipped).

    Raises:
        RecordingError: the file cannot be read, is not text, or holds no NMEA sentence.
    """
    try:
        text = path.read_text(encoding="ascii", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: not a readable NMEA log (ASCII text): {exc}") from exc
    lines = [ln for ln in text.splitlines() if ln.startswith("$") or ln.startswith("!")]
    if not lines:
        raise RecordingError(f"{path}: no NMEA sentence (lines starting with $)")
    return decode_sentences((ln, None) for ln in lines)


class NmeaLogReader(RecordingReader):
    """An NMEA log file as a recording: ``/nmea/fix`` (GGA) and, when present, ``/nmea/heading`` (HDT/THS)."""

    FIX_TOPIC, HEADING_TOPIC = "/nmea/fix", "/nmea/heading"

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.paths = [self.path]
        self.fixes, self.headings, self.counts = read_log(self.path)
        if not self.fixes:
            raise RecordingError(f"{self.path}: no usable GGA fix ({self.counts.to_dict()})")

    def topics(self) -> list[TopicInfo]:
        out = [TopicInfo(self.FIX_TOPIC, NMEA_FIX, len(self.fixes))]
        if self.headings:
            out.append(TopicInfo(self.HEADING_TOPIC, NMEA_HEADING, len(self.headings)))
        return out

    def decode_report(self, topic: str) -> DecodeReport | None:
        return self.counts.report() if topic in (self.FIX_TOPIC, self.HEADING_TOPIC) else None

    def messages(self, topics: Iterable[str], header_only: Iterable[str] = (), start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[RawMessage]:
        wanted = set(topics)
        items: list[tuple[int, str, str, NmeaFix | NmeaHeading]] = []
        if self.FIX_TOPIC in wanted:
            items += [(r.stamp_ns, self.FIX_TOPIC, NMEA_FIX, r) for r in self.fixes]
        if self.HEADING_TOPIC in wanted:
            items += [(r.stamp_ns, self.HEADING_TOPIC, NMEA_HEADING, r) for r in self.headings]
        for stamp, topic, msgtype, rec in sorted(items, key=lambda x: x[0]):
            if in_window(stamp, start_ns, stop_ns):
                yield RawMessage(topic, msgtype, stamp, rec, self.path.name)


class SentenceTopics(RecordingReader):
    """A bag reader whose ``nmea_msgs/Sentence`` topics ``T`` read as ``T/fix`` (GGA) and ``T/heading``
    (HDT/THS), decoded once on first use with the messages' header stamps (each record keeps its sentence's
    record time); the other topics as they are."""

    def __init__(self, inner: RecordingReader) -> None:
        self.inner = inner
        self.paths = inner.paths
        self.sentence_topics = [t.name for t in inner.topics() if t.msgtype == SENTENCE]
        self._decoded: dict[str, tuple[list[tuple[int, NmeaFix | NmeaHeading]], NmeaCounts]] = {}

    def decoded(self, topic: str) -> tuple[list[tuple[int, NmeaFix | NmeaHeading]], NmeaCounts]:
        """``(record_ns, fix or heading)`` of Sentence topic ``topic`` in record order, and the counts."""
        if topic not in self._decoded:
            from thermalbench.io.decode import header_ns

            dec, out = NmeaDecoder(), []
            for m in self.inner.messages([topic]):
                out += [(m.record_ns, r) for r in dec.feed(str(m.msg.sentence), header_ns(m.msg))]
            paired = with_accuracy([r for _, r in out], dec.counts)  # the same order, the GSTs taken out
            kept = [rec for rec, r in out if not isinstance(r, NmeaAccuracy)]
            self._decoded[topic] = (list(zip(kept, paired)), dec.counts)
        return self._decoded[topic]

    def decode_report(self, topic: str) -> DecodeReport | None:
        base, _, kind = topic.rpartition("/")
        if kind in ("fix", "heading") and base in self.sentence_topics:
            return self.decoded(base)[1].report()
        return self.inner.decode_report(topic)

    def topics(self) -> list[TopicInfo]:
        out = [t for t in self.inner.topics() if t.msgtype != SENTENCE]
        for name in self.sentence_topics:
            recs, _ = self.decoded(name)
            n_fix = sum(isinstance(r, NmeaFix) for _, r in recs)
            out.append(TopicInfo(f"{name}/fix", NMEA_FIX, n_fix))
            if len(recs) > n_fix:
                out.append(TopicInfo(f"{name}/heading", NMEA_HEADING, len(recs) - n_fix))
        return sorted(out, key=lambda t: t.name)

    def messages(self, topics: Iterable[str], header_only: Iterable[str] = (), start_ns: int | None = None,
                 stop_ns: int | None = None) -> Iterator[RawMessage]:
        wanted = set(topics)
        source = ", ".join(p.name for p in self.paths)
        derived: list[RawMessage] = []
        for name in self.sentence_topics:
            if not {f"{name}/fix", f"{name}/heading"} & wanted:
                continue
            for rec_ns, r in self.decoded(name)[0]:
                topic, msgtype = (f"{name}/fix", NMEA_FIX) if isinstance(r, NmeaFix) else (f"{name}/heading", NMEA_HEADING)
                if topic in wanted and in_window(rec_ns, start_ns, stop_ns):
                    derived.append(RawMessage(topic, msgtype, rec_ns, r, source))
        own = {i.name for i in self.inner.topics()}
        rest = [t for t in wanted if t in own]
        inner = self.inner.messages(rest, header_only, start_ns, stop_ns) if rest else iter(())
        return heapq.merge(inner, derived, key=lambda m: m.record_ns)

    def close(self) -> None:
        self.inner.close()


__all__ = ["NMEA_FIX", "NMEA_HEADING", "SENTENCE", "NmeaAccuracy", "NmeaCounts", "NmeaDecoder", "NmeaFix", "NmeaHeading",
           "NmeaLogReader", "SentenceTopics", "decode_sentences", "read_log"]
