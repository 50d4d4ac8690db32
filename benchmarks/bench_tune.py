"""tune --target ekf on a one-hour 10 Hz log: wall time of the staged search
(excerpts, then the whole log, curvature-scaled) against the single unscaled
search it replaced, in the same process and on the same log (the same optimum
within the stopping rule: the NLLs are printed), and filter evaluations per
second against evaluating the same innovation likelihood with filterpy.

    python3 benchmarks/bench_tune.py [--minutes 60]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    a = ap.parse_args()
    from bench_estimators import filterpy_rate

    from dpreplay.config import replay_settings
    from dpreplay.control.params import ControlConfig
    from dpreplay.estimators.stack import prepare, run_filter
    from dpreplay.replay import estimator_inputs
    from dpreplay.sim.scenarios import SCENARIOS, run_scenario
    from dpreplay.tune.run import tune

    cfg, model = replay_settings()
    import tempfile

    from dpreplay.io.mcapio import load_run
    from dpreplay.sim.io import save_result
    from dpreplay.sim.scenarios import TAU_NAMES

    sc = SCENARIOS["tour"]
    res = run_scenario(sc, model, seed=1, duration_s=a.minutes * 60)
    d = tempfile.mkdtemp()
    paths = save_result(res, sc, os.path.join(d, "tour.log"), rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1",
                        signals=TAU_NAMES + ("psi",), run_out=os.path.join(d, "tour.mcap"))
    run = load_run(paths["run"])
    df = estimator_inputs(run)
    n = len(df)
    tune("ekf", [run.with_stream("togsnav", run.streams["togsnav"].iloc[:600].reset_index(drop=True))], [], cfg,
         ControlConfig(), model)  # compile / load
    from dpreplay.replay import resolution_of
    from dpreplay.tune.ekf import fit_ekf

    t0 = time.perf_counter()
    r = tune("ekf", [run], [], cfg, ControlConfig(), model)
    wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    r0 = fit_ekf([df], cfg, model, resolutions=[resolution_of(run)], staged=False)
    wall0 = time.perf_counter() - t0
    args = prepare(df, cfg, model).horizontal
    t0 = time.perf_counter()
    k = 20
    for _ in range(k):
        run_filter(args)
    ev = k / (time.perf_counter() - t0)
    fp_steps = filterpy_rate(df.assign(u_bt=np.where(df.bottom_lock > 0.5, df.u_bt, np.nan)), model, min(n, 20000))
    fp_ev = fp_steps / n
    h, v = r.summary["horizontal"], r.summary["vertical"]
    print(f"log: {a.minutes:g} min at 10 Hz ({n} samples); tune --target ekf: {wall:.1f} s "
          f"({h['evaluations']} + {v['evaluations']} objective evaluations, converged {r.converged})")
    h0, v0 = r0.summary["horizontal"], r0.summary["vertical"]
    print(f"single unscaled search (the former method): {wall0:.1f} s ({h0['evaluations']} + {v0['evaluations']}); "
          f"staged {wall0 / wall:.1f}x faster; NLL horizontal {h['objective']:.2f} vs {h0['objective']:.2f}, "
          f"vertical {v['objective']:.2f} vs {v0['objective']:.2f}")
    print(f"horizontal filter likelihood evaluations: {ev:.1f}/s compiled vs {fp_ev:.2f}/s with filterpy "
          f"({ev / fp_ev:.0f}x)")


if __name__ == "__main__":
    main()
