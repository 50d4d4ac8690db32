"""``dpreplay live`` and ``dpreplay play``: a navigation stream as it arrives,
recorded crash-safe, watched, estimated step by step, and turned into a Run when
it ends.

Bytes come from a serial port (pyserial), a TCP connection (a serial-to-Ethernet
server, as ROV umbilicals use), UDP datagrams or a file another logger is still
writing. They arrive in arbitrary pieces, read by a ``Reader`` that does nothing
but read, stamp on arrival and append (a process of its own for a ``Source``,
``ProcessReader``). A binary PD0 stream (told from text by
its first checksum-valid ensemble, ``looks_binary``) goes to the capture byte for
byte and through the incremental scanner of ``ingest`` (``Pd0Scanner``). Of a text
stream ``Lines`` cuts the lines: every complete line is appended to the capture
as the logger would write it (``<unix seconds> <sentence>``, host time at arrival
unless the line carries its own stamp; ``host_clock``: it never goes back),
flushed at once and synced to disk at least once a second, so a kill -9 loses at
most the last second. While it runs, ``status`` parses the last minute of the
capture with the ingest parser (accepted and rejected lines, bottom lock, the
time since each signal's last valid sample) and ``LiveEstimates`` steps the
estimators of ``replay`` on over the settled samples. When the stream ends the
capture is ingested and replayed: the recorded Run is ``dpreplay ingest`` +
``replay`` of the capture, with the same rejections and reasons."""

from __future__ import annotations

import gc
import logging
import os
import queue
import re
import socket
import threading
import time
from dataclasses import dataclass, field

from dpreplay.errors import DpreplayError, UsageError

# numpy, pandas and the rest of dpreplay are imported inside the functions that need them: the reader
# process (``ProcessReader``, spawned) imports this module and must be stamping at once; this module
# alone imports in 0.09 s, with ingest, replay and the estimators 1.1 s (2-core machine).

_STAMP = re.compile(rb"^\s*[0-9]+(\.[0-9]*)?\s")  # a logger's leading unix-seconds stamp
SYNC_EVERY_S = 1.0  # the capture is synced to disk at least this often: a crash loses at most this much


class Lines:
    """Bytes in arbitrary pieces -> complete lines (without the line end); the
    unterminated rest waits for the next piece.

    Framing resynchronises on ``$`` as well as on line ends: a sentence starts
    with ``$``, so a ``$`` inside a line (after its logger stamp, if it has one)
    starts a new line. Garbage that arrived without a line end before a sentence
    is then a line of its own (rejected by ingest) and costs the sentence
    nothing; two sentences glued by a lost line end are both kept. The pieces cut
    from a stamped line keep its stamp."""

    def __init__(self):
        self._rest = b""

    def feed(self, chunk: bytes) -> list[bytes]:
        data = self._rest + chunk
        parts = data.split(b"\n")
        self._rest = parts.pop()
        out: list = []
        for p in parts:
            out.extend(resync(p[:-1] if p.endswith(b"\r") else p))
        return out

    def rest(self) -> bytes:
        """What is left when the stream ends: a line without its end (ingest calls it truncated)."""
        out, self._rest = self._rest, b""
        return out


def resync(line: bytes) -> list[bytes]:
    """A line cut before each ``$`` that does not start it (after its logger stamp):
    what came before a sentence is its own line; every piece keeps the stamp."""
    m = _STAMP.match(line)
    stamp, body = (line[:m.end()], line[m.end():]) if m else (b"", line)
    cut = body.find(b"$", 1)
    if cut < 0:
        return [line]
    pieces, start = [], 0
    while cut >= 0:
        pieces.append(body[start:cut])
        start, cut = cut, body.find(b"$", cut + 1)
    pieces.append(body[start:])
    return [stamp + p for p in pieces if p.strip()]


def stamped(line: bytes, t_unix: float) -> bytes:
    """The line as a logger writes it: its own stamp kept, else the host's arrival time."""
    return line if _STAMP.match(line) else b"%.3f %s" % (t_unix, line)


class Capture:
    """The raw capture file: lines appended as they arrive, flushed at once, synced
    to disk at least every ``SYNC_EVERY_S`` by a thread of its own (an fsync can
    take milliseconds; the reader that appends must not wait for it). Opened for
    append: a restarted ``live`` continues the same capture."""

    def __init__(self, path: str):
        self.path = path
        self._fh = open(path, "ab", buffering=0)
        self._synced = time.monotonic()
        self.lines = 0
        self.bytes = 0
        self._due = threading.Event()
        self._closing = False
        self._syncer = threading.Thread(target=self._sync_loop, name="dpreplay-capture-sync", daemon=True)
        self._syncer.start()

    def _sync_loop(self) -> None:
        while True:
            self._due.wait()
            self._due.clear()
            if self._closing:
                return
            try:
                os.fsync(self._fh.fileno())
            except (OSError, ValueError):  # closed under it: close() syncs itself
                return

    def add(self, lines: list[bytes], t_unix: float) -> list[bytes]:
        """Append the lines as the logger writes them; returns them so written (stamped)."""
        if not lines:
            return []
        out = [stamped(ln, t_unix) for ln in lines]
        data = b"".join(ln + b"\n" for ln in out)
        self._fh.write(data)
        self.lines += len(lines)
        self.bytes += len(data)
        self._sync_if_due()
        return out

    def add_raw(self, data: bytes, records: int) -> None:
        """Append bytes as they arrived (a binary PD0 stream: the capture is the
        stream itself); ``records``: the complete ensembles among them so far."""
        if data:
            self._fh.write(data)
            self.bytes += len(data)
        self.lines += records
        self._sync_if_due()

    def _sync_if_due(self) -> None:
        now = time.monotonic()
        if now - self._synced >= SYNC_EVERY_S:
            self._synced = now
            self._due.set()

    def add_unterminated(self, rest: bytes, t_unix: float) -> None:
        """The last piece of a stream that ended inside a line, written without a line end."""
        if rest:
            data = stamped(rest, t_unix)
            self._fh.write(data)
            self.bytes += len(data)

    def close(self) -> None:
        if self._fh.closed:
            return
        self._closing = True
        self._due.set()
        self._syncer.join()
        os.fsync(self._fh.fileno())
        self._fh.close()


# ------------------------------------------------------------------ sources

def tcp_source(host: str, port: int, timeout_s: float = 10.0, chunk: int = 4096):
    """Bytes from a TCP server until it closes the connection."""
    with socket.create_connection((host, port), timeout=timeout_s) as s:
        s.settimeout(0.5)
        while True:
            try:
                data = s.recv(chunk)
            except socket.timeout:
                yield b""  # nothing for a while: the caller's clock still runs (status, --duration)
                continue
            if not data:
                return
            yield data


def udp_source(port: int, host: str = "127.0.0.1", chunk: int = 65535):
    """Datagrams on a UDP port (each may hold one or several lines) at ``host``
    (loopback unless told; "0.0.0.0" every interface); never ends by itself."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, port))
        s.settimeout(0.5)
        while True:
            try:
                yield s.recv(chunk)
            except socket.timeout:
                yield b""


def follow_source(path: str, poll_s: float = 0.1, idle_end_s: float | None = None, chunk: int = 1 << 16):
    """Bytes a logger appends to ``path`` (from its start); ends after ``idle_end_s``
    without growth (never when None)."""
    with open(path, "rb") as fh:
        idle = 0.0
        while True:
            data = fh.read(chunk)
            if data:
                idle = 0.0
                yield data
                continue
            if idle_end_s is not None and idle >= idle_end_s:
                return
            time.sleep(poll_s)
            idle += poll_s
            yield b""


SERIAL_WAIT_S = 0.05  # a serial read returns after this long without a byte (the caller's clock runs on)


def serial_source(device: str, baud: int = 115200, wait_s: float = SERIAL_WAIT_S):
    """Bytes from a serial port (pyserial) as they come: one byte waited for (up to
    ``wait_s``), then whatever is waiting behind it (``in_waiting``), so a line is
    handed on when its last byte is in, not when a buffer fills or a timeout runs
    out; ends when the port goes away."""
    import serial

    with serial.Serial(device, baud, timeout=wait_s) as port:
        while True:
            try:
                data = port.read(1)
                if data and port.in_waiting:
                    data += port.read(port.in_waiting)
            except serial.SerialException:
                return
            yield data


# ------------------------------------------------------------------ watching

@dataclass
class Status:
    t_host: float
    lines: int
    window_s: float
    accepted: int = 0
    rejected: int = 0
    rejected_by_reason: dict = field(default_factory=dict)
    bottom_lock_share: float | None = None
    since_valid_s: dict = field(default_factory=dict)  # signal -> seconds since its last valid sample (host clock)
    unit: str = "lines"  # what the stream is counted in (PD0: records)

    def line(self) -> str:
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected_by_reason.items())) or "none"
        bl = "n/a" if self.bottom_lock_share is None else f"{100 * self.bottom_lock_share:.0f}%"
        stale = [f"{k} {v:.0f} s" for k, v in sorted(self.since_valid_s.items()) if v > 2.0]
        return (f"{self.lines} {self.unit}; last {self.window_s:.0f} s: {self.accepted} accepted, {self.rejected} rejected "
                f"({rej}); bottom lock {bl}" + (f"; no valid {', '.join(stale)}" if stale else ""))


WATCHED = ("psi", "depth", "u_bt", "v_bt", "altitude")


OWN_TIME_S = 3600.0  # stamps this far behind the host clock are the stream's own time, not arrival


def status(tail: bytes, rig, now_unix: float, lines: int, window_s: float) -> Status:
    """The last ``window_s`` of the capture (``tail``: its bytes) through the ingest parser."""
    st = Status(now_unix, lines, window_s)
    res = parse_lines(tail.splitlines(), rig) if tail else None
    return judged(res, st) if res is not None else st


class StatusWindow:
    """``status`` of a text stream's last ``window_s``, each line parsed once: at the
    first status after it came, with the sentence formats found on the first
    lines that tell (``detect``), its verdict (accepted: its time, bottom lock
    and which watched signals it holds; rejected: the reason) kept with its
    arrival. A status costs the lines new since the last, not the minute (60,000
    lines at 1 kHz, ~200 ms in which the loop did nothing else)."""

    def __init__(self, rig, window_s: float):
        from collections import deque

        self.rig, self.window_s = rig, window_s
        self.specs = None
        self.pending: list = []  # (arrival, stamped line) not parsed yet
        self.parts = deque()  # one per parse: arrays of its lines' verdicts (``_part``)

    def add(self, arrived) -> None:
        """Lines as they came: (host time, stamped line) pairs."""
        self.pending.extend(arrived)

    def _part(self, pairs: list):
        from dataclasses import replace

        import numpy as np
        import pandas as pd

        from dpreplay.ingest import detect
        from dpreplay.parsers.togsnav import parse_togsnav

        data = b"\n".join(ln for _, ln in pairs) + b"\n"
        if self.specs is None:
            det = detect("<live>", data, self.rig)
            if det.kind != "togsnav" or not det.specs:
                return None  # kept until lines tell (a window of garbage alone counts nothing, as ``status``)
            self.specs = det.specs
        res = parse_togsnav(data, self.specs, "<live>", replace(self.rig.togsnav, latitude_deg=self.rig.latitude_deg))
        arrival = np.array([a for a, _ in pairs], float)
        df, rej = res.table, res.rejections
        rows = df["line"].to_numpy(np.int64) - 1
        t0 = pd.Timestamp(res.start_time_utc).timestamp() if res.start_time_utc and len(df) else 0.0
        return {"arrival": arrival[rows], "t": t0 + df["t"].to_numpy(float),
                "lock": df["bottom_lock"].to_numpy(bool) if "bottom_lock" in df else None,
                "valid": {c: np.isfinite(df[c].to_numpy(float)) for c in WATCHED if c in df},
                "rej_arrival": arrival[rej["position"].to_numpy(np.int64) - 1],
                "reason": np.array(rej["reason"].tolist(), dtype=object), "last": float(arrival.max())}

    def status(self, now_unix: float, lines: int) -> Status:
        """The figures of the lines that came at or after ``now_unix - window_s``."""
        from collections import Counter

        import numpy as np

        if self.pending:
            part = self._part(self.pending)
            if part is not None:
                self.parts.append(part)
                self.pending = []
        cut = now_unix - self.window_s
        self.pending = [x for x in self.pending if x[0] >= cut]  # not told yet: kept for the window only
        while self.parts and self.parts[0]["last"] < cut:
            self.parts.popleft()
        st = Status(now_unix, lines, self.window_s)
        if not self.parts:
            return st
        ps = list(self.parts)
        keep = [p["arrival"] >= cut for p in ps]
        rkeep = [p["rej_arrival"] >= cut for p in ps]
        st.accepted = int(sum(k.sum() for k in keep))
        reasons = [r for p, k in zip(ps, rkeep) for r in p["reason"][k]]
        st.rejected = len(reasons)
        st.rejected_by_reason = dict(Counter(reasons))
        t = np.concatenate([p["t"][k] for p, k in zip(ps, keep)])
        if not len(t):
            return st
        if ps[-1]["lock"] is not None:
            st.bottom_lock_share = float(np.mean(np.concatenate([p["lock"][k] for p, k in zip(ps, keep)])))
        since_valid(st, t, {c: np.concatenate([p["valid"][c][k] for p, k in zip(ps, keep)]) for c in ps[-1]["valid"]})
        return st


def status_records(records: list, rig, now_unix: float, ensembles: int, window_s: float) -> Status:
    """The last ``window_s`` of a PD0 stream (its records) through the ingest decoder."""
    st = Status(now_unix, ensembles, window_s)
    res = parse_records(records, rig)
    return judged(res, st) if res is not None else st


def judged(res, st: Status) -> Status:
    """``st`` filled from a ParseResult of the last window (TOGSNAV lines or PD0 ensembles)."""
    import numpy as np

    s = res.stats
    st.unit = s.get("unit", "lines")
    st.accepted = int(s.get(f"{st.unit}_accepted", 0))  # lines, or PD0 records
    st.rejected = int(sum(s.get("rejected_by_reason", {}).values()))
    st.rejected_by_reason = dict(s.get("rejected_by_reason", {}))
    df = res.table
    t = None
    if len(df) and res.start_time_utc:
        import pandas as pd

        t = pd.Timestamp(res.start_time_utc).timestamp() + df["t"].to_numpy(float)
    if "bottom_lock" in df and len(df):
        st.bottom_lock_share = float(np.mean(df["bottom_lock"].to_numpy(bool)))
    if t is not None:
        since_valid(st, t, {c: np.isfinite(df[c].to_numpy(float)) for c in WATCHED if c in df})
    return st


def since_valid(st: Status, t, valid: dict) -> None:
    """``st.since_valid_s`` from the window's samples (``t``: their unix times, in
    order; ``valid``: signal -> where it was valid): seconds on the host clock,
    unless the lines carry stamps of another time (an old capture followed or
    played): then from the stream's own newest sample (its silence on the host
    clock is the no_data alarm). A signal never valid in the window: the window."""
    ref = st.t_host if st.t_host - t[-1] < OWN_TIME_S else t[-1]
    for c, ok in valid.items():
        st.since_valid_s[c] = float(ref - t[ok][-1]) if ok.any() else st.window_s


@dataclass
class Alarms:
    """Alarm conditions of a live stream, raised when they start and cleared when
    they end (each an event ``(t_unix, kind, detail)``):

    - ``no_data``: no line for ``no_data_s``;
    - ``no_valid_<signal>``: heading, depth or bottom track without a valid sample
      for ``stale_s`` while lines still arrive (a frozen or dead sensor, lost bottom);
    - ``rejections``: rejected lines (garbage, a device reset's chatter) among the
      last ``window_s`` of lines;

    and from the estimators' latest pass (``update_filters``):

    - ``dvl_unsuitable``: the DVL logic (Figure 5.3) calls the DVL unsuitable;
    - ``gated_<group>``: a measurement group (bottom track, water track, depth,
      altitude) rejected by its chi-square gate for more than ``gated_s``;
    - ``frozen_<signal>``: the signal checks (thesis 2.4) find it frozen at the
      last settled sample;
    - ``wild_<signal>``: ``wild_n`` or more wild points in the last minute."""

    no_data_s: float = 5.0
    stale_s: float = 10.0
    gated_s: float = 5.0
    wild_n: int = 5
    signals: tuple = ("psi", "depth", "u_bt")
    active: dict = field(default_factory=dict)  # kind -> t raised

    def _changes(self, now: float, cond: dict) -> list[tuple[float, str, str]]:
        events = []
        for kind, (on, detail) in cond.items():
            if on and kind not in self.active:
                self.active[kind] = now
                events.append((now, kind, f"raised: {detail}"))
            elif not on and kind in self.active:
                events.append((now, kind, f"cleared after {now - self.active.pop(kind):.1f} s"))
        return events

    def update_filters(self, now: float, latest: dict) -> list[tuple[float, str, str]]:
        """Alarms from ``LiveEstimates.latest`` (nothing before its first pass)."""
        from dpreplay.estimators.lock import STATE_NAMES, UNSUITABLE

        if not latest:
            return []
        state = latest.get("dvl_state")
        cond = {"dvl_unsuitable": (state == UNSUITABLE, f"DVL logic: {STATE_NAMES[state] if state is not None else '?'}")}
        for g, s in latest.get("gated_s", {}).items():
            cond[f"gated_{g}"] = (s > self.gated_s, f"{g}: rejected by its gate for {s:.1f} s")
        for sig, (frozen, wild) in latest.get("checks", {}).items():
            cond[f"frozen_{sig}"] = (frozen, f"{sig}: frozen (the same value, its unit silent)")
            cond[f"wild_{sig}"] = (wild >= self.wild_n, f"{sig}: {wild} wild points in the last {TAIL_S:.0f} s")
        return self._changes(now, cond)

    def update(self, st: Status, t_last_line: float | None) -> list[tuple[float, str, str]]:
        """Alarms from a status; ``t_last_line``: the host time of the last line, or of
        the start while none has come (a stream is not silent before ``no_data_s``)."""
        now = st.t_host
        silent = t_last_line is None or now - t_last_line > self.no_data_s
        cond = {"no_data": (silent, f"no line for {0 if t_last_line is None else now - t_last_line:.1f} s")}
        for sig in self.signals:
            since = st.since_valid_s.get(sig)
            cond[f"no_valid_{sig}"] = (not silent and since is not None and since > self.stale_s,
                                       f"{sig}: no valid sample for {since or 0:.1f} s")
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(st.rejected_by_reason.items()))
        cond["rejections"] = (st.rejected > 0, f"{st.rejected} rejected lines in the last {st.window_s:.0f} s ({reasons})")
        return self._changes(now, cond)


class HostClock:
    """Unix seconds that never go back: the wall clock at the start, then the
    monotonic clock (a clock set back by NTP mid-dive would stamp lines backwards).
    ``base`` maps the monotonic clock (the same in every process of the machine)
    to UTC, so a reader process stamps on the very same clock."""

    def __init__(self, base: float | None = None):
        self.base = time.time() - time.monotonic() if base is None else base

    def __call__(self) -> float:
        return self.base + time.monotonic()


def host_clock() -> HostClock:
    return HostClock()


@dataclass(frozen=True)
class Source:
    """A source named by how to open it ("tcp", "udp", "serial" or "follow" and the
    arguments of that ``*_source``): picklable, so a reader process can open it."""

    kind: str
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)

    def open(self):
        opener = {"tcp": tcp_source, "udp": udp_source, "serial": serial_source, "follow": follow_source}[self.kind]
        return opener(*self.args, **self.kwargs)


class _Pipe:
    """The reader process's items, sent with the capture's counts (and the stream's
    kind) by a thread of their own: a parent busy for a while fills the pipe, and
    it is that thread, not the reader, that waits."""

    def __init__(self, conn, capture: Capture, reader_kind):
        self.conn, self.capture, self.kind = conn, capture, reader_kind
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._send, name="dpreplay-reader-pipe", daemon=True)
        self._thread.start()

    def put(self, item) -> None:
        kind, t, got = item
        if isinstance(got, BaseException):
            try:  # an exception travels if it pickles (OSError does); else its text
                import pickle

                pickle.dumps(got)
            except Exception:  # noqa: BLE001 - whatever it is, it must not lose the end
                got = OSError(str(got))
        self._q.put((kind, t, got, self.capture.lines, self.capture.bytes, self.kind()))

    def _send(self) -> None:
        while True:
            item = self._q.get()
            try:
                self.conn.send(item)
            except (OSError, ValueError):  # the parent is gone
                return
            if item[0] == "end":
                return

    def join(self) -> None:
        self._thread.join()


def _while_parent(pieces, parent: int):
    """The pieces while the process that started this one lives (a kill -9 of
    ``live`` does not leave its reader behind)."""
    for piece in pieces:
        yield piece
        if os.getppid() != parent:
            return


def _reader_process(source: Source, path: str, base: float, parent: int, conn, stop) -> None:
    """A ``Reader`` in a process of its own: no computation in ``live`` can hold it up."""
    cap = Capture(path)
    holder: list = []
    pipe = _Pipe(conn, cap, lambda: holder[0].kind)
    reader = Reader(_while_parent(source.open(), parent), cap, HostClock(base), items=pipe, stop_event=stop)
    holder.append(reader)
    try:
        reader._run()
    finally:
        pipe.join()
        cap.close()
        conn.close()


class ProcessReader:
    """``Reader`` run in a child process (spawned): it reads, stamps on the same
    clock (the parent's ``HostClock.base`` on the machine's monotonic clock) and
    appends to the capture, and sends the items over a pipe. Used for a ``Source``
    (what ``dpreplay live`` opens): the estimators' numpy and pandas calls hold
    the interpreter's lock for up to half a second at 1 kHz, which a reader
    thread must wait out; a process does not."""

    def __init__(self, source: Source, capture: Capture, base: float | None):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.capture = capture
        self._recv, send = ctx.Pipe(duplex=False)
        self._stop = ctx.Event()
        base = HostClock().base if base is None else base
        self._proc = ctx.Process(target=_reader_process, args=(source, capture.path, base, os.getpid(), send, self._stop),
                                 name="dpreplay-reader", daemon=True)
        self._send = send
        self._clock = HostClock(base)
        self.kind = None

    def start(self) -> "ProcessReader":
        self._proc.start()
        self._send.close()  # the child's end: EOF here when the child is gone
        return self

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout_s: float | None = 10.0) -> None:
        self._proc.join(timeout_s)

    def get(self, timeout: float):
        if not self._recv.poll(timeout):
            raise queue.Empty
        try:
            kind, t, got, lines, nbytes, k = self._recv.recv()
        except EOFError:  # the child died without its "end"
            return "end", self._clock(), OSError("the reader process ended without a word")
        self.capture.lines, self.capture.bytes, self.kind = lines, nbytes, k
        return kind, t, got


class Reader:
    """The source read on a thread of its own that does nothing but read, stamp and
    append: each piece is stamped with ``clock()`` the moment it is read (a line at
    the arrival of the piece that ends it, a PD0 ensemble at that of its last
    byte), cut into lines (or ensembles) and appended to the capture, then handed
    to the consumer as ``(kind, t, items)``: "lines" (the lines as written),
    "records" (PD0 scanner records), "tick" (the source said nothing for a while)
    and finally "end" (with the exception that ended it, if any). Whatever the
    consumer does (status, estimators, publishing) cannot delay a stamp.

    ``stop()`` asks it to finish at its next piece (a source yields at least
    every half second); what it read until then is in the capture."""

    def __init__(self, source, capture: Capture, clock, items=None, stop_event=None):
        self.source, self.capture, self.clock = source, capture, clock
        self.items = items if items is not None else queue.SimpleQueue()  # anything with put(); get() for the consumer
        self.kind = None  # True: PD0 ensembles, False: text lines, None: not known yet
        self._stop = stop_event if stop_event is not None else threading.Event()
        self._thread = threading.Thread(target=self._run, name="dpreplay-reader", daemon=True)

    def start(self) -> "Reader":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout_s: float | None = None) -> None:
        self._thread.join(timeout_s)

    def get(self, timeout: float):
        """The next item, or ``queue.Empty`` after ``timeout`` seconds without one."""
        return self.items.get(timeout=timeout)

    def _take(self, now: float, chunk: bytes, lines: "Lines", pd0) -> None:
        """One piece, read at ``now``: appended and handed on."""
        if pd0 is not None:  # the capture is the stream itself; the records are its ensembles and rejects
            from dpreplay.parsers.pd0 import Ensemble  # imported with the scanner: a text reader stays light

            recs = pd0.feed(chunk) if chunk else []
            self.capture.add_raw(chunk, sum(isinstance(r, Ensemble) for r in recs))
            self.items.put(("records", now, recs) if recs else ("tick", now, None))
        else:
            written = self.capture.add(lines.feed(chunk), now) if chunk else []
            self.items.put(("lines", now, written) if written else ("tick", now, None))

    def _run(self) -> None:
        lines, pd0, error = Lines(), None, None
        held: list = []  # (arrival, piece) until the stream's kind is known: each keeps its own arrival
        try:
            for chunk in self.source:
                now = self.clock()
                if self.kind is None and chunk:
                    held.append((now, chunk))
                    self.kind = looks_binary(b"".join(c for _, c in held))
                    if self.kind is None:
                        self.items.put(("tick", now, None))
                        continue
                    if self.kind:
                        from dpreplay.parsers.pd0 import Pd0Scanner

                        pd0 = Pd0Scanner()
                    for at, piece in held:
                        self._take(at, piece, lines, pd0)
                    held = []
                else:
                    self._take(now, chunk, lines, pd0)
                if self._stop.is_set():
                    break
        except Exception as e:  # noqa: BLE001 - the consumer raises it (a lost port, a refused connection)
            error = e
        now = self.clock()
        for at, piece in held:  # too little to tell: lines
            self._take(at, piece, lines, None)
        if pd0 is not None:
            from dpreplay.parsers.pd0 import Ensemble

            recs = pd0.close()
            self.capture.add_raw(b"", sum(isinstance(r, Ensemble) for r in recs))
            if recs:
                self.items.put(("records", now, recs))
        else:
            self.capture.add_unterminated(lines.rest(), now)
        self.items.put(("end", now, error))


def run_live(source, capture: Capture, rig=None, duration_s: float | None = None, on_status=None,
             status_every_s: float = 1.0, window_s: float = 60.0, stop=None, publisher=None, alarms=None,
             on_alarm=None, estimates: LiveEstimates | None = None, on_estimates=None, clock=None) -> dict:
    """Read ``source`` (an iterator of byte pieces) into ``capture`` until it ends,
    ``duration_s`` passes or ``stop()`` says so; ``on_status(Status)`` about every
    ``status_every_s`` (the last ``window_s`` of the capture parsed); the new
    lines' samples to ``publisher`` (a ``FoxglovePublisher``) at the same pace;
    ``alarms`` (an ``Alarms``) judged on each status, its events to ``on_alarm``
    and in the result's ``events``; ``estimates`` (a ``LiveEstimates``) run when
    due, their settled rows to ``publisher`` and ``on_estimates``. ``source``: a
    ``Source`` (read by a ``ProcessReader``) or any iterator of byte pieces (read
    by a ``Reader`` thread). ``clock``: host seconds that never go back (default
    ``host_clock()``); the reader stamps the lines with it at their arrival, and
    this loop runs on those stamps (status, alarms, ``duration_s``), on the clock
    only while nothing arrives (a test gives a scripted one: the result is then
    the same on any machine)."""
    from collections import deque

    from dpreplay.parsers.pd0 import Ensemble

    recent: deque = deque()  # (host time, PD0 record) of the last window
    # a text stream's status: each line parsed once (only where a status is asked for: it keeps the lines till then)
    text_window = StatusWindow(rig, window_s) if rig is not None and (on_status or alarms is not None) else None
    fresh: list = []  # stamped lines not yet published
    events: list = []
    t_last_line = None
    clock = clock or host_clock()
    t0 = clock()
    next_status = t0 + status_every_s
    if isinstance(source, Source):
        reader = ProcessReader(source, capture, getattr(clock, "base", None)).start()
    else:
        reader = Reader(source, capture, clock).start()

    def raised(ev):  # an alarm raised or cleared: kept, told, and shown in the viewers
        events.append(ev)
        if on_alarm:
            on_alarm(ev)
        if publisher is not None and hasattr(publisher, "alarm"):
            publisher.alarm(ev)
    error, stopping, now, pending = None, False, t0, False
    gc.freeze()  # what lives already (modules, compiled kernels) stays out of the collector's passes: a full
    try:  # collection costs what the stream made since, not the 100+ ms that delayed a pass as long
        while True:
            wait = min(status_every_s, estimates.wait_s()) if pending else status_every_s
            try:  # rows waiting for a pass not due yet: woken when it is, not at the next line
                what, now, got = reader.get(timeout=wait)
            except queue.Empty:
                what, now, got = "tick", max(now, clock()), None
            if what == "end":
                error = got
                break
            pd0 = reader.kind is True
            written = got if what in ("lines", "records") else []
            if what == "lines" or (what == "records" and any(isinstance(r, Ensemble) for r in written)):
                t_last_line = now
            if pd0:
                recent.extend((now, ln) for ln in written)
            elif text_window is not None:
                text_window.add([(now, ln) for ln in written])
            if publisher is not None:
                fresh.extend(written)
            while recent and recent[0][0] < now - window_s:
                recent.popleft()
            if rig is not None and now >= next_status:
                if on_status or alarms is not None:
                    if pd0:
                        st = status_records([r for _, r in recent], rig, now, capture.lines, window_s)
                    else:
                        st = text_window.status(now, capture.lines)
                    if on_status:
                        on_status(st)
                    since = t_last_line if t_last_line is not None else t0
                    for ev in alarms.update(st, since) if alarms is not None else []:
                        raised(ev)
                for c, backlog in publisher.slow_clients() if hasattr(publisher, "slow_clients") else []:
                    raised((now, "foxglove_dropped", f"raised: Foxglove client {c} is too slow: its outbox of "
                                                     f"{backlog} messages filled and foxglove-sdk dropped messages for "
                                                     "it (the SDK does not say how many); the recording has them all"))
                if publisher is not None and fresh:
                    res = parse_records(fresh, rig) if pd0 else parse_lines(fresh, rig)
                    if res is not None:
                        publisher.publish(res.table, res.flags, res.start_time_utc, "pd0" if pd0 else "togsnav")
                    fresh = []
                next_status = now + status_every_s
            pending = estimates is not None and (pending or bool(written))
            if estimates is not None and (pending or what == "tick") and estimates.due():  # a tick: rows waiting
                pending = False  # for a PLC trace alongside
                _estimated(estimates.update(), publisher, on_estimates)
                for ev in alarms.update_filters(now, estimates.latest) if alarms is not None else []:
                    raised(ev)
            if not stopping and ((duration_s is not None and now - t0 >= duration_s) or (stop and stop())):
                reader.stop()  # it finishes at its next piece; what it read until then is handed on
                stopping = True
    finally:
        gc.unfreeze()
    reader.join()
    capture.close()
    if error is not None:
        raise error
    if estimates is not None:
        _estimated(estimates.update(final=True), publisher, on_estimates)
    return {"lines": capture.lines, "unit": "records" if reader.kind is True else "lines", "bytes": capture.bytes,
            "seconds": now - t0, "events": events}


def _estimated(got, publisher, on_estimates) -> None:
    if got is None:
        return
    from dpreplay.estimators.stack import innovation_flags

    start, est, inn, lock = got
    if publisher is not None:
        publisher.publish(est, None, start, "estimates")
        publisher.publish(inn, innovation_flags(inn), start, "innovations")  # the recording's why codes
        publisher.publish(lock, None, start, "dvl_lock")
    if on_estimates:
        on_estimates(start, est, inn, lock)


def with_alarm_events(run, events):
    """The Run with the live alarm events (host time) in its events table (stream
    ``live``, time from the Run's start)."""
    import pandas as pd

    from dataclasses import replace

    start = run.meta.get("start_time_utc")
    if not events or not start:
        return run
    t0 = pd.Timestamp(start).timestamp()
    ev = pd.DataFrame([(t - t0, "live", kind, detail) for t, kind, detail in events], columns=["t", "stream", "kind", "detail"])
    allev = pd.concat([run.events, ev], ignore_index=True).sort_values("t", kind="stable").reset_index(drop=True)
    return replace(run, events=allev)


# ------------------------------------------------------------------ play

def _delay(t: float | None, prev: float | None, speed: float, rate_hz: float) -> float:
    """The wait before a record stamped ``t`` after one stamped ``prev``: their
    interval divided by ``speed``, else (no stamp, a jump back or of an hour or
    more) one nominal period; nothing before the first."""
    if t is not None and prev is not None and 0 <= t - prev < 3600:
        return (t - prev) / speed
    return 0.0 if prev is None else 1.0 / (rate_hz * speed)


def paced(data: bytes, speed: float = 1.0, rate_hz: float = 10.0):
    """(delay before it, sentence) per line of a capture: logger stamps removed and
    kept as the pace (divided by ``speed``), else one line per 1 / rate_hz."""
    prev = None
    for raw in data.split(b"\n"):
        if not raw.strip():
            continue
        m = _STAMP.match(raw)
        if m:
            try:
                t = float(raw[:m.end()].strip())
            except ValueError:
                t = None
            line = raw[m.end():]
        else:
            t, line = None, raw
        delay = _delay(t, prev, speed, rate_hz)
        prev = t if t is not None else (prev or 0.0)
        yield delay, line + b"\r\n"


def paced_pd0(data: bytes, speed: float = 1.0, rate_hz: float = 10.0):
    """(delay before it, bytes) per record of a PD0 capture: each ensemble at the pace
    of its own clock (the variable leader's time, divided by ``speed``; else one per
    1 / rate_hz), bytes that are no ensemble (garbage, a damaged one) as they lie
    between them, so a client gets the capture byte for byte."""
    import math

    from dpreplay.parsers.pd0 import Ensemble, decode_ensemble, scan

    prev = None
    for rec in scan(data):
        if not isinstance(rec, Ensemble):
            yield 0.0, data[rec.offset:rec.offset + rec.length]
            continue
        t = (decode_ensemble(rec.data).get("variable") or {}).get("time", math.nan)
        delay = _delay(t if math.isfinite(t) else None, prev, speed, rate_hz)
        prev = t if math.isfinite(t) else prev
        yield delay, rec.data


def serve(data: bytes, host: str = "127.0.0.1", port: int = 0, speed: float = 1.0, rate_hz: float = 10.0,
          loop: bool = False, ready=None, clients: int = 1) -> None:
    """Serve a capture over TCP the way a TOGSNAV (or, for a PD0 capture, the DVL)
    would: one client at a time, the lines (ensembles) at their pace; the
    connection is closed at the end (``loop``: again from the start). ``ready(port)``
    is called once listening."""
    from dpreplay.parsers.pd0 import looks_like_pd0

    pace = paced_pd0 if looks_like_pd0(data) else paced
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as srv:
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((host, port))
        srv.listen(1)
        if ready:
            ready(srv.getsockname()[1])
        for _ in range(clients):
            conn, _addr = srv.accept()
            with conn:
                try:
                    while True:
                        for delay, line in pace(data, speed, rate_hz):
                            if delay > 0:
                                time.sleep(delay)
                            conn.sendall(line)
                        if not loop:
                            break
                except (BrokenPipeError, ConnectionResetError):
                    pass


# ------------------------------------------------------------------ Foxglove

BACKLOG = 1 << 16  # messages foxglove-sdk holds per client before it drops (its default, 1024, dropped estimates)
#: foxglove-sdk's log record when a client's outbox is full and it drops messages for it (it says when, not how many)
OUTBOX_LOGGER = "foxglove.websocket.connected_client.send_lossy"
OUTBOX_FULL = re.compile(r"outbox for client (\S+) full")


class OutboxWatch(logging.Handler):
    """The clients foxglove-sdk dropped messages for, from its own log (the SDK has no
    counter to read: its outbox drops the oldest message past ``BACKLOG`` and logs
    the first drop of a connection). One per process: the SDK's logging is set up
    once (``foxglove.set_log_level``, before any server starts); every publisher
    sees every server's drops."""

    _instance = None

    def __init__(self):
        super().__init__()
        self._readers: list = []
        lg = logging.getLogger(OUTBOX_LOGGER)
        lg.setLevel(logging.INFO)
        lg.propagate = False  # the SDK's chatter stays out of the user's log
        lg.addHandler(self)

    def emit(self, record) -> None:  # on a foxglove-sdk thread, under the handler's lock
        m = OUTBOX_FULL.search(record.getMessage())
        if m:
            for r in self._readers:
                r.append(m.group(1))

    @classmethod
    def get(cls, fg) -> "OutboxWatch":
        if cls._instance is None:
            cls._instance = cls()
            root = logging.getLogger()
            guard = logging.NullHandler()  # set_log_level calls logging.basicConfig: no handler of its own on root
            root.addHandler(guard)
            try:
                fg.set_log_level("INFO")
            finally:
                root.removeHandler(guard)
        return cls._instance

    def reader(self) -> list:
        """A list the client addresses are appended to as their drops are logged."""
        out: list = []
        with self.lock:
            self._readers.append(out)
        return out


def estimator_tables() -> dict:
    """The tables ``live`` hands on once settled (estimates, innovations, dvl_lock),
    without rows: their columns and types."""
    import numpy as np

    from dpreplay.estimators.ekf import NX_H, NX_V, NZ_H, NZ_V, outputs
    from dpreplay.estimators.stack import estimate_table, innovation_table, lock_table

    t = np.zeros(0)
    oh, ov = outputs(0, NX_H, NZ_H, False), outputs(0, NX_V, NZ_V, False)
    return {"estimates": estimate_table(t, oh, ov), "innovations": innovation_table(t, oh, ov),
            "dvl_lock": lock_table(t, np.zeros(0, np.int8))}


class FoxglovePublisher:
    """Samples as they become known, on a Foxglove WebSocket server (foxglove-sdk),
    one channel ``/<stream>`` per stream with the Run file's ``ros1msg`` schema and
    message layout (docs/run-format.md): a Foxglove layout made for the recording
    works live. Every column has its ``why_<column>`` code here, so a channel's
    schema stays the same from sample to sample."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, backlog: int = BACKLOG):
        import foxglove

        self._fg = foxglove
        self._subscribed = threading.Condition()
        self.subscriptions: dict = {}  # topic -> subscriptions made so far (a client's, or several)
        self.unsubscriptions: dict = {}  # topic -> subscriptions ended (a client left or unsubscribed)
        self.backlog = backlog
        self._dropped = OutboxWatch.get(foxglove).reader()
        self._told = 0
        from foxglove.channels import LogChannel

        self.server = foxglove.start_server(name="dpreplay live", host=host, port=port, server_listener=self,
                                            message_backlog_size=backlog)
        self.port = self.server.port
        self._channels: dict = {}  # stream -> (channel, layout)
        self._t0_ns = None
        self._alarms = LogChannel("/alarms")  # advertised at the start: a client connected before the first alarm gets it
        for stream, table in estimator_tables().items():  # so are the estimators' (their layout is known before a row)
            self._channel(stream, table)

    def publish(self, table, flags, start_utc: str | None, stream: str = "togsnav") -> int:
        """Log each row of a table (``t`` in s from ``start_utc``) on ``/<stream>``; returns the rows sent."""
        import numpy as np
        import pandas as pd

        from dpreplay.io.mcapio import payload_dtype

        if not len(table) or not start_utc:
            return 0
        t_abs = pd.Timestamp(start_utc).value + np.round(table["t"].to_numpy(float) * 1e9).astype(np.int64)
        if self._t0_ns is None:
            self._t0_ns = int(t_abs[0])
        channel, layout = self._channel(stream, table)
        rec = np.zeros(len(table), payload_dtype(layout))
        rec["t_ns"] = t_abs - self._t0_ns
        for f, c, _k in layout[1:]:
            if c.startswith("why:"):
                name = c[4:]
                rec[f] = flags[name].to_numpy(np.int8) if flags is not None and name in flags else 0
            elif c in table:
                rec[f] = table[c].to_numpy()
            else:
                rec[f] = np.nan if np.issubdtype(rec[f].dtype, np.floating) else 0
        for k in range(len(rec)):
            channel.log(rec[k].tobytes(), log_time=int(t_abs[k]))
        return len(rec)

    def _channel(self, stream: str, table):
        """(channel, layout) of ``/<stream>``, made at its first table: the Run file's
        schema for the table's columns, each with its ``why_`` code."""
        import numpy as np
        import pandas as pd

        from dpreplay.io.mcapio import schema_text, stream_layout

        if stream not in self._channels:
            cols = [c for c in table.columns if c != "t"]
            layout = stream_layout(table, pd.DataFrame({c: np.zeros(len(table), np.int8) for c in cols}))
            schema = self._fg.Schema(name="dpreplay/" + "".join(p.capitalize() for p in stream.split("_")),
                                     encoding="ros1msg", data=schema_text(layout).encode())
            self._channels[stream] = (self._fg.Channel(f"/{stream}", schema=schema, message_encoding="ros1"), layout)
        return self._channels[stream]

    def on_subscribe(self, client, channel) -> None:  # foxglove.websocket.ServerListener
        with self._subscribed:
            self.subscriptions[channel.topic] = self.subscriptions.get(channel.topic, 0) + 1
            self._subscribed.notify_all()

    def on_unsubscribe(self, client, channel) -> None:  # foxglove.websocket.ServerListener
        with self._subscribed:
            self.unsubscriptions[channel.topic] = self.unsubscriptions.get(channel.topic, 0) + 1
            self._subscribed.notify_all()

    def slow_clients(self) -> list:
        """(address, backlog) of the clients foxglove-sdk began dropping messages for
        since the last call (``OutboxWatch``)."""
        new = self._dropped[self._told:]
        self._told += len(new)
        return [(c, self.backlog) for c in new]

    def wait_subscribed(self, topic: str, count: int = 1, timeout_s: float | None = None) -> bool:
        """Block until ``topic`` has had ``count`` subscriptions (what is logged after
        reaches the subscriber); False if ``timeout_s`` passed first."""
        with self._subscribed:
            return self._subscribed.wait_for(lambda: self.subscriptions.get(topic, 0) >= count, timeout_s)

    def alarm(self, ev) -> None:
        """An alarm event (t_unix, kind, detail) on ``/alarms`` with Foxglove's own Log
        schema (a Log panel lists them): raised as a warning, cleared as info."""
        from foxglove.messages import Log, LogLevel, Timestamp

        t, kind, detail = ev
        ns = int(round(t * 1e9))
        level = LogLevel.Warning if detail.startswith("raised") else LogLevel.Info
        self._alarms.log(Log(timestamp=Timestamp(ns // 10**9, ns % 10**9), level=level, message=f"{kind} {detail}",
                             name="dpreplay live"), log_time=ns)

    def close(self) -> None:
        self.server.stop()


WEB_VIEWER_PORT = 9090  # --rerun-serve: the web viewer's page


class RerunPublisher:
    """The live samples and settled estimates to Rerun, with the blueprint and the
    entities of ``export --rerun`` (``export.rerun.log_tables``), on the time line
    the recording's export has (seconds from the first sample), so a viewer set up
    for the recording shows the live stream alike. ``how``: "spawn" a viewer,
    "connect" to one at ``target`` (a rerun+http URL), "serve" a gRPC server and the
    web viewer (``url`` is printed by the CLI), or "save" to the file ``target``."""

    def __init__(self, how: str = "spawn", target: str | None = None, host: str = "127.0.0.1"):
        import rerun as rr

        from dpreplay.export.rerun import blueprint

        self.rec = rr.RecordingStream("dpreplay-live")
        self.url = None
        bp = blueprint()
        if how == "spawn":
            self.rec.spawn(default_blueprint=bp)
        elif how == "connect":
            self.rec.connect_grpc(target, default_blueprint=bp)
        elif how == "serve":
            self.url = self.rec.serve_grpc(bind_ip=host, default_blueprint=bp)
            rr.serve_web_viewer(bind_ip=host, web_port=WEB_VIEWER_PORT, connect_to=self.url, open_browser=False)
        elif how == "save":
            self.rec.save(target, default_blueprint=bp)
        else:
            raise ValueError(f"unknown Rerun sink {how!r}")
        self._t0 = None
        self._first = True
        self._last: dict = {}
        self._att = None  # (t_abs, phi, theta, psi) of the samples so far: the pose of an estimate

    def publish(self, table, flags, start_utc: str | None, stream: str = "togsnav") -> int:
        """Log the rows of a Run table (``t`` in s from ``start_utc``); returns the rows sent."""
        import numpy as np
        import pandas as pd

        from dpreplay.export.rerun import log_tables

        if not len(table) or not start_utc:
            return 0
        t_abs = pd.Timestamp(start_utc).value / 1e9 + table["t"].to_numpy(float)
        if self._t0 is None:
            self._t0 = float(t_abs[0])
        rows = table.assign(t=t_abs - self._t0)
        nav = None
        if stream == "togsnav":
            nav = rows
            att = np.column_stack([t_abs] + [table[c].to_numpy(float) if c in table else np.zeros(len(table))
                                             for c in ("phi", "theta", "psi")])
            self._att = att if self._att is None else np.vstack([self._att, att])[-36000:]
        elif stream == "estimates" and self._att is not None:  # each estimate's attitude: the sample's own
            k = np.clip(np.searchsorted(self._att[:, 0], t_abs), 0, len(self._att) - 1)
            nav = pd.DataFrame({"t": rows["t"].to_numpy(), "phi": self._att[k, 1], "theta": self._att[k, 2],
                                "psi": self._att[k, 3]})
        parts = {"togsnav": dict(nav=nav), "estimates": dict(pose=nav, est=rows), "dvl_lock": dict(lock=rows),
                 "control": dict(ctl=rows)}.get(stream)
        if parts is None:
            return 0
        log_tables(self.rec, whole=self._first, last=self._last, **parts)
        self._first = False
        return len(rows)

    def alarm(self, ev) -> None:
        """An alarm event (t_unix, kind, detail) as a line of ``/events/alarms`` (the
        blueprint's text-log view), on the time line of the samples."""
        import rerun as rr

        t, kind, detail = ev
        rel = t - self._t0 if self._t0 is not None else 0.0
        level = "WARN" if detail.startswith("raised") else "INFO"
        self.rec.send_columns("/events/alarms", indexes=[rr.TimeColumn("time", duration=[rel])],
                              columns=rr.TextLog.columns(text=[f"{kind} {detail}"], level=[level]))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


class Publishers:
    """Several publishers (Foxglove, Rerun) fed the same tables."""

    def __init__(self, pubs: list):
        self.pubs = pubs

    def publish(self, table, flags, start_utc, stream: str = "togsnav") -> int:
        return max([p.publish(table, flags, start_utc, stream) for p in self.pubs] or [0])

    def alarm(self, ev) -> None:
        for p in self.pubs:
            p.alarm(ev)

    def slow_clients(self) -> list:
        return [c for p in self.pubs for c in (p.slow_clients() if hasattr(p, "slow_clients") else [])]

    def close(self) -> None:
        for p in self.pubs:
            p.close()


ALIGN_MIN_S = 30.0  # with a PLC trace alongside: its clock's lag is fixed from this much navigation, then kept
TAIL_S = 60.0  # the status line's filter figures are over this much of the log
CAUSAL_EVERY_S = 0.0  # causal checks: a pass whenever lines came (and PASS_SHARE times the last one's cost passed)
SUMMARY_S = 0.5  # the last minute's gate figures and check verdicts (status, alarms) are worked out this often
PASS_SHARE = 2.0  # the next pass waits at least this many times the last one's cost (passes take a third of a core at most)
PLC_WAIT_S = 10.0  # rows wait for a PLC trace alongside to pass them, unless it falls this far behind


class LiveEstimates:
    """The estimators of ``replay`` a stretch at a time, every ``every_s`` (1 s; or
    ``PASS_SHARE`` times as long as the last pass took). A pass reads what was written to the
    capture since the last (``CaptureTail``; the whole capture at the end, and for
    a capture read whole) and hands its new rows
    to ``estimators.window.StackStepper``: the checks judge them over the window
    they need, and the DVL logic and both filters step on from where they stopped
    over the samples the checks have settled (those more than ``checks.settle_s``
    older than the newest). Each row is computed once and handed
    on once, and it is the row replay of the recording gives, bit for bit; if the
    capture's history changed under a pass (the whole capture's ingest repairing
    what the pieces did not) the stepper says where (``diverged``) and
    ``closing_notes`` reports it, never hidden.

    What a live stream cannot know later is fixed at the start: whether the filters
    get a force input (a PLC trace alongside whose mapping has tau), and the PLC
    clock's lag, fixed from the first ``ALIGN_MIN_S`` of navigation and kept for the
    recording (``plc_offset_s``); nothing is settled before. A row holds the PLC's
    last values before it, so rows also wait for the trace to pass them (up to
    ``PLC_WAIT_S``: a trace that stops does not stop the estimates, and says so)."""

    def __init__(self, capture_path: str, rig, est, model, every_s: float = 1.0, alongside: tuple = ()):
        """``alongside``: files another logger is writing beside the stream (a PLC
        trace), read as they are at each pass (a file not there yet is skipped)."""
        self.path, self.rig, self.est, self.model, self.every_s = capture_path, rig, est, model, every_s
        self.alongside = tuple(alongside)
        self.next_at = time.monotonic() + every_s
        self.latest: dict = {}
        self.stepper = None
        self.plc_offset_s: float | None = None
        from dpreplay.estimators.checks import settle_s

        self.settle_s = settle_s(est.checks)
        sigs = {m.signal for m in rig.plc.columns.values()} if (self.alongside and rig.plc is not None) else set()
        self.has_tau = ({"tau_X", "tau_Y"} <= sigs, "tau_Z" in sigs)
        self._tail: list = []  # the innovations of the last TAIL_S (and those since, in pieces)
        self._summary_at = -float("inf")  # when the last minute's figures are worked out again
        self._tail_ingest = None  # a TextTail once the capture is known to suit one (False: it does not)
        self.plc_behind_s = 0.0  # the furthest a PLC trace alongside fell behind when rows did not wait for it
        self._t_max = -float("inf")  # the latest stamp given to the stepper

    def due(self) -> bool:
        return time.monotonic() >= self.next_at

    def wait_s(self) -> float:
        """How long until the next pass is due (0: now)."""
        return max(0.0, self.next_at - time.monotonic())

    def run(self):
        """The Run of the capture (and what is alongside) as it is now, with the PLC lag once fixed."""
        from dpreplay.ingest import ingest_files

        return ingest_files([self.path] + present(self.alongside), self.rig, plc_offset_s=self.plc_offset_s)

    def _pass_run(self, final: bool):
        """(Run, grown) a pass works on: without a PLC trace alongside, the rows of the
        capture's text written since the last pass alone (``CaptureTail.read_on``;
        ``grown``: True); with one, the capture read on (with the trace at its
        fixed lag); else (the end, a PD0 or several-sentence capture, a lag not
        fixed yet) ``run()``. The last pass is ``run()`` itself, so the stepper's
        check of the rows given compares the pieces read along the way with the
        whole capture."""
        from dpreplay.ingest import ingest_files

        aligning = bool(self.alongside) and self.plc_offset_s is None
        if final or aligning or self._tail_ingest is False:
            return self.run(), False
        if self._tail_ingest is None:
            self._tail_ingest = CaptureTail.for_capture(self.path, self.rig)
            if not self._tail_ingest:  # read whole: for good (False), or until its first bytes tell (None)
                return self.run(), False
        try:
            if not self.alongside:
                table = self._tail_ingest.read_on(keep=False)  # nothing reads the capture whole until the end
                return (self._tail_ingest.run_of(table) if table is not None else None), True
            run = self._tail_ingest.run()
        except ValueError:  # lines without stamps after all: their times need the whole capture
            self._tail_ingest = False
            return self.run(), False
        plc = present(self.alongside)
        if plc and run is not None:
            side = ingest_files(plc, self.rig, plc_offset_s=self.plc_offset_s)
            run = run.with_stream("plc", side.streams["plc"]) if "plc" in side.streams else run
        return run, False

    def update(self, final: bool = False):
        """(start_utc, settled estimates, their innovations, DVL states) since the last call, or None."""
        import numpy as np
        import pandas as pd

        from dpreplay.estimators.window import StackStepper
        from dpreplay.replay import estimator_columns, estimator_inputs, instrument_of, resolution_of

        t0 = time.monotonic()
        try:
            run, grown = self._pass_run(final)
        except (DpreplayError, ValueError, OSError):  # nothing usable yet (no line accepted, a trace half
            run, grown = None, False  # written): try again later; a programming error is not caught here
        if run is None:
            self.next_at = t0 + self.every_s
            return None
        inputs = estimator_columns(run) if grown else estimator_inputs(run)  # new rows: no table needed
        before = self._t_max if grown else -np.inf  # the new rows go on from the latest stamp given
        tt = np.maximum.accumulate(np.concatenate([[before], np.asarray(inputs["t"], float)]))[1:]
        self._t_max = float(tt[-1]) if len(tt) else self._t_max
        # a trace is expected (--plc): nothing settles before its lag can be found, whether or not its first
        # rows have come yet (a pass that ran before they had settled rows without the trace's tau)
        aligning = bool(self.alongside) and self.plc_offset_s is None and len(tt) and tt[-1] - tt[0] < ALIGN_MIN_S
        if not len(tt) or (aligning and not final):  # the PLC clock's lag is found by cross-correlation:
            self.next_at = t0 + self.every_s  # not from the first seconds
            return None
        if "plc" in run.streams and self.plc_offset_s is None:
            self.plc_offset_s = float(run.meta["stream_meta"]["plc"].get("offset_s", 0.0))
        if self.stepper is None:
            self.stepper = StackStepper(self.est, self.model, resolution_of(run), self.has_tau)
        upto = tt[-1] if final else tt[-1] - self.settle_s
        if "plc" in run.streams and len(run.streams["plc"]) and not final:  # a row holds the PLC's last values
            behind = upto - float(run.streams["plc"]["t"].max())  # before it: wait until they are in
            if behind > PLC_WAIT_S:
                self.plc_behind_s = max(self.plc_behind_s, behind)
            elif behind > 0:
                upto -= behind
        self.stepper.instrument = instrument_of(run)  # facts a later piece gave (a change after stepping shows)
        if grown:  # a pass costs its new rows
            got = self.stepper.extend(inputs, upto)
        else:  # the log so far, compared with what was given before; the last pass steps all, as replay does
            got = self.stepper.advance(inputs, upto, whole=final)
        self.next_at = time.monotonic() + max(self.every_s, PASS_SHARE * (time.monotonic() - t0))
        if got is None:
            return None
        est, inn, lock = got
        self._tail.append(inn)
        self.latest.update({"N": float(est["N_hat"].iloc[-1]), "E": float(est["E_hat"].iloc[-1]),
                            "D": float(est["D_hat"].iloc[-1]), "dvl_state": int(lock["dvl_state"].iloc[-1]),
                            "diverged": self.stepper.diverged})
        now = time.monotonic()
        if final or now >= self._summary_at:  # the last minute's figures: at most every SUMMARY_S, not per pass
            self._summary_at = now + SUMMARY_S
            self._tail = [tail(pd.concat(self._tail, ignore_index=True) if len(self._tail) > 1 else self._tail[0],
                               TAIL_S)]
            self.latest.update({"gated_s": gated_for(self._tail[0]), "sensors": sensor_lines(self._tail[0]),
                                "checks": check_lines(self.stepper.recent)})
        return run.meta.get("start_time_utc"), est, inn, lock

    def closing_notes(self, run) -> list[str]:
        """Where the live estimates may not be replay's of the recording ``run`` (the
        Run ``run()`` gives at the end), each said in a line; none when they are."""
        from dpreplay.estimators.stack import force_seen
        from dpreplay.ingest import ingest_files
        from dpreplay.replay import estimator_inputs

        notes = []
        if self.stepper is not None and self.stepper.diverged is not None:
            t, what = self.stepper.diverged
            at = f" at t={t:.2f} s" if t == t else ""
            notes.append(f"the capture's {what} changed under the live pass{at} (the ingest rewrote its history): "
                         "live estimates from there differ from replay of the recording")
        seen = force_seen(estimator_inputs(run))
        if self.stepper is not None and seen != self.has_tau:
            notes.append(f"the live filters were set up {'with' if self.has_tau[0] else 'without'} a force input and the "
                         f"recording has {'one' if seen[0] else 'none'}: its replay differs from the live estimates")
        if self.plc_behind_s > 0:
            notes.append(f"the PLC trace fell {self.plc_behind_s:.1f} s behind the navigation (more than "
                         f"{PLC_WAIT_S:.0f} s): rows settled without its latest samples may differ from replay")
        if self.plc_offset_s is not None and "plc" in run.streams:
            whole = ingest_files([self.path] + present(self.alongside), self.rig).meta["stream_meta"]["plc"]
            if abs(whole.get("offset_s", 0.0) - self.plc_offset_s) > 1e-6:
                notes.append(f"the PLC clock's lag was fixed at {self.plc_offset_s:.3f} s from the first "
                             f"{ALIGN_MIN_S:.0f} s (kept in the recording); the whole trace gives "
                             f"{whole['offset_s']:.3f} s ({whole.get('aligned_by', '')}): `dpreplay ingest` of the "
                             "capture and trace uses that")
        return notes


class CaptureTail:
    """A capture that grows, ingested a piece at a time: each ``run()`` parses only
    what was written since the last (``_parse``: complete lines, or the ensembles
    the incremental PD0 scanner is sure of) and puts it on the capture's time base
    (integer nanoseconds from its first sample), so a pass does not parse the whole
    dive again. The pieces are what ingest of the whole capture gives as long as
    that makes no decision on the whole (a stamp repaired against its neighbours, a
    PD0 time interpolated across a damaged ensemble); ``LiveEstimates`` checks that
    at the end. ``for_capture`` picks the reader (a capture with several sentence
    types or a pressure tare taken from its first samples is read whole)."""

    stream = ""

    def __init__(self, path: str, rig):
        self.path, self.rig = path, rig
        self.offset = 0
        self.t0_ns: int | None = None
        self.parts: list = []
        self.meta: dict = {}

    @staticmethod
    def for_capture(path: str, rig):
        """The reader of the capture: a ``Pd0Tail`` or ``TextTail``; False for one to
        read whole; None while its first bytes cannot tell (``looks_binary``)."""
        from dpreplay.ingest import detect

        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
        kind = looks_binary(head)
        if kind is None:
            return None
        if kind:
            return Pd0Tail(path, rig)
        det = detect(path, head, rig)
        if det.kind != "togsnav" or len(det.specs) != 1 or rig.togsnav.pressure_tare_auto:
            return False
        return TextTail(path, rig, det.specs)

    def _parse(self, data: bytes):
        """(ParseResult or None, bytes used) of the new bytes."""
        raise NotImplementedError

    def run(self):
        """The Run of the capture so far (None before the first sample)."""
        import pandas as pd

        self.read_on()
        if not self.parts:
            return None
        if len(self.parts) > 1:
            self.parts = [pd.concat(self.parts, ignore_index=True)]
        return self.run_of(self.parts[0])

    def run_of(self, table):
        """A Run of rows of the capture's navigation (its metadata so far)."""
        import pandas as pd

        from dpreplay.run import Run

        return Run({self.stream: table}, {self.stream: pd.DataFrame(index=table.index)}, pd.DataFrame(), (),
                   dict(self.meta))

    def read_on(self, keep: bool = True):
        """The rows parsed from what was written since the last read (kept for ``run``
        unless ``keep`` is False: a pass of a capture without a trace alongside never
        asks for them), or None when there are none."""
        import pandas as pd

        from dpreplay.parsers.base import nanoseconds, seconds

        with open(self.path, "rb") as fh:
            fh.seek(self.offset)
            data = fh.read()
        res, used = self._parse(data)
        self.offset += used
        if res is not None and len(res.table):
            if res.time_source != "timestamp":
                raise ValueError("samples without their time: the whole capture is needed for it")
            start = pd.Timestamp(res.start_time_utc).value
            if self.t0_ns is None:
                self.t0_ns = start
                self.meta = {"start_time_utc": res.start_time_utc,
                             "stream_meta": {self.stream: {"resolution": res.stats.get("resolution", {}),
                                                           **({"instrument": res.stats["instrument"]}
                                                              if res.stats.get("instrument") else {})}}}
            else:  # what the first pieces did not say of the instrument (no bottom-track block yet), as ingest finds it
                _fill_instrument(self.meta["stream_meta"][self.stream], res.stats.get("instrument"))
            table = res.table.drop(columns=[c for c in ("line", "offset") if c in res.table.columns])
            table["t"] = seconds(start - self.t0_ns + nanoseconds(table["t"].to_numpy()))
            if keep:
                self.parts.append(table)
            return table
        return None


def _fill_instrument(meta: dict, inst: dict | None) -> None:
    """Fill the instrument facts ``meta`` does not have yet (``frequency_khz``,
    ``bt_pings``: None until a piece carries them) from a later piece's."""
    if not inst:
        return
    have = meta.setdefault("instrument", {})
    for k, v in inst.items():
        if have.get(k) is None and v is not None:
            have[k] = v


class TextTail(CaptureTail):
    """A TOGSNAV capture read on a line at a time, with the sentence format found at its start."""

    stream = "togsnav"

    def __init__(self, path: str, rig, specs):
        super().__init__(path, rig)
        self.specs = specs

    def _parse(self, data: bytes):
        from dataclasses import replace

        from dpreplay.parsers.togsnav import parse_togsnav

        end = data.rfind(b"\n") + 1
        if not end:
            return None, 0
        return parse_togsnav(data[:end], self.specs, os.path.basename(self.path),
                             replace(self.rig.togsnav, latitude_deg=self.rig.latitude_deg)), end


class Pd0Tail(CaptureTail):
    """A PD0 capture read on an ensemble at a time (the incremental scanner of
    ``ingest``), the last fixed leader carried to ensembles that lack one."""

    stream = "pd0"

    def __init__(self, path: str, rig):
        from dpreplay.parsers.pd0 import Pd0Scanner

        super().__init__(path, rig)
        self.scanner = Pd0Scanner()
        self.fixed: dict = {}

    def _parse(self, data: bytes):
        from dpreplay.parsers.pd0 import records_to_result

        recs = self.scanner.feed(data)
        if not recs:
            return None, len(data)
        res = records_to_result(recs, len(data), os.path.basename(self.path), self.rig.dvl,
                                fixed=self.fixed)
        self.fixed = res.stats.get("fixed_leader_last") or self.fixed
        return res, len(data)


def tail(df, seconds: float):
    """The rows of the last ``seconds`` of a table."""
    t = df["t"].to_numpy(float)
    return df[t >= t[-1] - seconds].reset_index(drop=True) if len(t) else df


def sensor_lines(innovations) -> dict:
    """Per measurement group over the innovations given (the last minute): the share
    its gate rejected and its mean NIS per degree of freedom (None with too few)."""
    from dpreplay.estimators import diagnostics as dg
    from dpreplay.estimators.declare import HORIZONTAL, VERTICAL

    out = {}
    for decl in (HORIZONTAL, VERTICAL):
        for grp in decl.groups:
            flags = innovations[f"gate_{grp.nis_name}"].to_numpy()
            s = dg.measurement_summary(innovations["t"].to_numpy(float), {}, innovations[f"nis_{grp.nis_name}"].to_numpy(float),
                                       len(grp.measurements), flags)
            if s["updates"] or s["gate_rejected"]:
                out[grp.nis_name] = (s["gate_rejected_share"], s.get("nis_mean_per_dof"))
    return out


def check_lines(checks) -> dict:
    """Per checked signal at the last settled sample: whether it is frozen, and its
    wild points over the last ``TAIL_S`` (``checks``: the stepped rows' check codes,
    ``t`` and ``check_<signal>``)."""
    from dpreplay.signals import Invalid

    if checks is None or not len(checks):
        return {}
    t = checks["t"].to_numpy(float)
    recent = t >= t[-1] - TAIL_S
    return {c[6:]: (bool(checks[c].iloc[-1] == Invalid.FROZEN), int((checks[c].to_numpy()[recent] == Invalid.WILD_POINT).sum()))
            for c in checks.columns if c.startswith("check_")}


def sensor_text(sensors: dict) -> str:
    """The status line's part of ``sensor_lines``: ``; gate rejected / NIS: bt 0%/1.02, ...``."""
    pct = lambda x: "n/a" if x is None else f"{100 * x:.0f}%"  # noqa: E731
    num = lambda x: "n/a" if x is None else f"{x:.2f}"  # noqa: E731
    parts = [f"{name} {pct(share)}/{num(nis)}" for name, (share, nis) in sensors.items()]
    return ("; gate rejected / NIS: " + ", ".join(parts)) if parts else ""


def status_text(st, latest: dict | None) -> str:
    """The status line: the stream's last minute (``Status.line``), then the latest
    settled position, DVL state and each measurement group's gate figures."""
    if not latest:
        return st.line()
    from dpreplay.estimators.lock import STATE_NAMES

    return (st.line() + f" | N {latest['N']:.2f} E {latest['E']:.2f} D {latest['D']:.2f} m, "
            f"DVL {STATE_NAMES[latest['dvl_state']]}" + sensor_text(latest["sensors"]))


@dataclass
class LiveResult:
    run: object  # the Run: ingest + replay of the capture, with the live alarms in its events
    done: dict  # what ``run_live`` counted (lines or records, seconds, events, ...)
    notes: list  # where the live estimates and the recording's replay could differ, and why


@dataclass
class LiveSession:
    """One live recording: ``source`` (a ``Source``, read by a ``ProcessReader``, or an
    iterator of byte pieces) read into ``capture_path`` as it arrives, the
    estimators stepped on as the samples settle, and at the end the Run that
    ``ingest`` + ``replay`` make of the capture. ``clock``: host seconds that never
    go back (default ``host_clock()``); a test gives a scripted one."""
    source: object
    capture_path: str
    rig: object  # RigConfig
    est: object  # EstimatorConfig
    model: object  # VehicleModel
    ctrl: object = None  # ControlConfig for the recording's replay
    plc_files: tuple = ()  # PLC traces another logger writes beside the stream (--plc)
    causal: bool = False  # the checks look back only: a sample settles at once
    duration_s: float | None = None
    alarms: object = None  # Alarms (default thresholds when None)
    publisher: object = None  # Publishers (Foxglove, Rerun), or None
    clock: object = None
    applied: dict | None = None  # the configs and --set values, recorded in the Run
    estimates: LiveEstimates = field(init=False)

    def __post_init__(self):
        # causal checks settle a sample at once: a pass as lines come (or twice the last one's cost later)
        self.estimates = LiveEstimates(self.capture_path, self.rig, self.est, self.model,
                                       every_s=CAUSAL_EVERY_S if self.causal else 1.0, alongside=tuple(self.plc_files))

    def record(self, on_status=None, on_alarm=None, stop=None) -> LiveResult:
        """Read until the source ends, ``duration_s`` passes or ``stop()`` says so;
        ``on_status(Status)`` about once a second, ``on_alarm((t, kind, detail))`` as
        alarms are raised and cleared. A source that cannot be read is a
        ``UsageError`` naming the capture, which keeps what arrived."""
        from dpreplay.replay import replay

        cap = Capture(self.capture_path)
        try:
            done = run_live(self.source, cap, self.rig, self.duration_s, on_status, stop=stop, publisher=self.publisher,
                            alarms=self.alarms if self.alarms is not None else Alarms(), on_alarm=on_alarm,
                            estimates=self.estimates, clock=self.clock)
        except (OSError, ConnectionError) as e:
            cap.close()
            raise UsageError(f"the source cannot be read ({e}); what arrived is in {self.capture_path}") from None
        run = self.estimates.run()  # with the PLC lag the live estimates used
        notes = self.estimates.closing_notes(run)
        out = with_alarm_events(replay(run, self.est, self.model, control=self.ctrl, applied=self.applied),
                                done["events"])
        return LiveResult(out, done, notes)


def gated_for(innovations) -> dict:
    """Per measurement group, how long it has been rejected by its gate up to the
    last sample (the trailing run of ``gate_<group>`` = rejected; 0 when the last
    measurement was not rejected)."""
    import numpy as np

    from dpreplay.estimators.ekf import FLAG_NAMES

    rej = FLAG_NAMES.index("rejected")
    t = innovations["t"].to_numpy(float)
    out = {}
    for c in (c for c in innovations.columns if c.startswith("gate_")):
        f = innovations[c].to_numpy()
        seen = np.flatnonzero(f != FLAG_NAMES.index("none"))  # samples where the group was measured
        if not len(seen) or f[seen[-1]] != rej:
            out[c[5:]] = 0.0
            continue
        ok = seen[f[seen] != rej]
        first = seen[np.searchsorted(seen, ok[-1], side="right")] if len(ok) else seen[0]
        out[c[5:]] = float(t[seen[-1]] - t[first])
    return out


def present(paths) -> list[str]:
    """The files of ``paths`` that exist (and hold something) now."""
    return [p for p in paths if os.path.isfile(p) and os.path.getsize(p) > 0]


def looks_binary(head: bytes) -> bool | None:
    """Whether a stream's first bytes are PD0 (True), text (False) or not yet
    known (None: wait for more). PD0 once a checksum-valid ensemble is there;
    text once a first line of 8 or more printable bytes has come with no ensemble
    start (0x7F 0x7F) before it, three lines that are mostly printable, or 8 KiB
    without an ensemble."""
    from dpreplay.parsers.pd0 import looks_like_pd0

    if looks_like_pd0(head):
        return True
    lines = head.split(b"\n")[:-1]
    printable = sum(32 <= c < 127 or c in (9, 13) for c in b"".join(lines)) if lines else 0
    if (len(lines) >= 3 and printable >= 0.9 * max(1, sum(len(x) for x in lines))) or len(head) >= 8192:
        return False
    first = lines[0].rstrip(b"\r") if lines else b""
    if len(first) >= 8 and all(32 <= c < 127 or c == 9 for c in first) and b"\x7f\x7f" not in head:
        return False  # a whole printable line, no ensemble start: text at once (the first line is not held)
    return None


def parse_records(records: list, rig):
    """PD0 records (``Pd0Scanner``) through the ingest decoder: a ParseResult, or None without any."""
    from dpreplay.parsers.pd0 import records_to_result

    if not records:
        return None
    n = sum(r.length for r in records)
    return records_to_result(records, n, "<live>", rig.dvl)


def parse_lines(lines: list[bytes], rig):
    """New lines (as the capture holds them) through the ingest parser: the
    ParseResult, or None when they are not TOGSNAV."""
    from dataclasses import replace

    from dpreplay.ingest import detect
    from dpreplay.parsers.togsnav import parse_togsnav

    data = b"\n".join(lines) + b"\n"
    det = detect("<live>", data, rig)
    if det.kind != "togsnav" or not det.specs:
        return None
    return parse_togsnav(data, det.specs, "<live>", replace(rig.togsnav, latitude_deg=rig.latitude_deg))
