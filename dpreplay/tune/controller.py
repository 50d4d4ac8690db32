"""Controller gains by closed-loop simulation of ch. 8 scenarios with the
identified model (the thesis tuned online at sea, 8.1.2).

Parameters: Lambda of the position loops (N, E, D), of heading, and of the
velocity loops, in log space, bounded so the reference model stays slower than
the position loop and the position loop slower than the velocity loop. Cost:
station-keeping error (near the seabed, in units of 5 cm), heading error (0.25 deg),
time to come back within 0.2 m after the tether pull (30 s), thruster effort and
saturation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import minimize

from dpreplay.sim.trials import TRIALS, run_trial
from dpreplay.tune import FitResult

SCENARIOS = (("station_keeping_seabed", 120.0), ("heading_new", 90.0), ("forced_disturbance", 160.0))
WEIGHTS = {"position": 1.0, "heading": 1.0, "effort": 0.1, "saturation": 10.0, "recovery": 1.0}


def _gains(base, theta):
    lp, lh, lv = np.exp(theta)
    le = list(base.lambda_eta)
    le[0] = le[1] = le[2] = lp
    le[5] = lh
    ln = list(base.lambda_nu)
    for i in (0, 1, 2, 5):
        ln[i] = lv
    return replace(base, lambda_eta=tuple(le), lambda_nu=tuple(ln))


def evaluate(ctrl, model, seed: int = 0, est=None) -> dict:
    """Cost terms of one gain set over the tuning scenarios (same seeds: comparable)."""
    pos, head, effort, sat = [], [], [], []
    responses, recovery = {}, 0.0
    for name, dur in SCENARIOS:
        res = run_trial(TRIALS[name], model, seed=seed, duration_s=dur, ctrl=ctrl, est=est)
        T = res.truth
        dp = T["mode"].to_numpy() == 4
        e = np.sqrt((T.N - T.N_d) ** 2 + (T.E - T.E_d) ** 2 + (T.D - T.D_d) ** 2).to_numpy()
        if name == "station_keeping_seabed":
            pos.append(e[dp] if dp.any() else e)
        he = np.degrees(np.angle(np.exp(1j * (T.psi - T.psi_d).to_numpy())))
        head.append(he[T.t.to_numpy() > 10])
        thr = res.plc[[c for c in res.plc.columns if c != "D1000"]].to_numpy()[:, 6:14] / 1000.0
        effort.append(np.mean(np.sum((thr / 1900.0) ** 2, axis=1)))
        sat.append(np.mean(np.any(np.abs(thr) >= 1900 * (1 - 1e-6), axis=1)))
        if name == "forced_disturbance":
            t = T.t.to_numpy()
            release = TRIALS[name].tether[0][1]
            out = np.flatnonzero((t > release) & (e > 0.2))
            recovery = float(t[out[-1]] - release) if len(out) else 0.0  # last time outside 0.2 m
            responses = {"t": T.t.to_numpy().tolist(), "north_error_m": (T.N - T.N_d).to_numpy().tolist(),
                         "east_error_m": (T.E - T.E_d).to_numpy().tolist()}
    p = np.concatenate(pos)
    h = np.concatenate(head)
    terms = {"position_rms_m": float(np.sqrt(np.mean(p ** 2))), "position_max_m": float(p.max()),
             "heading_rms_deg": float(np.sqrt(np.mean(h ** 2))), "heading_max_deg": float(np.abs(h).max()),
             "effort": float(np.mean(effort)), "saturation_share": float(np.mean(sat)),
             "disturbance_recovery_s": recovery}
    terms["cost"] = (WEIGHTS["position"] * (terms["position_rms_m"] / 0.05) ** 2
                     + WEIGHTS["heading"] * (terms["heading_rms_deg"] / 0.25) ** 2
                     + WEIGHTS["effort"] * terms["effort"] + WEIGHTS["saturation"] * terms["saturation_share"]
                     + WEIGHTS["recovery"] * (recovery / 30.0) ** 2)
    terms["disturbance_response"] = responses
    return terms


def fit_controller(base, model, seed: int = 0, maxfev: int = 40, est=None, progress=None) -> FitResult:
    w_ref = max(base.ref_omega)
    lo = np.log([1.5 * w_ref, 1.5 * w_ref, 0.3])  # reference model slower than the loops
    hi = np.log([2.0, 3.0, 5.0])
    theta0 = np.log([base.lambda_eta[0], base.lambda_eta[5], base.lambda_nu[0]])

    def cost(th):
        if progress:
            progress("closed loop")
        th = np.clip(th, lo, hi)
        if th[2] < th[0]:  # the velocity loop must be faster than the position loop
            return 1e6 + float(th[0] - th[2])
        return evaluate(_gains(base, th), model, seed, est)["cost"]

    simplex = np.vstack([theta0] + [theta0 + 0.3 * e for e in np.eye(3)])  # +35 % steps in each Lambda
    r = minimize(cost, theta0, method="Nelder-Mead",
                 options={"maxfev": maxfev, "xatol": 0.02, "fatol": 0.01, "initial_simplex": simplex})
    th = np.clip(r.x, lo, hi)
    before = evaluate(base, model, seed, est)
    tuned = _gains(base, th)
    after = evaluate(tuned, model, seed, est)
    converged = bool(r.success)  # the optimiser's own criterion; a lower cost after a stopped search is not one
    frag = {"control": {"lambda_eta": [round(x, 4) for x in tuned.lambda_eta],
                        "lambda_nu": [round(x, 4) for x in tuned.lambda_nu]}}
    summary = {"scenarios": [s for s, _ in SCENARIOS], "seed": seed, "evaluations": int(r.nfev),
               "optimizer": str(r.message), "weights": WEIGHTS,
               "lambda_before": {"position": base.lambda_eta[0], "heading": base.lambda_eta[5], "velocity": base.lambda_nu[0]},
               "lambda_after": {"position": float(np.exp(th[0])), "heading": float(np.exp(th[1])), "velocity": float(np.exp(th[2]))},
               "before": before, "after": after, "reference_model_omega": w_ref}
    warnings = [] if r.success else [f"Nelder-Mead stopped: {r.message} (after {r.nfev} closed-loop evaluations)"]
    return FitResult("controller", frag, summary, converged, warnings)
