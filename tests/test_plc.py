import numpy as np
import pytest

from dpreplay.errors import ConfigError
from dpreplay.config import mapping_from_dict
from dpreplay.parsers.plc import align_offset, parse_plc, unwrap_counter

MAP = mapping_from_dict(
    {"plc": {"cycle_s": 0.1, "sync_wrap": 1000, "columns": {
        "D1000": {"signal": "sync"},
        "D1002": {"signal": "tau_X", "scale": 0.001, "unit": "N"},
        "D2000": {"signal": "sync"},
        "D2002": {"signal": "thrust_1", "scale": 0.001},
    }}},
    "test",
)


def csv(header, rows):
    return (",".join(header) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n").encode()


def test_unwrap_counter():
    x = np.array([997, 998, 999, 0, 1, 2])
    assert unwrap_counter(x, 1000).tolist() == [997, 998, 999, 1000, 1001, 1002]


def test_merge_two_traces_with_offset_start_and_dropped_rows():
    # DP PLC trace: sync 990..1014 (wraps at 1000), tau_X = sync * 1000 (logged x1000)
    s1 = list(range(990, 1015))
    a = csv(["Time", "D1000", "D1002"], [(k * 100, s % 1000, s * 1000) for k, s in enumerate(s1)])
    # log PLC: starts 5 cycles later, rows for sync 1003 and 1007 dropped
    s2 = [s for s in range(995, 1015) if s not in (1003, 1007)]
    b_map = mapping_from_dict({"plc": {"cycle_s": 0.1, "sync_wrap": 1000, "columns": {"D1000": {"signal": "sync"}, "D1002": {"signal": "tau_X", "scale": 0.001}, "D2002": {"signal": "thrust_1", "scale": 0.001}}}}, "t")
    b = csv(["Time", "D1000", "D2002"], [(k * 100 + 37, s % 1000, -s * 1000) for k, s in enumerate(s2)])
    r = parse_plc([("a.csv", a), ("b.csv", b)], b_map)
    t = r.table
    assert len(t) == 25 and t["sync"].tolist() == s1
    assert t["t"].tolist() == pytest.approx(np.arange(25) * 0.1)
    assert t["tau_X"].tolist() == pytest.approx(s1)
    th = t.set_index("sync")["thrust_1"]
    assert np.isnan(th[990]) and np.isnan(th[1003]) and th[1004] == pytest.approx(-1004)
    assert r.stats["lines_total"] == r.stats["lines_accepted"] + r.stats["lines_rejected"]


def test_bad_rows_are_counted():
    a = csv(["D1000", "D1002"], [(1, 5), (2, 6)]) + b"3,x\n4\n"
    r = parse_plc([("a.csv", a)], MAP)
    assert r.stats["rejected_by_reason"] == {"bad_row": 1, "unparseable_number": 1}
    assert r.stats["lines_total"] == 4 == r.stats["lines_accepted"] + r.stats["lines_rejected"]


def test_mapping_errors_name_the_key():
    with pytest.raises(ConfigError, match="plc.columns.D1.gain"):
        mapping_from_dict({"plc": {"columns": {"D1": {"signal": "sync", "gain": 2}}}}, "m.toml")
    with pytest.raises(ConfigError, match="sync"):
        mapping_from_dict({"plc": {"columns": {"D1": {"signal": "tau_X"}}}}, "m.toml")
    with pytest.raises(ConfigError, match="catalogue"):
        mapping_from_dict({"plc": {"columns": {"D1": {"signal": "sync"}, "D2": {"signal": "nonsense"}}}}, "m.toml")


def test_alignment_recovers_a_known_lag():
    rng = np.random.default_rng(7)
    t_nav = np.arange(0, 300, 0.1)
    psi = np.mod(np.cumsum(rng.normal(0, 0.02, len(t_nav))), 2 * np.pi)
    lag = 12.3
    t_plc = np.arange(0, 200, 0.1)
    psi_plc = np.interp(t_plc + lag, t_nav, np.unwrap(psi)) % (2 * np.pi)
    assert align_offset(t_nav, psi, t_plc, psi_plc, angle=True) == pytest.approx(lag, abs=0.1)
