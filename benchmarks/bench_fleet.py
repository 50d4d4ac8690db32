"""dpreplay batch throughput: N simulated dives of M minutes through ingest +
replay + metrics + report on a distributed LocalCluster with 1 and with 2
worker processes, in the same process run.

    python benchmarks/bench_fleet.py [--dives 200] [--minutes 10]

One station-keeping dive is simulated at run time and copied into N dive
folders (same bytes, separate dives: nothing is skipped). Reported: dives per
second for each worker count and the speed-up, the scheduler's overhead per
dive (wall time per dive minus the mean task time divided by the workers) and
each worker's peak resident memory (bounded by one dive, not by the fleet)."""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time


def peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dives", type=int, default=200)
    ap.add_argument("--minutes", type=float, default=10.0)
    a = ap.parse_args()
    from dpreplay.fleet import Dive, local_client, run_dive, run_fleet
    from dpreplay.sim.io import write_simulation
    from dpreplay.sim.trials import TRIALS

    work = tempfile.mkdtemp(prefix="bench-fleet-")
    try:
        src = os.path.join(work, "src")
        os.makedirs(src)
        p = write_simulation(TRIALS["station_keeping_seabed"], os.path.join(src, "sk.log"), seed=1,
                             duration_s=60 * a.minutes, rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1")
        dives = []
        for i in range(a.dives):
            d = os.path.join(work, "in", f"d{i:04d}")
            os.makedirs(d)
            files = [shutil.copy(p[k], d) for k in ("log", "plc")]
            dives.append(Dive(f"d{i:04d}", tuple(files), shutil.copy(p["rig"], d)))
        rates = {}
        for workers in (1, 2):
            client = local_client(workers)
            try:
                # each worker's imports and compiled kernels (from the warm numba cache), not timed
                client.run(run_dive, dives[0], os.path.join(work, f"warm{workers}"))
                out = os.path.join(work, f"out{workers}")
                t0 = time.perf_counter()
                rows = run_fleet(dives, out, client)
                wall = time.perf_counter() - t0
                mem = client.run(peak_rss_mb)
            finally:
                cluster = client.cluster
                client.close()
                cluster.close()
            done = sum(r["status"] == "done" for r in rows)
            rates[workers] = done / wall
            busy = sum(r.get("seconds") or 0.0 for r in rows) / workers  # the workers' own time per worker
            print(f"{workers} worker(s): {done} dives in {wall:.1f} s = {rates[workers]:.2f} dives/s; scheduler "
                  f"overhead {1000 * (wall - busy) / max(done, 1):.0f} ms per dive; peak RSS per worker "
                  f"{max(mem.values()):.0f} MB")
        print(f"speed-up with 2 workers: {rates[2] / rates[1]:.2f}x (target >= 1.7x)")
        print(f"wall time per dive: {1 / rates[1]:.3f} s with 1 worker, {1 / rates[2]:.3f} s with 2")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
