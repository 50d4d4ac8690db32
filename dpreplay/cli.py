"""The ``dpreplay`` command line: thin wrappers that parse arguments, call one
library function, and print or write. Exit status: 0 ok, 1 unusable data,
2 wrong command line or configuration."""

from __future__ import annotations

import errno
import json
import os
import signal
import sys
import threading

import click
import numpy as np

from dpreplay import __version__
from dpreplay.progress import Progress
from dpreplay.text import dumps
from dpreplay.bounds import Bound
from dpreplay.errors import DpreplayError
from dpreplay.io.files import is_temporary, remove_pending
from dpreplay.text import figure as _fmt
from dpreplay.tune import MAX_EVALUATIONS

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


class Number(click.ParamType):
    """A float option within a ``Bound`` (NaN and infinity refused unless it allows them)."""

    name = "number"

    def __init__(self, bound: Bound):
        self.bound = bound

    def convert(self, value, param, ctx):
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not self.bound.ok(x):
            self.fail(f"{value!r} is not {self.bound.describe()}", param, ctx)
        return x


class Output(click.Path):
    """An output file: its extension says what it holds, the same rule for every
    command (checked before any work, exit status 2); ``-`` for standard output
    where ``stdout`` allows it."""

    def __init__(self, *exts: str, what: str, stdout: bool = False):
        super().__init__(dir_okay=False, allow_dash=stdout)
        self.exts, self.what = tuple(e.lower() for e in exts), what

    def convert(self, value, param, ctx):
        value = super().convert(value, param, ctx)
        if value == "-" and self.allow_dash:
            return value
        if not str(value).lower().endswith(self.exts):
            ends = self.exts[0] if len(self.exts) == 1 else f"{', '.join(self.exts[:-1])} or {self.exts[-1]}"
            self.fail(f"{value}: {self.what} is written as {ends}; name it so", param, ctx)
        return value


RUN_OUT = Output(".mcap", what="a Run")


def json_option(what: str):
    """--json [FILE], the same on every command: alone (or ``-``) the answer as one
    JSON object on standard output instead of the text; with FILE.json the text as
    usual and the JSON written to the file."""
    return click.option("--json", "as_json", is_flag=False, flag_value="-", default=None, metavar="[FILE]",
                        type=Output(".json", what="a JSON answer", stdout=True),
                        help=f"{what.rstrip('.')}: --json alone on standard output instead of the text, "
                             "--json FILE.json into that file as well.")


def _json(as_json: str | None, obj, **kw) -> bool:
    """Give the JSON answer where --json says; True when it replaced the text."""
    if as_json is None:
        return False
    text = dumps(obj, **kw)
    if as_json == "-":
        click.echo(text)
        return True
    from dpreplay.io.files import atomic_output

    with atomic_output(as_json) as fh:
        fh.write((text + "\n").encode())
    return False
RATE = Number(Bound(lo=0.0, lo_open=True, hi=10_000.0, unit="Hz"))
LATITUDE = Number(Bound(lo=-90.0, hi=90.0, unit="degrees"))
SEED = click.IntRange(0, 2 ** 32 - 1)


def _salvage(f):
    """--salvage on a command that reads Runs (its ``salvage`` argument, passed to ``_load``)."""
    return click.option("--salvage", is_flag=True,
                        help="Read a damaged Run: keep what verifies (CRCs, sha256), leave out damaged chunks "
                             "and sources, and list what was left out.")(f)


def _fail(e: DpreplayError):
    click.echo(f"dpreplay: {e}", err=True)
    sys.exit(e.exit_code)


def _os_error(e: OSError) -> tuple[str, int]:
    """One sentence and an exit status for an operating-system error no command
    caught: a full disk or a device error is 1 (the data could not be written),
    a path the user named that cannot be written is 2 (a wrong command line)."""
    name = e.filename or ""
    if name and is_temporary(os.path.basename(str(name))):  # name the output, not its temporary
        base = os.path.basename(str(name))[1:].rsplit(".dpreplay-", 1)[0]
        name = os.path.join(os.path.dirname(str(name)), base)
    what = f"{name}: " if name else ""
    if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return (f"{what}{e.strerror.lower()}: the output was not written (no partial file is left); "
                "free some space or write elsewhere"), 1
    if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOENT, errno.ENOTDIR, errno.EISDIR,
                   errno.ENAMETOOLONG, errno.EINVAL):
        return f"{what}cannot be written ({(e.strerror or str(e)).lower()}); name another path", 2
    return f"{what}{(e.strerror or str(e)).lower()}", 1


#: commands that end normally on Ctrl-C / SIGTERM (their output written): they poll ``_STOP``
GRACEFUL = {"live"}
_STOP = threading.Event()


def _on_signal(signum, frame):
    """Ctrl-C (exit 130) or SIGTERM (143): remove the temporary outputs and exit at
    once. An exception would not do: raised inside a compiled callback (numba's
    cache) Python prints and ignores it, and the command would run on."""
    remove_pending()  # imported with the CLI: a signal during a later import finds it whole
    what = "interrupted" if signum == signal.SIGINT else "terminated"
    os.write(2, f"dpreplay: {what}; no partial output was left\n".encode())
    os._exit(128 + signum)


def _on_signal_graceful(_signum, _frame):
    """Ctrl-C / SIGTERM in a ``GRACEFUL`` command: it stops and writes what it has."""
    _STOP.set()


COMPILING = {"ingest", "replay", "tune", "simulate", "report", "capability", "whatif", "live", "batch"}  # commands that run compiled kernels


def _command_words(ctx) -> list[str]:
    return list(getattr(ctx, "_protected_args", None) or getattr(ctx, "protected_args", None) or []) + list(ctx.args)


def _compile_notice(ctx) -> None:
    """A line on stderr when the kernels will be compiled (a cold numba cache), at a
    terminal or not: in CI or a script the first command is otherwise silent for minutes."""
    from dpreplay import _cache

    args = _command_words(ctx)
    if args and args[0] in COMPILING and args[:2] != ["report", "plan"] and _cache.cold():
        click.echo("dpreplay: compiling the filters and the controller into numba's cache (first run after an install "
                   "or an upgrade: one to four minutes on two cores; later runs start at once)", err=True)


class _Group(click.Group):
    def invoke(self, ctx):
        _compile_notice(ctx)
        words = _command_words(ctx)
        handler = _on_signal_graceful if words and words[0] in GRACEFUL else _on_signal
        _STOP.clear()
        before = {}  # the one place signal handlers are set
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) in (signal.SIG_DFL, signal.default_int_handler):
                before[sig] = signal.signal(sig, handler)
        try:
            return super().invoke(ctx)
        except DpreplayError as e:
            _fail(e)
        except OSError as e:
            msg, code = _os_error(e)
            click.echo(f"dpreplay: {msg}", err=True)
            sys.exit(code)
        finally:  # a program that calls main() as a library gets its own handlers back
            for sig, h in before.items():
                signal.signal(sig, h)


@click.group(cls=_Group, context_settings=CONTEXT)
@click.version_option(__version__, prog_name="dpreplay")
def main():
    """Replay, analyse and tune ROV dynamic-positioning logs.

    \b
    A typical session:
      dpreplay ingest capture.log plc.csv -o dive.mcap --rig rig.toml
      dpreplay info dive.mcap
      dpreplay replay dive.mcap -o dive-replayed.mcap        # estimators, controller
      dpreplay tune dive.mcap --target ekf -o ekf.toml       # fit Q and R
      dpreplay replay dive.mcap -o tuned.mcap --config ekf.toml
      dpreplay report results tuned.mcap -o report.html --json summary.json
      dpreplay export tuned.mcap --rerun dive.rrd

    \b
    Rehearse ashore: dpreplay simulate --list; dpreplay report plan -o plan.html

    A Run (.mcap) opens in Foxglove: one channel per stream (/togsnav, /pd0,
    /plc, /estimates, /control, ...), the vehicle pose on /vehicle/pose after
    replay (its layout: dpreplay layout RUN -o layout.json), the raw source bytes and the
    rejected lines as attachments, parser statistics in the metadata
    (docs/run-format.md).
    """


FORMAT_SPEC = click.option("--format-spec", "format_spec", type=click.Path(exists=True, dir_okay=False),
                           help="File with a TOGSNAV custom-string spec, e.g. $X,%hea:f06.2%,...")
NOMINAL_RATE = click.option("--rate", type=RATE, help="Nominal output rate in Hz for lines without timestamps [10].")


@main.command(context_settings=CONTEXT)
@click.argument("raw", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=RUN_OUT, help="Run file to write (.mcap).")
@click.option("--rig", type=click.Path(exists=True, dir_okay=False), help="Rig TOML: site latitude, string format, units, PLC mapping.")
@FORMAT_SPEC
@click.option("--format", "fmt", type=click.Choice(["ikm1", "ikm1-fig41", "tgnav"]), help="A built-in string format (default: found from the content).")
@NOMINAL_RATE
@click.option("--latitude", type=LATITUDE, help="Site latitude in degrees for the UNESCO pressure-to-depth formula.")
@json_option("Print the summary as JSON.")
def ingest(raw, output, rig, format_spec, fmt, rate, latitude, as_json):
    """Parse raw logs of one dive into a Run.

    RAW are TOGSNAV serial captures (lines may start with a logger timestamp,
    Unix seconds or ISO 8601), RDI PD0 files, and PLC data-trace CSVs (these need
    a [plc] mapping in --rig). The format of each file is found from its content;
    --format or --format-spec forces a TOGSNAV string format for all text files.

    Every line is accepted or rejected with a reason; the summary gives the counts.
    """
    _not_an_input(output, *raw)
    from dpreplay.config import load_rig, rig_with
    from dpreplay.ingest import ingest_files, summarize
    from dpreplay.io.mcapio import save_run

    if fmt and format_spec:
        raise click.UsageError("give --format or --format-spec, not both")
    cfg = rig_with(load_rig(rig), rate_hz=rate, latitude_deg=latitude, fmt=fmt, format_spec=format_spec)
    with Progress("parsing", len(raw), quiet=as_json == "-") as bar:
        run = ingest_files(list(raw), cfg, progress=lambda p: bar.update(1, os.path.basename(p)))
    save_run(run, output)
    s = summarize(run)
    if not _json(as_json, s):
        click.echo(f"wrote {output}")
        _print_counts(s)
    if s["lines_accepted"] == 0:
        click.echo(f"dpreplay: no line of {', '.join(raw)} was accepted ({'see the reasons above' if as_json != '-' else 'rejected_by_reason'}); "
                   f"{output} holds the raw bytes and the rejections only", err=True)
        sys.exit(1)


CAUSAL_SET = ("estimators.checks.causal=true",)
CAUSAL = click.option("--causal", is_flag=True,
                      help="Signal checks from the past only (a trailing wild-point median): every verdict final at "
                           "once, so live settles a sample as it comes; the same as --set estimators.checks.causal=true. "
                           "The default looks a second ahead (a centred median).")


def _host_port(text: str, what: str, host_default: str = "") -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        n = int(port)
    except ValueError:
        n = -1
    if not 0 < n < 65536:
        raise click.UsageError(f"{what} {text}: expected HOST:PORT (or :PORT), a port from 1 to 65535")
    return host or host_default, n


@main.command(context_settings=CONTEXT)
@click.option("--tcp", help="HOST:PORT of a serial-to-Ethernet server (or `dpreplay play`).")
@click.option("--udp", help="[HOST]:PORT to receive datagrams on.")
@click.option("--serial", "device", type=click.Path(), help="Serial device, e.g. /dev/ttyUSB0 (pyserial).")
@click.option("--baud", type=click.IntRange(50, 10_000_000), default=115200, show_default=True, help="Serial baud rate.")
@click.option("--follow", type=click.Path(exists=True, dir_okay=False), help="A capture file another logger is still writing.")
@click.option("--idle-end", type=Number(Bound(lo=0.0, lo_open=True, unit="s")), help="With --follow: end after this long without new bytes.")
@click.option("--record", required=True, type=RUN_OUT,
              help="The Run to write when the stream ends (.mcap); the raw capture goes to RECORD.capture.log as it arrives.")
@click.option("--duration", type=Number(Bound(lo=0.0, lo_open=True, unit="s")), help="Stop after this many seconds.")
@click.option("--plc", "plc_files", multiple=True, type=click.Path(dir_okay=False),
              help="A PLC trace another logger writes beside the stream (needs --rig): read as it is at each pass of "
                   "the estimators (tau for the filters, pilot inputs and modes for the controller) and ingested "
                   "with the capture at the end.")
@click.option("--rig", type=click.Path(exists=True, dir_okay=False), help="Rig TOML, as for ingest.")
@FORMAT_SPEC
@click.option("--format", "fmt", type=click.Choice(["ikm1", "ikm1-fig41", "tgnav"]), help="A built-in string format (default: found from the content).")
@NOMINAL_RATE
@click.option("--latitude", type=LATITUDE, help="Site latitude in degrees.")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Config for the replay of the recording.")
@click.option("--set", "sets", multiple=True, help="Override a config value of the replay.")
@click.option("--foxglove", "fox_port", type=click.IntRange(0, 65535), is_flag=False, flag_value=8765, default=None,
              help="Serve the samples live to Foxglove (WebSocket, port 8765 or the one given; 0 picks a free one) "
                   "with the Run file's channels and schemas.")
@click.option("--rerun", "rerun_to", is_flag=False, flag_value="spawn", default=None, metavar="[URL]",
              help="Show the samples and settled estimates in Rerun with the blueprint of `export --rerun`: a viewer "
                   "is spawned, or the one at URL (rerun+http://HOST:PORT/proxy) is connected to.")
@click.option("--rerun-serve", is_flag=True, help="Serve the Rerun web viewer and its gRPC stream (the URL is printed).")
@CAUSAL
@click.option("--host", "bind_host", default="127.0.0.1", show_default=True,
              help="The address the Foxglove server, the Rerun servers and --udp :PORT listen on (0.0.0.0: every "
                   "interface, for a viewer on another machine).")
@click.option("--alarm-no-data", type=Number(Bound(lo=0.0, lo_open=True, unit="s")), default=5.0, show_default=True,
              help="Alarm when no line has arrived for this long.")
@click.option("--alarm-stale", type=Number(Bound(lo=0.0, lo_open=True, unit="s")), default=10.0, show_default=True,
              help="Alarm when heading, depth or bottom track has had no valid sample for this long.")
@click.option("--alarm-gated", type=Number(Bound(lo=0.0, lo_open=True, unit="s")), default=5.0, show_default=True,
              help="Alarm when a measurement group (bottom track, water track, depth, altitude) has been rejected by "
                   "its gate for this long (judged on each pass of the estimators).")
@click.option("--alarm-wild", type=click.IntRange(1, 1_000_000), default=5, show_default=True,
              help="Alarm when a signal has had this many wild points (signal checks) in the last minute.")
@json_option("Print the end summary as JSON (status lines still go to stderr).")
def live(tcp, udp, device, baud, follow, idle_end, record, duration, plc_files, rig, format_spec, fmt, rate, latitude,
         configs, sets, fox_port,
         rerun_to, rerun_serve, causal, bind_host, alarm_no_data, alarm_stale, alarm_gated, alarm_wild, as_json):
    """Record a TOGSNAV or PD0 stream as it arrives and replay it when it ends.

    \b
    One source:
      --tcp HOST:PORT     a serial-to-Ethernet server (ROV umbilicals), or dpreplay play
      --udp [HOST]:PORT   datagrams
      --serial DEV        a serial port (--baud)
      --follow FILE       a capture another logger is still writing (--idle-end S)

    Every line is appended to RECORD.capture.log as a logger writes it (host
    time at arrival unless the line has its own stamp) and synced to disk at
    least once a second: a kill -9 loses at most the last second, and `dpreplay
    ingest RECORD.capture.log` gives the dive back. A status line (stderr) gives
    the last minute: lines accepted and rejected with reasons, bottom lock, and
    how long each signal has had no valid sample. Alarms (no data, a sensor
    without valid samples, rejected lines; from the estimators: the DVL logic's
    unsuitable, a measurement group gated out, a frozen signal, a wild one) are
    printed when raised and cleared and kept in the Run's events (stream "live"). When the source closes,
    --duration passes or Ctrl-C is pressed, the capture is ingested and replayed
    into RECORD: the same Run `dpreplay ingest` + `replay` make of it.

    \b
    Example:
      dpreplay play dive.log --tcp 127.0.0.1:4001 --speed 10 &
      dpreplay live --tcp 127.0.0.1:4001 --record live.mcap --rig rig.toml

    Every second (longer when a pass takes long) the estimators step on over the
    samples the signal checks have settled, about a second after each sample:
    every estimate is computed once and is, bit for bit, the one replay of the
    recording gives (where that cannot hold, a note at the end says why). The
    status line shows the latest position, DVL state, and per measurement group
    its gate's rejected share and mean NIS per degree of freedom over the last
    minute. With --plc the PLC clock's lag is fixed from the first 30 s of
    navigation and kept in the recording. With --foxglove the samples go to
    Foxglove as they are parsed (/togsnav) and the estimates once settled
    (/estimates, /innovations, /dvl_lock): the Run file's channels and schemas,
    one layout for live and recording. --rerun and --rerun-serve show the same
    in Rerun, with the entities, time line and blueprint of `export --rerun`.

    A PD0 stream (told from text by its first valid ensemble) is recorded byte
    for byte; ingest of the capture gives the same Run as of the instrument's file.
    """
    from dpreplay import live as lv
    from dpreplay.config import control_settings, load_rig, replay_settings, rig_with

    picked = [x for x in (tcp, udp, device, follow) if x]
    if len(picked) != 1:
        raise click.UsageError("give one source: --tcp, --udp, --serial or --follow")
    _not_an_input(record, *([follow] if follow else []), *configs)
    capture = record + ".capture.log"
    _not_an_input(capture, *([follow] if follow else []))
    sets = sets + CAUSAL_SET if causal else sets
    rcfg = rig_with(load_rig(rig), rate_hz=rate, latitude_deg=latitude, fmt=fmt, format_spec=format_spec)
    if plc_files and rcfg.plc is None:
        raise click.UsageError("--plc needs --rig with a [plc] mapping (the trace's columns to signal names), as ingest does")
    est, model = replay_settings(configs, sets)
    ctrl = control_settings(configs, sets)
    if tcp:  # opened by the reader process (live.ProcessReader)
        source = lv.Source("tcp", _host_port(tcp, "--tcp", "127.0.0.1"))
    elif udp:
        host, port = _host_port(udp, "--udp", bind_host)
        source = lv.Source("udp", (port, host))
    elif device:
        source = lv.Source("serial", (device, baud))
    else:
        source = lv.Source("follow", (follow,), {"idle_end_s": idle_end})
    tty = sys.stderr.isatty()
    last = {"t": 0.0}

    from dpreplay.estimators.lock import STATE_NAMES

    # causal checks settle a sample at once: a pass every 0.1 s (or five times the last one's cost) hands it on
    live_est = lv.LiveEstimates(capture, rcfg, est, model, every_s=0.1 if causal else 1.0, alongside=plc_files)

    def show(st):
        e = live_est.latest
        text = st.line() + (f" | N {e['N']:.2f} E {e['E']:.2f} D {e['D']:.2f} m, DVL {STATE_NAMES[e['dvl_state']]}"
                            + lv.sensor_text(e["sensors"]) if e else "")
        if tty:
            sys.stderr.write("\r" + text[:240].ljust(120))
            sys.stderr.flush()
        elif st.t_host - last["t"] >= 10.0:
            click.echo(text, err=True)
            last["t"] = st.t_host

    pubs = []
    if fox_port is not None:
        pubs.append(lv.FoxglovePublisher(host=bind_host, port=fox_port))
        click.echo(f"Foxglove: open a connection to ws://{bind_host}:{pubs[-1].port}", err=True)
    if rerun_to:
        pubs.append(lv.RerunPublisher("spawn") if rerun_to == "spawn" else lv.RerunPublisher("connect", rerun_to))
    if rerun_serve:
        pubs.append(lv.RerunPublisher("serve", host=bind_host))
        click.echo(f"Rerun: open http://{bind_host}:{lv.WEB_VIEWER_PORT} (the web viewer, on the stream {pubs[-1].url})",
                   err=True)
    pub = lv.Publishers(pubs) if pubs else None
    try:
        cap = lv.Capture(capture)
        try:
            def alarm(ev):
                sys.stderr.write(("\n" if tty else "") + f"dpreplay live: ALARM {ev[1]} {ev[2]}\n")

            done = lv.run_live(source, cap, rcfg, duration, show, stop=_STOP.is_set, publisher=pub,
                               alarms=lv.Alarms(no_data_s=alarm_no_data, stale_s=alarm_stale, gated_s=alarm_gated,
                                                wild_n=alarm_wild), on_alarm=alarm,
                               estimates=live_est)
        except (OSError, ConnectionError) as e:
            cap.close()
            raise click.UsageError(f"the source cannot be read ({e}); what arrived is in {capture}")
    finally:
        if pub is not None:
            pub.close()
    if tty:
        sys.stderr.write("\n")
    from dpreplay.ingest import summarize
    from dpreplay.io.mcapio import save_run
    from dpreplay.provenance import applied
    from dpreplay.replay import replay as do_replay

    run = live_est.run()  # with the PLC lag the live estimates used
    notes = live_est.closing_notes(run)
    out = lv.with_alarm_events(do_replay(run, est, model, control=ctrl, applied=applied(configs, sets)), done["events"])
    save_run(out, record)
    s = summarize(out)
    for n in notes:
        click.echo(f"dpreplay live: note: {n}", err=True)
    if not _json(as_json, {"record": record, "capture": capture, **done, "notes": notes,
                           "events": [{"t_unix": t, "kind": k, "detail": d} for t, k, d in done["events"]],
                           "lines_accepted": s["lines_accepted"],
                           "lines_rejected": s["lines_rejected"], "rejected_by_reason": s["rejected_by_reason"]}):
        click.echo(f"wrote {record} and {capture}: {done['lines']} {done['unit']} in {done['seconds']:.1f} s")
        _print_counts(s)


@main.command(context_settings=CONTEXT)
@click.argument("log", type=click.Path(exists=True, dir_okay=False))
@click.option("--tcp", required=True, help="HOST:PORT to serve on (:0 picks a free port and prints it).")
@click.option("--speed", type=Number(Bound(lo=0.0, lo_open=True, hi=1e6)), default=1.0, show_default=True,
              help="Times real time.")
@click.option("--rate", type=RATE, default=10.0, show_default=True, help="Lines per second for lines without stamps.")
@click.option("--loop", is_flag=True, help="Start again from the top after the last line (until Ctrl-C).")
@click.option("--clients", type=click.IntRange(1, 1_000_000), default=1, show_default=True, help="Connections to serve, one after the other.")
def play(log, tcp, speed, rate, loop, clients):
    """Serve a recorded capture over TCP the way the TOGSNAV (or the DVL) would.

    The lines go out without their logger stamps, at the pace those stamps give
    (divided by --speed), or at --rate for lines without stamps; a PD0 capture
    goes out byte for byte, each ensemble at the pace of its own clock. The
    connection closes after the end. For tests, training and bench set-ups:

    \b
      dpreplay play dive.log --tcp 127.0.0.1:4001 --speed 20 &
      dpreplay live --tcp 127.0.0.1:4001 --record live.mcap
    """
    from dpreplay.live import serve

    host, port = _host_port(tcp, "--tcp", "127.0.0.1") if not tcp.endswith(":0") else (tcp[:-2] or "127.0.0.1", 0)
    with open(log, "rb") as fh:
        data = fh.read()
    serve(data, host, port, speed, rate, loop, ready=lambda p: click.echo(f"serving {log} on {host}:{p}", err=True),
          clients=clients)


def _print_counts(s: dict) -> None:
    click.echo(f"lines: {s['lines_total']} read, {s['lines_accepted']} accepted, {s['lines_rejected']} rejected")
    for reason, n in s["rejected_by_reason"].items():
        click.echo(f"  {n:>8}  {reason}")
    for src in s.get("sources", []):
        if src.get("embedded_pd0"):
            e = src["embedded_pd0"]
            click.echo(f"{src['path']}: a TOGSNAV capture with {e['ensembles']} PD0 ensembles ({e['bytes']} bytes) "
                       "inside: their bytes are rejected as undecodable_bytes, the text around them is read as usual")
    ts = s.get("time_stamps") or {}
    if ts.get("rejected"):
        why = ", ".join(f"{n} {k}" for k, n in ts["rejected_by_detail"].items())
        click.echo(f"time stamps: {ts['rejected']} rejected (bad_timestamp: {why}); their lines are kept, timed from their neighbours")
    for c in ts.get("clock_steps", []):
        click.echo(f"clock step: {c['source']} line {c['line']}, the logger clock jumped {c['jump_s']:+.3f} s; "
                   "later samples continue one period on (a discontinuity, not a gap)")


def _print_pd0(src: dict) -> None:
    """A PD0 source in ``info``: its frames (what the instrument had applied, what dpreplay applied),
    screening counts, sound speed, heading and constant attitude channels."""
    frames = src.get("frames")
    if frames:
        for name, f in frames.items():
            inst = "; ".join(f["instrument_applied"]) or "nothing (raw beam velocities)"
            click.echo(f"    {f['ensembles']} ensembles in {name} coordinates")
            click.echo(f"      the instrument had applied: {inst}")
            click.echo(f"      dpreplay applied: {'; '.join(f['dpreplay_applied'])}")
    else:  # a Run written before frames were recorded
        for cs, n in (src.get("coordinates") or {}).items():
            click.echo(f"    {n} ensembles in {cs} coordinates: {src['coordinate_handling'][cs]}")
    click.echo(f"    {src.get('three_beam_solutions', 0)} 3-beam solutions, {src.get('waves_packets', 0)} waves packets")
    sc = src.get("screening")
    if sc:
        th = sc["thresholds"]
        if not th.get("enabled"):
            click.echo("    screening: off ([dvl.screening] enabled = false)")
        else:
            lim = ", ".join(f"{k} {v:g}" for k, v in th.items() if k not in ("enabled", "instrument") and v is not None)
            own = ", ".join(f"{k} {v:g}" for k, v in (th.get("instrument") or {}).items() if v is not None)
            click.echo(f"    screening by dpreplay: {lim or 'none'}; the instrument's own (already applied): {own or 'not recorded'}")
        for kind in ("bottom_track", "water_track"):
            got = sc.get(kind) or {}
            click.echo(f"      {kind.replace('_', ' ')}: " + (", ".join(f"{n} {k}" for k, n in got.items()) or "none rejected"))
    ss = src.get("sound_speed")
    if ss and ss.get("instrument"):
        how = ss.get("corrected_by") or ss.get("not_corrected") or "no correction needed"
        fac = f", factor {ss['factor_min']:.4f}..{ss['factor_max']:.4f}" if ss.get("corrected_ensembles") else ""
        click.echo(f"    sound speed: the instrument's {ss['instrument']}; {ss['corrected_ensembles']} ensembles corrected "
                   f"({how}){fac}")
    hd = src.get("heading")
    if hd and (any(hd["heading_bias_eb_deg"]) or hd["declination_added_deg"]):
        click.echo(f"    heading: EB {hd['heading_bias_eb_deg']} deg already in the instrument's heading; "
                   f"{hd['declination_added_deg']:g} deg declination added by the rig")
    for name, c in (src.get("attitude_constant") or {}).items():
        click.echo(f"    {name} is constant at {c['value_deg']:g} deg over all {c['ensembles']} ensembles ({c['source']}): "
                   "no sensor is reporting it")
    for name, h in (src.get("attitude_held") or {}).items():
        click.echo(f"    {name} repeats one value in {h['ensembles']} ensembles (longest: {h['longest_ensembles']} from row "
                   f"{h['longest_first_row']}, at {h['value_deg']:g} deg; {h['source']}): hung, or pinned at its sensor's range")


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@json_option("Print one JSON object (lines_total, lines_accepted, lines_rejected, rejected_by_reason, streams, ...).")
@_salvage
def info(run, as_json, salvage):
    """Sources, time span, rates, signals, bottom lock and parser statistics of a Run."""
    from dpreplay.ingest import summarize
    from dpreplay.io.mcapio import load_run, summary

    stats = None
    if not salvage:
        try:  # a Run file records each stream's figures: nothing needs decoding
            st = summary(run)["streams"]
            stats = {n: v["stats"] for n, v in st.items()} if all(v.get("stats") for v in st.values()) else None
        except Exception:  # noqa: BLE001 - _load reports what is wrong with the file
            stats = None
    r = _load(run, load_run, salvage=salvage, raw=False, **({"streams": []} if stats is not None else {}))
    s = summarize(r, stats)
    if _json(as_json, s):
        return
    click.echo(f"{run}: start {s['start_time_utc'] or 'unknown (no timestamps)'}")
    for note in s.get("salvaged_from", []):
        click.echo(f"  made from a salvaged Run, which left out: {note}")
    for src in s["sources"]:
        click.echo(f"  source {src['id']}: {src['path']} [{src['kind']}] sha256 {src['sha256'][:16]}... ({src['detected']})")
        if src.get("coordinates"):
            _print_pd0(src)
    _print_counts(s)
    for name, st in s["streams"].items():
        rate = f"{st['rate_hz']:.2f} Hz" if st["rate_hz"] else "-"
        click.echo(f"stream {name}: {st['rows']} rows, {st['duration_s']:.1f} s, {rate} "
                   f"({st['time_source'] or 'derived: the times of the stream it was computed from'}), {st['gaps']} gaps, "
                   f"longest {st['longest_gap_s']:.2f} s")
        if "bottom_lock" in st:
            bl = st["bottom_lock"]
            click.echo(f"  bottom lock {100 * bl['share']:.1f}% of samples, {bl['dropouts']} dropouts, longest {bl['longest_dropout_s']:.1f} s")
        if st.get("dvl_ping_s"):
            click.echo(f"  DVL ping interval {st['dvl_ping_s']:.2f} s (median over the first readings; the lock "
                       "limits are never shorter than a few of it)")
        sig = ", ".join(f"{k} " + ("n/a" if v["valid_share"] is None else f"{100 * v['valid_share']:.0f}%") + (f" ({100 * v['frozen_share']:.0f}% frozen)"
                                                                  if v.get("frozen_share") else "")
                        for k, v in st["signals"].items())
        click.echo(f"  signals (valid share; frozen is not valid): {sig}")


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", type=RUN_OUT, required=True, help="The version-2 Run to write (not RUN itself).")
@_salvage
def upgrade(run, output, salvage):
    """Rewrite a Run file of an older format version (1: dpreplay 0.1) as the
    current one (docs/run-format.md). Every value, flag, event and source byte is
    carried over; the input is left as it was.

    \b
      dpreplay upgrade old-dive.mcap -o dive.mcap
    """
    from dpreplay.io.mcapio import FORMAT_VERSION, format_version, load_run, save_run

    _not_an_input(output, run)
    v = _load(run, lambda p, **_: format_version(p), salvage=salvage)
    r = _load(run, load_run, salvage=salvage)
    save_run(r, output)
    click.echo(f"wrote {output}: format version {v} -> {FORMAT_VERSION}, {len(r.streams)} streams, {len(r.sources)} sources")


def _only(path: str, cols, on) -> tuple[dict, dict | None]:
    """load_run arguments that decode only the streams and columns ``cols`` name
    (from the Run's metadata; everything for a version-1 file or no --columns),
    and the export names of the whole Run (the clash rule sees every stream)."""
    import pandas as pd

    from dpreplay.export.table import column_names
    from dpreplay.io.mcapio import summary
    from dpreplay.run import empty_run

    if not cols:
        return {}, None
    try:
        s = summary(path)
    except Exception:  # noqa: BLE001 - _load reports what is wrong with the file
        return {}, None
    if s["format_version"] == "1" or not s["streams"]:
        return {}, None
    shell = empty_run(s["meta"])
    for name, st in s["streams"].items():
        shell = shell.with_stream(name, pd.DataFrame(columns=[c for _, c, _ in st["layout"] if not c.startswith("why:")]))
    names = column_names(shell, on)
    if any(c not in names for c in cols if c != "t") or (on and on not in shell.streams):
        return {}, None  # sample_table names what is missing
    picked = [names[c] for c in cols if c != "t"]
    streams = list(dict.fromkeys([n for n, _ in picked] + ([on] if on else [])))
    return {"streams": streams, "columns": sorted({c for _, c in picked})}, names


def _not_an_input(output, *inputs) -> None:
    """Refuse, before any work, an output path that is one of the inputs (also
    through a link or another spelling) or whose folder does not exist."""
    if not output or output == "-":
        return
    folder = os.path.dirname(os.path.abspath(output))
    if not os.path.isdir(folder):
        raise click.UsageError(f"{output}: the folder {folder} does not exist (create it first)")
    if not os.access(folder, os.W_OK):
        raise click.UsageError(f"{output}: the folder {folder} is not writable")
    for i in inputs:
        if not i:
            continue
        same = os.path.realpath(output) == os.path.realpath(i)
        if not same and os.path.exists(output) and os.path.exists(i):
            same = os.path.samefile(output, i)
        if same:
            raise click.UsageError(f"-o {output} is the input {i}: dpreplay never overwrites an input; name a new file")


def _recorded_streams(path: str) -> dict:
    """load_run arguments for the recorded streams only: replay and tune recompute
    the derived ones (estimates, control, ...), so a replayed Run's are not decoded."""
    from dpreplay.io.mcapio import summary
    from dpreplay.replay import DERIVED

    try:
        s = summary(path)
    except Exception:  # noqa: BLE001 - _load reports what is wrong with the file
        return {}
    if s["format_version"] == "1":
        return {}
    return {"streams": [n for n in s["streams"] if n not in DERIVED]}


def _load(path, load_run, salvage=False, **kw):
    from dpreplay.io.mcapfile import DamagedFile, NotMcap

    try:
        run = load_run(path, salvage=salvage, **kw)
    except NotMcap:
        raise click.UsageError(f"{path} is not a dpreplay Run (not an MCAP file)")
    except DamagedFile as e:
        click.echo(f"dpreplay: {e}; the Run is damaged (--salvage reads what verifies)", err=True)
        sys.exit(1)
    except (ValueError, KeyError) as e:
        raise click.UsageError(f"{path} is not a dpreplay Run ({e})")
    except OSError as e:
        raise click.UsageError(f"{path} cannot be read ({e.strerror})")
    for note in getattr(run, "meta", {}).get("salvaged", []):
        click.echo(f"dpreplay: salvaged {path}: {note}", err=True)
    return run


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", type=Output(".csv", ".parquet", what="a table"), help="OUT.csv or OUT.parquet.")
@click.option("--columns", help="Comma-separated signal names to export (default: all). A name two streams carry is "
              "name@stream outside the reference stream (tau_X@control).")
@click.option("--align", type=click.Choice(["nearest", "hold", "none"]), default="nearest", show_default=True,
              help="Streams sampled at other instants: nearest sample (within half its interval), last sample "
                   "held, or none (one row per instant of any stream, NaN elsewhere).")
@click.option("--on", "on", metavar="STREAM", help="Reference stream whose instants are the rows (default: the "
              "navigation stream).")
@click.option("--flags", is_flag=True, help="Add why_<column>: the Invalid code of every NaN (0 valid).")
@click.option("--units", is_flag=True, help="CSV: units in the header names, 'psi [rad]' (Parquet always has them in "
              "its schema metadata).")
@click.option("--rerun", "rrd", type=Output(".rrd", what="a Rerun recording"), help="Write a Rerun recording (.rrd): 3D pose, track, setpoint, seabed, all series.")
@_salvage
def export(run, output, columns, align, on, flags, units, rrd, salvage):
    """Write a Run as one table, one row per sample instant: t [s from the Run's
    start], time (UTC), the signals in SI units (angles in rad) with their dtypes
    kept; or a Rerun recording to scrub through:

    \b
      dpreplay export dive.mcap -o dive.parquet --columns psi,depth,u_bt,v_bt,altitude
      dpreplay export dive-replayed.mcap -o dive.csv --columns N_hat,E_hat,tau_X@control --units
      dpreplay export dive-replayed.mcap --rerun dive.rrd && rerun dive.rrd
    """
    _not_an_input(output, run)
    _not_an_input(rrd, run)
    from dpreplay.export.table import sample_table, write_csv, write_parquet
    from dpreplay.io.files import atomic_output
    from dpreplay.io.mcapio import load_run

    if not output and not rrd:
        raise click.UsageError("give -o OUT.csv|OUT.parquet and/or --rerun OUT.rrd")
    cols = [c.strip() for c in columns.split(",") if c.strip()] if columns else None
    only, names = ({}, None) if rrd else _only(run, cols, on)
    r = _load(run, load_run, salvage=salvage, raw=False, **only)
    if rrd:
        from dpreplay.export.rerun import write_rrd

        from dpreplay.io.files import atomic_path

        with atomic_path(rrd) as tmp:
            ents = write_rrd(r, tmp)
        click.echo(f"wrote {rrd}: {len(ents)} entities" + ("" if "estimates" in r.streams else " (not replayed: raw series only)"))
        if not output:
            return
    try:
        table, notes = sample_table(r, cols, align, on, flags, names)
    except KeyError as e:
        from dpreplay.export.table import column_names

        raise click.UsageError(f"--columns/--on: no {e.args[0]} (signals: {', '.join(column_names(r, on))}; "
                               f"streams: {', '.join(r.streams)})")
    with atomic_output(output) as fh:
        if output.lower().endswith(".csv"):
            write_csv(table, notes, fh, units)
        else:
            write_parquet(table, notes, fh)
    click.echo(f"wrote {output}: {len(table)} rows (align {align}), {len(table.columns)} columns")


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=Output(".json", what="a Foxglove layout", stdout=True),
              help="layout.json to write ('-' for standard output).")
def layout(run, output):
    """A Foxglove layout for this Run's topics.

    The shipped layout (3D vehicle on /vehicle/pose, position, velocity, depth,
    heading, innovations and NIS, generalized force, thrusters, control mode and
    DVL state, events) cut to what the Run holds: the navigation plots on its own
    stream (/togsnav or /pd0), one line per thruster the vehicle has, and a panel
    with nothing to draw left out (a Run not yet replayed has no estimates).
    In Foxglove: Layouts, Import from file.

    \b
      dpreplay layout dive-replayed.mcap -o dive-layout.json
    """
    _not_an_input(output, run)
    from dpreplay.export.layout import layout_for
    from dpreplay.io.files import atomic_output
    from dpreplay.io.mcapio import topic_fields

    try:
        topics, nav = topic_fields(run)
    except DpreplayError:
        raise
    except Exception as e:  # noqa: BLE001 - not an MCAP file at all
        raise click.UsageError(f"{run}: not a Run file ({type(e).__name__}: {e})") from None
    text = json.dumps(layout_for(topics, nav), indent=2) + "\n"
    if output == "-":
        click.echo(text, nl=False)
        return
    with atomic_output(output) as fh:
        fh.write(text.encode())
    n = sum("paths" in v or "topics" in v or "topicPath" in v for v in json.loads(text)["configById"].values())
    click.echo(f"wrote {output}: {n} panels for {', '.join(sorted(topics))}")


@main.command(context_settings=CONTEXT)
def formats():
    """The built-in TOGSNAV string formats and the custom-string identifiers."""
    from dpreplay.parsers.spec import BUILTIN, IDENTIFIERS, OPERATORS, builtin_spec

    for name in BUILTIN:
        s = builtin_spec(name)
        click.echo(f"{name}: {s.n_fields} fields\n  {s.text}")
    click.echo("\nidentifiers (app. F Table 10) -> dpreplay signal:")
    for code, i in IDENTIFIERS.items():
        click.echo(f"  {code}  {i.description} [{i.native_unit}] -> {i.signal}")
    click.echo("operators (Table 11): " + "; ".join(f"{k} {v}" for k, v in OPERATORS.items()))


@main.command(context_settings=CONTEXT)
@click.argument("scenario", required=False)
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="TOGSNAV log to write; LOG.truth.csv, LOG.plc.csv and LOG.rig.toml go next to it.")
@click.option("--run", "run_out", type=RUN_OUT, help="Also ingest the log and PLC trace into this Run (.mcap).")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Random seed: the same seed writes the same files.")
@click.option("--duration", type=Number(Bound(lo=0.0, lo_open=True, hi=30 * 86400.0, unit="s")), help="Seconds to simulate (default: the scenario's).")
@click.option("--rate", type=RATE, default=10.0, show_default=True, help="Log rate in Hz.")
@click.option("--latitude", type=LATITUDE, default=58.5, show_default=True, help="Site latitude (pressure from depth, gravity).")
@click.option("--format", "fmt", type=click.Choice(["ikm1", "ikm1-fig41", "tgnav"]), default="ikm1", show_default=True)
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Vehicle/config TOML (the simulated plant).")
@click.option("--set", "sets", multiple=True, help="Override a config value, e.g. --set vehicle.outfits='[\"skid\"]'.")
@click.option("--variant", type=click.Choice(["corrected", "as-flown"]), help="Estimators and controller flown in closed loop (default corrected).")
@click.option("--list", "list_", is_flag=True, help="List the scenarios and exit.")
@click.option("--fleet", type=click.IntRange(1, 10000), help="Write N dives of the ch. 8 scenarios (or of SCENARIO) into "
              "the folder -o, one folder per dive, with a manifest.toml for `dpreplay batch` (60 s each, SCENARIO's "
              "own duration, or --duration).")
@click.option("--no-broken", is_flag=True, help="With --fleet: leave out the deliberately broken dive.")
@click.option("--vehicles", type=click.IntRange(1, 26), default=2, show_default=True,
              help="With --fleet: the dives go to this many vehicles in turn (rov-a, rov-b, ...).")
@click.option("--damping-drift", type=Number(Bound(lo=-0.9, hi=10.0, unit="relative")), default=0.0,
              help="With --fleet: the plant's damping grows by this share from the first dive to the last (fouling: 0.15).")
@click.option("--thruster-loss", metavar="N:SHARE:DATE",
              help="With --fleet: thruster N gives 1 - SHARE of its thrust from DATE on (5:0.3:2026-03-01).")
@json_option("Print what was written as JSON.")
def simulate(scenario, output, run_out, seed, duration, rate, latitude, fmt, configs, sets, variant, list_, fleet,
             no_broken, vehicles, damping_drift, thruster_loss, as_json):
    """Simulate a sea-trial scenario and write what the TOGSNAV would have logged.

    \b
    Scenarios (thesis ch. 8.1.3), see --list. Estimator tests, flown by a pilot:
      drift    vehicle gripped to an installation: estimates must not drift
      tour     a 30 m x 15 m tour with a DVL outage, back to the start point
      descent  descent from 5 m to 45 m; the DVL finds the bottom on the way
    Controller tests, flown in closed loop by dpreplay's DP system:
      heading_old, heading_new, depth, depth_rate, roll_pitch, force_control,
      station_keeping_seabed, station_keeping_wave_zone,
      station_keeping_varying_depth, forced_disturbance

    \b
    Example:
      dpreplay simulate tour -o tour.log --run tour.mcap --seed 1
      dpreplay replay tour.mcap -o tour-replayed.mcap

    The truth (position, velocity, current, forces) goes to LOG.truth.csv.
    """
    from dpreplay.sim.io import all_scenarios

    SCENARIOS = all_scenarios()
    if fleet:
        if not output:
            raise click.UsageError("give -o DIR, the folder the fleet's dives go to")
        from dpreplay.sim.io import write_fleet

        if os.path.exists(output) and not os.path.isdir(output):
            raise click.UsageError(f"{output}: exists and is not a folder")
        os.makedirs(output, exist_ok=True)
        from dpreplay.sim.io import FLEET_SCENARIOS, PlantDrift

        drift = PlantDrift(damping=damping_drift, **_thruster_loss(thruster_loss))
        if scenario is not None and scenario not in SCENARIOS:
            raise click.UsageError(f"unknown scenario '{scenario}' (see --list)")
        path = write_fleet(fleet, output, seed=seed, duration_s=duration or (None if scenario else 60.0), broken=not no_broken,
                           scenarios=(scenario,) if scenario else FLEET_SCENARIOS,
                           vehicles=tuple(f"rov-{chr(97 + i)}" for i in range(vehicles)), drift=drift)
        if not _json(as_json, {"manifest": path, "dives": fleet}):
            click.echo(f"wrote {fleet} dives and {path}")
        return
    if list_ and _json(as_json, [{"name": s.name, "test": s.test, "description": s.description}
                                 for s in SCENARIOS.values()]):
        return
    if list_ or scenario is None:
        for s in SCENARIOS.values():
            click.echo(f"{s.name:30s} {s.test}: {s.description}")
        if not list_:
            raise click.UsageError("give a SCENARIO (one of the above) and -o LOG")
        return
    if scenario not in SCENARIOS:
        raise click.UsageError(f"unknown scenario '{scenario}' (known: {', '.join(SCENARIOS)})")
    if not output:
        raise click.UsageError("give -o LOG, the TOGSNAV log to write")
    if output.lower().endswith((".mcap", ".rrd", ".parquet", ".html", ".toml", ".csv")):
        raise click.UsageError(f"-o {output}: -o is the TOGSNAV text log (LOG.log or LOG.txt); the Run goes to --run X.mcap")
    _not_an_input(output, *configs)
    _not_an_input(run_out, *configs)
    from dpreplay.sim.io import write_simulation

    with Progress("simulate", 1, quiet=as_json == "-") as bar:  # one step: the line says what runs and how long it took
        bar.update(0, f"{scenario}: {SCENARIOS[scenario].test}")
        written = write_simulation(SCENARIOS[scenario], output, seed=seed, duration_s=duration, rate_hz=rate,
                                   latitude_deg=latitude, spec_name=fmt, configs=configs, sets=sets, run_out=run_out,
                                   variant=variant)
        bar.update(1, "written")
    if _json(as_json, written):
        return
    for k, v in written.items():
        click.echo(f"{k}: {v}")


def _thruster_loss(text: str | None) -> dict:
    """--thruster-loss N:SHARE:DATE as PlantDrift fields."""
    if not text:
        return {}
    parts = text.split(":")
    try:
        n, share = int(parts[0]), float(parts[1])
        date = parts[2] if len(parts) > 2 and parts[2] else None
        if date:
            import datetime

            datetime.date.fromisoformat(date)
    except (ValueError, IndexError):
        raise click.UsageError(f"--thruster-loss {text}: expected N:SHARE:DATE, e.g. 5:0.3:2026-03-01") from None
    if not 1 <= n <= 64 or not 0.0 <= share <= 1.0:
        raise click.UsageError(f"--thruster-loss {text}: the thruster is 1-based and the share within 0 to 1")
    return {"thruster": n, "loss": share, "from_date": date}


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=RUN_OUT, help="Run file to write (.mcap).")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Config TOML or tune fragment ([estimators], [vehicle]); several are applied in order.")
@click.option("--set", "sets", multiple=True, help="Override one value: --set estimators.lock.uptime_s=10, --set estimators.horizontal.r='[1e-4,1e-4,4e-4,4e-4]'.")
@click.option("--variant", type=click.Choice(["corrected", "as-flown"]), help="corrected (default): the consistent model; as-flown: the sea-trial configuration of thesis 6.1.")
@click.option("--smooth", is_flag=True, help="Add an RTS smoother pass (stream 'smoothed'): the best offline estimate.")
@CAUSAL
@click.option("--control", "control_mode", type=click.Choice(["auto", "hold", "off"]), default="auto", show_default=True,
              help="auto: run the controller where the Run says what the pilot did (a PLC trace with the mode or "
                   "pilot inputs, or a rig with dp_vehicle = true); hold: always, holding station where the log "
                   "starts (a counterfactual without DP information); off: estimators only.")
@click.option("--no-control", is_flag=True, help="Same as --control off.")
@json_option("Print the diagnostics as JSON.")
@_salvage
def replay(run, output, configs, sets, variant, smooth, causal, control_mode, no_control, as_json, salvage):
    """Run the thesis' DP system offline on a Run: estimators, then controller.

    Signal checks (wild points, frozen and stuttering signals), the DVL lock
    logic (Figure 5.3), the horizontal EKF (N, E, surge, sway, current, bias) and
    the vertical EKF (depth, depth rate, altitude, bias). The output Run gets the
    streams checks, dvl_lock, estimates (with standard deviations), innovations
    (with NIS) and, with --smooth, smoothed; replaying again replaces them.

    Then the controller and the thrust allocation (stream control: tau, thrust
    and frequency per thruster, saturation, allocation residual, setpoints,
    mode), driven by the pilot inputs and mode the Run's PLC trace carries. A
    Run without them (a DVL file alone) gets no controller unless --control
    hold asks for one: it then holds station where the log starts (mode from
    --set control.mode=..., default dp) and the Run and its report say that this
    is a counterfactual, not what the vehicle did.

    The diagnostics give per sensor the share of NIS outside the chi-square 95%
    bound, the innovation whiteness, gaps and dead-reckoning time, each with
    pass / warn / fail.
    """
    _not_an_input(output, run, *configs)
    sets = sets + CAUSAL_SET if causal else sets
    from dpreplay.config import replay_settings, run_settings
    from dpreplay.io.mcapio import load_run, save_run
    from dpreplay.provenance import applied
    from dpreplay.replay import recorded_settings, replay as do_replay

    cfg, model = replay_settings(configs, sets, variant)  # a wrong setting is refused before the Run is read
    control_mode = "off" if no_control else control_mode
    bar = Progress("replay (stages)", 3, quiet=as_json == "-")
    bar.update(0, "reading the Run")
    r = _load(run, load_run, salvage=salvage, **_recorded_streams(run))
    bar.update(1, "estimators" + (", smoother" if smooth else "") + (", controller" if control_mode != "off" else ""))
    recorded = recorded_settings(r)
    cfg, model, ctrl = run_settings(recorded, configs, sets, variant)
    if control_mode == "off":
        ctrl = None
    if recorded and as_json != "-":
        click.echo(f"settings: the simulation's, recorded in the Run ({json.dumps(recorded)}), then --config and --set",
                   err=True)
    out = do_replay(r, cfg, model, smooth=smooth, control=ctrl, control_mode=control_mode,
                    applied=applied(configs, sets, recorded))
    bar.update(1, f"writing {output}")
    save_run(out, output)
    bar.update(1, "done")
    bar.close()
    d = out.meta["replay"].get("diagnostics", {})
    if _json(as_json, {"output": output, "variant": cfg.variant, "diagnostics": d,
                       "control": out.meta["replay"].get("control")}):
        return
    click.echo(f"wrote {output} ({cfg.variant}{', smoothed' if smooth else ''})")
    click.echo("  " + model_line(d))
    _print_diagnostics(d)
    c = out.meta["replay"].get("control")
    if c:
        modes = ", ".join(f"{k} {100 * v:.0f}%" for k, v in c["mode_share"].items() if v > 0)
        click.echo(f"  control      modes: {modes}; thrusters saturated {100 * c['saturated_share']:.1f}% of samples")


@main.command(context_settings=CONTEXT)
@click.argument("run", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=RUN_OUT, help="The counterfactual dive as a Run (.mcap): every report, export and viewer reads it.")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="The candidate: a config or fragment ([control] gains, reference model, allocation weights, [estimators], [vehicle]); on top of the dive's own settings, later ones win.")
@click.option("--set", "sets", multiple=True, help="One candidate value: --set control.lambda_eta='[0.4,0.4,0.3,1,1,0.6]'.")
@click.option("--plant", "plants", multiple=True, type=click.Path(exists=True, dir_okay=False), help="The vehicle as identified (tune --target damping / thruster fragments): the simulated vehicle of both the dive's own settings and the candidate.")
@click.option("--failed", multiple=True, type=click.IntRange(1, 64), help="A failed thruster of the candidate (1-based, as the PLC numbers them); repeat for several.")
@click.option("--draws", type=click.IntRange(1, 1000), default=1, show_default=True, help="Noise draws per simulation: the figures are the median, with the range.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the noise draws.")
@click.option("--report", "report_path", type=Output(".html", what="a report"), help="Write the comparison report (self-contained HTML).")
@json_option("Print the comparison as JSON.")
@_salvage
def whatif(run, output, configs, sets, plants, failed, draws, seed, report_path, as_json, salvage):
    """What other settings would have done on this dive: a counterfactual replay.

    RUN is a replayed dive with its PLC trace (commanded force, pilot inputs,
    modes). From it: the disturbance the vehicle fought (the smoothed bias
    forces b_X, b_Y, b_Z and the current of the two EKFs, turned into plant
    forces; the moments from the measured rates), the pilot inputs and
    the mode sequence, where the DVL had bottom lock, and sensor noise of the
    size the dive's own data show. The closed loop (the controller, allocation
    and estimator code of replay and simulate) flies the plant twice: with the
    dive's own settings, the check that plant and forcing explain the dive, and
    with the candidate (--config, --set, --failed).

    \b
    Example:
      dpreplay whatif dive-replayed.mcap --set control.lambda_eta='[0.4,0.4,0.3,1,1,0.6]' \\
          --plant damping.toml --draws 5 -o whatif.mcap --report whatif.html

    The comparison gives footprint r50/r95/max, heading and depth error,
    saturation share and thrust used for the dive as flown, own settings and
    candidate. Exit status 1 when own settings do not reproduce the dive
    (consistency fail): the candidate's figures are then not to be trusted.
    """
    _not_an_input(output, run, *configs, *plants)
    _not_an_input(report_path, run, *configs, *plants)
    if report_path and os.path.realpath(report_path) == os.path.realpath(output):
        raise click.UsageError("--report and -o name the same file")
    from dpreplay.config import layered
    from dpreplay.io.mcapio import load_run, save_run
    from dpreplay.whatif import whatif as do_whatif

    layers, where = layered(configs, sets)
    vehicle, _ = layered(plants)
    extra = set(vehicle) - {"vehicle"}
    if extra:
        raise click.UsageError(f"--plant takes vehicle fragments ([vehicle]); {', '.join(plants)} also has "
                               f"{', '.join(sorted(extra))}: give those with --config")
    r = _load(run, load_run, salvage=salvage)
    with Progress("flying the dive again (simulations)", 2 * draws, quiet=as_json == "-") as bar:
        w = do_whatif(r, layers, where, vehicle, tuple(failed), draws, seed, lambda case: bar.update(1, case))
    save_run(w.run, output)
    from dpreplay.provenance import applied, generated, of_run, of_settings

    trace = dict(generated() + of_run(r) + of_settings(applied(configs, sets), "candidate")
                 + (of_settings(applied(plants), "plant") if plants else []))
    if report_path:
        from dpreplay.io.files import atomic_output
        from dpreplay.report.whatif import whatif_html

        with atomic_output(report_path) as fh:
            fh.write(whatif_html(w.summary, r, w.own_run, w.run, w.forcing.table, f"What if: {run}",
                                 trace.items()).encode())
    con = w.summary["consistency"]
    if not _json(as_json, {"output": output, "report": report_path, **w.summary, "trace": trace}):
        from dpreplay.report.whatif import consistency_text, criteria_rows

        click.echo(f"wrote {output}" + (f" and {report_path}" if report_path else ""))
        click.echo(f"own settings against the dive: {con['level']}  (" + ", ".join(
            f"{k} {consistency_text(v)}" for k, v in con.items() if isinstance(v, dict)) +
            "; pass within 10% (shares within 0.05), warn within 25% (0.15))")
        rows = [("criterion", "as flown", "own", "candidate", "change")]
        rows += [(name, a, o, c, ch) for name, _, a, o, c, ch in criteria_rows(w.summary)]
        wide = [max(len(str(r[i])) for r in rows) for i in range(5)]  # every column as wide as its widest cell
        for r in rows:
            click.echo("  " + f"{r[0]:<{wide[0]}s}  " + "  ".join(f"{str(x):>{wide[i + 1]}s}" for i, x in enumerate(r[1:4]))
                       + f"  {r[4]}")
    if con["level"] == "fail":
        click.echo("dpreplay: the dive's own settings do not reproduce the dive: plant or forcing is off, "
                   "the candidate's figures are not to be trusted (see the report)", err=True)
        sys.exit(1)


def model_line(d: dict) -> str:
    """What ran: the horizontal process model and why, the DVL's ping interval and the lock limits."""
    m = d.get("horizontal_model", "kinetic")
    why = {"kinetic": "6.3 with the commanded force from the Run", "kinematic": "no commanded force in the Run: "
           "velocity over ground a random walk, no bias"}[m]
    ping = d.get("dvl_ping_s")
    lim = d.get("lock_limits_s") or {}
    tail = (f"; DVL ping {ping:.2f} s, lock after {lim.get('uptime_s', 0):g} s, dropout {lim.get('max_dropout_s', 0):g} s"
            if ping else "; no DVL ping found")
    return f"model        {m} ({why}; --set estimators.horizontal.model=kinetic|kinematic){tail}"


def _print_diagnostics(d: dict) -> None:
    """Every figure with its level and the band that gives it (estimators/diagnostics.py, LIMITS)."""
    from dpreplay.estimators.diagnostics import LIMITS

    def row(what, value, lv, name, unit="", scale=1.0):
        p, w, _ = LIMITS[name]
        click.echo(f"    {what:22s} {value:>9s}  {lv:4s}  (pass <= {scale * p:g}{unit}, warn <= {scale * w:g}{unit})")

    for k in ("bottom_track", "water_track", "depth", "altitude"):
        m = d.get(k, {})
        if not m.get("updates"):
            click.echo(f"  {k:12s} no updates")
            continue
        click.echo(f"  {k:12s} {m['updates']} updates")
        row("NIS above chi2 95%", f"{_fmt(m['nis_outside_share'], '.1f', 100)}%", m["nis_outside_level"],
            "nis_outside_share", "%", 100)
        mo, mu = LIMITS["nis_mean_over"], LIMITS["nis_mean_under"]
        click.echo(f"    {'mean NIS / dof':22s} {_fmt(m.get('nis_mean_per_dof'), '.2f'):>9s}  "
                   f"{m.get('nis_mean_level', 'n/a'):4s}  (pass {1 / mu[0]:g}-{mo[0]:g}, warn {1 / mu[1]:g}-{mo[1]:g}; "
                   "below: warn, conservative)")
        row("longest gap", f"{_fmt(m['longest_gap_s'], '.1f')} s", m.get("longest_gap_level", "n/a"), "longest_gap_s", " s")
        for n, w in m["whiteness"].items():
            row(f"whiteness {n}", f"{_fmt(w.get('whiteness_outside_share'), '.0f', 100)}%", w["whiteness_level"],
                "whiteness_outside_share", "% of lags", 100)
    dv = d.get("dvl", {})
    if dv:
        click.echo(f"  DVL logic    suitable {_fmt(dv['suitable_share'], '.1f', 100)}% of the time")
        row("dead reckoning", f"{_fmt(dv.get('dead_reckoning_share'), '.1f', 100)}%", dv["dead_reckoning_level"],
            "dead_reckoning_share", "%", 100)
        row("unsuitable", f"{_fmt(dv.get('unsuitable_share'), '.1f', 100)}%", dv["unsuitable_level"],
            "unsuitable_share", "%", 100)
    if d.get("checks"):
        click.echo("  checks       " + ", ".join(f"{k} {v} samples" for k, v in d["checks"].items()))
    if not any(d.get(k, {}).get("updates") for k in ("bottom_track", "water_track", "depth", "altitude")):
        click.echo("  nothing to estimate from: no bottom-track, water-track, depth or altitude sample was valid; "
                   "no verdict (see `dpreplay info` for what the Run holds)")
    click.echo(f"  overall      {d.get('overall', 'n/a')}")


@main.command(context_settings=CONTEXT)
@click.option("-o", "--output", type=Output(".png", ".svg", ".pdf", what="the polar plot"), help="Polar plot to write (.png, .svg, .pdf).")
@click.option("--failed", multiple=True, type=click.IntRange(1, 64), help="A failed thruster (1-based, in the vehicle file's order: Merlin 1-8); repeat for several. The plot shows intact and failed.")
@click.option("--directions", type=click.IntRange(8, 3600), default=360, show_default=True, help="Number of directions.")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Vehicle/config TOML (damping, thrusters).")
@click.option("--set", "sets", multiple=True, help="Override a value, e.g. --set vehicle.thrusters.tau_max=1500.")
@json_option("Print the limits per direction as JSON.")
def capability(output, failed, directions, configs, sets, as_json):
    """The DP capability polar plot: the largest current held, per direction.

    Thesis 3.5 and app. E: from the thruster limit, T (3.31), the allocation and
    the tow-tank damping.

    \b
    Example:
      dpreplay capability -o capability.png --failed 5
    """
    _not_an_input(output, *configs)
    from dpreplay.config import replay_settings
    from dpreplay.control.capability import capability as cap

    _, model = replay_settings(configs, sets)
    cases = {"all thrusters": cap(model, directions)}
    if failed:
        from dpreplay.control.allocation import failed_out
        from dpreplay.control.params import ControlConfig

        avail = failed_out(ControlConfig(), model, failed)
        cases[f"thruster {', '.join(map(str, failed))} failed"] = cap(model, directions, avail)
    if output:
        from dpreplay.report.figures import capability_polar, save

        save(capability_polar(cases, f"DP capability, {model.name}"), output)
    if _json(as_json, {k: v.as_dict() for k, v in cases.items()}):
        return
    for k, v in cases.items():
        i = int(np.argmin(v.v_max))
        click.echo(f"{k}: {v.v_max.min():.2f} m/s at {np.degrees(v.beta[i]):.0f} deg (worst) to {v.v_max.max():.2f} m/s")
    if output:
        click.echo(f"wrote {output}")


@main.command(context_settings=CONTEXT)
@click.argument("inputs", nargs=-1, type=click.Path(exists=True, dir_okay=False))
@click.option("--target", required=True, type=click.Choice(["ekf", "damping", "thruster", "controller"]), help="What to fit.")
@click.option("-o", "--output", required=True, type=Output(".toml", what="a config fragment"), help="Config fragment to write (.toml); replay --config takes it.")
@click.option("--truth", "truths", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Ground truth CSV (from simulate), one per Run, in order: fit to the truth instead of the likelihood.")
@click.option("--holdout", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Runs only scored, not fitted (cross-validation).")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Config/fragments to start from (e.g. the identified damping for --target controller).")
@click.option("--set", "sets", multiple=True, help="Override a starting value.")
@click.option("--variant", type=click.Choice(["corrected", "as-flown"]), help="Model variant of the filters being tuned.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the simulations (--target controller).")
@click.option("--max-evaluations", "max_evaluations", type=click.IntRange(4, 10000), default=MAX_EVALUATIONS,
              show_default=True,
              help="Closed-loop evaluations the controller search may use (about 0.3 s each).")
@click.option("--report", "report_path", type=Output(".html", what="a fit report"), help="Write a fit report (self-contained HTML).")
@click.option("--scheduler", help="--target damping on many Runs: spread the per-Run work over Dask (local: a "
                                  "LocalCluster on this machine; tcp://HOST:8786: a running scheduler whose workers "
                                  "read the Run files themselves). Default: in this process.")
@click.option("--workers", type=click.IntRange(1, 512), help="Worker processes of --scheduler local [one per core].")
@json_option("Print the fit summary as JSON.")
@_salvage
def tune(inputs, target, output, truths, holdout, configs, sets, variant, seed, max_evaluations, report_path, scheduler,
         workers, as_json, salvage):
    """Fit what the data can tell and write it as a config fragment.

    \b
      ekf         Q and R of both EKFs from Runs: maximum likelihood of the
                  innovations (or, with --truth, least estimation error);
                  per value an uncertainty, and a warning when the data
                  cannot tell it (flat objective)
      damping     quadratic damping from a tow-tank table (CSV, as
                  datasets/thesis/tow-tank-drag.csv) or from Runs (eq. 3.14
                  with M known; also the thrust gain of the thruster map)
      thruster    frequency-thrust map from a pull-test table (CSV), compared
                  with the thesis' sine map on the same points
      controller  Lambda gains by closed-loop simulation of ch. 8 scenarios,
                  or, given replayed Runs, on the dives' own recovered
                  disturbance, pilot inputs and modes (as dpreplay whatif)

    \b
    Example:
      dpreplay tune datasets/thesis/tow-tank-drag.csv --target damping -o damping.toml
      dpreplay tune dive.mcap --target ekf -o ekf.toml --report ekf-fit.html
      dpreplay replay dive.mcap -o tuned.mcap --config ekf.toml

    A fit that does not converge says so and exits with status 1.
    """
    _not_an_input(output, *inputs, *truths, *holdout, *configs)
    _not_an_input(report_path, *inputs, *truths, *holdout, *configs)
    from dpreplay.config import control_settings, replay_settings, to_toml
    from dpreplay.io.files import atomic_output
    from dpreplay.io.mcapio import load_run
    from dpreplay.tune.run import tune as do_tune

    cfg, model = replay_settings(configs, sets, variant)
    ctrl = control_settings(configs, sets, variant)
    mcaps = [p for p in inputs if p.lower().endswith(".mcap")]
    if scheduler:  # the workers read the Runs; here only their metadata is checked
        from dpreplay.io.mcapio import summary

        for p in mcaps:
            try:
                summary(p)
            except Exception as e:  # noqa: BLE001 - the same message a full load would give
                raise click.UsageError(f"{p} is not a dpreplay Run ({e})")
        runs = mcaps
    else:
        runs = [_load(p, load_run, salvage=salvage, raw=False, **_recorded_streams(p)) for p in mcaps]
    tables = [_read_csv(p) for p in inputs if p.lower().endswith(".csv")]
    other = [p for p in inputs if not p.lower().endswith((".mcap", ".csv"))]
    if other:
        raise click.UsageError(f"inputs must be Runs (.mcap) or tables (.csv): {', '.join(other)}")
    if truths and len(truths) != len(runs):
        raise click.UsageError(f"give one --truth per Run ({len(runs)} Runs, {len(truths)} truths)")
    tr = [_read_csv(p) for p in truths] if truths else None
    hold = [_load(p, load_run, salvage=salvage, raw=False, **_recorded_streams(p)) for p in holdout]
    done = {}
    bar = Progress(f"fitting {target} (evaluations)", quiet=as_json == "-")

    def progress(what):  # the optimisers give no length: a line that counts the evaluations as they happen
        done[what] = done.get(what, 0) + 1
        bar.update(1, ", ".join(f"{k} {v}" for k, v in done.items()))

    if scheduler:
        if target != "damping" or not runs:
            raise click.UsageError("--scheduler spreads a joint damping fit over Runs (--target damping with .mcap inputs)")
        from dpreplay.fleet import dask_client

        with dask_client(scheduler, workers) as client:  # the workers read the Run files
            res = do_tune(target, [os.path.abspath(p) for p in runs], tables, cfg, ctrl, model, tr, hold, seed,
                          max_evaluations, progress, client)
    else:
        res = do_tune(target, runs, tables, cfg, ctrl, model, tr, hold, seed, max_evaluations, progress)
    bar.close()
    from dpreplay.tune import fragment_header

    header = fragment_header(res, f"dpreplay tune --target {target}\ninputs: {', '.join(inputs) or '(simulation)'}")
    with atomic_output(output) as fh:
        fh.write(to_toml(res.fragment, header).encode())
    from dpreplay.provenance import applied, generated, of_files, of_settings

    trace = dict(generated() + of_files(list(inputs)) + of_settings(applied(configs, sets)))
    if report_path:
        from dpreplay.report.fit import fit_report

        with atomic_output(report_path) as fh:
            fh.write(fit_report(res, list(inputs), trace.items()).encode())
    if not _json(as_json, {"target": target, "output": output, "converged": res.converged,
                           "warnings": res.warnings, "fragment": res.fragment, "summary": res.summary, "trace": trace}):
        click.echo(f"wrote {output}" + (f" and {report_path}" if report_path else ""))
        _print_fit(res)
    if not res.converged:
        click.echo(f"dpreplay: the {target} fit did not converge; the fragment is the best point found", err=True)
        sys.exit(1)


def _read_csv(path):
    import pandas as pd

    try:
        return pd.read_csv(path, comment="#")
    except Exception as e:  # noqa: BLE001 - any parse error is the user's file
        raise click.UsageError(f"{path}: not a readable CSV table ({e})")


def _print_fit(res) -> None:
    from dpreplay.tune import fit_lines

    for line in fit_lines(res):
        click.echo(line)


@main.command(context_settings=CONTEXT)
@click.argument("manifest", type=click.Path(exists=True))
@click.option("-o", "--output", "outdir", required=True, type=click.Path(file_okay=False),
              help="Folder for the dives' outputs (OUTDIR/<dive id>/run.mcap, report.html) and the fleet's.")
@click.option("--scheduler", default="local", show_default=True,
              help="local: a Dask LocalCluster on this machine; or tcp://HOST:8786, a running Dask scheduler.")
@click.option("--workers", type=click.IntRange(1, 512), help="Worker processes of the local cluster [one per core].")
@click.option("--config", "configs", multiple=True, type=click.Path(exists=True, dir_okay=False),
              help="Config TOML or tune fragment for every dive's replay; several are applied in order.")
@click.option("--set", "sets", multiple=True, help="Override a config value for every dive.")
@click.option("--force", is_flag=True, help="Redo dives whose outputs are up to date.")
@click.option("--no-reports", is_flag=True, help="No report.html per dive (the fleet table and fleet.html are written): "
              "drawing a short dive's figures takes longer than replaying it.")
@click.option("--tune", "tune_targets", default="", metavar="ekf,damping",
              help="Fit these per dive (tune --target): fragments OUTDIR/<dive id>/tune-<target>.toml, the values "
                   "and their uncertainties in the fleet table, and their trends over date.")
@json_option("Print the fleet summary as JSON.")
def batch(manifest, outdir, scheduler, workers, configs, sets, force, no_reports, tune_targets, as_json):
    """A fleet's dives on Dask: per dive ingest -> replay -> metrics -> report,
    then the fleet table and report.

    \b
    MANIFEST is a TOML file of [[dive]] tables, a CSV file, or a folder with one
    folder per dive (datasets/fleet-manifest.toml shows the fields: id, files,
    rig, vehicle, test, date). Outputs:
      OUTDIR/<dive id>/run.mcap, report.html, dive.json (tune-<target>.toml)
      OUTDIR/fleet.parquet   one row per dive: metrics, levels, diagnostics,
                             fitted values (--tune), failures
      OUTDIR/fleet.html      trends over date per vehicle, distributions, dives

    \b
    A dive whose inputs (sha256), settings and dpreplay version match its
    dive.json is skipped (--force redoes it): an interrupted batch started again
    finishes the rest. A dive that fails is recorded with its stage and message
    and the others go on; the exit status is 1 when any dive failed.

    \b
    Example:
      dpreplay simulate --fleet 6 -o fleet --seed 1
      dpreplay batch fleet/manifest.toml -o fleet-out --workers 2
    A cluster: `dask scheduler` on one machine, `dask worker tcp://HOST:8786` on
    the others (dpreplay installed), then --scheduler tcp://HOST:8786 (docs/fleet.md).
    """
    import pandas as pd

    from dpreplay.config import replay_settings
    from dpreplay.fleet import dask_client, fleet_frame, read_manifest, run_fleet
    from dpreplay.io.files import atomic_output
    from dpreplay.provenance import applied, generated, of_files, of_settings
    from dpreplay.report.fleet import fleet_html, fleet_trends

    from dpreplay.fleet import TUNE_TARGETS

    targets = tuple(t.strip() for t in tune_targets.split(",") if t.strip())
    bad = [t for t in targets if t not in TUNE_TARGETS]
    if bad:
        raise click.UsageError(f"--tune {bad[0]}: a batch fits {', '.join(TUNE_TARGETS)} per dive")
    dives = read_manifest(manifest)
    replay_settings(configs, sets)  # a wrong setting is refused before any dive starts
    if os.path.exists(outdir) and not os.path.isdir(outdir):
        raise click.UsageError(f"{outdir}: exists and is not a folder")
    os.makedirs(outdir, exist_ok=True)
    _not_an_input(os.path.join(outdir, "fleet.html"), manifest)
    counts = {"done": 0, "skipped": 0, "failed": 0}
    with dask_client(scheduler, workers) as client:
        if as_json != "-":
            click.echo(f"{len(dives)} dives on {scheduler}; Dask dashboard: {client.dashboard_link}", err=True)
        with Progress("dives", len(dives), quiet=as_json == "-") as bar:
            def progress(row):
                counts[row["status"]] += 1
                bar.update(1, ", ".join(f"{k} {v}" for k, v in counts.items()))

            rows = run_fleet(dives, os.path.abspath(outdir), client, configs, sets, force, progress, targets,
                             reports=not no_reports)
    df = fleet_frame(rows)
    trends = fleet_trends(df)
    with atomic_output(os.path.join(outdir, "fleet.parquet")) as fh:
        typed = df.assign(date=pd.to_datetime(df["date"], errors="coerce"))  # a date, not text, for a reader's filters
        typed.astype({c: "string" for c in typed.columns if typed[c].dtype == object}).to_parquet(fh, index=False)
    trace = dict(generated() + of_files([manifest], "manifest") + of_settings(applied(configs, sets), "settings for every dive"))
    with atomic_output(os.path.join(outdir, "fleet.html")) as fh:
        fh.write(fleet_html(df, trends, trace.items()).encode())
    failed = df[df["status"] == "failed"]
    if not _json(as_json, {"dives": len(df), **counts, "failed_dives": failed[["id", "stage", "error"]].to_dict("records"),
                           "trends": trends, "trace": trace}):
        click.echo(f"wrote {outdir}/fleet.parquet and fleet.html: {counts['done']} done, {counts['skipped']} up to date, "
                   f"{counts['failed']} failed")
        for r in failed.itertuples():
            click.echo(f"  failed {r.id} at {r.stage}: {r.error}")
    if len(failed):
        sys.exit(1)


@main.group(context_settings=CONTEXT, cls=_Group)
def report():
    """Test plans and results reports (self-contained HTML, Markdown, JSON)."""


@report.command("plan", context_settings=CONTEXT)
@click.argument("plan_file", required=False, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=Output(".html", ".md", ".pdf", what="a plan"), help="PLAN.html, PLAN.md for Markdown, or PLAN.pdf (printed by headless Chromium).")
def report_plan(plan_file, output):
    """The test plan as the document a team takes to sea: ordered tests, a
    checklist per procedure, what to log (signal names), acceptance criteria,
    space for notes. Without PLAN_FILE: the ch. 8 programme of the thesis."""
    _not_an_input(output, *([plan_file] if plan_file else []))
    _printable(output)
    from dpreplay.provenance import generated, of_files
    from dpreplay.report.plan import plan_html, plan_markdown

    plan = _plan(plan_file)
    trace = generated() + (of_files([plan_file], "plan file") if plan_file else [("plan file", "the built-in ch. 8 plan")])
    text = plan_markdown(plan, trace) if output.lower().endswith(".md") else plan_html(plan, trace)
    _write_document(output, text)
    click.echo(f"wrote {output} ({len(plan.tests)} tests)")


def _printable(output: str) -> None:
    """Refuse a .pdf before any work when no browser can print it."""
    if output.lower().endswith(".pdf"):
        from dpreplay.report.pdf import browser, no_browser

        if browser() is None:
            raise click.UsageError(no_browser(output))


def _write_document(output: str, html: str) -> None:
    """A report or plan as the extension says: .pdf printed by headless Chromium, else the text itself."""
    from dpreplay.io.files import atomic_output

    if output.lower().endswith(".pdf"):
        from dpreplay.report.pdf import write_pdf

        write_pdf(html, output)
        return
    with atomic_output(output) as fh:
        fh.write(html.encode())


def _plan(path):
    from dpreplay.config import load_toml
    from dpreplay.report.plan import default_plan, plan_from_dict

    return default_plan() if path is None else plan_from_dict(load_toml(path), path)


@report.command("results", context_settings=CONTEXT)
@click.argument("runs", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=Output(".html", ".pdf", what="a report"), help="REPORT.html to write, or REPORT.pdf (printed by headless Chromium).")
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), help="Plan TOML (default: the ch. 8 plan).")
@click.option("--test", "test_id", help="Which plan test the Runs are (default: from each Run's metadata).")
@click.option("--compare", "compare_cfg", type=click.Path(exists=True, dir_okay=False), help="A config fragment: replay each Run with it too and plot both.")
@click.option("--truth", "truths", multiple=True, type=click.Path(exists=True, dir_okay=False), help="Truth CSV per Run (simulations): drawn in the North-East plot.")
@json_option("The summary of every metric")
@_salvage
def report_results(runs, output, plan_file, test_id, compare_cfg, truths, as_json, salvage):
    """Results of Runs against a test plan: per test the metrics with pass /
    warn / fail, the generic station-keeping and estimator metrics, figures
    (North-East with the 0.2 m circle, estimates with +-2 sigma, innovations
    and NIS, DVL and mode timelines, forces and thrusters, DP capability) and
    the overall verdict. Runs that have not been replayed are replayed first
    (corrected variant). Exit status 0 whatever the verdict; read --json."""
    _not_an_input(output, *runs, plan_file, compare_cfg, *truths)
    _not_an_input(as_json, *runs, plan_file, compare_cfg, *truths)
    _printable(output)
    import pandas as pd

    from dpreplay.config import control_settings, replay_settings
    from dpreplay.io.mcapio import load_run
    from dpreplay.provenance import applied
    from dpreplay.report.results import ResultsJob

    plan = _plan(plan_file)
    if test_id and plan.find(test_id) is None:
        raise click.UsageError(f"--test {test_id}: not in the plan ({', '.join(t.id for t in plan.tests)})")
    compare = ((os.path.basename(compare_cfg), *replay_settings([compare_cfg]), control_settings([compare_cfg]),
                applied([compare_cfg])) if compare_cfg else None)
    job = ResultsJob([lambda p=p: _load(p, load_run, salvage=salvage, raw=False) for p in runs], [os.path.basename(p) for p in runs],
                     plan, test_id, (*replay_settings(), control_settings()), compare,
                     [pd.read_csv(t) for t in truths] if truths else None, applied())
    with Progress("report (stages)", len(job.stages), quiet=as_json == "-") as bar:
        for label, step in job.stages:
            bar.update(0, label)
            step()
            bar.update(1)
    summ, html = job.summary, job.html
    _write_document(output, html)
    if not _json(as_json, summ, sort_keys=True):
        click.echo(f"wrote {output}: overall {summ['overall']}")
        for r in summ["runs"]:
            click.echo(f"  {r['file']}: {r['test'] or 'no test'} -> {r['verdict']}")
