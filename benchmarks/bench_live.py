"""`dpreplay live`: per-sample latency from the bytes' arrival to the estimate
handed on (median and p99), with and without the Foxglove server attached, and
how fast a stream may come before the reader falls behind.

    python3 benchmarks/bench_live.py [--seconds 60] [--speeds 1,4,16,64]

A simulated station-keeping log (generated at run time) is served over loopback
TCP at its 10 Hz pace times each speed, ``--seconds`` of wall time each (so a
faster stream carries more samples); `live` records it and runs the estimators
on the capture as it does at sea (every 5 s, on the whole capture; a row is handed
on once it is a second old). The latency of a row is the wall time it was handed
on minus its arrival time (the capture stamps each line on arrival, and the Run's
time is that stamp). "Falls behind": the reader's last line arrives later than the
server sent it by more than a second (lines queue in the socket).

The baseline, in the same process, is the same pass of the estimators run once on
the finished recording (what `replay` does): the live cost is that pass repeated.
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
    log = os.path.join(folder, "sk.log")
    subprocess.run([sys.executable, "-m", "dpreplay", "simulate", "station_keeping_seabed", "-o", log, "--duration",
                    str(seconds), "--seed", "2"], check=True, capture_output=True)
    return open(log, "rb").read(), os.path.join(folder, "sk.rig.toml")


def one(data: bytes, rig, est, model, speed: float, viewer: bool, folder: str) -> dict:
    from dpreplay.live import Capture, FoxglovePublisher, LiveEstimates, run_live, serve, tcp_source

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
    done = run_live(tcp_source("127.0.0.1", port[0]), Capture(path), rig, publisher=pub,
                    estimates=LiveEstimates(path, rig, est, model),
                    on_estimates=lambda start, e, i, lk: handed.append((time.time(), pd.Timestamp(start).timestamp(),
                                                                         e["t"].to_numpy(float))))
    th.join(30)
    if pub is not None:
        pub.close()
    lat = np.concatenate([w - (s + t) for w, s, t in handed]) if handed else np.array([np.nan])
    streaming = [w - (s + t) for w, s, t in handed[:-1]]  # rows handed on while the stream lasted
    lat_stream = np.concatenate(streaming) if streaming else np.array([np.nan])
    return {"speed": speed, "rate_hz": 10.0 * speed, "viewer": viewer, "lines": done["lines"],
            "median_s": float(np.median(lat_stream)), "p99_s": float(np.percentile(lat_stream, 99)),
            "rows": int(sum(len(t) for _, _, t in handed)), "lag_s": float(done["seconds"] + t0 - sent.get("t1", t0)),
            "all_median_s": float(np.median(lat))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--speeds", default="1,4,16,64")
    a = ap.parse_args()
    from dpreplay.config import load_rig, replay_settings
    from dpreplay.estimators.stack import run_stack
    from dpreplay.ingest import ingest_files
    from dpreplay.live import LiveEstimates
    from dpreplay.replay import estimator_inputs, resolution_of

    est, model = replay_settings()
    with tempfile.TemporaryDirectory() as d:
        speeds = [float(x) for x in a.speeds.split(",")]
        data, rig_path = simulated(d, a.seconds * max(speeds))
        lines = data.splitlines()
        rig = load_rig(rig_path)
        warm = os.path.join(d, "warm.log")
        with open(warm, "wb") as fh:
            fh.write(b"\n".join(data.splitlines()[:50]) + b"\n")
        LiveEstimates(warm, rig, est, model).update(final=True)  # compiled before the clock runs
        results = []
        for speed in speeds:
            part = b"\n".join(lines[:int(10 * speed * a.seconds)]) + b"\n"
            for viewer in (False, True) if speed == 1.0 else (False,):
                results.append(one(part, rig, est, model, speed, viewer, d))
                r = results[-1]
                print(f"{r['rate_hz']:6.0f} Hz, viewer {'on ' if viewer else 'off'}: latency median {r['median_s']:.2f} s, "
                      f"p99 {r['p99_s']:.2f} s while streaming ({r['rows']} rows of {r['lines']} lines); "
                      f"reader done {r['lag_s']:+.2f} s after the server")
        cap = os.path.join(d, "live-1-0.capture.log")
        t0 = time.perf_counter()
        run = ingest_files([cap], rig)
        run_stack(estimator_inputs(run), est, model, False, resolution_of(run))
        base = time.perf_counter() - t0
        n = len(run.streams["togsnav"])
        print(f"baseline: one pass (ingest + estimators) on the {a.seconds:g} s recording: {base * 1000:.0f} ms "
              f"({n} samples); live repeats it every 5 s (or 5x the pass time) on the capture so far")


if __name__ == "__main__":
    main()
