"""Memory and time against log length: `dpreplay ingest`, `replay`, `replay --smooth`
and `export` (Parquet) as whole processes on generated logs of growing length, each
stage's peak resident memory (the child's own ``ru_maxrss``, from ``os.wait4``) and
its wall time per line against the shortest log's. The bars set for them: peak RSS
at most 1.5 GB at every length, time per line within 1.2x of the shortest log's.

    python benchmarks/bench_scale.py [--lines 1000000,4000000] [--json FILE]

The logs are timestamped ``$IKM1`` lines at 10 Hz (``bench_ingest``'s capture,
written in pieces so the generator's own memory stays small), generated at run
time in a temporary folder and deleted after each length.

Ingest and replay still hold the whole log (they are not streamed yet): on the
2-core, 24 GiB machine ``replay --smooth`` of 4,000,000 lines peaked at 5.8 GB
and ingest at 4.8 GB, so 26,000,000 lines (30 days, ~31 GB) do not fit;
``--stages`` leaves stages out (``--stages ingest,replay,export``) on a smaller
machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_ingest import generate  # noqa: E402

PIECE = 500_000  # lines generated at a time
RSS_MAX_GB = 1.5
PER_LINE_MAX = 1.2


def write_log(path: str, n: int) -> int:
    """n lines at 10 Hz in pieces (each piece its own seed, the clock running on)."""
    size = 0
    with open(path, "wb") as fh:
        for k, start in enumerate(range(0, n, PIECE)):
            data = generate(min(PIECE, n - start), seed=k + 1, t0=1367057702.0 + start * 0.1)
            fh.write(data)
            size += len(data)
    return size


def run_child(cmd: list[str]) -> tuple[float, int]:
    """(wall seconds, peak RSS bytes) of one command run as a child process."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace")
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {p.returncode}:\n{err[-2000:]}")
    return wall, usage.ru_maxrss * 1024


def stages(log: str, d: str, replayed: bool = True) -> dict:
    """The commands of each stage; export reads the replayed Run (the ingested one
    without the replay stage)."""
    dp = [sys.executable, "-m", "dpreplay"]
    run, rep, sm, pq = (os.path.join(d, x) for x in ("run.mcap", "rep.mcap", "smooth.mcap", "out.parquet"))
    cols = "psi,depth,u_bt,v_bt" + (",N_hat,E_hat,N_hat_std" if replayed else "")
    return {
        "ingest": dp + ["ingest", log, "-o", run, "--format", "ikm1"],
        "replay": dp + ["replay", run, "-o", rep],
        "replay --smooth": dp + ["replay", run, "-o", sm, "--smooth"],
        "export": dp + ["export", rep if replayed else run, "-o", pq, "--columns", cols],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lines", default="1000000,4000000", help="comma-separated log lengths [1000000,4000000]")
    ap.add_argument("--stages", default="ingest,replay,replay --smooth,export",
                    help="comma-separated stages to run [ingest,replay,replay --smooth,export]")
    ap.add_argument("--json", help="also write the figures to this file")
    a = ap.parse_args()
    sizes = [int(x) for x in a.lines.split(",")]
    wanted = [x.strip() for x in a.stages.split(",")]
    unknown = set(wanted) - set(stages("", ""))
    if unknown:
        ap.error(f"no stage {', '.join(sorted(unknown))}")
    rows = []
    with tempfile.TemporaryDirectory() as warm:  # compile (or load) the kernels before anything is timed
        wl = os.path.join(warm, "w.log")
        write_log(wl, 2000)
        for cmd in stages(wl, warm).values():
            run_child(cmd)
    for n in sizes:
        with tempfile.TemporaryDirectory() as d:
            log = os.path.join(d, "capture.log")
            size = write_log(log, n)
            for stage, cmd in stages(log, d, "replay" in wanted).items():
                if stage not in wanted:
                    continue
                wall, rss = run_child(cmd)
                out = cmd[cmd.index("-o") + 1]
                rows.append({"lines": n, "log_bytes": size, "stage": stage, "wall_s": wall, "peak_rss_bytes": rss,
                             "output_bytes": os.path.getsize(out)})
                print(f"{n:>11,} lines  {stage:16s} {wall:8.1f} s  peak RSS {rss / 1e9:6.2f} GB  "
                      f"output {os.path.getsize(out) / 1e6:8.1f} MB", flush=True)
    base = {r["stage"]: r["wall_s"] / r["lines"] for r in rows if r["lines"] == sizes[0]}
    print(f"\n| lines | stage | wall | per line vs {sizes[0]:,} | peak RSS | bars (RSS <= {RSS_MAX_GB} GB, "
          f"per line <= {PER_LINE_MAX}x) |\n| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        ratio = r["wall_s"] / r["lines"] / base[r["stage"]]
        r["per_line_ratio"] = ratio
        ok_rss = r["peak_rss_bytes"] <= RSS_MAX_GB * 1e9
        ok_t = ratio <= PER_LINE_MAX
        r["bars"] = "met" if ok_rss and ok_t else "not met: " + ", ".join(
            x for x, ok in (("memory", ok_rss), ("time per line", ok_t)) if not ok)
        print(f"| {r['lines']:,} | {r['stage']} | {r['wall_s']:.1f} s | {ratio:.2f}x | "
              f"{r['peak_rss_bytes'] / 1e9:.2f} GB | {r['bars']} |")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
