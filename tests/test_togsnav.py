import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dpreplay.parsers.spec import builtin_spec
from dpreplay.parsers.togsnav import TogsnavOptions, classify_line, detect_specs, parse_togsnav
from dpreplay.seawater import depth_from_pressure
from dpreplay.signals import Invalid

FIG = builtin_spec("ikm1-fig41")
IKM1 = builtin_spec("ikm1")
GOOD = b"$IKM1,338.65,+004.65,+001.51,00,2,,0009.229,,-9.99,-9.99,000.00,000.00,000.00,-9.99,-9.99,+00.79736,-00.25930,-09.77914,+00.00000,+00.00001,+00.00000"
LOCKED = b"$IKM1,012.50,-001.00,+000.50,00,2,,0025.000,,+0.25,-0.10,001.20,001.10,001.30,+0.05,-0.02,+00.10000,+00.20000,-09.80000,+00.00010,-00.00020,+00.00100"


def parse(data, specs=(FIG,), **kw):
    return parse_togsnav(data, list(specs), "test", TogsnavOptions(latitude_deg=58.5, **kw))


def assert_counts_add_up(r):
    s = r.stats
    assert s["lines_total"] == s["lines_accepted"] + s["lines_rejected"]
    assert s["lines_rejected"] == sum(s["rejected_by_reason"].values()) == len(r.rejections)
    assert s["lines_accepted"] == len(r.table)


def test_figure_41_lines(fig41_bytes):
    assert [s.name for s in detect_specs(fig41_bytes, [IKM1, FIG, builtin_spec("tgnav")])] == ["ikm1-fig41"]
    r = parse(fig41_bytes)
    assert_counts_add_up(r)
    assert r.stats["lines_total"] == 13
    assert r.table["line"].tolist() == [1, 4, 6, 9, 12]  # the five intact lines, with their line numbers
    assert r.stats["rejected_by_reason"] == {"damaged_header": 8}  # SIKM1 x4, SIRM1 x3, the garbled STEM1 line
    assert sorted(r.rejections["position"].tolist()) == [2, 3, 5, 7, 8, 10, 11, 13]
    first = r.table.iloc[0]
    assert first["psi"] == pytest.approx(math.radians(338.65))
    assert first["theta"] == pytest.approx(math.radians(4.65))
    assert first["phi"] == pytest.approx(math.radians(1.51))
    assert first["pressure"] == pytest.approx(9.229)
    assert first["depth"] == pytest.approx(depth_from_pressure(9.229, 58.5))
    assert first["acc_z"] == pytest.approx(-9.77914)
    # the DVL had no bottom lock on land: -9.99 and zero ranges are NaN with reasons
    assert r.table["u_bt"].isna().all() and not r.table["bottom_lock"].any()
    assert (r.flags["u_bt"] == Invalid.SATURATED).all()
    assert (r.flags["range_1"] == Invalid.ZERO_RANGE).all()
    assert (r.flags["altitude"] == Invalid.NO_BEAMS).all()
    # nominal 10 Hz: the five good lines sit at lines 1, 4, 6, 9, 12 -> slots 0, 3, 5, 8, 11
    assert r.table["t"].tolist() == pytest.approx([0.0, 0.3, 0.5, 0.8, 1.1])
    assert r.time_source == "nominal_rate"


def test_specific_force_matches_attitude_under_sname_signs(fig41_bytes):
    # at rest f_x = g sin(theta), f_y = -g cos(theta) sin(phi): CDL pitch/roll signs are SNAME's
    t = parse(fig41_bytes).table
    g = np.sqrt(t.acc_x**2 + t.acc_y**2 + t.acc_z**2)
    assert np.allclose(t.acc_x, g * np.sin(t.theta), atol=0.01)
    assert np.allclose(t.acc_y, -g * np.cos(t.theta) * np.sin(t.phi), atol=0.01)


def test_gyro_units_rad_per_sample_vs_rad_per_s():
    a = parse(GOOD + b"\n").table
    b = parse(GOOD + b"\n", gyro_units="rad/s").table
    assert a["q"].iloc[0] == pytest.approx(0.00001 * 50)
    assert b["q"].iloc[0] == pytest.approx(0.00001)


def test_depth_units_metres():
    t = parse(GOOD + b"\n", depth_units="m").table
    assert t["depth"].iloc[0] == pytest.approx(9.229) and "pressure" not in t


def test_bottom_locked_line_values():
    t = parse(LOCKED + b"\n").table.iloc[0]
    assert t["u_bt"] == pytest.approx(0.25) and t["v_bt"] == pytest.approx(-0.10)
    assert t["altitude"] == pytest.approx((1.2 + 1.1 + 1.3) / 3)
    assert t["n_beams"] == 3 and bool(t["bottom_lock"])
    assert t["psi"] == pytest.approx(math.radians(12.5))


def test_binary_bytes_before_a_whole_sentence_cost_it_nothing():
    """Line noise or a binary span (a PD0 ensemble) glued before a sentence
    without a newline between: the sentence after the last binary byte is kept,
    with its logger stamp; binary inside a sentence is still rejected."""
    stamped = b"1371024000.100 " + GOOD
    r = parse(GOOD + b"\n" + b"\x7f\x7f\x00\x9a\xff" + stamped + b"\n" + GOOD + b"\n")
    assert_counts_add_up(r)
    assert r.stats["lines_accepted"] == 3 and r.stats["rejected_by_reason"] == {}
    assert classify_line(b"\xff\xfe" + stamped, [FIG])[:3] == ("accept", 0, b"1371024000.100")


@pytest.mark.parametrize(
    "line,reason",
    [
        (b"", "blank_line"),
        (b"Packet loss", "device_chatter"),
        (b"TOGSNAV 1.1.5 - Main - Tue 27 Nov 2102 18:16:52", "device_chatter"),
        (b"Mode = 9 Status = 00 IPS = dBar", "device_chatter"),
        (b"$cdl.directcomm.dvl.on", "device_chatter"),
        (b"$GPGGA,123519,4807.038,N", "unknown_sentence"),
        (b"SIKM1" + GOOD[5:], "damaged_header"),
        (GOOD[:60], "truncated_line"),
        (GOOD + b",1,2", "wrong_field_count"),
        (GOOD[:100] + GOOD, "glued_sentences"),
        (GOOD[:40] + b"\xff\xfe" + GOOD[42:], "undecodable_bytes"),
        (b"\xff\xfe" + GOOD[:60] + b"\x7f", "undecodable_bytes"),
        (GOOD + b"*00", "checksum_mismatch"),
    ],
)
def test_reject_reasons(line, reason):
    assert classify_line(line, [FIG])[0] == reason
    r = parse(GOOD + b"\n" + line + b"\n" + GOOD + b"\n")
    assert_counts_add_up(r)
    assert r.stats["lines_accepted"] == 2
    assert r.stats["rejected_by_reason"] == {reason: 1}
    assert r.rejections["position"].tolist() == [2]


def test_unparseable_number_rejects_the_line():
    bad = GOOD.replace(b"+004.65", b"+0x4.65")
    r = parse(GOOD + b"\n" + bad + b"\n")
    assert_counts_add_up(r)
    assert r.stats["rejected_by_reason"] == {"unparseable_number": 1}
    assert r.rejections.iloc[0]["position"] == 2 and "pit" in r.rejections.iloc[0]["detail"]


def test_valid_nmea_checksum_is_accepted():
    x = 0
    for ch in GOOD[1:]:
        x ^= ch
    r = parse(GOOD + b"*%02X\n" % x)
    assert r.stats["lines_accepted"] == 1


def test_truncated_last_line_without_newline():
    r = parse(GOOD + b"\n" + GOOD[:-20])
    assert r.stats["rejected_by_reason"] == {"truncated_line": 1}


def test_unix_and_iso_timestamps_and_time_anomalies_reported():
    lines = [b"1367057702.10 " + GOOD, b"1367057702.20 " + GOOD, b"1367057702.20 " + GOOD, b"1367057702.15 " + GOOD]
    r = parse(b"\n".join(lines) + b"\n")
    assert r.time_source == "timestamp"
    assert r.table["t"].tolist() == pytest.approx([0.0, 0.1, 0.1, 0.05], abs=1e-6)  # float64 Unix seconds: 0.24 us ulp
    assert r.stats["timestamps_repeated"] == 1 and r.stats["repeated_at_lines"] == [3]
    assert r.stats["timestamps_backwards"] == 1 and r.stats["backwards_at_lines"] == [4]
    assert r.start_time_utc.startswith("2013-04-27T10:15:02.1")
    iso = b"2013-04-27T10:15:02.100Z," + GOOD + b"\n2013-04-27T10:15:02.300Z," + GOOD + b"\n"
    r2 = parse(iso)
    assert r2.table["t"].tolist() == pytest.approx([0.0, 0.2])


def test_blocks_give_the_same_result(fig41_bytes):
    data = (fig41_bytes + GOOD + b"\nPacket loss\n" + LOCKED + b"\n") * 50
    a = parse(data)
    b = parse_togsnav(data, [FIG], "test", TogsnavOptions(latitude_deg=58.5), block_bytes=1000)
    assert a.table.equals(b.table) and a.rejections.equals(b.rejections)


def test_two_sentence_types_in_one_capture():
    tg = b"$TGNAV,338.65,+004.65,+001.51,00,2,,0009.229,,+0.10,+0.20,001.00,001.00,001.00,001.00"
    r = parse(GOOD + b"\n" + tg + b"\n", specs=(FIG, builtin_spec("tgnav")))
    assert r.stats["lines_accepted"] == 2
    assert r.table["range_4"].isna().iloc[0] and r.flags["range_4"].iloc[0] == Invalid.NOT_MEASURED
    assert r.table["range_4"].iloc[1] == pytest.approx(1.0)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=3000))
def test_random_bytes_never_crash_and_counts_add_up(data):
    r = parse(data)
    assert_counts_add_up(r)


line_parts = st.lists(
    st.sampled_from([GOOD, LOCKED, GOOD[:40], b"Packet loss", b"", b"\x00\x01", b"SIKM1" + GOOD[5:], GOOD + GOOD, b"$X,1", b"1367057702.1 " + GOOD]),
    max_size=40,
)


@settings(max_examples=200, deadline=None)
@given(line_parts, st.sampled_from([b"\n", b"\r\n"]))
def test_mixed_lines_counts_add_up(parts, eol):
    data = eol.join(parts)
    r = parse(data)
    assert_counts_add_up(r)
    n_lines = len(parts) - (1 if parts and parts[-1] == b"" else 0)
    assert r.stats["lines_total"] == n_lines


@settings(max_examples=100, deadline=None)
@given(
    st.floats(0, 359.99),
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-2, 2),
    st.floats(0.3, 30),
)
def test_rendered_lines_parse_back(hea, pit, rol, u, alt):
    vals = {"hea": hea, "pit": pit, "rol": rol, "erf": 0, "mod": 2, "dep": 10.0, "bvx": u * 1000, "bvy": -u * 500,
            "br1": alt * 100, "br2": alt * 100, "br3": alt * 100, "br4": alt * 100, "rvx": 0, "rvy": 0,
            "acx": 0.1, "acy": 0.2, "acz": -9.8, "gwx": 0.0, "gwy": 0.0, "gwz": 0.0}
    line = IKM1.render(vals).encode()
    t = parse(line + b"\n", specs=(IKM1,)).table.iloc[0]
    assert t["psi"] == pytest.approx(math.radians(round(hea, 2)) % (2 * math.pi), abs=1e-6)
    assert t["theta"] == pytest.approx(math.radians(pit), abs=1e-4)
    assert t["u_bt"] == pytest.approx(u, abs=0.0051)
    assert t["altitude"] == pytest.approx(alt, abs=0.0051)


def test_timestamps_are_exact_nanoseconds_on_both_paths():
    """The compiled scan and the per-line classifier read a logger timestamp into the
    same integer nanoseconds (no float rounding of Unix seconds)."""
    import pandas as pd

    from dpreplay.parsers.fastscan import NO_TIME
    from dpreplay.parsers.togsnav import parse_timestamps

    got = parse_timestamps(pd.Series(["1367057702.123456789", "1367057702.1", "12.5", "2013-06-12T08:00:00.25Z", "junk", ""]))
    assert got.tolist() == [1367057702123456789, 1367057702100000000, 12500000000,
                            1371024000250000000, NO_TIME, NO_TIME]
    line = "1367057702.1 $IKM1,338.65,+004.65,+001.51,00,2,0009.229,+00.10,-00.20,002.00,002.00,002.00,002.00,-9.99,-9.99,+00.79736,-00.25930,-09.77914,+00.00000,+00.00001,+00.00000"
    data = f"{line}\n1367057702.2 {line.split(' ', 1)[1]}\n1367057702.3 {line.split(' ', 1)[1]}*00\n".encode()
    res = parse_togsnav(data, [builtin_spec("ikm1")], opts=TogsnavOptions(latitude_deg=58.5))
    assert res.table["t"].tolist()[:2] == [0.0, 0.1]  # exactly 0.1, not 0.09999990463256836
    assert res.stats["clock"] == {"name": "logger", "tick_ns": 100_000_000}
