"""Estimator accuracy: dpreplay's simulated dives x degradations, each estimated by
dpreplay (corrected, corrected + RTS smoother, as flown), by plain dead reckoning
from bottom track and by a reference 6-state linear KF (+ RTS) written with
filterpy, scored against the simulator's truth (``accuracy.py`` says how the logs
are made so that they do not share the filter's assumptions).

    python3 benchmarks/bench_accuracy.py [--seed 3] [--kinds station_keeping,tour,...] [--markdown]

Prints one row per cell: position RMSE (m) of every estimator, then dpreplay
corrected's max error, velocity and current RMSE against the reference KF's,
and the share of position NEES above its 95 % bound. ``--markdown`` prints the
README's table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import accuracy as A  # noqa: E402

KINDS = ("station_keeping", "tour", "north_crossing", "forced_disturbance")
LONG = 1500.0  # s: the log of the 600 s hole


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--dogs", default=",".join(A.DOGS))
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--json", default=None, help="write every cell's figures to this file")
    a = ap.parse_args(argv)
    cells = {}
    t0 = time.perf_counter()
    for kind in a.kinds.split(","):
        log = A.simulate_log(kind, seed=a.seed)
        for dog in a.dogs.split(","):
            lg = log
            if dog == "hole 600 s":
                if kind != "station_keeping":
                    continue
                lg = A.simulate_log(kind, seed=a.seed, duration_s=LONG)
            c = A.cell(lg, dog, a.seed)
            cells[f"{kind} / {dog}"] = c
            print(row(kind, dog, c), file=sys.stderr if a.markdown else sys.stdout, flush=True)
    if a.markdown:
        print(markdown(cells))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(cells, fh, indent=1)
    print(f"# {len(cells)} cells in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


COLS = ("corrected", "smoothed", "as flown", "dead reckoning", "reference KF", "reference RTS")


def verdict(c: dict) -> str:
    """Whether the cell meets the issue's bars (position, current, smoother)."""
    best = min(c["dead reckoning"]["pos_rmse"], c["reference KF"]["pos_rmse"])
    ok = [c["corrected"]["pos_rmse"] <= best + 0.01,
          c["corrected"]["cur_rmse"] <= 1.2 * c["reference KF"]["cur_rmse"],
          c["smoothed"]["pos_rmse"] <= c["corrected"]["pos_rmse"] + 1e-3]
    return "ok" if all(ok) else "LOSES: " + ", ".join(n for n, g in zip(("position", "current", "smoother"), ok) if not g)


def row(kind, dog, c) -> str:
    pos = " ".join(f"{c[k]['pos_rmse']:7.3f}" for k in COLS)
    cc = c["corrected"]
    return (f"{kind:18s} {dog:15s} {cc['model']:9s} pos {pos} | max {cc['pos_max']:.2f} vel {cc['vel_rmse']:.3f}/"
            f"{c['reference KF']['vel_rmse']:.3f} cur {cc['cur_rmse']:.3f}/{c['reference KF']['cur_rmse']:.3f} "
            f"nees>95% {cc['nees_above']:.2f} | {verdict(c)}")


def markdown(cells: dict) -> str:
    head = ("| log / degradation | model | corrected | + smoother | as flown | dead reckoning | ref. KF | ref. RTS | "
            "current: corrected / ref. KF | NEES > 95 % | bars |")
    out = [head, "|" + " --- |" * 11]
    for name, c in cells.items():
        cc = c["corrected"]
        pos = " | ".join(f"{c[k]['pos_rmse']:.3f}" for k in COLS)
        out.append(f"| {name} | {cc['model']} | {pos} | {cc['cur_rmse']:.3f} / {c['reference KF']['cur_rmse']:.3f} | "
                   f"{cc['nees_above']:.2f} | {verdict(c)} |")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
