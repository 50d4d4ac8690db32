"""``dpreplay live``."""

from __future__ import annotations

import sys

import click

from dpreplay import live as lv
from dpreplay.bounds import Bound
from dpreplay.commands._options import (CAUSAL, CAUSAL_SET, CONTEXT, FORMAT_SPEC, host_port, json_option, LATITUDE,
    NOMINAL_RATE, not_an_input, Number, RUN_OUT, STOP, string_format)
from dpreplay.commands._output import emit_json, print_counts
from dpreplay.config import control_settings, load_rig, replay_settings, rig_with
from dpreplay.ingest import summarize
from dpreplay.io.mcapio import save_run
from dpreplay.provenance import applied


@click.command(context_settings=CONTEXT)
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
@string_format(help="A built-in string format (default: found from the content).")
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
    picked = [x for x in (tcp, udp, device, follow) if x]
    if len(picked) != 1:
        raise click.UsageError("give one source: --tcp, --udp, --serial or --follow")
    not_an_input(record, *([follow] if follow else []), *configs)
    capture = record + ".capture.log"
    not_an_input(capture, *([follow] if follow else []))
    sets = sets + CAUSAL_SET if causal else sets
    rcfg = rig_with(load_rig(rig), rate_hz=rate, latitude_deg=latitude, fmt=fmt, format_spec=format_spec)
    if plc_files and rcfg.plc is None:
        raise click.UsageError("--plc needs --rig with a [plc] mapping (the trace's columns to signal names), as ingest does")
    est, model = replay_settings(configs, sets)
    ctrl = control_settings(configs, sets)
    if tcp:  # opened by the reader process (live.ProcessReader)
        source = lv.Source("tcp", host_port(tcp, "--tcp", "127.0.0.1"))
    elif udp:
        host, port = host_port(udp, "--udp", bind_host)
        source = lv.Source("udp", (port, host))
    elif device:
        source = lv.Source("serial", (device, baud))
    else:
        source = lv.Source("follow", (follow,), {"idle_end_s": idle_end})
    tty = sys.stderr.isatty()
    last = {"t": 0.0}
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
    session = lv.LiveSession(source, capture, rcfg, est, model, ctrl, plc_files=plc_files, causal=causal,
                             duration_s=duration, publisher=pub, applied=applied(configs, sets),
                             alarms=lv.Alarms(no_data_s=alarm_no_data, stale_s=alarm_stale, gated_s=alarm_gated,
                                              wild_n=alarm_wild))

    def show(st):
        text = lv.status_text(st, session.estimates.latest)
        if tty:
            sys.stderr.write("\r" + text[:240].ljust(120))
            sys.stderr.flush()
        elif st.t_host - last["t"] >= 10.0:
            click.echo(text, err=True)
            last["t"] = st.t_host

    def alarm(ev):
        sys.stderr.write(("\n" if tty else "") + f"dpreplay live: ALARM {ev[1]} {ev[2]}\n")

    try:
        res = session.record(show, alarm, stop=STOP.is_set)
    finally:
        if pub is not None:
            pub.close()
    if tty:
        sys.stderr.write("\n")
    out, done, notes = res.run, res.done, res.notes
    save_run(out, record)
    s = summarize(out)
    for n in notes:
        click.echo(f"dpreplay live: note: {n}", err=True)
    if not emit_json(as_json, {"record": record, "capture": capture, **done, "notes": notes,
                           "events": [{"t_unix": t, "kind": k, "detail": d} for t, k, d in done["events"]],
                           "lines_accepted": s["lines_accepted"],
                           "lines_rejected": s["lines_rejected"], "rejected_by_reason": s["rejected_by_reason"]}):
        click.echo(f"wrote {record} and {capture}: {done['lines']} {done['unit']} in {done['seconds']:.1f} s")
        print_counts(s)
