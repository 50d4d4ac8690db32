"""Causal signal checks (``--causal``: a trailing wild-point median, every verdict
from the past) against the default ones (a centred median, a second of look-ahead)
on the accuracy benchmark's simulated dives and degradations (``accuracy.py``):
dpreplay corrected's position and velocity RMSE against the simulator's truth,
and how many samples the checks removed, each way.

    python3 benchmarks/bench_causal.py [--seed 3] [--kinds station_keeping,tour,...] [--markdown]
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import accuracy as A  # noqa: E402

KINDS = ("station_keeping", "tour", "north_crossing", "forced_disturbance")
DOGS = ("10 Hz", "1 Hz", "hole 20 s", "WT 3x noise", "DVL 1 per 5 s")


def one(lg, causal: bool) -> dict:
    from dpreplay.estimators.params import default_config

    cfg = default_config("corrected")
    cfg = replace(cfg, checks=replace(cfg.checks, causal=causal))
    res = A.dpreplay_estimates(lg, cfg=cfg)
    est = res.estimates
    s = A.score(est[["N_hat", "E_hat"]].to_numpy(), lg.truth, est[["u_s_hat", "v_s_hat"]].to_numpy())
    removed = int((res.findings["kind"].isin(["wild_point", "frozen"]) * res.findings["samples"]).sum())
    return {"pos": s["pos_rmse"], "vel": s["vel_rmse"], "removed": removed}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--markdown", action="store_true")
    a = ap.parse_args(argv)
    rows = []
    for kind in a.kinds.split(","):
        log = A.simulate_log(kind, seed=a.seed)
        for dog in DOGS:
            lg = A.degrade(log, dog, a.seed, plc=False)
            d, c = one(lg, False), one(lg, True)
            rows.append((kind, dog, d, c))
            print(f"{kind:18s} {dog:14s} pos {d['pos']:.3f} -> {c['pos']:.3f} m, vel {d['vel']:.4f} -> {c['vel']:.4f} m/s, "
                  f"removed {d['removed']} -> {c['removed']}", file=sys.stderr if a.markdown else sys.stdout, flush=True)
    if a.markdown:
        print("| log / degradation | position RMSE: look-ahead / causal | velocity RMSE | samples removed by the checks |")
        print("| --- | --- | --- | --- |")
        for kind, dog, d, c in rows:
            print(f"| {kind} / {dog} | {d['pos']:.3f} / {c['pos']:.3f} m | {d['vel']:.4f} / {c['vel']:.4f} m/s | "
                  f"{d['removed']} / {c['removed']} |")
        dp = np.array([[d["pos"], c["pos"]] for _, _, d, c in rows])
        worse = np.max(dp[:, 1] - dp[:, 0])
        print(f"\nCausal minus look-ahead, position RMSE: median {np.median(dp[:, 1] - dp[:, 0]) * 1000:+.1f} mm, "
              f"largest {worse * 1000:+.1f} mm over {len(rows)} cells.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
