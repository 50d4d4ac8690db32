"""Estimator accuracy: dpreplay's simulated dives x degradations, each estimated by
dpreplay (corrected, corrected + RTS smoother, as flown), by plain dead reckoning
from bottom track and by a reference 6-state linear KF (+ RTS) written with
filterpy, scored against the simulator's truth (``accuracy.py`` says how the logs
are made so that they do not share the filter's assumptions). Every cell runs
twice: without the PLC trace and with it (the model column says which process
model ran: the inertial one where the accelerometers come fast enough, else the
kinetic model of 6.3 with the force and a fast DVL, else the kinematic one).

    python3 benchmarks/bench_accuracy.py [--seeds 20,21,22,23] [--kinds station_keeping,tour,...] [--markdown] [--ensemble 4]

Each cell is pooled over the logs of ``--seeds`` (one seed: one realisation,
which cannot rank two estimators within the bars' centimetre where the position
is a random walk). Prints one row per cell: position RMSE (m) of every
estimator, then dpreplay corrected's max error, velocity and current RMSE
against the reference KF's, and the share of position NEES above its 95 %
bound. ``--markdown`` prints the
README's tables; ``--ensemble N`` adds the smoother and sigma pooled over N seeds
(one realisation cannot judge either where the position is unobservable).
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
DOGS = tuple(d for d in A.DOGS if d != "no PLC trace")  # the PLC trace is the table, not a degradation
LONG = 1500.0  # s: the log of the 600 s hole
ENSEMBLE_DOGS = ("10 Hz", "hole 20 s", "DVL 1 per 5 s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default=",".join(map(str, A.BAR_SEEDS)),
                    help="the logs' seeds; each cell pooled over them (default: accuracy.BAR_SEEDS)")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--dogs", default=",".join(DOGS))
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--ensemble", type=int, default=0, metavar="N", help="seeds of the smoother/sigma ensemble")
    ap.add_argument("--json", default=None, help="write every cell's figures to this file")
    a = ap.parse_args(argv)
    cells = {False: {}, True: {}}
    t0 = time.perf_counter()
    out = sys.stderr if a.markdown else sys.stdout
    seeds = tuple(int(x) for x in a.seeds.split(","))
    for kind in a.kinds.split(","):
        for dog in a.dogs.split(","):
            if dog == "hole 600 s" and kind != "station_keeping":
                continue
            for plc in (False, True):
                c = A.pooled_cell(kind, dog, seeds, plc, duration_s=LONG if dog == "hole 600 s" else None)
                cells[plc][f"{kind} / {dog}"] = c
                print(row(kind, dog, plc, c), file=out, flush=True)
    ens = ensemble(a.kinds.split(","), a.ensemble, out) if a.ensemble else {}
    if a.markdown:
        for plc in (False, True):
            print(f"\n{'With' if plc else 'Without'} the PLC trace:\n")
            print(markdown(cells[plc]))
        print("\n" + summary(cells))
        if ens:
            print("\n" + ensemble_markdown(ens, a.ensemble))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"without_plc": cells[False], "with_plc": cells[True],
                       "ensemble": {f"{k} / {d}": v for (k, d), v in ens.items()}}, fh, indent=1)
    print(f"# {sum(len(c) for c in cells.values())} cells in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


COLS = ("corrected", "smoothed", "as flown", "dead reckoning", "reference KF", "reference RTS")


def bars(c: dict) -> list:
    """The issue's bars on one cell: position within 1 cm of the better baseline,
    current within 1.2x the reference KF's."""
    best = min(c["dead reckoning"]["pos_rmse"], c["reference KF"]["pos_rmse"])
    return [c["corrected"]["pos_rmse"] <= best + 0.01, c["corrected"]["cur_rmse"] <= 1.2 * c["reference KF"]["cur_rmse"]]


def verdict(c: dict) -> str:
    ok = bars(c)
    return "ok" if all(ok) else "LOSES: " + ", ".join(n for n, g in zip(("position", "current"), ok) if not g)


def row(kind, dog, plc, c) -> str:
    pos = " ".join(f"{c[k]['pos_rmse']:7.3f}" for k in COLS)
    cc = c["corrected"]
    return (f"{kind:18s} {dog:15s} {'PLC' if plc else '-':3s} {cc['model']:9s} pos {pos} | max {cc['pos_max']:.2f} "
            f"vel {cc['vel_rmse']:.3f}/{c['reference KF']['vel_rmse']:.3f} cur {cc['cur_rmse']:.3f}/"
            f"{c['reference KF']['cur_rmse']:.3f} nees>95% {cc['nees_above']:.2f} | {verdict(c)}")


def markdown(cells: dict) -> str:
    head = ("| log / degradation | model | corrected | + smoother | as flown | dead reckoning | ref. KF | ref. RTS | "
            "current: corrected / ref. KF | bars |")
    out = [head, "|" + " --- |" * 10]
    for name, c in cells.items():
        cc = c["corrected"]
        pos = " | ".join(f"{c[k]['pos_rmse']:.3f}" for k in COLS)
        out.append(f"| {name} | {cc['model']} | {pos} | {cc['cur_rmse']:.3f} / {c['reference KF']['cur_rmse']:.3f} | "
                   f"{verdict(c)} |")
    return "\n".join(out)


def summary(cells: dict) -> str:
    parts = []
    for plc in (False, True):
        won = sum(all(bars(c)) for c in cells[plc].values())
        parts.append(f"{won} of {len(cells[plc])} cells {'with' if plc else 'without'} the PLC trace")
    return "Meeting both bars: " + "; ".join(parts) + "."


def ensemble(kinds, n: int, out) -> dict:
    """``accuracy.ensemble_scores`` per (kind, dog) over seeds 20 ... 20 + n - 1."""
    res = {}
    for kind in kinds:
        for dog in ENSEMBLE_DOGS:
            v = res[(kind, dog)] = A.ensemble_scores(kind, dog, range(20, 20 + n))
            print(f"ensemble {kind:18s} {dog:15s} pos {v['pf']:.3f}/{v['ps']:.3f} vel {v['vf']:.4f}/{v['vs']:.4f} "
                  f"nees>95% {v['nees_above']:.3f}", file=out, flush=True)
    return res


def ensemble_markdown(ens: dict, n: int) -> str:
    out = [f"Pooled over {n} seeds (20 ...), without the PLC trace:", "",
           "| log / degradation | position: filter / smoother | velocity: filter / smoother | errors beyond sigma's 95 % bound |",
           "|" + " --- |" * 4]
    for (kind, dog), v in ens.items():
        out.append(f"| {kind} / {dog} | {v['pf']:.3f} / {v['ps']:.3f} | {v['vf']:.4f} / {v['vs']:.4f} | "
                   f"{100 * v['nees_above']:.1f} % |")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
