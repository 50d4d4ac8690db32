"""Controller speed.

1. A full replay (checks, DVL logic, both EKFs, controller, allocation) of a
   generated 10-hour 10 Hz log, against filterpy running the horizontal EKF alone
   on the same inputs in the same process (target: at least 10x filterpy's rate).
2. Closed-loop simulation of one hour of sea trial (station keeping, plant at
   50 Hz, DP cycle at 10 Hz), with and without rendering the TOGSNAV lines.

    python3 benchmarks/bench_control.py [--hours 10] [--filterpy-steps 20000]
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=10.0)
    ap.add_argument("--filterpy-steps", type=int, default=20000)
    a = ap.parse_args()
    from bench_estimators import filterpy_rate, make_inputs

    from dpreplay.config import replay_settings
    from dpreplay.control.params import ControlConfig
    from dpreplay.control.stack import run_control
    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.estimators.stack import run_stack
    from dpreplay.sim.trials import TRIALS, run_trial

    _, model = replay_settings()
    n = int(a.hours * 36000)
    df = make_inputs(n)
    cfg, ctrl = EstimatorConfig(), ControlConfig()
    small = df.iloc[:200].reset_index(drop=True)
    r = run_stack(small, cfg, model)
    t0 = time.perf_counter()
    run_control(small, r.estimates, r.dvl_lock.dvl_state.to_numpy(), ctrl, model)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = run_stack(df, cfg, model)
    t_est = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_control(df, res.estimates, res.dvl_lock.dvl_state.to_numpy(), ctrl, model)
    t_ctl = time.perf_counter() - t0
    fp = filterpy_rate(df, model, min(a.filterpy_steps, n))
    full = n / (t_est + t_ctl)
    print(f"full replay of {a.hours:g} h ({n} steps): estimators {t_est:.2f} s + controller and allocation {t_ctl:.2f} s "
          f"= {full:,.0f} steps/s (controller alone {n / t_ctl:,.0f} steps/s; first call {first:.2f} s)")
    print(f"filterpy horizontal EKF alone: {fp:,.0f} steps/s; ratio full replay / filterpy {full / fp:.1f}x (target >= 10x)")
    tr = TRIALS["station_keeping_seabed"]
    run_trial(tr, model, seed=0, duration_s=20)  # compile / load
    t0 = time.perf_counter()
    run_trial(tr, model, seed=0, duration_s=3600)
    t_sim = time.perf_counter() - t0
    from dpreplay.sim import trials as T

    saved = T.render_lines
    T.render_lines = lambda spec, fields, t: []
    t0 = time.perf_counter()
    run_trial(tr, model, seed=0, duration_s=3600)
    t_core = time.perf_counter() - t0
    T.render_lines = saved
    print(f"closed-loop simulation of 1 h (180,000 plant steps, 36,000 DP cycles): {t_core:.2f} s without writing lines, "
          f"{t_sim:.2f} s with the 36,000 TOGSNAV lines rendered")


if __name__ == "__main__":
    main()
