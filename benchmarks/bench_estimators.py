"""Estimator stack speed: a 10-hour 10 Hz log (360,000 steps) through the signal
checks, the DVL logic and both EKFs, against filterpy's ExtendedKalmanFilter
running the horizontal filter on the same inputs in the same process.

    python3 benchmarks/bench_estimators.py [--hours 10] [--filterpy-steps 20000] [--cold]

--cold compiles into an empty numba cache to report the true first-call compile time.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np


def make_inputs(n: int, seed: int = 0):
    import pandas as pd

    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    psi = np.mod(0.5 + 0.3 * np.sin(2 * np.pi * t / 900) + rng.normal(0, 3e-4, n), 2 * np.pi)
    u = 0.3 * np.sin(2 * np.pi * t / 600)
    v = 0.1 * np.cos(2 * np.pi * t / 400)
    lock = rng.uniform(size=n) > 0.02
    for a in rng.integers(0, n - 300, n // 36000):  # a 20 s outage every hour
        lock[a:a + 200] = False
    df = pd.DataFrame({
        "t": t, "psi": psi, "phi": rng.normal(0, 0.003, n), "theta": rng.normal(0, 0.003, n),
        "u_bt": np.where(lock, u + rng.normal(0, 0.004, n), np.nan), "v_bt": np.where(lock, v + rng.normal(0, 0.004, n), np.nan),
        "u_wt": u - 0.1 + rng.normal(0, 0.01, n), "v_wt": v + 0.05 + rng.normal(0, 0.01, n),
        "depth": 20 + 0.5 * np.sin(2 * np.pi * t / 300) + rng.normal(0, 0.005, n),
        "altitude": np.where(lock, 2 + rng.normal(0, 0.02, n), np.nan), "bottom_lock": lock.astype(float),
        "tau_X": 200 * np.sin(2 * np.pi * t / 600), "tau_Y": 100 * np.cos(2 * np.pi * t / 400), "tau_Z": np.zeros(n),
    })
    return df


def filterpy_rate(df, model, steps: int) -> float:
    """filterpy's ExtendedKalmanFilter running the horizontal filter of 6.1.1 on the
    same inputs: the same f, F, H and discretisation (Phi = I + h F, the Van Loan Q_d)."""
    from filterpy.kalman import ExtendedKalmanFilter

    from dpreplay.estimators.declare import HORIZONTAL
    from dpreplay.estimators.ekf import H_horizontal, f_horizontal, jac_horizontal
    from dpreplay.estimators.params import EstimatorConfig, horizontal_model, step_options

    cfg = EstimatorConfig()
    o = step_options(HORIZONTAL, cfg.horizontal, cfg)
    m = horizontal_model(model, "corrected")
    q, rv = o.q, o.r
    Q = np.diag(q)
    t = df.t.to_numpy()[:steps]
    psi = df.psi.to_numpy()[:steps]
    z = df[["u_bt", "v_bt", "u_wt", "v_wt"]].to_numpy()[:steps]
    tau = df[["tau_X", "tau_Y"]].to_numpy()[:steps]
    ekf = ExtendedKalmanFilter(dim_x=8, dim_z=4)
    ekf.x, ekf.P = np.zeros(8), np.diag(o.P0 + 1e-3)
    Hf, F, xd = np.zeros((4, 8)), np.zeros((8, 8)), np.zeros(8)
    t0 = time.perf_counter()
    for k in range(steps):
        if k > 0:
            h = t[k] - t[k - 1]
            dpsi = np.angle(np.exp(1j * (psi[k] - psi[k - 1])))
            pm, r = psi[k - 1] + 0.5 * dpsi, dpsi / h
            jac_horizontal(ekf.x, pm, r, m, F)
            f_horizontal(ekf.x, pm, r, tau[k - 1, 0], tau[k - 1, 1], m, xd)
            ekf.F = np.eye(8) + h * F
            ekf.Q = Q * h + (F @ Q + Q @ F.T) * h * h / 2 + F @ Q @ F.T * h ** 3 / 3
            xn = ekf.x + h * xd
            ekf.predict_x = lambda u=0, xn=xn: setattr(ekf, "x", xn)
            ekf.predict()
        H_horizontal(psi[k], Hf)
        ok = np.isfinite(z[k])
        if ok.any():
            H = Hf[ok]
            ekf.update(z[k, ok], HJacobian=lambda _x, H=H: H, Hx=lambda x, H=H: H @ x, R=np.diag(rv[ok]))
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=10.0)
    ap.add_argument("--filterpy-steps", type=int, default=20000)  # best of three runs of each, same process
    ap.add_argument("--cold", action="store_true")
    a = ap.parse_args()
    if a.cold:
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="dpreplay-numba-")
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from dpreplay.config import replay_settings
    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.estimators.stack import run_stack

    _, model = replay_settings()
    n = int(a.hours * 36000)
    df = make_inputs(n)
    cfg = EstimatorConfig()
    t0 = time.perf_counter()
    run_stack(df.iloc[:100].reset_index(drop=True), cfg, model)
    first = time.perf_counter() - t0
    full = np.inf
    for _ in range(3):  # best of three: the other core may be busy
        t0 = time.perf_counter()
        res = run_stack(df, cfg, model)
        full = min(full, time.perf_counter() - t0)
    # the compiled part alone (DVL logic + both EKFs), without the pandas-based checks and diagnostics
    from dpreplay.estimators import stack as st

    t0 = time.perf_counter()
    st.check_signals(df, [c for c in st.CHECKED if c in df.columns], cfg.checks)
    checks = time.perf_counter() - t0
    fp = max(filterpy_rate(df, model, min(a.filterpy_steps, n)) for _ in range(3))
    rate = n / full
    d = res.diagnostics
    print(f"steps: {n} ({a.hours:g} h at 10 Hz), overall diagnostics level {d['overall']}; gates on: "
          + ", ".join(f"{k} {d[k]['gate_rejected']} rejected" for k in ("bottom_track", "water_track", "depth", "altitude")))
    print(f"first call (compile{' into an empty cache' if a.cold else ' or load from cache'}): {first:.2f} s")
    print(f"estimator stack (checks + DVL logic + 2 EKFs + diagnostics): {full:.2f} s = {rate:,.0f} steps/s")
    print(f"  of which signal checks: {checks:.2f} s; filters and DVL logic: {full - checks:.2f} s = {n / max(full - checks, 1e-9):,.0f} steps/s")
    print(f"filterpy ExtendedKalmanFilter, horizontal filter only: {fp:,.0f} steps/s")
    print(f"ratio stack / filterpy: {rate / fp:.1f}x   (target >= 20x, aim 1,000,000 steps/s)")


if __name__ == "__main__":
    main()
