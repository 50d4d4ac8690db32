"""`dpreplay replay` as a whole process on a generated 10-hour 10 Hz log, against
(a) filterpy's EKF running the horizontal filter alone on the same number of steps
and (b) the compute alone (estimators + controller, in this process); the replayed
Run's size against its tables as zstd Parquet plus its raw bytes zstd-compressed;
the process's peak memory against its output tables in memory.

    python3 benchmarks/bench_replay.py [--hours 10] [--filterpy-steps 20000]

The log is generated at run time (bench_ingest's capture); the controller runs in
"hold" mode (station keeping where the log starts) so the whole DP system runs.
"""

from __future__ import annotations

import argparse
import io
import os
import resource
import subprocess
import sys
import tempfile
import time

import zstandard

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_estimators import filterpy_rate, make_inputs  # noqa: E402
from bench_ingest import generate  # noqa: E402


def table_bytes(run) -> tuple[int, int]:
    """(zstd Parquet bytes of every stream with its flags, zstd bytes of the raw sources)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    total = 0
    for name, df in run.streams.items():
        t = df.copy()
        for c in run.flags[name].columns:
            t[f"why_{c}"] = run.flags[name][c].to_numpy()
        buf = io.BytesIO()
        pq.write_table(pa.Table.from_pandas(t, preserve_index=False), buf, compression="zstd")
        total += buf.tell()
    raw = sum(len(zstandard.ZstdCompressor(level=3).compress(s.raw)) for s in run.sources)
    return total, raw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=10.0)
    ap.add_argument("--filterpy-steps", type=int, default=20000)
    a = ap.parse_args()
    from dpreplay.config import RigConfig, control_settings, replay_settings
    from dpreplay.ingest import ingest_files
    from dpreplay.io.mcapio import load_run, save_run
    from dpreplay.replay import replay

    n = int(a.hours * 36000)
    with tempfile.TemporaryDirectory() as d:
        log, run_p, out_p = (os.path.join(d, x) for x in ("capture.log", "run.mcap", "out.mcap"))
        with open(log, "wb") as fh:
            fh.write(generate(n))
        save_run(ingest_files([log], RigConfig(latitude_deg=58.5, format="ikm1")), run_p)
        cmd = [sys.executable, "-m", "dpreplay", "replay", run_p, "-o", out_p, "--control", "hold"]
        small = os.path.join(d, "small.mcap")
        save_run(ingest_files([log], RigConfig(latitude_deg=58.5, format="ikm1")).__class__(
            *(lambda r: ({k: v.iloc[:2000] for k, v in r.streams.items()}, {k: v.iloc[:2000] for k, v in r.flags.items()},
                         r.rejections, r.sources, r.meta))(load_run(run_p))), small)
        subprocess.run(cmd[:4] + [small, "-o", os.path.join(d, "w.mcap"), "--control", "hold"], check=True,
                       capture_output=True)  # the numba cache is warm for both measurements
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        t_proc = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024

        run = load_run(run_p)
        cfg, model = replay_settings()
        ctl = control_settings()
        replay(load_run(small), cfg, model, control=ctl, control_mode="hold")
        t0 = time.perf_counter()
        out = replay(run, cfg, model, control=ctl, control_mode="hold")
        t_compute = time.perf_counter() - t0

        rate = filterpy_rate(make_inputs(a.filterpy_steps), model, a.filterpy_steps)
        t_fp = n / rate

        size = os.path.getsize(out_p)
        tab, raw = table_bytes(out)
        mem = sum(df.memory_usage(deep=True).sum() for df in out.streams.values()) + \
            sum(df.memory_usage(deep=True).sum() for df in out.flags.values())
    print(f"log: {n} steps ({a.hours:g} h at 10 Hz)")
    print(f"replay, whole process: {t_proc:.2f} s;  compute alone (estimators + controller): {t_compute:.2f} s "
          f"-> {t_proc / t_compute:.2f}x the compute (target <= 1.5x)")
    print(f"filterpy horizontal EKF alone, {n} steps: {t_fp:.1f} s ({rate:.0f} steps/s over {a.filterpy_steps}) "
          f"-> replay is {t_proc / t_fp:.3f}x filterpy (target <= 0.25x)")
    print(f"Run file: {size / 1e6:.1f} MB; tables as zstd Parquet {tab / 1e6:.1f} MB + raw zstd {raw / 1e6:.1f} MB "
          f"-> {size / (tab + raw):.2f}x (target <= 1.5x)")
    print(f"peak memory of the replay process: {peak / 1e6:.0f} MB; output tables in memory {mem / 1e6:.0f} MB "
          f"-> {peak / mem:.2f}x (target <= 3x)")


if __name__ == "__main__":
    main()
