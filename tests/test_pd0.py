import os
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import REAL_DVL, read
from dpreplay.parsers.pd0 import looks_like_pd0, parse_pd0, scan

FILES = ["RDI_withBT.000", "winriver02_transect.PD0", "adcp_auv_51.pd0", "ND072023.PD0"]


def assert_accounted(r, data):
    s = r.stats
    assert s["records_total"] == s["records_accepted"] + s["records_rejected"]
    assert s["bytes_accepted"] + s["bytes_rejected"] == len(data)


@pytest.mark.parametrize("name,ensembles", [("RDI_withBT.000", 1721), ("winriver02_transect.PD0", 830 + 1), ("adcp_auv_51.pd0", 51), ("ND072023.PD0", 54)])
def test_reads_every_real_file(name, ensembles):
    data = read(os.path.join(REAL_DVL, name))
    assert looks_like_pd0(data)
    r = parse_pd0(data, name)
    assert_accounted(r, data)
    assert r.stats["records_accepted"] == ensembles


def test_auv_first_ensemble_decoded_by_hand():
    # adcp_auv_51.pd0, first ensemble. Variable leader at offset 81:
    #   80 00 | 0e 00 | 0e 0c 13 11 11 37 5e | ... | dc 05 | 00 00 | d3 65 | 36 fe | 54 01
    #   ID    | ens 14| 2014-12-19 17:17:55.94       | c=1500| ED=0 | 260.67 deg | -4.58 | +3.40
    # Bottom track at offset 295, bytes 16..43:
    #   ranges 8f 05 92 05 59 05 c9 05 = 1423 1426 1369 1481 cm
    #   velocities c6 ff 77 ff 0c 00 fd ff = -58 -137 +12 -3 mm/s (ship coordinates, EX=0x17)
    #   percent good 64 64 64 64 = 100
    data = read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))
    r = parse_pd0(data)
    t = r.table.iloc[0]
    assert r.start_time_utc.startswith("2014-12-19T17:17:55.94")
    assert t["ensemble"] == 14 and t["sound_speed"] == 1500
    assert np.rad2deg(t["psi"]) == pytest.approx(260.67)
    assert np.rad2deg(t["theta"]) == pytest.approx(-4.58)
    assert np.rad2deg(t["phi"]) == pytest.approx(3.40)
    assert [t[f"range_{k}"] for k in range(1, 5)] == pytest.approx([14.23, 14.26, 13.69, 14.81])
    # RDI gives the bottom's velocity relative to the instrument: the vehicle's is minus that
    assert t["u_bt"] == pytest.approx(0.137) and t["v_bt"] == pytest.approx(0.058) and t["w_bt"] == pytest.approx(0.012)
    assert t["e_bt"] == pytest.approx(-0.003)
    assert t["bt_pg_1"] == 100 and bool(t["bottom_lock"])
    assert r.stats["coordinates"] == "ship" and r.stats["fixed_leader"]["beam_angle_deg"] == 30


def test_rdi_with_bt_truncated_tail_bad_values_and_signed_pressure():
    data = read(os.path.join(REAL_DVL, "RDI_withBT.000"))
    r = parse_pd0(data)
    assert r.stats["rejected_by_reason"] == {"truncated_ensemble": 1}
    assert r.stats["coordinates"] == "earth"
    assert 0.4 < r.stats["bottom_lock_share"] < 0.6  # bottom track drops out often
    assert r.table["pressure"].min() > -1.0  # all-ones words are small negative gauge pressures, not 4e6 dbar


def test_glider_bottom_track_never_valid():
    r = parse_pd0(read(os.path.join(REAL_DVL, "ND072023.PD0")))
    assert r.table["u_bt"].isna().all() and not r.table["bottom_lock"].any()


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


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=4000), st.integers(0, 3))
def test_random_bytes_around_real_ensembles(noise, where):
    data = read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))[:2000]
    blob = [noise + data, data + noise, noise, data[:where * 100] + noise + data][where]
    r = parse_pd0(blob)
    assert_accounted(r, blob)
    items = list(scan(blob))
    spans = sorted((x[1], x[1] + (len(x[2]) if x[0] == "ok" else x[2])) for x in items)
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:]))  # no byte counted twice
