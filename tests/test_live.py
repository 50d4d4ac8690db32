"""dpreplay live (first part) and play: a capture served over TCP and a
pseudo-terminal in random-sized pieces, recorded, and compared with ingest of the
same bytes; a kill -9 mid-stream; the status of the last minute."""

import os
import random
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import wait_for
from dpreplay.cli import main
from dpreplay.config import load_rig
from dpreplay.ingest import ingest_files, summarize
from dpreplay.io.mcapio import load_run
from dpreplay.live import Lines, paced, resync, serve, status

GARBAGE = [b"\x00\xff\xfe garbage at the wrong baud rate \x81\x82", b"$IKM1,1,2,3", b"TOGS BOOT v2.1 ready"]


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A simulated 60 s station-keeping log with garbage bursts and a device reset
    (boot chatter) in the middle, and its rig."""
    d = tmp_path_factory.mktemp("live")
    r = CliRunner().invoke(main, ["simulate", "station_keeping_seabed", "-o", str(d / "sk.log"), "--duration", "60",
                                  "--seed", "4"])
    assert r.exit_code == 0, r.output
    lines = (d / "sk.log").read_bytes().splitlines()
    rng = random.Random(3)
    for at in sorted(rng.sample(range(50, len(lines) - 50), 3), reverse=True):
        stamp = lines[at].split(b" ", 1)[0]
        lines[at:at] = [stamp + b" " + g for g in GARBAGE]
    (d / "dirty.log").write_bytes(b"\n".join(lines) + b"\n")
    return d


def _sentences(data: bytes) -> list[bytes]:
    """The lines of a capture without their logger stamps."""
    return [line for _, line in ((d, ln.rstrip(b"\r\n")) for d, ln in paced(data))]


def _served(data: bytes, speed: float):
    port, ready = [], threading.Event()
    th = threading.Thread(target=serve, args=(data,), kwargs=dict(speed=speed, ready=lambda p: (port.append(p), ready.set())),
                          daemon=True)
    th.start()
    ready.wait(10)
    return port[0], th


def test_live_over_tcp_records_every_line_and_gives_the_run_ingest_gives(capture):
    data = (capture / "dirty.log").read_bytes()
    port, th = _served(data, speed=20.0)
    rec = capture / "tcp.mcap"
    r = CliRunner().invoke(main, ["live", "--tcp", f"127.0.0.1:{port}", "--record", str(rec), "--rig",
                                  str(capture / "sk.rig.toml"), "--json"])
    assert r.exit_code == 0, r.output
    th.join(5)
    cap = (capture / "tcp.mcap.capture.log").read_bytes()
    assert _sentences(cap) == _sentences(data)  # nothing lost, nothing added, in order
    rig = load_rig(str(capture / "sk.rig.toml"))
    live_run = load_run(str(rec))
    alone = summarize(ingest_files([str(capture / "tcp.mcap.capture.log")], rig))
    orig = summarize(ingest_files([str(capture / "dirty.log")], rig))
    got = summarize(live_run)
    assert got["rejected_by_reason"] == alone["rejected_by_reason"] == orig["rejected_by_reason"]
    assert got["lines_rejected"] == len(GARBAGE) * 3 and got["lines_accepted"] == orig["lines_accepted"]
    # the recording is ingest + replay of the capture
    from dpreplay.config import control_settings, replay_settings
    from dpreplay.replay import replay

    est, model = replay_settings()
    again = replay(ingest_files([str(capture / "tcp.mcap.capture.log")], rig), est, model, control=control_settings())
    for c in ("N_hat", "E_hat", "D_hat", "u_s_hat"):
        assert np.array_equal(live_run.streams["estimates"][c].to_numpy(), again.streams["estimates"][c].to_numpy())


def test_live_from_a_serial_port_in_random_pieces(capture, tmp_path):
    """A pseudo-terminal pair stands in for the serial port; the bytes go in pieces
    of 1 to 300 bytes. The port is opened (pyserial flushes its input on open)
    before the first byte is written, and the run ends when every line is in the
    capture: events, not pauses."""
    import itertools

    from dpreplay.live import Capture, run_live, serial_source

    data = b"".join(line + b"\r\n" for line in _sentences((capture / "dirty.log").read_bytes())[:400])
    master, slave = os.openpty()
    name = os.ttyname(slave)
    rng = random.Random(9)
    written = threading.Event()

    def write():
        i = 0
        while i < len(data):
            n = rng.randint(1, 300)
            os.write(master, data[i:i + n])
            i += n
        written.set()

    source = serial_source(name)
    first = next(source)  # the port is open (and flushed) once the source has given its first piece
    th = threading.Thread(target=write, daemon=True)
    th.start()
    cap = Capture(str(tmp_path / "pty.capture.log"))
    want = len(_sentences(data))
    run_live(itertools.chain([first], source), cap, load_rig(str(capture / "sk.rig.toml")),
             stop=lambda: written.is_set() and cap.lines >= want)
    th.join(60)
    os.close(master)
    os.close(slave)
    assert _sentences((tmp_path / "pty.capture.log").read_bytes()) == _sentences(data)


def test_the_host_clock_stamps_never_go_back_when_the_wall_clock_is_set_back(monkeypatch):
    """Lines are stamped on the wall clock of the start plus the monotonic clock:
    NTP setting the wall clock back an hour mid-dive does not stamp lines backwards."""
    import dpreplay.live as lv

    clock = lv.host_clock()
    a = clock()
    monkeypatch.setattr(lv.time, "time", lambda: a - 3600.0)
    b = clock()
    assert a <= b < a + 1.0


def test_kill_9_mid_stream_loses_nothing_live_had_read(capture, tmp_path):
    """live --follow of a file a 'logger' writes; kill -9 once live has read 150
    lines: every one of them is in the capture, whole and in order (each is written
    unbuffered as it is read), no Run was left, and the capture ingests. The waits
    are for events (the capture file opened, the lines in it), not pauses; how soon
    a line reaches the capture is for benchmarks, not a test."""
    src = tmp_path / "growing.log"
    src.write_bytes(b"")
    lines = _sentences((capture / "sk.log").read_bytes())[:300]
    rec = tmp_path / "k.mcap"
    cap_path = tmp_path / "k.mcap.capture.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, "-m", "dpreplay", "live", "--follow", str(src), "--record", str(rec)],
                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def captured():
        return cap_path.read_bytes().splitlines() if cap_path.exists() else []
    try:
        wait_for(lambda: cap_path.exists() or p.poll() is not None, "live to open its capture")
        with open(src, "ab", buffering=0) as fh:
            for ln in lines[:150]:
                fh.write(ln + b"\n")
            wait_for(lambda: len(captured()) >= 150 or p.poll() is not None, "live to read 150 lines")
            fh.write(lines[150] + b"\n" + lines[151][:30])  # more on the way when the kill comes
        p.send_signal(signal.SIGKILL)
        p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
    got = [x.split(b" ", 1)[1] if b" " in x else x for x in captured()]
    assert len(got) >= 150 and got[:150] == lines[:150] and set(got[150:]) <= {lines[150], lines[151][:30]}
    assert not rec.exists()  # no Run: the process never got to write it
    r = CliRunner().invoke(main, ["ingest", str(cap_path), "-o", str(tmp_path / "back.mcap")])
    assert r.exit_code == 0, r.output
    back = summarize(load_run(str(tmp_path / "back.mcap")))
    assert back["lines_accepted"] >= 150 and back["lines_rejected"] <= 1  # at most a line cut by the kill


def test_status_names_the_silent_signals_and_the_rejections_of_the_last_minute(capture):
    """The stream stopped 30 s ago after a garbage line: every watched signal has been
    without a valid sample for 30 s, and the rejection is counted with its reason."""
    rig = load_rig(str(capture / "sk.rig.toml"))
    raw = (capture / "sk.log").read_bytes().splitlines()[:400]
    t_last = float(raw[-1].split(b" ", 1)[0])
    tail = b"\n".join(raw + [b"%.3f " % t_last + GARBAGE[0]]) + b"\n"
    s = status(tail, rig, t_last + 30.0, 401, 60.0)
    assert s.accepted == 400 and s.rejected == 1 and sum(s.rejected_by_reason.values()) == 1
    assert s.since_valid_s["u_bt"] == pytest.approx(30.0, abs=0.2)
    assert "no valid" in s.line() and "u_bt 30 s" in s.line()
    assert status(b"", rig, 0.0, 0, 60.0).accepted == 0
    # an old capture followed or played now: judged on its own time (its newest sample), not on the host clock
    old = status(tail, rig, t_last + 86400.0 * 400, 401, 60.0)
    assert old.since_valid_s["u_bt"] == pytest.approx(0.0, abs=0.2) and "no valid" not in old.line()


@pytest.mark.parametrize("seed", [0, 1])
def test_the_status_of_lines_parsed_once_is_the_status_of_the_minute_parsed_whole(capture, seed):
    """``StatusWindow`` (each line parsed once, at the first status after it came)
    gives ``status`` of the last minute's lines parsed together, at every status:
    on the dirty capture (garbage, a device reset's chatter) with the AHRS hung and
    wild depths, lines arriving a few at a time, a status about every second, a
    pause longer than the window, and an old capture's own time."""
    from dpreplay.live import StatusWindow

    rig = load_rig(str(capture / "sk.rig.toml"))
    lines = [ln for ln in _hard(capture).split(b"\n") if ln]
    rng = np.random.default_rng(seed)
    arrival = np.cumsum(rng.uniform(0.0, 0.2, len(lines))) + 1.7e9
    arrival[len(lines) // 2:] += 90.0  # a silence longer than the window
    sw, seen, k, checked, rejected = StatusWindow(rig, 60.0), [], 0, 0, 0
    while k < len(lines):
        n = int(rng.integers(1, 25))
        pairs = list(zip(arrival[k:k + n], lines[k:k + n]))
        sw.add(pairs)
        seen += pairs
        k += n
        now = float(arrival[min(k, len(lines)) - 1]) + float(rng.uniform(0.0, 1.0))
        for late in ((0.0, 86400.0 * 400) if k >= len(lines) else (0.0,)):
            got = sw.status(now + late, k)
            window = [ln for at, ln in seen if at >= now + late - 60.0]
            want = status(b"\n".join(window) + b"\n" if window else b"", rig, now + late, k, 60.0)
            assert (got.accepted, got.rejected, got.rejected_by_reason) == \
                   (want.accepted, want.rejected, want.rejected_by_reason), (k, late)
            assert got.bottom_lock_share == want.bottom_lock_share
            assert got.since_valid_s == pytest.approx(want.since_valid_s, abs=1e-6), (k, late)
            checked, rejected = checked + 1, max(rejected, got.rejected)
    assert checked > 20 and rejected > 0  # the garbage and the chatter were in some window


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(1, 50), min_size=1, max_size=40))
def test_lines_in_any_pieces_are_the_lines_of_the_whole(data, cuts):
    """Bytes cut anywhere (half a line, several at once) give the lines of the whole."""
    lines, out, i, k = Lines(), [], 0, 0
    while i < len(data):
        n = cuts[k % len(cuts)]
        out += lines.feed(data[i:i + n])
        i, k = i + n, k + 1
    rest = lines.rest()
    whole = data.split(b"\n")
    assert out == [q for p in whole[:-1] for q in resync(p[:-1] if p.endswith(b"\r") else p)] and rest == whole[-1]


@pytest.mark.parametrize("line,pieces", [
    (b"$IKM1,1,2", [b"$IKM1,1,2"]),
    (b"1700000000.100 $IKM1,1,2", [b"1700000000.100 $IKM1,1,2"]),
    (b"\x1b[2Jjunk$IKM1,1,2", [b"\x1b[2Jjunk", b"$IKM1,1,2"]),  # garbage without its line end before a sentence
    (b"$IKM1,1,2$IKM1,3,4", [b"$IKM1,1,2", b"$IKM1,3,4"]),  # a lost line end: both sentences kept
    (b"1700000000.100 xx$IKM1,1,2", [b"1700000000.100 xx", b"1700000000.100 $IKM1,1,2"]),  # the stamp kept
    (b"Packet loss", [b"Packet loss"]),
    (b"", [b""]),  # a blank line stays one (ingest counts it)
])
def test_framing_resynchronises_on_a_dollar(line, pieces):
    assert resync(line) == pieces


def test_garbage_without_a_line_end_costs_only_itself(tmp_path):
    """600 valid lines, 200 of them after a garbage chunk that has no line end (the
    issue's TCP case): all 600 accepted, the 200 garbage pieces rejected on their own."""
    from dpreplay.live import Capture, run_live

    rng = random.Random(3)
    valid = [b"$TGNAV,%06.2f,+001.00,-000.50,00,2,,0012.500,,+0.10,-0.05,010.00,010.10,009.90,010.00" % (k % 360)
             for k in range(600)]
    pieces = []
    for k, ln in enumerate(valid):
        if k % 3 == 0:
            pieces.append(bytes(rng.randrange(33, 127) for _ in range(rng.randint(1, 20))).replace(b"$", b"#"))
        pieces.append(ln + b"\r\n")
    cap = Capture(str(tmp_path / "g.capture.log"))
    run_live(iter(pieces), cap, load_rig(None), clock=lambda: 1.7e9)
    s = summarize(ingest_files([str(tmp_path / "g.capture.log")], load_rig(None)))
    assert s["lines_accepted"] == 600 and s["lines_rejected"] == 200


def _foxglove_client(pub, topic: str, sub_id: int, n: int, then):
    """A Foxglove WebSocket protocol client (the websockets package): waits for
    ``topic`` to be advertised, subscribes with ``sub_id``, and once the server has
    the subscription (``pub.wait_subscribed``: an event, not a pause) runs ``then()``
    (which logs on the server); returns (the channel's advertisement, the first ``n``
    binary messages)."""
    port = pub.port
    import asyncio
    import json

    import websockets

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            chan = None
            while chan is None:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if msg.get("op") == "advertise":
                    chan = next((c for c in msg["channels"] if c["topic"] == topic), None)
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": chan["id"]}]}))
            def subscribed_then():
                assert pub.wait_subscribed(topic, timeout_s=60), f"the server never had the subscription to {topic}"
                then()
            await asyncio.get_running_loop().run_in_executor(None, subscribed_then)
            got = []
            while len(got) < n:
                m = await asyncio.wait_for(ws.recv(), 60)
                if isinstance(m, bytes) and m[0] == 1:
                    got.append(m)
            return chan, got
    return asyncio.run(client())


@pytest.mark.parametrize("name", ["dirty.log", "RDI_withBT.000", "LB180210_3_corrupted.PD0"])
@settings(max_examples=12, deadline=None, derandomize=True)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=12))
def test_a_capture_read_on_piece_by_piece_is_what_ingest_of_the_whole_gives(capture, name, cuts):
    """What a live pass reads on from where the last stopped (``CaptureTail``: the
    complete lines, or the ensembles the PD0 scanner is sure of, on the capture's
    nanosecond time base), cut at any bytes, is the navigation stream ingest of
    the whole capture gives: every row, time and value, with garbage and boot
    chatter (text) or damaged ensembles (a real RDI file) in between."""
    import tempfile

    from conftest import DATA

    from dpreplay.live import CaptureTail

    if name == "dirty.log":
        rig, data = load_rig(str(capture / "sk.rig.toml")), (capture / name).read_bytes()
    else:
        rig, data = load_rig(None), open(os.path.join(DATA, "real-dvl", name), "rb").read()
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "c.capture.log")
        ends = sorted({max(1, int(c * len(data))) for c in cuts}) + [len(data)]
        with open(path, "wb") as fh:
            fh.write(data[:ends[0]])
        tail = None
        for a, b in zip(ends, ends[1:] + [None]):
            tail = tail or CaptureTail.for_capture(path, rig)
            got = tail.run() if tail else None
            if b is not None:
                with open(path, "ab") as fh:
                    fh.write(data[a:b])
        whole = ingest_files([path], rig)
    want = whole.streams[whole.primary]
    nav = got.streams[whole.primary]
    assert got.meta["start_time_utc"] == whole.meta["start_time_utc"] and list(nav.columns) == list(want.columns)
    for c in want.columns:
        assert np.array_equal(nav[c].to_numpy(), want[c].to_numpy(), equal_nan=nav[c].dtype.kind == "f"), c


def test_foxglove_websocket_client_receives_samples_that_decode_with_the_advertised_schema(capture):
    """A client speaking the Foxglove WebSocket protocol (the websockets package):
    it sees /togsnav advertised with a ros1msg schema, subscribes, and every sample
    it receives decodes, by that schema alone, to the parsed values."""
    from dpreplay.live import FoxglovePublisher, parse_lines

    rig = load_rig(str(capture / "sk.rig.toml"))
    lines = (capture / "sk.log").read_bytes().splitlines()
    first, second = parse_lines(lines[:50], rig), parse_lines(lines[50:90], rig)
    pub = FoxglovePublisher(port=0)
    try:
        pub.publish(first.table, first.flags, first.start_time_utc)  # the channel exists from the first samples on

        chan, got = _foxglove_client(pub, "/togsnav", 7, len(second.table),
                                     lambda: pub.publish(second.table, second.flags, second.start_time_utc))
    finally:
        pub.close()
    assert chan["encoding"] == "ros1" and chan["schemaEncoding"] == "ros1msg"
    ros = {"float64": "<f8", "float32": "<f4", "int64": "<i8", "int32": "<i4", "int16": "<i2", "int8": "i1",
           "uint8": "u1", "bool": "?"}
    fields = [ln.split("#")[0].split() for ln in chan["schema"].splitlines() if ln.strip()]
    dt = np.dtype([(name, ros[typ]) for typ, name in fields])
    sub = {int.from_bytes(m[1:5], "little") for m in got}
    rec = np.concatenate([np.frombuffer(m[13:], dt) for m in got])
    assert sub == {7} and len(rec) == len(second.table)
    for c in ("psi", "depth", "u_bt", "altitude"):
        assert np.allclose(rec[c], second.table[c].to_numpy(float), equal_nan=True), c
    assert np.all(np.diff(rec["t_ns"]) > 0)


class ScriptedClock:
    """Host seconds that a test sets: what ``run_live`` stamps and paces by."""

    def __init__(self, t: float = 1.7e9):
        self.t = t

    def __call__(self) -> float:
        return self.t


def scripted_source(data: bytes, clock: ScriptedClock, speed: float, tick_s: float = 0.1):
    """The pieces a TCP client gets from ``serve(data, speed)``, each arriving on
    ``clock`` at the time its pace says (the clock is set before it is yielded); in a
    silence an empty piece every ``tick_s``, as ``tcp_source``'s socket timeout gives."""
    from dpreplay.live import paced

    for delay, piece in paced(data, speed):
        at = clock.t + delay
        while clock.t + tick_s < at:
            clock.t += tick_s
            yield b""
        clock.t = at
        yield piece


def test_alarms_are_raised_and_cleared_at_the_right_times_and_nothing_is_lost(capture, tmp_path):
    """A 30 s silence (1.5 s at 20x) and a device reset (boot chatter) in the middle of
    the stream, on a scripted clock (the machine's load cannot move it): no_data is
    raised once the silence has lasted no_data_s (at the first socket timeout after)
    and cleared when lines come back; rejections while the chatter is in the window;
    every line is in the capture, stamped with its arrival."""
    from dpreplay.live import Alarms, Capture, run_live, with_alarm_events

    raw = (capture / "sk.log").read_bytes().splitlines()
    stamps = [float(x.split(b" ", 1)[0]) for x in raw]
    mid = len(raw) // 2
    lines = [b"%.3f %s" % (t + (30.0 if i >= mid else 0.0), x.split(b" ", 1)[1]) for i, (t, x) in enumerate(zip(stamps, raw))]
    lines[mid:mid] = [b"%.3f TOGS BOOT v2.1 ready" % (stamps[mid] + 30.0), b"%.3f \x00\xff\xfe" % (stamps[mid] + 30.0)]
    data = b"\n".join(lines) + b"\n"
    rig = load_rig(str(capture / "sk.rig.toml"))
    clock, tick = ScriptedClock(), 0.1
    cap = Capture(str(tmp_path / "a.capture.log"))
    done = run_live(scripted_source(data, clock, 20.0, tick), cap, rig, status_every_s=0.1, window_s=1.0,
                    alarms=Alarms(no_data_s=0.5, stale_s=5.0), clock=clock)
    got = (tmp_path / "a.capture.log").read_bytes()
    assert _sentences(got) == _sentences(data)
    host = [float(x.split(b" ", 1)[0]) for x in got.splitlines()]
    back = next(i for i, x in enumerate(got.splitlines()) if b"TOGS BOOT" in x)  # the first line after the silence
    t_quiet, t_back = host[back - 1], host[back]
    assert t_back - t_quiet == pytest.approx(30.0 / 20.0 + 0.1 / 20.0, abs=2e-3)  # 30 s at 20x, and one period
    raised = [t for t, k, d in done["events"] if k == "no_data" and d.startswith("raised")]
    assert len(raised) == 1 and 0.5 < raised[0] - t_quiet <= 0.5 + tick + 0.1 + 1e-9  # a tick and a status period
    cleared = [t for t, k, d in done["events"] if k == "no_data" and d.startswith("cleared")]
    assert len(cleared) == 1 and 0.0 <= cleared[0] - t_back <= 0.1 + 1e-9
    rej = [(t, d) for t, k, d in done["events"] if k == "rejections"]
    assert rej[0][1].startswith("raised") and 0.0 <= rej[0][0] - t_back <= 0.1 + 1e-9
    assert rej[1][1].startswith("cleared") and rej[1][0] - rej[0][0] == pytest.approx(1.0, abs=0.1 + 2e-3)
    assert [k for _, k, _ in done["events"]].count("no_data") == 2  # raised once, cleared once
    run = with_alarm_events(ingest_files([str(tmp_path / "a.capture.log")], rig), done["events"])
    live_ev = run.events[run.events.stream == "live"]
    assert len(live_ev) == len(done["events"]) and live_ev.t.between(0, 200).all()


def _hard(capture) -> bytes:
    """The dirty capture with its AHRS hung for 25 s (heading, attitude, rates and
    accelerations repeat) and three wild depths: the checks that look ahead."""
    lines = (capture / "dirty.log").read_bytes().split(b"\n")
    data = [k for k, ln in enumerate(lines) if b"$IKM1," in ln and ln.count(b",") == 20]
    hang = data[250]
    frozen = lines[hang].split(b",")
    for k in data[250:500]:
        parts = lines[k].split(b",")
        for f in (1, 2, 3, 15, 16, 17, 18, 19, 20):
            parts[f] = frozen[f]
        lines[k] = b",".join(parts)
    for k in (data[100], data[520], data[530]):
        parts = lines[k].split(b",")
        parts[6] = b"%08.3f" % (float(parts[6]) + 5.0)
        lines[k] = b",".join(parts)
    return b"\n".join(lines)


@pytest.mark.parametrize("causal", [False, True])
def test_live_estimates_once_settled_are_the_replays_of_the_recording(capture, tmp_path, causal):
    """The estimators step on every 0.5 s while a 60 s log is written at 40x (and
    followed) with garbage, a device reset, a hung AHRS and wild depths (the
    checks that look ahead: each is removed, live and in replay alike); every row
    they hand on (estimates, innovations, DVL state) is, to the last bit, the row
    replay of the recording gives; together they cover every sample once, and the
    live run has nothing to confess (no closing note). With causal checks
    (``--causal``) the same holds, and a row is settled as it comes instead of
    1.05 s after its sample."""
    import pandas as pd

    from dpreplay.config import replay_settings
    from dpreplay.estimators.stack import run_stack
    from dpreplay.live import Alarms, Capture, LiveEstimates, follow_source, parse_lines, run_live
    from dpreplay.replay import estimator_inputs, resolution_of

    from dpreplay.commands._options import CAUSAL_SET

    rig = load_rig(str(capture / "sk.rig.toml"))
    parse_lines((capture / "sk.log").read_bytes().splitlines()[:20], rig)
    est, model = replay_settings((), CAUSAL_SET if causal else ())
    warm = tmp_path / "warm.log"  # the filters loaded before the clock matters
    warm.write_bytes(b"\n".join((capture / "sk.log").read_bytes().splitlines()[:50]) + b"\n")
    LiveEstimates(str(warm), rig, est, model).update(final=True)
    logged = str(tmp_path / "logger.log")  # followed as a logger writes it: the log's own clock
    got = []

    def gate(k):  # the logger waits for a pass that settles rows: early, inside the hang (lines 250-500 of
        if k in (15, 40, 58):  # about 600, 10 a piece) and after it, however busy the machine
            n = len(got)
            wait_for(lambda: len(got) > n, f"a live pass with settled rows after piece {k}")

    hard = _hard(capture)
    th = _written(hard, logged, speed=40.0, gate=gate)  # the AHRS hangs for 25 s of it
    path = str(tmp_path / "e.capture.log")
    live_est = LiveEstimates(path, rig, est, model, every_s=0.5)
    assert live_est.settle_s == pytest.approx(0.0 if causal else 1.05)
    cap, n_lines = Capture(path), len(hard.splitlines())
    done = run_live(follow_source(logged), cap, rig, estimates=live_est, alarms=Alarms(),
                    on_estimates=lambda start, e, i, lk: got.append((e, i, lk)),
                    stop=lambda: th.done.is_set() and cap.lines >= n_lines)
    th.join(60)
    assert done["lines"] > 600 and len(got) >= 3  # several passes while it streamed, and the last one
    run = live_est.run()  # the recording's Run
    final = run_stack(estimator_inputs(run), est, model, False, resolution_of(run))
    assert {"frozen", "wild_point"} <= set(final.findings["kind"])
    assert (final.findings["signal"] == "depth").sum() == 3
    live_est_df = pd.concat([g[0] for g in got], ignore_index=True)
    live_inn = pd.concat([g[1] for g in got], ignore_index=True)
    live_lock = pd.concat([g[2] for g in got], ignore_index=True)
    assert np.array_equal(live_est_df["t"].to_numpy(), final.estimates["t"].to_numpy())  # every sample, once
    for live_df, ref in ((live_est_df, final.estimates), (live_inn, final.innovations), (live_lock, final.dvl_lock)):
        for c in ref.columns:
            a, b = live_df[c].to_numpy(float), ref[c].to_numpy(float)
            assert np.array_equal(a, b, equal_nan=True), c
    assert live_est.closing_notes(run) == []
    hung = [d for _, k, d in done["events"] if k == "frozen_psi"]  # the checks' verdict, alarmed while it lasted
    assert len(hung) == 2 and hung[0].startswith("raised") and hung[1].startswith("cleared")
    assert not any(k.startswith("wild_") for _, k, _ in done["events"])  # three wild depths: fewer than 5 a minute
    share, nis = live_est.latest["sensors"]["bt"]
    assert share is not None and 0 <= share < 0.2 and nis is not None


def test_live_to_rerun_gives_the_entities_of_the_recordings_export(capture, tmp_path):
    """The samples and the settled estimates stream to Rerun (here a file sink; a
    spawned, connected or served viewer gets the same stream) with the entities of
    `export --rerun`: raw series, the pose, the estimates with their bands, the DVL
    state and its changes as text; the recording verifies with `rerun rrd verify`."""
    import os
    import shutil
    import subprocess
    import sys

    import rerun.chunk as rc

    from dpreplay.config import replay_settings
    from dpreplay.live import Capture, LiveEstimates, RerunPublisher, run_live, tcp_source

    rig = load_rig(str(capture / "sk.rig.toml"))
    est, model = replay_settings()
    port, th = _served((capture / "sk.log").read_bytes(), speed=30.0)
    path, rrd = str(tmp_path / "r.capture.log"), str(tmp_path / "live.rrd")
    pub = RerunPublisher("save", rrd)
    done = run_live(tcp_source("127.0.0.1", port), Capture(path), rig, publisher=pub, status_every_s=0.2,
                    estimates=LiveEstimates(path, rig, est, model, every_s=0.5))
    pub.alarm((time.time(), "no_data", "raised: no line for 5.0 s"))  # what run_live hands on when one is raised
    th.join(5)
    pub.close()
    assert done["lines"] >= 590
    ents = set(rc.RrdReader(rrd).store().schema().entity_paths())
    for e in ("/world/vehicle", "/timeseries/heading/psi_deg", "/timeseries/velocity/raw_u_bt",
              "/timeseries/position/N_hat", "/timeseries/position/N_hat_plus_2sigma", "/timeseries/state/dvl_state",
              "/events/dvl_state", "/events/alarms"):
        assert e in ents, e
    exe = shutil.which("rerun", path=os.path.dirname(sys.executable)) or shutil.which("rerun")  # rerun-sdk's CLI
    assert exe, "the rerun command of rerun-sdk is not installed"
    v = subprocess.run([exe, "rrd", "verify", rrd], capture_output=True, text=True)
    assert v.returncode == 0, v.stderr


def test_filter_alarms_from_the_estimators_pass():
    """The estimators' pass raises and clears the filter alarms: a group rejected by
    its gate for longer than the limit (the trailing run of rejections, in seconds
    of the log), and the DVL logic's unsuitable."""
    import pandas as pd

    from dpreplay.estimators.ekf import FLAG_NAMES
    from dpreplay.estimators.lock import LOCKED, UNSUITABLE
    from dpreplay.live import Alarms, gated_for

    acc, rej, none = (FLAG_NAMES.index(k) for k in ("accepted", "rejected", "none"))
    t = np.arange(100) * 0.1
    bt = np.full(100, acc)
    bt[40:] = rej
    bt[90:] = none  # not measured at the end: the run of rejections still counts to the last measurement
    depth = np.full(100, acc)
    depth[95:] = rej
    inn = pd.DataFrame({"t": t, "gate_bt": bt, "gate_depth": depth, "gate_wt": np.full(100, none)})
    g = gated_for(inn)
    assert g == pytest.approx({"bt": t[89] - t[40], "depth": t[99] - t[95], "wt": 0.0})
    al = Alarms(gated_s=3.0)
    ev = al.update_filters(100.0, {"dvl_state": UNSUITABLE, "gated_s": g})
    assert sorted(k for _, k, _ in ev) == ["dvl_unsuitable", "gated_bt"]
    assert all(d.startswith("raised") for _, _, d in ev)
    ev = al.update_filters(104.0, {"dvl_state": LOCKED, "gated_s": {"bt": 0.0, "depth": 0.4, "wt": 0.0}})
    assert sorted((k, d) for _, k, d in ev) == [("dvl_unsuitable", "cleared after 4.0 s"), ("gated_bt", "cleared after 4.0 s")]
    assert al.update_filters(105.0, {}) == []
    ev = al.update_filters(106.0, {"checks": {"psi": (True, 0), "depth": (False, 5), "u_bt": (False, 4)}})
    assert sorted(k for _, k, _ in ev) == ["frozen_psi", "wild_depth"]
    ev = al.update_filters(108.0, {"checks": {"psi": (False, 0), "depth": (False, 1)}})
    assert sorted((k, d) for _, k, d in ev) == [("frozen_psi", "cleared after 2.0 s"), ("wild_depth", "cleared after 2.0 s")]


def test_the_estimators_channels_are_advertised_before_their_first_row():
    """A Foxglove client connected before any estimate sees /estimates, /innovations
    and /dvl_lock advertised (with /alarms), with the schema the first settled rows
    then go out on: the Run file's layout for the stack's own tables."""
    import pandas as pd

    from dpreplay.io.mcapio import payload_dtype, schema_text, stream_layout
    from dpreplay.live import FoxglovePublisher, estimator_tables

    pub = FoxglovePublisher(port=0)
    est = {k: pd.DataFrame({c: np.ones(2, v[c].dtype) for c in v.columns}) for k, v in estimator_tables().items()}
    try:
        for k, table in est.items():
            flags = pd.DataFrame({c: np.zeros(2, np.int8) for c in table.columns if c != "t"})
            layout = stream_layout(table, flags)
            chan, (m,) = _foxglove_client(pub, f"/{k}", 9, 1, lambda k=k, table=table: pub.publish(
                table.iloc[:1], None, "2026-12-24T00:00:00Z", k))
            assert chan["schema"] == schema_text(layout) and chan["encoding"] == "ros1"
            assert len(m) == 13 + payload_dtype(layout).itemsize  # opcode, subscription, log time, then the row
    finally:
        pub.close()
    assert set(est) == {"estimates", "innovations", "dvl_lock"}


def test_alarms_reach_foxglove_on_its_log_schema():
    """An alarm raised live goes to Foxglove on /alarms with Foxglove's own Log
    schema (its Log panel lists them); /alarms is advertised from the start, so a
    client connected before the first alarm subscribes and receives that one."""
    from dpreplay.live import FoxglovePublisher

    pub = FoxglovePublisher(port=0)
    try:
        chan, (m,) = _foxglove_client(pub, "/alarms", 3, 1,
                                      lambda: pub.alarm((time.time(), "no_data", "raised: no line for 5.0 s")))
    finally:
        pub.close()
    assert chan["schemaName"] == "foxglove.Log"
    assert int.from_bytes(m[1:5], "little") == 3 and b"no_data raised: no line for 5.0 s" in m


def test_a_foxglove_client_too_slow_to_keep_up_is_reported_not_silent():
    """A client that subscribes and then stops reading (its socket's buffers full)
    makes foxglove-sdk drop messages once its outbox (here 8 messages) is full: the
    publisher names that client (``slow_clients``, from the SDK's own log record),
    once; a client that reads everything is never named; the closed connection's
    unsubscription is counted (``on_unsubscribe``)."""
    import asyncio
    import json

    import websockets

    from conftest import wait_for

    from dpreplay.live import FoxglovePublisher

    fast = FoxglovePublisher(port=0)
    try:
        chan, got = _foxglove_client(fast, "/alarms", 1, 200, lambda: [
            fast.alarm((time.time(), "no_data", f"raised: {k}")) for k in range(200)])
        assert len(got) == 200 and fast.slow_clients() == []
    finally:
        fast.close()

    slow = FoxglovePublisher(port=0, backlog=8)

    async def stalled():
        async with websockets.connect(f"ws://127.0.0.1:{slow.port}", subprotocols=["foxglove.sdk.v1"],
                                      max_queue=1, close_timeout=0.1) as ws:
            while True:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if msg.get("op") == "advertise":
                    break
            cid = next(c["id"] for c in msg["channels"] if c["topic"] == "/alarms")
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": cid}]}))
            await asyncio.get_running_loop().run_in_executor(None, lambda: slow.wait_subscribed("/alarms",
                                                                                                timeout_s=60))
            for k in range(20000):  # far more than the outbox and the sockets hold, none read
                slow.alarm((time.time(), "no_data", "raised: " + "x" * 200))
            named = []
            wait_for(lambda: named.extend(slow.slow_clients()) or named, "the SDK's record of a full outbox")
            return named
    try:
        named = asyncio.run(stalled())
        assert len(named) == 1 and named[0][0].startswith("127.0.0.1:") and named[0][1] == 8
        wait_for(lambda: slow.unsubscriptions.get("/alarms", 0) == 1, "the closed client's unsubscription")
        assert slow.slow_clients() == []
    finally:
        slow.close()


def test_live_raises_an_alarm_when_a_viewer_drops_messages(tmp_path):
    """What ``slow_clients`` names becomes a ``foxglove_dropped`` alarm at the next
    status (raised on the console, in the viewers and in the recording's events),
    on a scripted clock."""
    from dpreplay.live import Capture, run_live

    class Viewer:
        def __init__(self):
            self.alarms, self.pending = [], [("127.0.0.1:5555", 8)]

        def publish(self, table, flags, start_utc, stream="togsnav"):
            return len(table)

        def alarm(self, ev):
            self.alarms.append(ev)

        def slow_clients(self):
            out, self.pending = self.pending, []
            return out

    data = b"".join(b"%.1f $IKM1,12.5,0.1,0.2\n" % (1.7e9 + 0.1 * k) for k in range(40))
    clock, viewer = ScriptedClock(), Viewer()
    done = run_live(scripted_source(data, clock, 1.0), Capture(str(tmp_path / "v.capture.log")), load_rig(None),
                    status_every_s=0.5, publisher=viewer, clock=clock)
    ev = [e for e in done["events"] if e[1] == "foxglove_dropped"]
    assert len(ev) == 1 and viewer.alarms == ev
    assert ev[0][2].startswith("raised: Foxglove client 127.0.0.1:5555 is too slow: its outbox of 8 messages")


def _served_raw(data: bytes, seed: int, pause_s: float = 0.002):
    """A TCP server that sends ``data`` once in random pieces (1 to 700 bytes) and closes."""
    import socket

    rng = random.Random(seed)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def run():
        conn, _ = srv.accept()
        i = 0
        while i < len(data):
            n = rng.randint(1, 700)
            conn.sendall(data[i:i + n])
            i += n
            time.sleep(pause_s)
        conn.close()
        srv.close()
    th = threading.Thread(target=run, daemon=True)
    th.start()
    return srv.getsockname()[1], th


@pytest.mark.parametrize("name,pause_s,counted", [("RDI_withBT.000", 0.001, True),
                                                   ("ADCP_data_Corrupted.000", 0.0, False)])  # one ensemble, at its end
def test_live_pd0_over_tcp_in_pieces_records_the_stream_and_ingests_like_the_file(name, pause_s, counted, tmp_path):
    """A binary PD0 stream (a real RDI file, one with damaged ensembles) over TCP in
    random pieces: live tells it from text by its first ensemble, the capture is the
    stream byte for byte, the status counts its records, and the Run equals ingest
    of the file, with the same rejections and reasons. The estimates stepped on
    while it streamed (the ensembles read on a piece at a time) are, bit for bit,
    replay's of the recording."""
    import pandas as pd

    from conftest import DATA
    from dpreplay.config import replay_settings
    from dpreplay.estimators.stack import run_stack
    from dpreplay.live import Capture, LiveEstimates, run_live, tcp_source
    from dpreplay.replay import estimator_inputs, instrument_of, resolution_of

    rig = load_rig(None)
    est, model = replay_settings()
    data = open(os.path.join(DATA, "real-dvl", name), "rb").read()
    warm = tmp_path / "warm.pd0"  # the kernels loaded (or compiled, on a fresh clone) before the clock matters
    warm.write_bytes(data[:20000])
    LiveEstimates(str(warm), rig, est, model).update(final=True)
    port, th = _served_raw(data, seed=5, pause_s=pause_s)
    path = str(tmp_path / "p.capture.log")
    seen, got = [], []
    live_est = LiveEstimates(path, rig, est, model, every_s=0.3)
    done = run_live(tcp_source("127.0.0.1", port), Capture(path), rig, on_status=seen.append, status_every_s=0.5,
                    estimates=live_est, on_estimates=lambda start, e, i, lk: got.append(e))
    th.join(10)
    rec = live_est.run()
    final = run_stack(estimator_inputs(rec), est, model, False, resolution_of(rec), instrument_of(rec)).estimates
    live = pd.concat(got, ignore_index=True)
    assert len(live) == len(final) and live_est.closing_notes(rec) == []
    for c in final.columns:
        assert np.array_equal(live[c].to_numpy(float), final[c].to_numpy(float), equal_nan=True), c
    assert open(path, "rb").read() == data
    live_run, file_run = ingest_files([path], rig), ingest_files([os.path.join(DATA, "real-dvl", name)], rig)
    a, b = summarize(live_run), summarize(file_run)
    assert a["lines_accepted"] == b["lines_accepted"] == done["lines"] > 0
    assert a["rejected_by_reason"] == b["rejected_by_reason"]
    assert live_run.streams["pd0"].equals(file_run.streams["pd0"])
    if counted:  # 1 MB over 3 s: the status counted the records of the last minute while it streamed
        assert seen and seen[-1].unit == "records" and seen[-1].accepted > 100


def _written(src: bytes, path, speed: float, pieces: int = 60, beside=None, gate=None):
    """A logger writing ``src`` (stamped lines) to ``path`` at ``speed`` times its
    stamps' pace; ``beside``: (trace, its path, head lines, pieces behind): a PLC
    logger writing its trace in the same steps, that many pieces late; ``gate(k)``
    is called after piece k (it may wait for the reader: an event, however busy the
    machine). The thread's ``done`` event is set after the last piece."""
    lines = src.splitlines(keepends=True)
    step = -(-len(lines) // pieces)
    span = float(lines[-1].split(b" ", 1)[0]) - float(lines[0].split(b" ", 1)[0])
    other = []
    if beside is not None:
        trace, tpath, head, late = beside
        rows = trace.splitlines(keepends=True)
        other = [rows[head:][k * step:(k + 1) * step] for k in range(pieces)]
        with open(tpath, "wb") as fh:
            fh.write(b"".join(rows[:head]))

    def write():
        with open(path, "ab", buffering=0) as fh:
            for k in range(pieces + (beside[3] if beside else 0)):
                fh.write(b"".join(lines[k * step:(k + 1) * step]))
                if beside is not None and 0 <= k - beside[3] < pieces:
                    with open(beside[1], "ab") as tf:
                        tf.write(b"".join(other[k - beside[3]]))
                if gate is not None:
                    gate(k)
                time.sleep(span / speed / pieces)  # the logger's pace: nothing is judged by it
        th.done.set()

    open(path, "wb").close()
    th = threading.Thread(target=write, daemon=True)
    th.done = threading.Event()
    th.start()
    return th


def test_a_plc_trace_beside_the_stream_feeds_the_live_estimates_and_the_run(capture, tmp_path):
    """A capture another logger writes (followed, its own stamps: the log's clock)
    at 30x with the PLC trace another logger writes beside it, 3 s late (--plc): the
    trace is read at each pass, its clock's lag fixed from the first 30 s of
    navigation and kept, and rows wait for the trace to pass them; the settled
    estimates are, bit for bit, those of replay of the recording (capture + trace
    at that lag: the filters take its tau), not of the capture alone."""
    import pandas as pd

    from dpreplay.config import replay_settings
    from dpreplay.estimators.stack import run_stack
    from dpreplay.ingest import ingest_files
    from dpreplay.live import Capture, LiveEstimates, follow_source, run_live
    from dpreplay.replay import estimator_inputs, resolution_of

    rig = load_rig(str(capture / "sk.rig.toml"))
    est, model = replay_settings()
    plc = str(tmp_path / "plc-logger.csv")
    logged = str(tmp_path / "logger.log")
    got = []
    pieces = 60

    def gate(k):  # twice after the lag is fixed, the logger waits for a pass that settles rows
        if k in (2 * pieces // 3, pieces - 5):
            n = len(got)
            wait_for(lambda: len(got) > n, f"a live pass with settled rows after piece {k}")

    sk = (capture / "sk.log").read_bytes()
    th = _written(sk, logged, speed=30.0, pieces=pieces, beside=((capture / "sk.plc.csv").read_bytes(), plc, 2, 3),
                  gate=gate)
    path = str(tmp_path / "k.capture.log")
    live_est = LiveEstimates(path, rig, est, model, every_s=0.5, alongside=(plc, str(tmp_path / "later.csv")))
    cap, n_lines = Capture(path), len(sk.splitlines())
    run_live(follow_source(logged), cap, rig, estimates=live_est, on_estimates=lambda start, e, i, lk: got.append(e),
             stop=lambda: th.done.is_set() and cap.lines >= n_lines)
    th.join(60)
    run = live_est.run()
    assert "plc" in run.streams and len(run.streams["plc"])
    assert run.meta["stream_meta"]["plc"]["aligned_by"].startswith("given")
    # nothing settled before the lag was fixed: a row stepped without the trace's tau (or with it at another lag)
    # would differ from replay of the recording below, bit for bit; how far the first settled pass reaches
    # depends on when the trace's rows came in (rows wait for them), not only on the lag
    assert len(got) >= 3 and got[0]["t"].iloc[0] == 0.0
    with_plc = run_stack(estimator_inputs(run), est, model, False, resolution_of(run)).estimates
    alone = ingest_files([path], rig)
    without = run_stack(estimator_inputs(alone), est, model, False, resolution_of(alone)).estimates
    live = pd.concat(got, ignore_index=True)
    assert np.array_equal(live["t"].to_numpy(), with_plc["t"].to_numpy())
    for c in with_plc.columns:
        assert np.array_equal(live[c].to_numpy(float), with_plc[c].to_numpy(float), equal_nan=True), c
    assert not np.allclose(with_plc["b_X_hat"].to_numpy(float), without["b_X_hat"].to_numpy(float))  # tau was used
    assert live_est.closing_notes(run) == []  # the whole trace gives the same lag


def test_play_serves_a_pd0_capture_at_its_ensembles_pace_byte_for_byte():
    """play of a PD0 capture: the ensembles at the pace of their own clock (NE051400:
    about 3.5 s apart, here at 2000x), every byte of the file, damaged ones included."""
    from conftest import DATA
    from dpreplay.live import paced_pd0, tcp_source

    for name in ("NE051400.PD0", "ADCP_data_Corrupted.000"):
        data = open(os.path.join(DATA, "real-dvl", name), "rb").read()
        assert b"".join(b for _, b in paced_pd0(data)) == data
    data = open(os.path.join(DATA, "real-dvl", "NE051400.PD0"), "rb").read()
    delays = [d for d, _ in paced_pd0(data, speed=1.0)]
    assert 2.0 < float(np.median([d for d in delays if d > 0])) < 6.0  # the instrument's own ping interval
    port, th = _served(data, speed=2000.0)
    got = b"".join(tcp_source("127.0.0.1", port))
    th.join(10)
    assert got == data


@pytest.mark.parametrize("quiet_s,raised", [(0.3, False), (1.0, True)])
def test_no_data_is_not_raised_before_its_threshold_at_the_start(quiet_s, raised):
    """A stream whose first line comes after ``quiet_s`` of silence: no_data (0.5 s) is
    raised only once the silence from the start has lasted that long."""
    from dpreplay.live import Alarms, Capture, run_live

    clock = ScriptedClock()
    t0 = clock.t
    line = b"$TGNAV,010.00,+001.00,-000.50,00,2,,0012.500,,+0.10,-0.05,010.00,010.10,009.90,010.00\r\n"

    def source():
        while clock.t < t0 + quiet_s:
            clock.t += 0.1
            yield b""
        for _ in range(5):
            clock.t += 0.1
            yield line

    import tempfile

    with tempfile.TemporaryDirectory() as d:
        done = run_live(source(), Capture(os.path.join(d, "q.capture.log")), load_rig(None), status_every_s=0.1,
                        alarms=Alarms(no_data_s=0.5), clock=clock)
    ev = [(t - t0, d) for t, k, d in done["events"] if k == "no_data"]
    if raised:
        assert ev[0][1].startswith("raised") and 0.5 < ev[0][0] <= 0.5 + 0.1 + 1e-9
        assert "no line for 0.6 s" in ev[0][1] and ev[1][1].startswith("cleared")
    else:
        assert ev == []


def test_each_serial_line_has_its_own_stamp(tmp_path):
    """Through a pseudo-terminal pair, a line at a time (the next written once the
    capture has the last): every line its own stamp, the clock's reading when it
    arrived (a scripted clock moved 0.1 s per line: the machine's load cannot move it)."""
    from dpreplay.live import Capture, run_live, serial_source

    master, slave = os.openpty()
    clock = ScriptedClock()
    t0 = clock.t
    line = b"$TGNAV,010.00,+001.00,-000.50,00,2,,0012.500,,+0.10,-0.05,010.00,010.10,009.90,010.00\r\n"
    source = serial_source(os.ttyname(slave))
    first = next(source)  # the port is open (and flushed)
    cap = Capture(str(tmp_path / "s.capture.log"))
    n = 30

    def write():
        for k in range(n):
            clock.t = t0 + 0.1 * (k + 1)
            os.write(master, line)
            wait_for(lambda: cap.lines > k, f"line {k} in the capture")

    th = threading.Thread(target=write, daemon=True)
    th.start()
    import itertools

    run_live(itertools.chain([first], source), cap, load_rig(None), stop=lambda: cap.lines >= n, clock=clock)
    th.join(60)
    os.close(master)
    os.close(slave)
    stamps = [float(x.split(b" ", 1)[0]) for x in (tmp_path / "s.capture.log").read_bytes().splitlines()]
    assert stamps == pytest.approx([t0 + 0.1 * (k + 1) for k in range(n)], abs=1e-6)


def test_a_reader_process_records_what_a_reader_thread_does(capture, tmp_path):
    """A ``Source`` (what the CLI opens) is read in a process of its own
    (``ProcessReader``): the capture holds every sentence served, in order, with
    stamps that never go back, and the end result counts what the child read."""
    from dpreplay.live import Capture, Source, run_live

    data = (capture / "dirty.log").read_bytes()
    port, th = _served(data, speed=40.0)
    cap = Capture(str(tmp_path / "p.capture.log"))
    done = run_live(Source("tcp", ("127.0.0.1", port)), cap, load_rig(str(capture / "sk.rig.toml")))
    th.join(10)
    got = (tmp_path / "p.capture.log").read_bytes()
    assert _sentences(got) == _sentences(data)
    stamps = [float(x.split(b" ", 1)[0]) for x in got.splitlines()]
    assert np.all(np.diff(stamps) >= 0) and done["lines"] == len(got.splitlines()) and done["bytes"] == len(got)


def test_a_source_that_cannot_be_opened_is_one_sentence_exit_2(tmp_path):
    """Nothing listens on the port: the reader process's error reaches the command."""
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # a port nothing listens on
    r = CliRunner().invoke(main, ["live", "--tcp", f"127.0.0.1:{port}", "--record", str(tmp_path / "x.mcap")])
    assert r.exit_code == 2 and "the source cannot be read" in r.output and "Traceback" not in r.output


def test_a_pass_retries_on_nothing_usable_yet_and_raises_a_programming_error(tmp_path, monkeypatch):
    """A pass that finds nothing usable (no line accepted yet, a trace half written)
    tries again later; any other exception is a defect and is raised, not taken
    for "no estimates yet"."""
    from dpreplay.config import RigConfig, replay_settings
    from dpreplay.errors import InputError
    from dpreplay.live import LiveEstimates

    est, model = replay_settings()
    le = LiveEstimates(str(tmp_path / "none.capture.log"), RigConfig(latitude_deg=58.5, format="ikm1"), est, model)
    for why in (InputError("no line accepted"), ValueError("a half-written trace"), FileNotFoundError("not yet")):
        monkeypatch.setattr(le, "_pass_run", lambda final, why=why: (_ for _ in ()).throw(why))
        assert le.update() is None
    monkeypatch.setattr(le, "_pass_run", lambda final: (None, False))
    assert le.update() is None
    monkeypatch.setattr(le, "_pass_run", lambda final: (_ for _ in ()).throw(TypeError("a bug")))
    with pytest.raises(TypeError, match="a bug"):
        le.update()


def test_a_live_session_records_the_run_that_ingest_and_replay_make_of_its_capture(capture, tmp_path):
    """``LiveSession`` on a scripted source and clock (no sockets, no sleeps): the
    Run it returns is, stream for stream, ingest + replay of the capture it wrote,
    with the alarms in the events; the status line shows the settled estimates."""
    import pandas as pd

    from dpreplay.config import control_settings, replay_settings
    from dpreplay.ingest import ingest_files
    from dpreplay.live import LiveSession, status_text
    from dpreplay.replay import replay

    rig = load_rig(str(capture / "sk.rig.toml"))
    est, model = replay_settings()
    lines = (capture / "sk.log").read_bytes().splitlines(keepends=True)
    clock = ScriptedClock()

    def pieces():  # 10 lines a second of host time, the clock moved by the source itself
        for k in range(0, len(lines), 10):
            clock.t += 1.0
            yield b"".join(lines[k:k + 10])

    path = str(tmp_path / "s.capture.log")
    statuses = []
    session = LiveSession(pieces(), path, rig, est, model, control_settings(), clock=clock)
    res = session.record(on_status=statuses.append)
    again = replay(ingest_files([path], rig), est, model, control=control_settings())
    assert set(res.run.streams) == set(again.streams)
    for name in again.streams:
        pd.testing.assert_frame_equal(res.run.streams[name], again.streams[name], check_exact=True)
    assert res.done["lines"] == len(lines) and res.notes == []
    last = session.estimates.latest  # the last pass's settled estimates, as the status line shows them
    assert statuses and last is not None
    text = status_text(statuses[-1], last)
    assert text.startswith(statuses[-1].line()) and f"N {last['N']:.2f}" in text and "DVL " in text
    assert status_text(statuses[-1], None) == statuses[-1].line()  # nothing settled yet: the stream's figures only
