"""`dpreplay live`: per-sample latency from the bytes' arrival to the estimate
handed on (median and p99), with and without the Foxglove server attached, how
fast a stream may come before the reader falls behind, and what a pass of the
estimators costs deep into a long dive.

    python3 benchmarks/bench_live.py [--seconds 60] [--speeds 1,4,16,64] [--hours 1,4,12]

A simulated station-keeping log (generated at run time) is served over loopback
TCP at its 10 Hz pace times each speed, ``--seconds`` of wall time each (so a
faster stream carries more samples); `live` records it and steps the estimators
on as it does at sea (a pass every second; a row is handed on once the checks
have settled it, a second after its sample). The latency of a row is the wall
time it was handed on minus its arrival time (the capture stamps each line on
arrival, and the Run's time is that stamp). "Falls behind": the reader's last
line arrives later than the server sent it by more than a second.

Arrival to stamp (``--stamps RATES``, e.g. ``10,1000``): a server in another
process sends the log's sentences (without stamps) over loopback TCP at each
rate, one ``send`` per line, noting its wall time before each; ``live`` records
them with the estimators and the status on, while a CPU-bound process competes
for each core. A line's delay is its capture stamp minus its send time: the
reader thread's stamp, whatever the estimators are doing.

Pass cost: a capture of ``--hours`` of 10 Hz data (a simulated one-hour tour,
repeated with shifted stamps), 5 s more of it, and a pass of ``LiveEstimates``
(the median of five such) (the new text read on, the checks, the filters stepped over the new
samples), against the baseline in the same process: ingest and ``run_stack`` of
the whole capture, which is what a pass cost before the filters were stepped.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np
import pandas as pd


def simulated(folder: str, seconds: float) -> tuple[bytes, str]:
    """``seconds`` of a simulated 10 Hz log: 10 min simulated, repeated with shifted stamps as needed."""
    log = os.path.join(folder, "sk.log")
    base = min(seconds, 600.0)
    subprocess.run([sys.executable, "-m", "dpreplay", "simulate", "station_keeping_seabed", "-o", log, "--duration",
                    str(base), "--seed", "2"], check=True, capture_output=True)
    first = open(log, "rb").read().splitlines(keepends=True)
    lines = []
    for k in range(int(np.ceil(seconds / base))):
        for ln in first:
            stamp, rest = ln.split(b" ", 1)
            lines.append(b"%.3f %s" % (float(stamp) + base * k, rest))
    return b"".join(lines), os.path.join(folder, "sk.rig.toml")


def one(data: bytes, rig, est, model, speed: float, viewer: bool, folder: str, every_s: float = 1.0) -> dict:
    from dpreplay.live import Capture, FoxglovePublisher, LiveEstimates, Source, run_live, serve

    port, ready = [], threading.Event()
    sent = {}

    def served():
        sent["t0"] = time.time()
        serve(data, speed=speed, ready=lambda p: (port.append(p), ready.set()))
        sent["t1"] = time.time()
    th = threading.Thread(target=served, daemon=True)
    th.start()
    ready.wait(10)
    path = os.path.join(folder, f"live-{speed:g}-{int(viewer)}.capture.log")
    if os.path.exists(path):
        os.remove(path)
    handed = []
    pub = FoxglovePublisher(port=0) if viewer else None
    t0 = time.time()
    done = run_live(Source("tcp", ("127.0.0.1", port[0])), Capture(path), rig, publisher=pub,  # as `dpreplay live`
                    estimates=LiveEstimates(path, rig, est, model, every_s=every_s),
                    on_estimates=lambda start, e, i, lk: handed.append((time.time(), pd.Timestamp(start).timestamp(),
                                                                         e["t"].to_numpy(float))))
    th.join(30)
    if pub is not None:
        pub.close()
    lat = np.concatenate([w - (s + t) for w, s, t in handed]) if handed else np.array([np.nan])
    streaming = [w - (s + t) for w, s, t in handed[:-1]]  # rows handed on while the stream lasted
    lat_stream = np.concatenate(streaming) if streaming else np.array([np.nan])
    # rows that came from a second after the first estimates on (the first wait for the DVL's first readings)
    first_w = handed[0][0] if handed else 0.0
    settled = [(w - (s + t))[s + t >= first_w + 1.0] for w, s, t in handed[:-1]]
    lat_settled = np.concatenate(settled) if settled else np.array([])
    lat_settled = lat_settled if len(lat_settled) else np.array([np.nan])
    served_s = sent.get("t1", time.time()) - sent["t0"]
    return {"speed": speed, "rate_hz": 10.0 * speed, "viewer": viewer, "lines": done["lines"],
            "served_hz": done["lines"] / served_s if served_s > 0 else float("nan"),
            "median_s": float(np.median(lat_stream)), "p99_s": float(np.percentile(lat_stream, 99)),
            "rows": int(sum(len(t) for _, _, t in handed)), "lag_s": float(done["seconds"] + t0 - sent.get("t1", t0)),
            "all_median_s": float(np.median(lat)), "settled_median_s": float(np.median(lat_settled)),
            "settled_p99_s": float(np.percentile(lat_settled, 99)), "settled_rows": int(np.isfinite(lat_settled).sum())}


SENDER = r"""
import socket, sys, time, numpy as np
lines, rate, out, base = open(sys.argv[1], "rb").read().splitlines(), float(sys.argv[2]), sys.argv[3], float(sys.argv[4])
now = lambda: base + time.monotonic()  # live's own clock (HostClock): the delays need no clock mapping
srv = socket.socket(); srv.bind(("127.0.0.1", 0)); srv.listen(1)
print(srv.getsockname()[1], flush=True)
conn, _ = srv.accept(); conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
sent = np.empty(len(lines)); t0 = now() + 0.2
for k, ln in enumerate(lines):
    while now() < t0 + k / rate:
        time.sleep(min(0.001, max(0.0, t0 + k / rate - now())))
    sent[k] = now(); conn.sendall(ln + b"\r\n")
conn.close(); np.save(out, sent)
"""


def stamp_delay(data: bytes, rig, est, model, rate_hz: float, seconds: float, folder: str, compete: int,
                process: bool = True) -> dict:
    """Capture stamp minus send time of every line sent at ``rate_hz`` for ``seconds``, with ``compete``
    CPU-bound processes running and the estimators stepping on; the reader in a process of its own
    (``Source``, as `dpreplay live` runs it) or a thread (``process`` False)."""
    from dpreplay.live import tcp_source

    from dpreplay.live import Capture, HostClock, LiveEstimates, Source, run_live

    if not process:  # a thread reader waits for the interpreter's lock: hand it over every 1 ms, not 5
        sys.setswitchinterval(0.001)
    body = [ln.split(b" ", 1)[1] for ln in data.splitlines()[:int(rate_hz * seconds)]]
    src = os.path.join(folder, f"send-{rate_hz:g}.txt")
    with open(src, "wb") as fh:
        fh.write(b"\n".join(body) + b"\n")
    out = os.path.join(folder, f"sent-{rate_hz:g}.npy")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(compete)]
    try:
        clock = HostClock()
        sender = subprocess.Popen([sys.executable, "-c", SENDER, src, str(rate_hz), out, repr(clock.base)],
                                  stdout=subprocess.PIPE)
        port = int(sender.stdout.readline())
        path = os.path.join(folder, f"stamps-{rate_hz:g}.capture.log")
        if os.path.exists(path):
            os.remove(path)
        run_live(Source("tcp", ("127.0.0.1", port)) if process else tcp_source("127.0.0.1", port), Capture(path), rig,
                 estimates=LiveEstimates(path, rig, est, model), clock=clock)
        sender.wait(60)
    finally:
        for h in hogs:
            h.kill()
    sent = np.load(out)
    stamps = np.array([float(x.split(b" ", 1)[0]) for x in open(path, "rb").read().splitlines()])
    d = (stamps[:len(sent)] - sent) * 1000.0
    return {"rate_hz": rate_hz, "lines": len(stamps), "sent": len(sent), "median_ms": float(np.median(d)),
            "p99_ms": float(np.percentile(d, 99)), "max_ms": float(d.max()),
            "distinct_stamps": int(len(np.unique(stamps)))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--speeds", default="1,4,16,64,256,1024", help="times the log's 10 Hz (each with Foxglove off and on)")
    ap.add_argument("--hours", default="1,4,12", help="dive lengths for the pass cost (empty: skip)")
    ap.add_argument("--stamps", default="", help="rates (Hz) for arrival -> stamp, e.g. 10,1000 (empty: skip)")
    ap.add_argument("--causal", action="store_true", help="causal checks and a pass every 0.1 s, as `live --causal`")
    ap.add_argument("--compete", type=int, default=2, help="CPU-bound processes during --stamps")
    a = ap.parse_args()
    from dpreplay.config import load_rig, replay_settings
    from dpreplay.live import CAUSAL_EVERY_S, LiveEstimates

    est, model = replay_settings((), ("estimators.checks.causal=true",) if a.causal else ())
    every = CAUSAL_EVERY_S if a.causal else 1.0
    with tempfile.TemporaryDirectory() as d:
        speeds = [float(x) for x in a.speeds.split(",")]
        data, rig_path = simulated(d, a.seconds * max(speeds))
        lines = data.splitlines()
        rig = load_rig(rig_path)
        warm = os.path.join(d, "warm.log")
        with open(warm, "wb") as fh:  # compiled before the clock runs: whole passes, then passes of new rows
            fh.write(b"\n".join(data.splitlines()[:300]) + b"\n")
        warming = LiveEstimates(warm, rig, est, model, every_s=0.0)
        for k in range(300, 340, 10):
            warming.update()
            with open(warm, "ab") as fh:
                fh.write(b"\n".join(data.splitlines()[k:k + 10]) + b"\n")
        warming.update(final=True)
        for rate in [float(x) for x in a.stamps.split(",") if x]:
            for process in (True, False):
                r = stamp_delay(data, rig, est, model, rate, a.seconds, d, a.compete, process)
                print(f"arrival -> stamp at {rate:g} Hz, reader {'process' if process else 'thread '}, {a.compete} "
                      f"CPU-bound processes competing: median {r['median_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, max "
                      f"{r['max_ms']:.1f} ms ({r['lines']} of {r['sent']} lines, {r['distinct_stamps']} distinct stamps)",
                      flush=True)
        if a.stamps:
            return
        results = []
        for speed in speeds:
            part = b"\n".join(lines[:int(10 * speed * a.seconds)]) + b"\n"
            for viewer in (False, True):
                results.append(one(part, rig, est, model, speed, viewer, d, every))
                r = results[-1]
                print(f"{r['rate_hz']:6.0f} Hz (served at {r['served_hz']:.0f} Hz), viewer {'on ' if viewer else 'off'}: "
                      f"latency median {r['median_s']:.2f} s, p99 {r['p99_s']:.2f} s while streaming ({r['rows']} rows of "
                      f"{r['lines']} lines); the {r['settled_rows']} rows from 1 s after the first estimates: median "
                      f"{r['settled_median_s'] * 1000:.1f} ms, p99 {r['settled_p99_s'] * 1000:.1f} ms; reader done "
                      f"{r['lag_s']:+.2f} s after the server", flush=True)
        for viewer in (False, True):
            kept = [r["served_hz"] for r in results if r["viewer"] == viewer and r["lag_s"] <= 1.0]
            fell = [r["served_hz"] for r in results if r["viewer"] == viewer and r["lag_s"] > 1.0]
            print(f"viewer {'on ' if viewer else 'off'}: kept up to {max(kept) if kept else float('nan'):.0f} Hz served"
                  + (f"; fell behind at {min(fell):.0f} Hz" if fell else "; fell behind at no rate tried"))
        for hours in [float(h) for h in a.hours.split(",") if h]:
            r = pass_cost(d, hours, est, model)
            print(f"pass at {hours:g} h of 10 Hz data ({r['samples']} samples), 5 s new: {r['pass_s'] * 1000:.0f} ms; "
                  f"baseline (ingest + run_stack of the whole capture) {r['whole_s'] * 1000:.0f} ms: "
                  f"{r['whole_s'] / r['pass_s']:.1f}x")


def pass_cost(folder: str, hours: float, est, model) -> dict:
    """One pass of ``LiveEstimates`` with 5 s new after ``hours`` of data, and the whole-capture baseline."""
    from dpreplay.config import load_rig
    from dpreplay.estimators.stack import run_stack
    from dpreplay.ingest import ingest_files
    from dpreplay.live import LiveEstimates
    from dpreplay.replay import estimator_inputs, resolution_of

    tour = os.path.join(folder, "tour.log")
    if not os.path.exists(tour):
        subprocess.run([sys.executable, "-m", "dpreplay", "simulate", "tour", "-o", tour, "--duration", "3600", "--seed",
                        "2"], check=True, capture_output=True)
    rig = load_rig(os.path.join(folder, "tour.rig.toml"))
    one_hour = open(tour, "rb").read().splitlines(keepends=True)
    lines = []
    for k in range(int(np.ceil(hours))):
        for ln in one_hour:
            stamp, rest = ln.split(b" ", 1)
            lines.append(b"%.3f %s" % (float(stamp) + 3600.0 * k, rest))
    lines = lines[:int(hours * 36000)]
    cap = os.path.join(folder, f"pass-{hours:g}.capture.log")
    reps = 5
    with open(cap, "wb") as fh:
        fh.write(b"".join(lines[:-50 * (reps + 1)]))
    warm = ingest_files([tour], rig)  # the whole-log kernels compiled before the clock runs
    run_stack(estimator_inputs(warm).iloc[:600], est, model, False, resolution_of(warm))
    live = LiveEstimates(cap, rig, est, model)
    live.update()  # the capture so far: the first pass
    times = []
    for k in range(reps + 1, 0, -1):  # then passes of 5 s new each; the first warms (compiled already)
        with open(cap, "ab") as fh:
            fh.write(b"".join(lines[len(lines) - 50 * k:len(lines) - 50 * (k - 1)]))
        t0 = time.perf_counter()
        live.update()
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times[1:]))
    t0 = time.perf_counter()
    run = ingest_files([cap], rig)
    run_stack(estimator_inputs(run), est, model, False, resolution_of(run))
    whole = time.perf_counter() - t0
    return {"samples": len(lines), "pass_s": dt, "whole_s": whole}


if __name__ == "__main__":
    main()
