"""RDI PD0: every real file against an independent decoder, ensembles encoded here
for what no file shows (more than 64 data types, beam coordinates from known
velocities, waves packets, short leaders), and the incremental scanner."""

import os
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import REAL_DVL, ROOT, read
from dpreplay.parsers.pd0 import Pd0Options, Pd0Scanner, Screening, looks_like_pd0, parse_pd0, scan
from dpreplay.seawater import sound_speed_medwin
from dpreplay.signals import Invalid

REAL = sorted(f for f in os.listdir(REAL_DVL) if not f.endswith(".md"))


# --------------------------------------------------------- an independent decoder
def independent_count(data: bytes) -> tuple[int, int]:
    """Ensembles with a valid checksum, found the simplest way: at every 7F 7F take
    the byte count, check the 16-bit sum, jump over a good ensemble, else step one
    byte. Returns (ensembles, bytes inside them)."""
    i, n, count, inside = 0, len(data), 0, 0
    while i + 4 <= n:
        if data[i] == 0x7F and data[i + 1] == 0x7F:
            nb = data[i + 2] | data[i + 3] << 8
            if nb >= 6 and i + nb + 2 <= n and sum(data[i:i + nb]) & 0xFFFF == (data[i + nb] | data[i + nb + 1] << 8):
                count += 1
                inside += nb + 2
                i += nb + 2
                continue
        i += 1
    return count, inside


def assert_accounted(r, data):
    s = r.stats
    assert s["records_total"] == s["records_accepted"] + s["records_rejected"]
    assert s["bytes_accepted"] + s["bytes_rejected"] == len(data)


@pytest.mark.parametrize("name", REAL)
def test_every_real_file_against_an_independent_decoder(name):
    data = read(os.path.join(REAL_DVL, name))
    r = parse_pd0(data, name)
    assert_accounted(r, data)
    n, inside = independent_count(data)
    assert r.stats["ensembles_accepted"] == n
    assert r.stats["bytes_accepted"] == inside


# the counts the files are known for (SOURCES.md), and what each one is in
KNOWN = {"RDI_withBT.000": (1721, "earth"), "winriver02_transect.PD0": (831, "ship"), "adcp_auv_51.pd0": (51, "ship"),
         "ND072023.PD0": (54, "earth"), "ADCP_CCE1T_20.000": (20, "earth"), "ADCP_data_Corrupted.000": (1, "earth"),
         "LB180210_3_corrupted.PD0": (2, "earth"), "ND161646.PD0": (38, "earth"), "NE051400.PD0": (193, "earth"),
         "RDI_test01.000": (22, "beam")}


@pytest.mark.parametrize("name", REAL)
def test_real_files_counts_and_coordinates(name):
    r = parse_pd0(read(os.path.join(REAL_DVL, name)))
    n, coords = KNOWN[name]
    assert r.stats["ensembles_accepted"] == n and r.stats["coordinates"] == coords
    assert looks_like_pd0(read(os.path.join(REAL_DVL, name)))


def test_damaged_files_reject_exactly_the_damaged_ensemble():
    r = parse_pd0(read(os.path.join(REAL_DVL, "ADCP_data_Corrupted.000")))
    assert r.stats["rejected_by_reason"] == {"checksum_mismatch": 1} and r.rejections.position.iloc[0] == 0
    r = parse_pd0(read(os.path.join(REAL_DVL, "LB180210_3_corrupted.PD0")))
    assert r.stats["rejected_by_reason"] == {"checksum_mismatch": 1} and r.stats["ensembles_accepted"] == 2


def test_auv_first_ensemble_decoded_by_hand():
    # adcp_auv_51.pd0, first ensemble. Variable leader at offset 81 (46 bytes: REMUS, no pressure):
    #   80 00 | 0e 00 | 0e 0c 13 11 11 37 5e | ... | dc 05 | 00 00 | d3 65 | 36 fe | 54 01
    #   ID    | ens 14| 2014-12-19 17:17:55.94       | c=1500| ED=0 | 260.67 deg | -4.58 | +3.40
    # Bottom track at offset 295, bytes 16..43:
    #   ranges 8f 05 92 05 59 05 c9 05 = 1423 1426 1369 1481 cm
    #   velocities c6 ff 77 ff 0c 00 fd ff = -58 -137 +12 -3 mm/s (ship coordinates, EX=0x17:
    #   starboard, forward, up of the bottom relative to the instrument; e = -3)
    data = read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))
    r = parse_pd0(data)
    t = r.table.iloc[0]
    assert r.start_time_utc.startswith("2014-12-19T17:17:55.94")
    assert t["ensemble"] == 14 and t["sound_speed"] == 1500
    assert np.rad2deg(t["psi"]) == pytest.approx(260.67)
    # EZ 0000001: attitude from outside (no gimbal-pitch correction), a fixed sound speed, the temperature measured
    assert np.rad2deg(t["theta"]) == pytest.approx(-4.58) and np.rad2deg(t["phi"]) == pytest.approx(3.40)
    assert [t[f"range_{k}"] for k in range(1, 5)] == pytest.approx([14.23, 14.26, 13.69, 14.81])
    # the vehicle's velocity is minus the bottom's: 0.137 fwd, 0.058 stbd, 0.012 down. EX 0x17 says ship
    # coordinates with tilts: the instrument has levelled it already, so it is the body-seabed velocity as it is
    # (dolfyn: pitch = roll = 0 there), scaled from the fixed 1500 m/s to Medwin's at 5.18 degC, 31 ppt, ED 0 m
    k = sound_speed_medwin(5.18, 31.0, 0.0) / 1500.0
    assert k == pytest.approx(0.9776, abs=1e-4)
    assert t["u_bt"] == pytest.approx(0.137 * k, abs=1e-12) and t["v_bt"] == pytest.approx(0.058 * k, abs=1e-12)
    assert t["w_bt"] == pytest.approx(0.012 * k, abs=1e-12) and t["e_bt"] == pytest.approx(-0.003 * k)
    raw = parse_pd0(data, opts=Pd0Options(sound_speed_correction=False)).table.iloc[0]
    assert (raw["u_bt"], raw["v_bt"], raw["w_bt"]) == pytest.approx((0.137, 0.058, 0.012), abs=1e-12)
    assert r.stats["sound_speed"]["instrument"] == "fixed (EC)" and r.stats["sound_speed"]["corrected_ensembles"] == 51
    assert r.stats["frames"]["ship, tilts, 3-beam"]["instrument_applied"][-1] == "levelled by pitch and roll"
    assert t["bt_pg_1"] == 100 and bool(t["bottom_lock"])
    assert np.isnan(t["pressure"]) and r.flags["pressure"].iloc[0] == Invalid.NOT_MEASURED  # a 46-byte leader
    assert r.stats["fixed_leader"]["beam_angle_deg"] == 30 and r.stats["fixed_leader"]["heading_alignment_deg"] == 45.0


def test_rdi_with_bt_truncated_tail_bad_values_and_signed_pressure():
    data = read(os.path.join(REAL_DVL, "RDI_withBT.000"))
    r = parse_pd0(data)
    assert r.stats["rejected_by_reason"] == {"truncated_ensemble": 1}
    assert 0.4 < r.stats["bottom_lock_share"] < 0.6  # bottom track drops out often
    assert r.table["pressure"].min() > -1.0  # all-ones words are small negative gauge pressures, not 4e6 dbar
    # 3-beam solutions: velocity valid, the error velocity not (RDI writes -32768 there)
    three = (r.table["u_bt"].notna() & r.table["e_bt"].isna()).sum()
    assert three >= 1 and r.stats["three_beam_solutions"] == three


def test_glider_bottom_track_never_valid_and_water_track_only():
    r = parse_pd0(read(os.path.join(REAL_DVL, "ND072023.PD0")))
    assert r.table["u_bt"].isna().all() and not r.table["bottom_lock"].any()
    r = parse_pd0(read(os.path.join(REAL_DVL, "ND161646.PD0")))
    screened = r.flags["u_wt"] == Invalid.ERROR_VELOCITY  # |e| above 0.1 m/s: the beams disagree
    assert screened.sum() == 2 == r.stats["screening"]["water_track"]["error_velocity"]
    assert r.table["u_wt"][~screened].notna().all() and r.table["u_bt"].isna().all()
    off = parse_pd0(read(os.path.join(REAL_DVL, "ND161646.PD0")), opts=Pd0Options(screening=Screening(enabled=False)))
    assert off.table["u_wt"].notna().all() and off.stats["screening"]["water_track"] == {}


def test_beam_coordinate_file_without_bottom_track_gives_no_velocity():
    r = parse_pd0(read(os.path.join(REAL_DVL, "RDI_test01.000")))
    assert r.stats["coordinates"] == "beam" and r.stats["fixed_leader"]["up_looking"]
    assert r.table["u_bt"].isna().all() and r.table["e_bt"].isna().all()
    assert (r.flags["u_bt"] == Invalid.NOT_MEASURED).all()


# ------------------------------------------------------------ an encoder for tests
def _fixed(ex=0b11111, ea=0.0, angle=20, convex=True, up=False, freq=4, short=False, ez=0, eb=0.0):
    b = bytearray(59)
    struct.pack_into("<H", b, 0, 0x0000)
    b[2], b[3] = 51, 40
    lsb = freq | (0x08 if convex else 0) | (0x80 if up else 0)
    msb = {15: 0, 20: 1, 30: 2}.get(angle, 3) | 0x40
    struct.pack_into("<BB", b, 4, lsb, msb)
    b[8], b[9] = 4, 10
    b[25] = ex
    struct.pack_into("<h", b, 26, int(round(ea * 100)))
    struct.pack_into("<h", b, 28, int(round(eb * 100)))
    b[30] = ez
    if not short:
        b[58] = angle
    return bytes(b[:58] if short else b)


def _variable(heading=0.0, pitch=0.0, roll=0.0, ens=1, length=65, pressure=None):
    b = bytearray(length)
    struct.pack_into("<H", b, 0, 0x0080)
    struct.pack_into("<H", b, 2, ens)
    b[4:11] = bytes([24, 5, 17, 12, 0, 0, 0])
    struct.pack_into("<H", b, 14, 1500)
    struct.pack_into("<H", b, 16, 200)
    struct.pack_into("<H", b, 18, int(round(heading * 100)) % 36000)
    struct.pack_into("<h", b, 20, int(round(pitch * 100)))
    struct.pack_into("<h", b, 22, int(round(roll * 100)))
    if length >= 52 and pressure is not None:
        struct.pack_into("<i", b, 48, int(pressure))
    if length >= 65:
        b[57:65] = bytes([20, 24, 5, 17, 12, ens // 60 % 60, ens % 60, 0])
    return bytes(b)


def _bottom(vel_mm=(0, 0, 0, 0), ranges_cm=(500, 500, 500, 500), ref=(0, 0, 0), ref_vel=(-32768,) * 4,
            corr=(250,) * 4, amp=(80,) * 4, pg=(100,) * 4):
    b = bytearray(85)
    struct.pack_into("<H", b, 0, 0x0600)
    struct.pack_into("<4H", b, 16, *ranges_cm)
    struct.pack_into("<4h", b, 24, *[int(round(v)) for v in vel_mm])
    b[32:36], b[36:40], b[40:44] = bytes(corr), bytes(amp), bytes(pg)
    struct.pack_into("<3H", b, 44, *ref)
    struct.pack_into("<4h", b, 50, *ref_vel)
    return bytes(b)


def ensemble(blocks) -> bytes:
    n = len(blocks)
    hdr = 6 + 2 * n
    offs, pos = [], hdr
    for blk in blocks:
        offs.append(pos)
        pos += len(blk)
    nbytes = pos
    body = bytearray(b"\x7f\x7f" + struct.pack("<H", nbytes) + b"\x00" + bytes([n]) + struct.pack(f"<{n}H", *offs))
    for blk in blocks:
        body += blk
    body += struct.pack("<H", sum(body) & 0xFFFF)
    return bytes(body)


def _nmea(k):
    text = f"$GPGGA,{k:06d},5830.000,N,00530.000,E,1,08,0.9,0.0,M,0.0,M,,*00\r\n".encode()
    return struct.pack("<H", 0x2022) + struct.pack("<H", len(text)) + text


def test_more_than_64_data_types_are_an_ensemble():
    """WinRiver II writes many NMEA blocks per ensemble: 70 data types, checksum good."""
    blocks = [_fixed(ex=0b10111), _variable(), _bottom(vel_mm=(-100, -200, 0, 5))] + [_nmea(k) for k in range(67)]
    e = ensemble(blocks)
    assert e[5] == 70
    r = parse_pd0(e + e)
    assert r.stats["ensembles_accepted"] == 2 and r.stats["records_rejected"] == 0
    # ship coordinates: starboard -0.1, forward -0.2 of the bottom: the vehicle goes 0.2 fwd, 0.1 stbd
    assert r.table["u_bt"].iloc[0] == pytest.approx(0.2) and r.table["v_bt"].iloc[0] == pytest.approx(0.1)


def _beams_for(X, Y, Z, angle=20.0, convex=True, e=0.0):
    """Beam velocities that the RDI beam-to-instrument matrix turns into (X, Y, Z, e),
    inverted by hand: X = c a (b1 - b2), Y = c a (b4 - b3), Z = b (b1+b2+b3+b4),
    e = d (b1 + b2 - b3 - b4), a = 1/(2 sin th), b = 1/(4 cos th), d = a/sqrt 2."""
    th = np.radians(angle)
    c = 1.0 if convex else -1.0
    a, b = 1 / (2 * np.sin(th)), 1 / (4 * np.cos(th))
    d = a / np.sqrt(2)
    s = Z / b  # b1 + b2 + b3 + b4
    p = e / d  # (b1 + b2) - (b3 + b4)
    b12, b34 = (s + p) / 2, (s - p) / 2
    dx, dy = X / (c * a), Y / (c * a)  # b1 - b2, b4 - b3
    return np.array([(b12 + dx) / 2, (b12 - dx) / 2, (b34 - dy) / 2, (b34 + dy) / 2])


@pytest.mark.parametrize("ea,convex,angle", [(0.0, True, 20), (45.0, True, 30), (-30.0, False, 20)])
def test_beam_coordinate_bottom_track_from_known_velocities(ea, convex, angle):
    """Bottom moving (X, Y, Z) = (0.1, -0.3, 0.02) m/s past the head in instrument
    coordinates, written as beam velocities: the parser's velocity is the hand
    transform: ship = R(EA) instrument, vehicle = - ship."""
    X, Y, Z = 0.1, -0.3, 0.02
    b = _beams_for(X, Y, Z, angle, convex) * 1000
    e = ensemble([_fixed(ex=0b00000, ea=ea, angle=angle, convex=convex), _variable(), _bottom(vel_mm=b)])
    r = parse_pd0(e)
    a = np.radians(ea)
    stbd, fwd = X * np.cos(a) + Y * np.sin(a), Y * np.cos(a) - X * np.sin(a)
    t = r.table.iloc[0]
    assert t["u_bt"] == pytest.approx(-fwd, abs=2e-3) and t["v_bt"] == pytest.approx(-stbd, abs=2e-3)
    assert t["w_bt"] == pytest.approx(Z, abs=2e-3)  # up of the bottom = down of the vehicle
    assert t["e_bt"] == pytest.approx(0.0, abs=2e-3) and bool(t["bottom_lock"])
    assert r.stats["coordinates"] == "beam"


def test_beam_coordinates_three_beam_solution():
    X, Y, Z = 0.25, 0.1, -0.01
    b = _beams_for(X, Y, Z) * 1000
    b[2] = -32768  # beam 3 bad
    r = parse_pd0(ensemble([_fixed(ex=0), _variable(), _bottom(vel_mm=b)]))  # EX: no 3-beam solutions
    assert np.isnan(r.table["u_bt"].iloc[0]) and r.flags["u_bt"].iloc[0] == Invalid.THREE_BEAM_NOT_ALLOWED
    assert r.stats["screening"]["bottom_track"] == {"three_beam_not_allowed": 1}
    r = parse_pd0(ensemble([_fixed(ex=0b00010), _variable(), _bottom(vel_mm=b)]))
    t = r.table.iloc[0]
    assert t["u_bt"] == pytest.approx(-Y, abs=2e-3) and t["v_bt"] == pytest.approx(-X, abs=2e-3)
    assert np.isnan(t["e_bt"]) and r.stats["three_beam_solutions"] == 1
    b[1] = -32768  # two bad beams: no solution
    r = parse_pd0(ensemble([_fixed(ex=0b00010), _variable(), _bottom(vel_mm=b)]))
    assert np.isnan(r.table["u_bt"].iloc[0]) and not r.table["bottom_lock"].iloc[0]


def test_each_ensemble_is_read_in_its_own_coordinates():
    """A checksum-valid first ensemble with a damaged fixed leader (beam coordinates
    by mistake) does not take bottom track away from the 50 good ones after it."""
    bad = ensemble([_fixed(ex=0b00000), _variable(ens=1), _bottom(vel_mm=(-32768,) * 4)])
    good = [ensemble([_fixed(ex=0b11111), _variable(ens=k + 2, heading=90.0), _bottom(vel_mm=(100, 200, 0, 3))])
            for k in range(50)]
    r = parse_pd0(bad + b"".join(good))
    assert r.stats["coordinates_by_ensemble"] == {"beam": 1, "earth": 50}
    # earth: East 0.1, North 0.2 of the bottom; the vehicle goes -0.1 E, -0.2 N; heading 90 (east):
    # u_s = cos N + sin E = -0.1, v_s = -sin N + cos E = +0.2 (eq. 3.9)
    u = r.table["u_bt"].to_numpy()[1:]
    v = r.table["v_bt"].to_numpy()[1:]
    assert np.allclose(u, -0.1, atol=1e-9) and np.allclose(v, 0.2, atol=1e-9)


def test_reference_layer_switched_off_is_not_measured_not_zero():
    on = ensemble([_fixed(), _variable(), _bottom(ref=(10, 20, 60), ref_vel=(50, -40, 0, 7))])
    off = ensemble([_fixed(), _variable(), _bottom(ref=(0, 0, 0), ref_vel=(0, 0, 0, 0))])
    r = parse_pd0(on + off)
    assert r.table["e_wt"].iloc[0] == pytest.approx(0.007) and np.isnan(r.table["e_wt"].iloc[1])
    assert r.flags["e_wt"].iloc[1] == Invalid.NOT_MEASURED and r.flags["u_wt"].iloc[1] == Invalid.NOT_MEASURED


def test_missing_variable_leader_is_no_block():
    e = ensemble([_fixed(), _bottom(vel_mm=(10, 10, 0, 0))])
    r = parse_pd0(e)
    for c in ("psi", "phi", "theta", "depth", "pressure"):
        assert np.isnan(r.table[c].iloc[0]) and r.flags[c].iloc[0] == Invalid.NO_BLOCK


def waves_packet(n=40) -> bytes:
    body = bytearray(b"\x7f\x79" + struct.pack("<H", n)) + bytes(range(n - 4))
    return bytes(body + struct.pack("<H", sum(body) & 0xFFFF))


def test_waves_packets_are_their_own_kind():
    e = ensemble([_fixed(), _variable(), _bottom()])
    blob = e + waves_packet() + e
    r = parse_pd0(blob)
    assert_accounted(r, blob)
    assert r.stats["ensembles_accepted"] == 2 and r.stats["waves_packets"] == 1
    assert r.stats["rejected_by_reason"] == {"waves_packet": 1}


def test_resync_after_garbage_and_checksum_error():
    data = read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))
    n = struct.unpack_from("<H", data, 2)[0] + 2
    e1, e2, e3 = data[:n], data[n : 2 * n], data[2 * n : 3 * n]
    bad = bytearray(e2)
    bad[100] ^= 0xFF  # one flipped byte: checksum fails
    blob = b"garbage\x7f\x7f!" + e1 + bytes(bad) + b"\x00" * 13 + e3 + e1[:50]
    r = parse_pd0(blob)
    assert_accounted(r, blob)
    assert r.stats["records_accepted"] == 2
    reasons = r.rejections["reason"].tolist()
    assert reasons[0] in ("garbage", "bad_header") and "checksum_mismatch" in reasons and reasons[-1] == "truncated_ensemble"
    assert r.rejections["position"].iloc[0] == 0


def test_a_damaged_header_claiming_more_bytes_than_the_file_does_not_swallow_it():
    e = ensemble([_fixed(), _variable(), _bottom()])
    lie = b"\x7f\x7f\xff\xf0\x00\x02\x0a\x00\x20\x00"  # claims 61695 bytes
    blob = lie + e + e
    r = parse_pd0(blob)
    assert r.stats["ensembles_accepted"] == 2 and r.stats["bytes_accepted"] == 2 * len(e)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=4000), st.integers(0, 3))
def test_random_bytes_around_real_ensembles(noise, where):
    data = read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))[:2000]
    blob = [noise + data, data + noise, noise, data[:where * 100] + noise + data][where]
    r = parse_pd0(blob)
    assert_accounted(r, blob)
    items = list(scan(blob))
    spans = sorted((x.offset, x.offset + x.length) for x in items)
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))  # no byte counted twice
    assert sum(b - a for a, b in spans) == len(blob)  # and every byte once


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(1, 700), min_size=1, max_size=40), st.binary(max_size=300))
def test_fed_in_pieces_the_scanner_gives_the_records_of_the_whole(cuts, noise):
    """Bytes arriving in arbitrary pieces (half an ensemble, several at once)."""
    data = read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))[:3000] + noise + waves_packet() + \
        read(os.path.join(REAL_DVL, "RDI_withBT.000"))[:1500]
    whole = scan(data)
    sc = Pd0Scanner()
    got, pos = [], 0
    for c in cuts:
        got += sc.feed(data[pos:pos + c])
        pos += c
    got += sc.feed(data[pos:]) + sc.close()
    assert got == whole


def _screening_row(name: str) -> str:
    r = parse_pd0(read(os.path.join(REAL_DVL, name)), name)
    st = r.stats

    def counts(d):
        return ", ".join(f"{n} {k}" for k, n in d.items()) or "0"

    frames = "; ".join(f"{k} ({v['ensembles']})" for k, v in st["frames"].items())
    return (f"| `{name}` | {frames} | {int(r.table['u_bt'].notna().sum())} | {counts(st['screening']['bottom_track'])} | "
            f"{counts(st['screening']['water_track'])} | {st['three_beam_solutions']} | {st['sound_speed']['corrected_ensembles']} |")


def test_screening_counts_of_the_real_files_are_these():
    """docs/formats.md's table of frames and screening counts is what the parser gives on every real file."""
    doc = open(os.path.join(ROOT, "docs", "formats.md"), encoding="utf-8").read()
    names = sorted(f for f in os.listdir(REAL_DVL) if not f.endswith(".md"))
    assert len(names) == 10
    for name in names:
        row = _screening_row(name)
        assert row in doc, f"docs/formats.md should hold the row\n{row}"
