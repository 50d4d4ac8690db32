"""Ingest speed: dpreplay's TOGSNAV parser and the whole ingest to MCAP, against a
straightforward line-by-line Python parser (split on commas, float() each field,
a DataFrame, Parquet) measured in the same process on the same generated capture.

    python benchmarks/bench_ingest.py [--lines 1000000]

The capture is generated at run time (timestamped $IKM1 lines, four beam ranges,
bottom-lock dropouts, 0.1% damaged lines); nothing large is committed.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import tracemalloc

import numpy as np
import pandas as pd

from dpreplay.config import RigConfig
from dpreplay.ingest import ingest_files
from dpreplay.io.mcapio import save_run
from dpreplay.parsers.spec import builtin_spec
from dpreplay.parsers.togsnav import TogsnavOptions, parse_togsnav


def generate(n: int, seed: int = 1, t0: float = 1367057702.0) -> bytes:
    """n timestamped $IKM1 lines at 10 Hz from Unix time t0."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) * 0.1
    hea = np.mod(200 + np.cumsum(rng.normal(0, 0.05, n)), 360)
    pit = rng.normal(1.0, 0.3, n)
    rol = rng.normal(-0.5, 0.3, n)
    dep = 20 + np.cumsum(rng.normal(0, 0.002, n))
    lock = rng.random(n) > 0.05
    u = rng.normal(0.1, 0.05, n)
    v = rng.normal(0.0, 0.05, n)
    alt = 1.5 + rng.normal(0, 0.02, n)
    acc = rng.normal(0, 0.02, (n, 3)) + [0.17, -0.09, -9.8]
    gyr = rng.normal(0, 2e-5, (n, 3))
    lines = []
    for i in range(n):
        if lock[i]:
            bv = f"{u[i]:+05.2f},{v[i]:+05.2f},{alt[i]:06.2f},{alt[i]:06.2f},{alt[i]:06.2f},{alt[i]:06.2f}"
        else:
            bv = "-9.99,-9.99,000.00,000.00,000.00,000.00"
        lines.append(
            f"{t[i]:.2f} $IKM1,{hea[i]:06.2f},{pit[i]:+07.2f},{rol[i]:+07.2f},00,2,{dep[i]:08.3f},{bv},-9.99,-9.99,"
            f"{acc[i, 0]:+09.5f},{acc[i, 1]:+09.5f},{acc[i, 2]:+09.5f},{gyr[i, 0]:+09.5f},{gyr[i, 1]:+09.5f},{gyr[i, 2]:+09.5f}"
        )
    for i in rng.choice(n, n // 1000, replace=False):  # damage 0.1% of the lines
        lines[i] = lines[i][: len(lines[i]) // 2]
    return ("\n".join(lines) + "\n").encode()


def baseline_parse(path: str) -> pd.DataFrame:
    """The straightforward parser a user would write first."""
    names = ["hea", "pit", "rol", "erf", "mod", "dep", "bvx", "bvy", "br1", "br2", "br3", "br4", "rvx", "rvy", "acx", "acy", "acz", "gwx", "gwy", "gwz"]
    rows, bad = [], 0
    with open(path, encoding="ascii", errors="replace") as fh:
        for line in fh:
            ts, _, sentence = line.strip().partition(" ")
            parts = sentence.split(",")
            if parts[0] != "$IKM1" or len(parts) != 21:
                bad += 1
                continue
            try:
                row = [float(ts)] + [float(p) if p else float("nan") for p in parts[1:]]
            except ValueError:
                bad += 1
                continue
            rows.append(row)
    return pd.DataFrame(rows, columns=["time"] + names)


def timed(f, *a, **k):
    t0 = time.perf_counter()
    out = f(*a, **k)
    return out, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--lines", type=int, default=1_000_000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "capture.log")
        data, t_gen = timed(generate, args.lines)
        with open(path, "wb") as fh:
            fh.write(data)
        size_mb = len(data) / 1e6
        print(f"capture: {args.lines} lines, {size_mb:.1f} MB (generated in {t_gen:.1f} s)")

        df, t_base_parse = timed(baseline_parse, path)
        _, t_base_pq = timed(df.to_parquet, os.path.join(d, "baseline.parquet"))
        t_base = t_base_parse + t_base_pq
        print(f"baseline: parse {t_base_parse:.2f} s, + Parquet {t_base_pq:.2f} s = {t_base:.2f} s ({len(df)} rows)")

        spec = builtin_spec("ikm1")
        opts = TogsnavOptions(latitude_deg=58.5)
        with open(path, "rb") as fh:
            raw = fh.read()
        parse_togsnav(raw[:100_000], [spec], "warm-up", opts)  # numba's cache loaded (or compiled) before timing
        r, t_parse = timed(parse_togsnav, raw, [spec], "capture.log", opts)
        print(f"dpreplay parse: {t_parse:.2f} s ({len(r.table)} rows, {r.stats['lines_rejected']} rejected)  ->  {t_base_parse / t_parse:.1f}x the baseline parse")

        def whole():
            run = ingest_files([path], RigConfig(latitude_deg=58.5, format="ikm1"))
            save_run(run, os.path.join(d, "run.mcap"))
            return run

        _, t_ingest = timed(whole)
        mcap_mb = os.path.getsize(os.path.join(d, "run.mcap")) / 1e6
        print(f"dpreplay ingest -> MCAP: {t_ingest:.2f} s ({mcap_mb:.1f} MB)  ->  {t_base / t_ingest:.2f}x the baseline parse + Parquet")

        del r
        tracemalloc.start()
        r = parse_togsnav(raw, [spec], "capture.log", opts)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        sig_mb = (r.table.memory_usage(deep=True).sum() + r.flags.memory_usage(deep=True).sum()) / 1e6
        print(f"parse peak memory above the raw bytes: {peak / 1e6:.0f} MB = {peak / 1e6 / sig_mb:.2f}x the signal tables ({sig_mb:.0f} MB), {peak / len(raw):.2f}x the file")


if __name__ == "__main__":
    main()
