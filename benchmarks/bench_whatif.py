"""whatif speed: a counterfactual replay of a one-hour dive with N noise draws,
against ``replay`` (estimators and controller) of the same dive in the same process.

The dive is simulated at run time (station keeping near the seabed, 10 Hz, the
ch. 8 closed loop), ingested from its files and replayed; then ``whatif`` flies
it again with other gains: the forcing (one RTS smoother pass), N draws with
the dive's own settings and N with the candidate (closed loop + replay each).

    python3 benchmarks/bench_whatif.py [--hours 1] [--draws 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--draws", type=int, default=10)
    a = ap.parse_args()
    from dataclasses import replace as dc_replace

    from dpreplay.config import control_settings, replay_settings
    from dpreplay.replay import replay
    from dpreplay.sim.io import trial_run
    from dpreplay.sim.trials import TRIALS
    from dpreplay.whatif import whatif

    est, model = replay_settings()
    ctrl = control_settings()
    tr = dc_replace(TRIALS["station_keeping_seabed"], duration_s=a.hours * 3600.0)
    with tempfile.TemporaryDirectory() as d:
        run = trial_run(tr, d, model, est, ctrl, seed=1)
        small = trial_run(dc_replace(tr, duration_s=30.0), d, model, est, ctrl, name="small")
    whatif(replay(small, est, model, control=ctrl), {}, "warm-up", draws=1)  # compile / load every kernel once
    t0 = time.perf_counter()
    dive = replay(run, est, model, control=ctrl)
    t_replay = time.perf_counter() - t0
    t0 = time.perf_counter()
    w = whatif(dive, {"control": {"lambda_eta": [0.4, 0.4, 0.3, 1.0, 1.0, 0.8]}}, "bench", draws=a.draws, seed=1)
    t_whatif = time.perf_counter() - t0
    n = len(dive.streams["estimates"])
    print(f"replay of a {a.hours:g} h dive ({n} samples, estimators + controller): {t_replay:.2f} s")
    print(f"whatif with {a.draws} draws ({2 * a.draws} closed loops and replays + one smoother pass): {t_whatif:.2f} s = "
          f"{t_whatif / t_replay:.1f}x the replay ({t_whatif / (2 * a.draws):.2f} s per simulated dive); "
          f"consistency {w.summary['consistency']['level']}")


if __name__ == "__main__":
    main()
