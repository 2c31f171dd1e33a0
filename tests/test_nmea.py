"""NMEA as a GNSS source: sentences, time rules, bad-sentence counts, bags with nmea_msgs/Sentence, and the
real receiver logs against gpsd's own decoding (``../shared/realdata/gpsd_nmea``)."""

from __future__ import annotations

import json

import numpy as np
import pynmea2
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from thermalbench.errors import RecordingError
from thermalbench.io import open_recording
from thermalbench.io.decode import decode_attitude, decode_fix
from thermalbench.io.nmea import NMEA_FIX, NMEA_HEADING, SENTENCE, SENTENCE_DEF, decode_sentences, read_log

from .helpers import realdata


def _line(body: str) -> str:
    """``$body*CS`` with its checksum."""
    return f"${body}*{pynmea2.NMEASentence.checksum(body):02X}"


GGA = "GPGGA,{t},4404.1271062,N,12118.8438377,W,{q},14,0.8,1127.630,M,-20.300,M,1.0,0000"
RMC = "GNRMC,{t},A,4404.1271062,N,12118.8438377,W,000.0,171.0,{d},,,F,V"


def test_a_log_gives_utc_stamps_from_the_rmc_date_and_the_gga_time_across_midnight():
    lines = [_line(GGA.format(t="235959.90", q=4)),  # before any date: the first RMC's
             _line(RMC.format(t="235959.90", d="290322")), _line("GNHDT,244.28,T"),
             _line(GGA.format(t="000000.10", q=5))]  # past midnight: the next day
    fixes, heads, counts = decode_sentences((ln, None) for ln in lines)
    day = 1648512000 * 10**9  # 2022-03-29T00:00:00Z
    assert [f.stamp_ns for f in fixes] == [day + 86_399_900_000_000, day + 86_400_100_000_000]
    assert [(f.quality, f.status) for f in fixes] == [(4, 2), (5, 1)]  # RTK fixed -> GBAS, float -> SBAS
    assert fixes[0].altitude == pytest.approx(1127.63 - 20.3) and fixes[0].latitude == pytest.approx(44.068785103)
    assert [(h.stamp_ns, h.heading_deg) for h in heads] == [(day + 86_399_900_000_000, 244.28)]  # its epoch's time
    assert counts.fixes == 2 and counts.headings == 1


def test_bad_sentences_are_counted_not_fatal():
    good = _line(GGA.format(t="003832.000", q=4))
    lines = [_line("GNHDT,244.28,T"),  # no time yet
             _line(RMC.format(t="003832.000", d="290322")), good,
             good[:-2] + "00",  # a bad checksum
             _line("GPGGA,003833.000,,N,12118.8438377,W,4,14,0.8,1127.630,M,-20.300,M,1.0,0000"),  # no latitude
             _line("GNTHS,244.28,V"),  # heading marked invalid
             "$GPGGA,003834.000,4404.1271062,N",  # no checksum at all: counted with the bad ones
             "not a sentence", _line("GNGSA,A,3,05,12,,,,,,,,,,,1.7,0.8,1.6,1")]  # unparsable; another type
    fixes, heads, c = decode_sentences((ln, None) for ln in lines)
    assert len(fixes) == 1 and not heads
    assert (c.sentences, c.bad_checksum, c.empty_field, c.invalid_heading, c.untimed_heading) == (9, 2, 1, 1, 1)
    assert c.unparsable == 1


def test_gga_without_any_date_is_counted_undated(tmp_path):
    log = tmp_path / "gnss.nmea"
    log.write_text(_line(GGA.format(t="003832.000", q=4)) + "\n")
    fixes, _, counts = read_log(log)
    assert not fixes and counts.no_date == 1
    (tmp_path / "ok.nmea").write_text(_line(RMC.format(t="003832.000", d="290322")) + "\n"
                                      + _line(GGA.format(t="003832.000", q=4)) + "\n")
    ok = open_recording([tmp_path / "ok.nmea"])
    rep = ok.decode_report("/nmea/fix")
    assert rep == ok.decode_report("/nmea/heading") and (rep.read, rep.kept, rep.skipped) == (2, {"fixes": 1, "headings": 0}, {})
    assert rep.warning("/nmea/fix") is None and ok.decode_report("/gnss") is None
    with pytest.raises(RecordingError, match=r"gnss.nmea: no usable GGA fix .*'no_date': 1"):
        open_recording([log])
    (tmp_path / "empty.log").write_text("# a comment only\n")
    with pytest.raises(RecordingError, match=r"empty.log: no NMEA sentence"):
        open_recording([tmp_path / "empty.log"])
    (tmp_path / "bin.nmea").write_bytes(b"\xff\xfe$GPGGA")
    with pytest.raises(RecordingError, match=r"bin.nmea: not a readable NMEA log"):
        open_recording([tmp_path / "bin.nmea"])


def test_sentence_topics_in_a_bag_read_as_fix_and_heading_with_header_stamps(tmp_path):
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(SENTENCE_DEF, SENTENCE))
    Sentence, Header, Time = store.types[SENTENCE], store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    bag = tmp_path / "nmea.bag"
    t0 = 1_700_000_000 * 10**9
    with Ros1Writer(bag) as w:
        conn = w.add_connection("/nmea_sentence", SENTENCE, typestore=store)
        for k, body in enumerate([GGA.format(t="003832.000", q=2), "GNHDT,90.0,T", GGA.format(t="003833.000", q=4)]):
            stamp = t0 + k * 100_000_000
            msg = Sentence(Header(seq=k, stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="gnss"),
                           _line(body))
            w.write(conn, stamp + 5_000_000, store.serialize_ros1(msg, SENTENCE))
    r = open_recording([bag])
    assert {t.name: (t.msgtype, t.count) for t in r.topics()} == {"/nmea_sentence/fix": (NMEA_FIX, 2),
                                                                  "/nmea_sentence/heading": (NMEA_HEADING, 1)}
    fixes = [decode_fix(m) for m in r.messages(["/nmea_sentence/fix"])]
    assert [(f.stamp_ns, f.status) for f in fixes] == [(t0, 1), (t0 + 200_000_000, 2)]  # the header stamps
    att = [decode_attitude(m) for m in r.messages(["/nmea_sentence/heading"])]
    assert att[0].heading_only and att[0].stamp_ns == t0 + 100_000_000
    assert np.allclose(att[0].q_xyzw, [0, 0, 0, 1])  # heading 90 deg (east) is ENU yaw 0
    # the decode report of both derived topics is the Sentence topic's; other topics have none
    rep = r.decode_report("/nmea_sentence/fix")
    assert rep == r.decode_report("/nmea_sentence/heading") and (rep.read, rep.kept) == (3, {"fixes": 2, "headings": 1})
    assert r.decode_report("/nmea_sentence") is None and r.decode_report("/other/fix") is None


def _gpsd(log, cls: str) -> dict[int, dict]:
    """gpsd's decoded reports of class ``cls`` in the ``.chk`` beside ``log``, by their time (int64 ns): the first of
    each epoch (gpsd reports some twice)."""
    out: dict[int, dict] = {}
    for ln in log.with_name(log.name + ".chk").read_text().splitlines():
        rep = json.loads(ln) if ln.startswith("{") else {}
        if rep.get("class") == cls and "time" in rep:
            out.setdefault(int(np.datetime64(rep["time"].rstrip("Z"), "ns").astype(np.int64)), rep)
    return out


@pytest.mark.realdata
@pytest.mark.parametrize("name", ["nmea-rtk.log", "skytraq-PX1172RH_DS.log"])
def test_real_receiver_logs_decode_as_gpsd_decodes_them(name):
    path = realdata(f"gpsd_nmea/{name}")
    fixes, heads, counts = read_log(path)
    tpv = _gpsd(path, "TPV")  # gpsd's position reports, one per epoch
    assert len(fixes) == len(tpv) and counts.bad_checksum == counts.empty_field == counts.no_date == 0
    gpsd_status = {1: 1, 2: 2, 4: 3, 5: 4}  # GGA quality -> gpsd's status (DGPS 2, RTK fixed 3, RTK float 4)
    for f, (stamp, rep) in zip(fixes, sorted(tpv.items())):
        assert stamp == f.stamp_ns
        assert abs(f.latitude - rep["lat"]) < 1e-8 and abs(f.longitude - rep["lon"]) < 1e-8
        assert f.altitude == pytest.approx(rep["altHAE"], abs=1e-3)
        assert gpsd_status[f.quality] == rep["status"]
    att = {t: rep["heading"] for t, rep in _gpsd(path, "ATT").items()}  # gpsd's heading per epoch
    assert {h.stamp_ns for h in heads} == set(att)
    assert all(h.heading_deg == pytest.approx(att[h.stamp_ns], abs=1e-6) for h in heads)


@pytest.mark.realdata
@pytest.mark.parametrize("name", ["skytraq-dgps.log", "ublox-zed-f9p-nmea.log"])
def test_gst_sigmas_of_real_logs_are_the_fixes_accuracy_as_gpsd_decodes_them(name):
    path = realdata(f"gpsd_nmea/{name}")
    fixes, _, counts = read_log(path)
    gst = _gpsd(path, "GST")
    with_std = [f for f in fixes if np.isfinite(f.std_m[0])]
    assert len(with_std) == counts.accuracies > 0 and counts.unpaired_accuracy == 0
    assert {f.stamp_ns for f in with_std} <= set(gst)
    for f in with_std:
        g = gst[f.stamp_ns]
        assert f.std_m == pytest.approx((g["lat"], g["lon"], g["alt"]), abs=1e-9)
    m = [decode_fix(_raw(f)) for f in with_std[:3]]
    assert all(x.cov_type == 2 and not x.quality_only for x in m)
    assert m[0].cov[[0, 4, 8]] == pytest.approx([with_std[0].std_m[1] ** 2, with_std[0].std_m[0] ** 2,
                                                 with_std[0].std_m[2] ** 2])  # ENU: east is the longitude's


def _raw(fix):
    from thermalbench.io.base import RawMessage

    return RawMessage("/nmea/fix", NMEA_FIX, fix.stamp_ns, fix, "test")


def test_a_gga_without_gst_is_gated_by_its_quality_and_one_with_gst_by_its_sigmas():
    from thermalbench.ingest.config import GnssConfig
    from thermalbench.ingest.gnss import gate

    lines = [_line(RMC.format(t="003832.000", d="290322"))]
    for k, q in enumerate((4, 5, 2, 1)):  # RTK fixed, float, DGPS, GPS: no GST
        lines.append(_line(GGA.format(t=f"00383{2 + k}.000", q=q)))
    lines += [_line("GPGST,003836.000,1.2,,,,0.02,0.03,0.05"), _line(GGA.format(t="003836.000", q=1)),  # GST first
              _line(GGA.format(t="003837.000", q=4)), _line("GPGST,003837.000,1.2,,,,0.9,1.1,2.0"),
              _line("GPGST,003850.000,1.2,,,,0.9,1.1,2.0")]  # no GGA of that time
    fixes, _, counts = decode_sentences((ln, None) for ln in lines)
    assert counts.accuracies == 2 and counts.unpaired_accuracy == 1
    decoded = [decode_fix(_raw(f)) for f in fixes]
    assert [d.quality_only for d in decoded] == [True, True, True, True, False, False]
    ok, reasons = gate(decoded, GnssConfig())
    # no accuracy: RTK fixed alone passes; GST 2-3 cm passes whatever its quality, GST 0.9-1.1 m fails the std gate
    assert ok.tolist() == [True, False, False, False, True, False]
    assert reasons == {"non_finite": 0, "status": 0, "std": 1, "unknown_accuracy": 3}
    ok, _ = gate(decoded, GnssConfig(nmea_min_status_without_accuracy=1))
    assert ok.tolist() == [True, True, True, False, True, False]
