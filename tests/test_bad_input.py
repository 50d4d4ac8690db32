"""Bad input, bad config, bad disk: one sentence and nothing lost.

Each defect found by trying one bad value at a time keeps its regression test
with the exact input; the fuzzing campaign at the end checks the invariants on
generated input (seeded, bounded; ``pytest --long`` runs 20x the examples)."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dpreplay.cli import main
from dpreplay.config import layered, replay_settings, rig_from_dict
from dpreplay.errors import ConfigError
from dpreplay.io.mcapfile import DamagedFile
from dpreplay.io.mcapio import load_run, save_run
from dpreplay.parsers.clock import ClockLimits, check_stamps
from dpreplay.parsers.plc import parse_plc
from dpreplay.parsers.spec import builtin_spec
from dpreplay.parsers.togsnav import parse_togsnav
from dpreplay.signals import Invalid

SCALE = int(os.environ.get("DPREPLAY_FUZZ_SCALE", "1"))
T0 = 1371024000
BODY = ("$IKM1,030.02,-000.04,-000.03,00,02,0020.191,+0.00,-0.00,002.00,001.98,002.01,002.08,-0.17,-0.07,"
        "-00.00392,-00.00309,-09.80800,+00.00001,+00.00001,-00.00003")
IKM1 = [builtin_spec("ikm1")]


def log(n=20, stamps=None) -> str:
    """n $IKM1 lines at 10 Hz with Unix stamps; ``stamps``: {line index: stamp text}."""
    stamps = stamps or {}
    return "".join(f"{stamps.get(i, f'{T0 + 0.1 * i:.3f}')} {BODY}\n" for i in range(n))


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def write(tmp_path, name, text, mode="w"):
    p = tmp_path / name
    with open(p, mode) as fh:
        fh.write(text)
    return p


# ------------------------------------------------------------------ time stamps

@pytest.mark.parametrize("stamp", ["1e15", "99999999999", "-1e12", "2262-04-12T00:00:00Z", "0.000", "99999999999.0",
                                   "yesterday"])
def test_one_implausible_stamp_is_rejected_and_its_line_kept(stamp):
    r = parse_togsnav(log(20, {10: stamp}).encode(), IKM1)
    assert r.stats["lines_accepted"] == 20 and r.stats["lines_rejected"] == 0
    assert r.stats["timestamps_rejected"]["count"] == 1 and r.stats["timestamps_rejected"]["at_lines"] == [11]
    assert np.allclose(np.diff(r.table["t"]), 0.1, atol=1e-9)  # line 11 timed from its neighbours
    assert r.start_time_utc.startswith("2013-06-12")


def test_a_stamp_in_the_year_5138_or_a_reset_to_the_epoch_costs_no_replay_time(tmp_path):
    """A logger clock reset in the middle (0.000) once made replay sub-step a fake gap of 43 years."""
    for stamp in ("0.000", "99999999999"):
        p = write(tmp_path, "a.log", log(20, {10: stamp}))
        assert cli("ingest", p, "-o", tmp_path / "a.mcap").exit_code == 0
        run = load_run(str(tmp_path / "a.mcap"))
        assert run.streams["togsnav"]["t"].iloc[-1] == pytest.approx(1.9)


def test_a_persistent_clock_step_is_a_discontinuity_not_a_gap():
    stamps = {i: f"{T0 + 30 * 86400 + 0.1 * i:.3f}" for i in range(10, 20)}  # the clock jumps 30 days on
    r = parse_togsnav(log(20, stamps).encode(), IKM1)
    assert [c["line"] for c in r.stats["clock_steps"]] == [11]
    assert r.stats["clock_steps"][0]["jump_s"] == pytest.approx(30 * 86400 + 0.1)
    assert np.allclose(np.diff(r.table["t"]), 0.1, atol=1e-9)
    back = {i: f"{0.1 * (i - 10):.3f}" for i in range(10, 20)}  # a reset to a relative clock: all implausible
    r = parse_togsnav(log(20, back).encode(), IKM1)
    assert r.stats["timestamps_rejected"]["count"] == 10 and np.allclose(np.diff(r.table["t"]), 0.1, atol=1e-9)


def test_relative_clock_with_a_backward_reset_and_an_outlier():
    ts = np.array([0, 1, 2, 3, 50_000, 5, 6, 7, 8, 9], np.int64) * 100_000_000  # 5000 s outlier at slot 4
    t, bad, why, steps = check_stamps(ts, np.arange(10), ClockLimits(), 100_000_000)
    assert bad.tolist() == [False] * 4 + [True] + [False] * 5 and why[4] == "inconsistent with neighbours"
    assert np.all(np.diff(t) == 100_000_000) and steps == []
    ts = np.r_[np.arange(100, 120), np.arange(0, 20)] * 100_000_000  # backwards 12 s for good, in the middle
    t, bad, why, steps = check_stamps(ts, np.arange(40), ClockLimits(), 100_000_000)
    assert not bad.any() and steps == [(20, -11_900_000_000)] and np.all(np.diff(t) == 100_000_000)
    ts = np.r_[np.arange(100, 104), np.arange(0, 20)] * 100_000_000  # four stamps before a reset: outliers
    t, bad, why, steps = check_stamps(ts, np.arange(24), ClockLimits(), 100_000_000)
    assert bad.tolist() == [True] * 4 + [False] * 20 and steps == [] and np.all(np.diff(t) == 100_000_000)


def test_a_real_pause_of_the_logger_is_kept():
    stamps = {i: f"{T0 + 600 + 0.1 * i:.3f}" for i in range(10, 20)}  # ten minutes without lines
    r = parse_togsnav(log(20, stamps).encode(), IKM1)
    assert r.stats["clock_steps"] == [] and r.stats["timestamps_rejected"]["count"] == 0
    assert np.diff(r.table["t"]).max() == pytest.approx(600.1)


def test_nominal_rate_lines_keep_their_slot_whatever_their_fate():
    lines = [BODY] * 10
    lines[3] = "%" + BODY[1:]  # one bit flipped in the '$' (0x24 -> 0x25)
    lines[6] = BODY.replace("$IKM1", "$IKM2")
    r = parse_togsnav(("\n".join(lines) + "\n").encode(), IKM1)
    assert r.stats["rejected_by_reason"] == {"damaged_header": 2}
    assert np.allclose(r.table["t"], [0.0, 0.1, 0.2, 0.4, 0.5, 0.7, 0.8, 0.9])


@pytest.mark.parametrize("args", [["--rate", "nan"], ["--rate", "inf"], ["--rate", "-1"], ["--latitude", "nan"]])
def test_rate_and_latitude_must_be_finite(tmp_path, args):
    p = write(tmp_path, "a.log", BODY + "\n")
    r = cli("ingest", p, "-o", tmp_path / "a.mcap", *args)
    assert r.exit_code == 2 and args[0] in r.output and not (tmp_path / "a.mcap").exists()


# ------------------------------------------------------------------ configuration

BAD_SETS = [
    ("estimators=1", "estimators"),
    ("estimators.horizontal=1", "estimators.horizontal"),
    ('vehicle.mass.M="x"', "mass.M"),
    ("control.weights=[0,0,0,0,0,0,0,0]", "control.weights"),
    ("control.weights=[nan,1,1,1,1,1,1,1]", "control.weights"),
    ("control.knob_T=0", "control.knob_T"),
    ("estimators.horizontal.r.u_bt=inf", "estimators.horizontal.r.u_bt"),
    ("estimators.horizontal.q.N=nan", "estimators.horizontal.q.N"),
    ("estimators.horizontal.P0.N=nan", "estimators.horizontal.P0.N"),
    ("vehicle.damping.quadratic=[nan,1,1,1,1,1]", "damping.quadratic"),
    ("control.lambda_eta=[nan,1,1,1,1,1]", "control.lambda_eta"),
    ("vehicle.mass.m=-1", "mass.m"),
    ("vehicle.mass.m=0", "mass.m"),
    ("vehicle.thrusters.tau_max=-1", "thrusters.tau_max"),
    ("estimators.lock.uptime_s=-1", "estimators.lock.uptime_s"),
    ("control.mode=warp", "control.mode"),
    ("estimators.horizontal.discretization=rk4", "estimators.horizontal.discretization"),
    ("vehicle.outfits=3", "vehicle.outfits"),
    ("vehicle.name=3", "vehicle.name"),
]


@pytest.mark.parametrize("setting,key", BAD_SETS)
def test_a_wrong_value_is_one_sentence_naming_the_key(setting, key):
    with pytest.raises(ConfigError) as e:
        replay_settings(sets=[setting])
    assert f"'{key}'" in str(e.value) and "\n" not in str(e.value)


def test_replay_refuses_a_wrong_control_value_even_without_control(tmp_path):
    p = write(tmp_path, "a.log", log(5))
    assert cli("ingest", p, "-o", tmp_path / "a.mcap").exit_code == 0
    r = cli("replay", tmp_path / "a.mcap", "-o", tmp_path / "b.mcap", "--no-control", "--set", "control.mode=warp")
    assert r.exit_code == 2 and "control.mode" in r.output and "Traceback" not in r.output


@pytest.mark.parametrize("text,key", [
    ('[plc]\ncycle_s = nan\n[plc.columns]\nD1 = {signal = "sync"}\n', "plc.cycle_s"),
    ('[plc]\nfoo = 1\n[plc.columns]\nD1 = {signal = "sync"}\n', "plc.foo"),
    ('[plc.columns]\nD1 = {signal = "sync", scale = "milli"}\n', "plc.columns.D1.scale"),
    ("[rig]\nfoo = 1\n", "rig.foo"),
    ("[togsnav]\nfoo = 1\n", "togsnav.foo"),
    ("[togsnav]\nrate_hz = nan\n", "togsnav.rate_hz"),
    ('[togsnav]\nplausible_from = "soon"\n', "togsnav.plausible_from"),
    ("rig = 3\n", "rig"),
    ("[dvl]\nlever_arm_m = [0.4, 0.0]\n", "dvl.lever_arm_m"),
    ("[dvl]\nlever_arm_m = [0.4, 0.0, 80.0]\n", "dvl.lever_arm_m"),
    ("[dvl]\nmounting_pitch_deg = 400\n", "dvl.mounting_pitch_deg"),
    ("[dvl]\nsound_speed_mps = 15000\n", "dvl.sound_speed_mps"),
    ('[dvl]\nsound_speed_correction = "yes"\n', "dvl.sound_speed_correction"),
    ("[dvl.screening]\nmax_error_velocity = -0.1\n", "dvl.screening.max_error_velocity"),
    ("[dvl.screening]\nmin_correlation = true\n", "dvl.screening.min_correlation"),
    ("[dvl.screening]\nmin_pg = 20\n", "dvl.screening.min_pg"),
    ("[dvl]\nscreening = 1\n", "dvl.screening"),
])
def test_rig_files_are_checked_like_configs(tmp_path, text, key):
    rig = write(tmp_path, "rig.toml", text)
    r = cli("ingest", write(tmp_path, "a.log", log(3)), "-o", tmp_path / "a.mcap", "--rig", rig)
    assert r.exit_code == 2 and f"'{key}'" in r.output and "rig.toml" in r.output and "Traceback" not in r.output


def test_a_config_that_is_not_utf8(tmp_path):
    p = write(tmp_path, "c.toml", b"[estimators]\nh_max = 0.1\n\xff\xfe = 1\n", "wb")
    with pytest.raises(ConfigError, match="not UTF-8"):
        layered([str(p)])


@pytest.mark.parametrize("args", [["--rate", "nan"], ["--duration", "inf"], ["--seed", "-1"], ["--rate", "100"],
                                  ["--rate", "30"]])
def test_simulate_flags(tmp_path, args):
    """A log rate the 50 Hz plant cannot give (above it, or not a whole fraction of
    it: 30 Hz was written as 25 Hz stamped 30) is refused, naming what it can."""
    r = cli("simulate", "drift", "-o", tmp_path / "s.log", *args)
    assert r.exit_code == 2 and args[0] in r.output and not os.listdir(tmp_path)
    if args[1] in ("100", "30"):
        assert "50 Hz" in r.output and "whole number" in r.output


# ------------------------------------------------------------------ data that lies quietly

def test_plc_values_carry_flags_and_infinity_is_never_valid():
    from dpreplay.config import mapping_from_dict

    m = mapping_from_dict({"plc": {"columns": {"S": {"signal": "sync"}, "X": {"signal": "tau_X"}}}}, "t")
    csv = b"S,X\n1,10\n2,inf\n3,1e400\n4,nan\n5,\n,7\n6,-5\n"
    r = parse_plc([("p.csv", csv)], m)
    x, why = r.table["tau_X"].to_numpy(), r.flags["tau_X"].to_numpy()
    assert np.isfinite(x[[0, 5]]).all() and np.isnan(x[1:5]).all()
    assert why.tolist() == [0, Invalid.NOT_FINITE, Invalid.NOT_FINITE, Invalid.NAN_IN_SOURCE, Invalid.EMPTY_FIELD, 0]
    assert r.stats["rejected_by_reason"] == {"bad_row": 1}  # the row without a sync value, counted
    assert r.stats["lines_total"] == r.stats["lines_accepted"] + r.stats["lines_rejected"]


def test_a_log_with_every_field_empty_gets_no_verdict(tmp_path):
    empty = "".join(f"{T0 + 0.1 * i:.3f} $IKM1" + "," * 20 + "\n" for i in range(50))
    p = write(tmp_path, "e.log", empty)
    assert cli("ingest", p, "-o", tmp_path / "e.mcap").exit_code == 0
    r = cli("replay", tmp_path / "e.mcap", "-o", tmp_path / "r.mcap", "--json")
    assert r.exit_code == 0
    d = json.loads(r.output)
    assert d["diagnostics"]["overall"] == "n/a"
    r = cli("replay", tmp_path / "e.mcap", "-o", tmp_path / "r.mcap")
    assert "nothing to estimate from" in r.output
    assert not re.search(r"\s(pass|warn|fail)\s+\(pass", r.output)  # no figure gets a level, only its band
    r = cli("tune", tmp_path / "e.mcap", "--target", "ekf", "-o", tmp_path / "f.toml")
    assert r.exit_code == 1 and "nothing to fit" in r.output and not (tmp_path / "f.toml").exists()
    r = cli("tune", tmp_path / "e.mcap", "--target", "damping", "-o", tmp_path / "f.toml")
    assert r.exit_code == 1 and "nothing to fit" in r.output and not (tmp_path / "f.toml").exists()


def test_tune_with_a_table_that_is_not_truth(tmp_path):
    p = write(tmp_path, "a.log", log(30))
    assert cli("ingest", p, "-o", tmp_path / "a.mcap").exit_code == 0
    truth = write(tmp_path, "t.csv", "S,X\n1,2\n")
    r = cli("tune", tmp_path / "a.mcap", "--target", "ekf", "--truth", truth, "-o", tmp_path / "f.toml")
    assert r.exit_code == 2 and "not a truth table" in r.output


def test_a_plc_trace_too_short_to_align(tmp_path):
    rig = write(tmp_path, "rig.toml", '[plc.columns]\nS = {signal = "sync"}\nH = {signal = "psi", align = true}\n')
    plc = write(tmp_path, "p.plc.csv", "S,H\n1,0.5\n2,0.5\n3,0.5\n")
    r = cli("ingest", write(tmp_path, "a.log", log(20)), plc, "-o", tmp_path / "a.mcap", "--rig", rig, "--json")
    assert r.exit_code == 0, r.output
    meta = load_run(str(tmp_path / "a.mcap"), raw=False).meta
    assert meta["stream_meta"]["plc"]["aligned_by"].startswith("none (valid psi samples")


# ------------------------------------------------------------------ Run integrity

@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    (d / "a.log").write_text(log(200))
    assert cli("ingest", d / "a.log", "-o", d / "a.mcap").exit_code == 0
    return d / "a.mcap"


def test_raw_bytes_are_checked_against_their_sha256(tmp_path, small_run):
    from dataclasses import replace

    run = load_run(str(small_run))
    bad = replace(run, sources=(replace(run.sources[0], sha256="0" * 64),))
    save_run(bad, str(tmp_path / "b.mcap"))
    with pytest.raises(DamagedFile, match="sha256"):
        load_run(str(tmp_path / "b.mcap"))
    got = load_run(str(tmp_path / "b.mcap"), salvage=True)
    assert got.sources[0].raw == b"" and "sha256" in got.meta["salvaged"][0]
    assert got.streams["togsnav"].equals(run.streams["togsnav"])
    r = cli("replay", tmp_path / "b.mcap", "-o", tmp_path / "c.mcap")
    assert r.exit_code == 1 and "sha256" in r.output and "--salvage" in r.output
    r = cli("replay", "--salvage", tmp_path / "b.mcap", "-o", tmp_path / "c.mcap")
    assert r.exit_code == 0 and "salvaged" in r.output


def test_not_a_run_is_a_usage_error(tmp_path):
    r = cli("info", write(tmp_path, "x.mcap", "hello"))
    assert r.exit_code == 2 and "not an MCAP file" in r.output


# ------------------------------------------------------------------ files and disks

@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_devices_and_fifos_are_refused(tmp_path):
    r = cli("ingest", "/dev/zero", "-o", tmp_path / "z.mcap")
    assert r.exit_code == 2 and "character device" in r.output
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    r = cli("ingest", fifo, "-o", tmp_path / "z.mcap")  # a FIFO without a writer once blocked forever
    assert r.exit_code == 2 and "FIFO" in r.output
    r = cli("replay", tmp_path / "z.mcap", "-o", tmp_path / "y.mcap", "--config", fifo)
    assert r.exit_code == 2


def test_a_killed_process_leaves_temporaries_that_the_next_start_removes(tmp_path):
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    from dpreplay.io import files

    stale = tmp_path / f".a.mcap.dpreplay-{p.pid}-{files._tag('a.mcap', p.pid)}.part"
    stale.write_bytes(b"\0" * 1000)
    os.setxattr(stale, files._XATTR, str(p.pid).encode())
    r = CliRunner().invoke(main, ["ingest", str(write(tmp_path, "a.log", log(3))), "-o", str(tmp_path / "a.mcap")])
    assert r.exit_code == 0 and not stale.exists() and "removed" in r.output
    assert sorted(os.listdir(tmp_path)) == ["a.log", "a.mcap"]


def test_a_users_files_that_look_like_temporaries_are_never_removed(tmp_path):
    """Only a name whose tag verifies and, on a file system with attributes, the
    attribute dpreplay sets, is ever removed: not the old ``.X.tmp-N`` pattern, not a
    forged name without the attribute, not a name with a wrong tag."""
    from dpreplay.io import files

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    mine = {f".notes.txt.tmp-{p.pid}": b"notes", ".a.mcap.tmp-999999": b"x",
            f".b.mcap.dpreplay-{p.pid}-{files._tag('b.mcap', p.pid)}.part": b"no attribute",
            f".c.mcap.dpreplay-{p.pid}-{'0' * 12}.part": b"wrong tag"}
    for n, b in mine.items():
        (tmp_path / n).write_bytes(b)
    r = CliRunner().invoke(main, ["ingest", str(write(tmp_path, "a.log", log(3))), "-o", str(tmp_path / "a.mcap")])
    assert r.exit_code == 0 and "removed" not in r.output
    assert all((tmp_path / n).read_bytes() == b for n, b in mine.items())


def test_markdown_plans_escape_like_the_html_ones(tmp_path):
    plan = write(tmp_path, "p.toml", '[plan]\ntitle = "<script>alert(1)</script>"\n\n[[test]]\nid = "t1"\n'
                 'name = "<img src=x onerror=alert(1)>"\npurpose = "[click](javascript:alert(1))"\n'
                 'setup = "# not a heading"\nprocedure = ["*x*"]\nlog = ["psi`x"]\n')
    r = cli("report", "plan", plan, "-o", tmp_path / "p.md")
    assert r.exit_code == 0, r.output
    md = (tmp_path / "p.md").read_text()
    assert "<script" not in md and "<img" not in md and "[click](" not in md
    assert "&lt;script>" in md and "\\[click\\]" in md and "``psi`x``" in md


# ------------------------------------------------------------------ the fuzzing campaign's findings

BAD = os.path.join(os.path.dirname(__file__), "data", "bad")


def _chunk_start(path) -> int:
    """Where the Run file's first chunk starts (a byte in it damages one channel)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return min(c.chunk_start_offset for c in make_reader(fh).get_summary().chunk_indexes)


def test_replay_salvage_of_a_run_whose_only_stream_is_damaged(tmp_path, small_run):
    """replay --salvage once crashed on the empty stream a damaged chunk leaves
    (``Out of range float values are not JSON compliant``); now the replayed Run is
    written, its valid shares are n/a (not NaN), and it does not claim the damage."""
    data = bytearray(small_run.read_bytes())
    data[_chunk_start(small_run) + 60] ^= 1
    bad = write(tmp_path, "in.mcap", bytes(data), "wb")
    r = cli("replay", bad, "-o", tmp_path / "r.mcap", "--salvage")
    assert r.exit_code == 0 and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    assert "salvaged" in r.output and (tmp_path / "r.mcap").exists()
    info = cli("info", tmp_path / "r.mcap", "--json")
    assert info.exit_code == 0 and "salvaged" not in info.output.split("{", 1)[0]  # r.mcap itself is whole
    sig = json.loads(info.output)["streams"]["togsnav"]["signals"]
    assert {v["valid_share"] for v in sig.values()} == {None}
    said = cli("info", tmp_path / "r.mcap").output
    assert "psi n/a" in said and "made from a salvaged Run, which left out: chunk at byte" in said
    assert json.loads(info.output)["salvaged_from"]


def test_a_stamp_a_run_file_cannot_hold_is_refused_before_anything_is_written(tmp_path, small_run):
    """An old Run with a wild stamp once gave OverflowError, and a stamp past the
    unsigned log time wrapped silently (1e12 s read back as 3.9e9 s)."""
    from dataclasses import replace

    from dpreplay.errors import InputError

    run = load_run(str(small_run))
    for wild in (1e12, -1e12, float("inf")):
        df = run.streams["togsnav"].copy()
        df.loc[5, "t"] = wild
        with pytest.raises(InputError, match=r"stream togsnav row 6 has t = .* which a Run's log time cannot hold"):
            save_run(replace(run, streams={**run.streams, "togsnav": df}), str(tmp_path / "w.mcap"))
        assert os.listdir(tmp_path) == []
    df = run.streams["togsnav"].copy()
    df.loc[5, "t"] = 9e9  # 285 years: still held, exactly
    save_run(replace(run, streams={**run.streams, "togsnav": df}), str(tmp_path / "w.mcap"))
    assert load_run(str(tmp_path / "w.mcap")).streams["togsnav"]["t"].iloc[5] == 9e9


def _mixed(tmp_path, newline_after: bool):
    from conftest import REAL_DVL

    text = log(600).encode().split(b"\n")
    pd0 = open(os.path.join(REAL_DVL, "adcp_auv_51.pd0"), "rb").read()[:3000]
    return write(tmp_path, "mixed.log", b"\n".join(text[:100]) + b"\n" + pd0 + (b"\n" if newline_after else b"")
                 + b"\n".join(text[100:]), "wb")


@pytest.mark.parametrize("newline_after", [True, False])
def test_a_text_capture_with_pd0_ensembles_inside_keeps_every_text_line(tmp_path, newline_after):
    """3000 bytes of a real PD0 file inside a TOGSNAV capture were read as PD0
    (8 lines read, 600 lost without a word); now the text is TOGSNAV, every one
    of its 600 lines is accepted (also the one glued after the binary span), and
    the ensembles are counted and said."""
    r = cli("ingest", _mixed(tmp_path, newline_after), "-o", tmp_path / "m.mcap", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    assert s["sources"][0]["kind"] == "togsnav" and s["lines_accepted"] == 600
    assert s["lines_total"] == s["lines_accepted"] + s["lines_rejected"]
    assert set(s["rejected_by_reason"]) == {"undecodable_bytes"}
    assert s["sources"][0]["embedded_pd0"] == {"ensembles": 6, "bytes": 2592}
    said = cli("ingest", tmp_path / "mixed.log", "-o", tmp_path / "n.mcap").output
    assert "a TOGSNAV capture with 6 PD0 ensembles (2592 bytes) inside" in said


def test_a_pd0_file_with_text_inside_stays_pd0(tmp_path):
    from conftest import REAL_DVL

    pd0 = open(os.path.join(REAL_DVL, "RDI_withBT.000"), "rb").read()
    p = write(tmp_path, "m.000", pd0[:300000] + log(200).encode() + pd0[300000:], "wb")
    s = json.loads(cli("ingest", p, "-o", tmp_path / "m.mcap", "--json").output)
    alone = json.loads(cli("ingest", os.path.join(REAL_DVL, "RDI_withBT.000"), "-o", tmp_path / "a.mcap", "--json").output)
    assert s["sources"][0]["kind"] == "pd0" and "bytes of TOGSNAV text inside" in s["sources"][0]["detected"]
    assert s["lines_accepted"] >= alone["lines_accepted"] - 1  # at most the ensemble the text was put into


@pytest.mark.parametrize("cmd", ["ingest", "replay", "report"])
def test_a_full_disk_is_one_sentence_exit_1_and_no_partial_file(tmp_path, small_run, monkeypatch, cmd):
    """ENOSPC once gave OSError tracebacks in ingest, replay and report results
    (tried on a 2 MB tmpfs); here the disk fills at the last flush of the output."""
    import errno

    import dpreplay.io.files as files

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(files.os, "fsync", full)
    out = tmp_path / "out"
    out.mkdir()
    args = {"ingest": ["ingest", write(tmp_path, "a.log", log(30)), "-o", out / "a.mcap"],
            "replay": ["replay", small_run, "-o", out / "r.mcap"],
            "report": ["report", "results", small_run, "-o", out / "r.html"]}[cmd]
    r = cli(*args)
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), (r.output, r.exception)
    assert f"{args[-1]}: no space left on device: the output was not written" in r.output
    assert os.listdir(out) == []


def test_an_output_that_cannot_be_written_is_exit_2_naming_it(tmp_path):
    r = cli("ingest", write(tmp_path, "a.log", log(5)), "-o", "/proc/x.mcap")
    assert r.exit_code == 2 and "/proc/x.mcap: cannot be written" in r.output, r.output
    assert isinstance(r.exception, SystemExit), r.exception


def test_a_plc_trace_with_a_damaged_header_is_one_sentence(tmp_path):
    """Its header's newline lost, the first row glued on: once ``ValueError:
    Duplicate names`` or ``AttributeError: 'DataFrame' object has no attribute 'str'``."""
    trace = os.path.join(BAD, "plc-header-glued.csv")
    r = cli("ingest", write(tmp_path, "a.log", log(30)), trace, "--rig", os.path.join(BAD, "plc.rig.toml"),
            "-o", tmp_path / "a.mcap")
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), (r.output, r.exception)
    assert "plc-header-glued.csv line 2: the header is damaged (the column name '0' is there twice)" in r.output
    assert not (tmp_path / "a.mcap").exists()


@pytest.mark.parametrize("files,said", [
    ('["zip://x::/etc/passwd"]', "not 'zip://' or a chained URL ('::')"),
    ('["zip://dive.log"]', "not 'zip://'"),
    ('["file::https://x/dive.log"]', "or a chained URL ('::')"),
])
def test_manifest_urls_dpreplay_cannot_read_are_refused_by_name(tmp_path, files, said):
    m = write(tmp_path, "m.toml", f'[[dive]]\nid = "a"\nfiles = {files}\n')
    r = cli("batch", m, "-o", tmp_path / "out")
    assert r.exit_code == 2 and said in r.output and "m.toml, dive 1: key 'files'" in r.output, r.output


@pytest.mark.parametrize("dive_id,said", [("a\\u0000b", "holds a control character"),
                                          ("x" * 300, "300 bytes, more than the 200")])
def test_a_dive_id_that_cannot_name_a_folder_is_refused(tmp_path, dive_id, said):
    m = write(tmp_path, "m.toml", f'[[dive]]\nid = "{dive_id}"\nfiles = ["a.log"]\n')
    r = cli("batch", m, "-o", tmp_path / "out")
    assert r.exit_code == 2 and said in r.output and "key 'id'" in r.output, r.output


def test_an_ftp_url_that_cannot_be_fetched_fails_its_dive_in_one_sentence(tmp_path):
    """``ftp://127.0.0.1:9/x`` once failed with ``TypeError: FTPFileSystem.__init__()
    missing 'host'``: now it is fetched as a URL, and its failure is said."""
    from dpreplay.fleet import Dive, run_dive

    row = run_dive(Dive("a", ("ftp://127.0.0.1:9/x.log",)), str(tmp_path))
    assert row["status"] == "failed" and row["stage"] == "read"
    assert row["error"].startswith("ftp://127.0.0.1:9/x.log: cannot be fetched (") and "TypeError" not in row["error"]


@pytest.mark.parametrize("setting,said", [
    ("vehicle.mass.m=1e-320", "'mass.m': must be a finite number >= 0.5 and <= 200000 (kg, a vehicle's mass)"),
    ("vehicle.restoring.rho=1.0", "'restoring.rho': must be a finite number >= 950 and <= 1100 (kg/m^3"),
    ("vehicle.restoring.g=98.1", "'restoring.g': must be a finite number >= 9.7 and <= 9.9 (m/s^2"),
    ("vehicle.restoring.r_b=[0,0,-160]", "'restoring.r_b': must be a finite number >= -50 and <= 50 (m from CO)"),
])
def test_values_no_vehicle_can_have_are_refused_with_their_unit(tmp_path, small_run, setting, said):
    r = cli("replay", small_run, "-o", tmp_path / "r.mcap", "--set", setting)
    assert r.exit_code == 2 and said in r.output, r.output
    assert not (tmp_path / "r.mcap").exists()


def test_report_to_pdf_is_printed_or_refused_never_html_named_pdf(tmp_path, small_run, monkeypatch):
    from dpreplay.report.pdf import browser

    monkeypatch.setenv("DPREPLAY_CHROMIUM", str(tmp_path / "no-such-browser"))
    r = cli("report", "results", small_run, "-o", tmp_path / "r.pdf")
    assert r.exit_code == 2 and "a PDF is printed by headless Chromium, which is not installed" in r.output
    assert os.listdir(tmp_path) == []
    monkeypatch.delenv("DPREPLAY_CHROMIUM")
    if browser() is None:
        if os.environ.get("CI"):
            pytest.fail("CI must have Debian's chromium (.ci/run installs it)")
        pytest.skip("no chromium here: the printed half of this test needs it")
    r = cli("report", "plan", "-o", tmp_path / "p.pdf")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "p.pdf").read_bytes()[:5] == b"%PDF-" and sorted(os.listdir(tmp_path)) == ["p.pdf"]


# ------------------------------------------------------------------ the fuzzing campaign

HOSTILE_STAMPS = st.sampled_from(["", "0.000", "1e15", "-1e12", "99999999999", "2262-04-12T00:00:00Z", "nan", "x",
                                  "1371024000.05", "2013-06-12T08:00:00Z", "1371023990.0", "1371030000.0"])


@settings(max_examples=60 * SCALE, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.integers(0, 29), HOSTILE_STAMPS, max_size=8),
       st.dictionaries(st.integers(0, 29), st.tuples(st.integers(0, 200), st.integers(0, 7)), max_size=4))
def test_fuzz_togsnav_stamps_and_bit_flips(stamps, flips):
    """Counts add up, an intact line keeps its values, time is finite, every NaN has a reason."""
    lines = log(30, stamps).encode().split(b"\n")[:-1]
    for i, (pos, bit) in flips.items():
        b = bytearray(lines[i])
        if pos < len(b):
            b[pos] ^= 1 << bit
        lines[i] = bytes(b)
    data = b"\n".join(lines) + b"\n"
    r = parse_togsnav(data, IKM1)
    s = r.stats
    assert s["lines_total"] == 30 == s["lines_accepted"] + s["lines_rejected"] == len(r.table) + len(r.rejections)
    assert np.isfinite(r.table["t"]).all()
    intact = parse_togsnav((BODY + "\n").encode(), IKM1).table.drop(columns=["t", "line"]).iloc[0]
    for i in set(range(30)) - set(flips):
        row = r.table[r.table["line"] == i + 1].drop(columns=["t", "line"])
        assert len(row) == 1 and row.iloc[0].equals(intact)
    for c in r.table.columns:
        if r.table[c].dtype.kind == "f":
            nan = r.table[c].isna().to_numpy()
            assert not nan.any() or (r.flags[c].to_numpy()[nan] != 0).all(), c


PLC_VALUE = st.one_of(st.sampled_from(["", "nan", "inf", "-inf", "1e400", "x", " 7 ", "+3", "0x10"]),
                      st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10 ** 20, 10 ** 20).map(str))


@settings(max_examples=60 * SCALE)
@given(st.lists(st.tuples(st.one_of(st.integers(0, 70000).map(str), PLC_VALUE), PLC_VALUE), max_size=25))
def test_fuzz_plc_rows(rows):
    from dpreplay.config import mapping_from_dict

    m = mapping_from_dict({"plc": {"columns": {"S": {"signal": "sync"}, "X": {"signal": "tau_X"}}}}, "t")
    csv = ("S,X\n" + "".join(f"{a},{b}\n" for a, b in rows)).encode()
    r = parse_plc([("p.csv", csv)], m)
    s = r.stats
    assert s["lines_total"] == len(rows) == s["lines_accepted"] + s["lines_rejected"]
    if "tau_X" in r.table:
        x = r.table["tau_X"].to_numpy(float)
        assert not np.isinf(x).any()
        nan = np.isnan(x)
        assert not nan.any() or (r.flags["tau_X"].to_numpy()[nan] != 0).all()


CONFIG_KEYS = ["estimators.h_max", "estimators.gap_s", "estimators.horizontal.q.N", "estimators.horizontal.r.u_bt",
               "estimators.vertical.P0.D", "estimators.horizontal.gate_sigma.bottom_track",
               "estimators.horizontal.coast_tau_s", "estimators.lock.uptime_s", "estimators.lock.stutter_max_drops",
               "estimators.checks.wild_k", "control.lambda_eta", "control.knob_T", "control.weights",
               "control.setpoint_N", "control.mode", "control.available", "vehicle.mass.m", "vehicle.mass.M",
               "vehicle.damping.quadratic", "vehicle.restoring.V", "vehicle.thrusters.tau_max",
               "vehicle.thrusters.alpha_deg", "vehicle.outfits", "estimators.variant"]
HOSTILE = st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e400", '"x"', "[]", "[1]", "[nan,1,1,1,1,1]",
                           "[1,1,1,1,1,1,1,1]", "{}", "true", "1", "0.5", "[[1,0],[0,1]]", "1e308"])


@settings(max_examples=150 * SCALE)
@given(st.lists(st.tuples(st.sampled_from(CONFIG_KEYS), HOSTILE), min_size=1, max_size=3))
def test_fuzz_config_values(sets):
    """Every hostile value is a ConfigError or a config without NaN or infinity where none is allowed."""
    try:
        cfg, model = replay_settings(sets=[f"{k}={v}" for k, v in sets])
        from dpreplay.config import control_settings

        ctrl = control_settings(sets=[f"{k}={v}" for k, v in sets])
    except ConfigError as e:
        assert "\n" not in str(e)
        return
    assert np.isfinite(model.M).all() and model.m > 0 and np.isfinite(model.D_q).all()
    assert all(np.isfinite(v) for v in cfg.horizontal.q.values()) and all(w > 0 for w in ctrl.weights)
    assert np.isfinite(ctrl.lambda_eta).all() and ctrl.knob_T > 0 and cfg.h_max > 0


@settings(max_examples=40 * SCALE)
@given(st.dictionaries(st.sampled_from(["rig", "togsnav", "dvl", "plc"]),
                       st.dictionaries(st.sampled_from(["latitude_deg", "rate_hz", "min_beams", "cycle_s", "name",
                                                        "depth_units", "mounting_yaw_deg", "dp_vehicle", "columns",
                                                        "max_clock_jump_s", "plausible_to", "lever_arm_m",
                                                        "sound_speed_mps", "sound_speed_correction", "screening"]),
                                       st.one_of(st.floats(), st.integers(), st.text(max_size=5), st.booleans(),
                                                 st.lists(st.integers(), max_size=2))), max_size=3))
def test_fuzz_rig_tables(d):
    try:
        rig_from_dict(d, "rig.toml")
    except ConfigError as e:
        assert str(e).startswith("rig.toml: ")


@settings(max_examples=40 * SCALE, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, 10 ** 9), st.integers(0, 7)), min_size=1, max_size=3), st.integers(0, 3))
def test_fuzz_run_files_damaged_are_refused_or_salvaged(small_run, tmp_path, flips, cut):
    """A Run with flipped bits or cut short is refused with the damaged part named, or loads
    exactly as it was written; with --salvage it loads what verifies or is refused."""
    data = bytearray(small_run.read_bytes())
    for pos, bit in flips:
        data[pos % len(data)] ^= 1 << bit
    if cut:
        data = data[: len(data) * (4 - cut) // 4]
    p = tmp_path / "d.mcap"
    p.write_bytes(bytes(data))
    good = load_run(str(small_run))
    try:
        got = load_run(str(p))
        assert got.streams["togsnav"].equals(good.streams["togsnav"]) and got.sources[0].raw == good.sources[0].raw
    except DamagedFile as e:
        assert str(p) in str(e)
    try:
        got = load_run(str(p), salvage=True)
        for name, df in got.streams.items():  # what is kept is what was written
            ref = good.streams[name].set_index("t")
            assert ref.loc[df["t"]].reset_index().equals(df)
    except DamagedFile:
        pass


@settings(max_examples=12 * SCALE, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.sampled_from([["info"], ["export", "-o", "{d}/x.csv"], ["replay", "-o", "{d}/r.mcap"],
                        ["upgrade", "-o", "{d}/u.mcap"]]),
       st.lists(st.tuples(st.integers(0, 10 ** 9), st.integers(0, 7)), max_size=2),
       st.sampled_from([[], ["--salvage"], ["--set", "control.knob_T=nan"], ["--config", "{d}/x.csv"]]))
def test_fuzz_cli_never_a_traceback(small_run, tmp_path_factory, cmd, flips, extra):
    """Through the CLI: exit 0, 1 or 2, never a traceback, and no temporary file left."""
    d = tmp_path_factory.mktemp("cli")
    data = bytearray(small_run.read_bytes())
    for pos, bit in flips:
        data[pos % len(data)] ^= 1 << bit
    (d / "in.mcap").write_bytes(bytes(data))
    args = [a.format(d=d) for a in cmd[:1] + [str(d / "in.mcap")] + cmd[1:] + extra]
    if cmd[0] not in ("replay",) and extra[:1] in (["--set"], ["--config"]):
        args = args[: len(args) - 2]
    r = CliRunner().invoke(main, args)
    assert r.exit_code in (0, 1, 2), (args, r.output, r.exception)
    assert r.exception is None or isinstance(r.exception, SystemExit), (args, r.output)
    assert not [n for n in os.listdir(d) if ".part" in n]


def every_nan_flagged_and_nothing_infinite(run) -> list:
    """(stream, column) pairs that break the rule: a NaN without a reason code, or an infinity."""
    bad = []
    for name, df in run.streams.items():
        fl = run.flags.get(name, pd.DataFrame(index=df.index))
        for c in df.columns:
            if df[c].dtype.kind != "f":
                continue
            x = df[c].to_numpy()
            nan = np.isnan(x)
            if np.isinf(x).any() or (nan.any() and (c not in fl or (fl[c].to_numpy()[nan] == 0).any())):
                bad.append((name, c))
    return bad


REAL = sorted(f for f in os.listdir(os.path.join(os.path.dirname(__file__), "..", "datasets", "real-dvl"))
              if not f.endswith(".md"))


@pytest.mark.parametrize("name", REAL)
def test_real_files_through_the_cli_every_nan_has_a_reason(tmp_path, name):
    """ingest and replay of every real file through the CLI: no traceback (one once came from a
    diagnostic the data could not give), and every NaN of every stream carries its reason."""
    from conftest import REAL_DVL

    r = cli("ingest", os.path.join(REAL_DVL, name), "-o", tmp_path / "a.mcap")
    assert r.exit_code == 0, r.output
    r = cli("replay", tmp_path / "a.mcap", "-o", tmp_path / "b.mcap")
    assert r.exit_code == 0 and r.exception is None, r.output
    assert every_nan_flagged_and_nothing_infinite(load_run(str(tmp_path / "b.mcap"))) == []


def test_the_plausible_range_and_the_jump_limit_come_from_the_rig():
    rig = rig_from_dict({"togsnav": {"plausible_from": "2000-01-01", "plausible_to": "2030-01-01T00:00:00Z",
                                     "max_clock_jump_s": 3600}}, "rig.toml")
    assert rig.togsnav.clock == ClockLimits(946_684_800 * 10 ** 9, 1_893_456_000 * 10 ** 9, 3600.0, 1.0)
    with pytest.raises(ConfigError, match="plausible_from"):
        rig_from_dict({"togsnav": {"plausible_from": "2200-01-01"}}, "rig.toml")


def test_an_index_that_points_past_the_end_is_a_damaged_file(tmp_path, small_run):
    """The summary's metadata index with its offset bit-flipped beyond the file (the
    --long campaign's find): upgrade and info read the index without the summary CRC
    first, and say the Run is damaged (exit 1), never a struct.error traceback."""
    import struct

    from dpreplay.io.mcapfile import McapReader

    data = bytearray(small_run.read_bytes())
    with McapReader(str(small_run)) as r:
        off = r.summary.metadata[0].offset
    at = data.rindex(struct.pack("<Q", off))  # the index record, in the summary near the end
    data[at:at + 8] = struct.pack("<Q", off + 4 * len(data))
    (tmp_path / "in.mcap").write_bytes(bytes(data))
    for cmd in (["upgrade", tmp_path / "in.mcap", "-o", tmp_path / "u.mcap"], ["info", tmp_path / "in.mcap"]):
        r = cli(*cmd)
        assert r.exit_code == 1 and "damaged" in r.output, (cmd, r.output)
        assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
