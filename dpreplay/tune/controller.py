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

from dpreplay.control.allocation import saturated
from dpreplay.control.params import DP, HOLDS_HEADING
from dpreplay.model.thrusters import limits, signal_names
from dpreplay.replay import resolution_of
from dpreplay.sim.scenarios import plc_columns
from dpreplay.sim.trials import TRIALS, plc_signals, run_trial
from dpreplay.tune import FitResult
from dpreplay.whatif import Settings, fly, forcing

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
        dp = T["mode"].to_numpy() == DP
        e = np.sqrt((T.N - T.N_d) ** 2 + (T.E - T.E_d) ** 2 + (T.D - T.D_d) ** 2).to_numpy()
        if name == "station_keeping_seabed":
            pos.append(e[dp] if dp.any() else e)
        he = np.degrees(np.angle(np.exp(1j * (T.psi - T.psi_d).to_numpy())))
        head.append(he[T.t.to_numpy() > 10])
        sig = plc_signals(model)
        addr = plc_columns(sig)
        thr = res.plc[[addr[s] for s in signal_names(model.thrusters, "thrust")]].to_numpy() / 1000.0  # 6.4: x 1000
        tau_max = limits(model.thrusters)
        effort.append(np.mean(np.sum((thr / tau_max) ** 2, axis=1)))
        sat.append(np.mean(np.any(saturated(thr, tau_max), axis=1)))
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
    terms["cost"] = _cost(terms)
    terms["disturbance_response"] = responses
    return terms


def _cost(terms: dict) -> float:
    return (WEIGHTS["position"] * (terms["position_rms_m"] / 0.05) ** 2
            + WEIGHTS["heading"] * (terms["heading_rms_deg"] / 0.25) ** 2
            + WEIGHTS["effort"] * terms["effort"] + WEIGHTS["saturation"] * terms["saturation_share"]
            + WEIGHTS["recovery"] * (terms.get("disturbance_recovery_s", 0.0) / 30.0) ** 2)


def loop_terms(out, tau_max) -> dict:
    """The cost terms of one closed-loop run (``sim.closed_loop`` outputs) from its
    truth: horizontal distance from the setpoint in DP, heading error where the
    heading is held (after 10 s), effort and saturation of the thrusters."""
    X, U, DIAG = out.X, out.U, out.DIAG
    mode = DIAG[:, 0].astype(int)
    dp = mode == DP
    e = np.hypot(X[:, 0] - DIAG[:, 1], X[:, 1] - DIAG[:, 2])
    p = e[dp] if dp.any() else e
    held = np.isin(mode, HOLDS_HEADING)
    held[:100] = False
    he = np.degrees(np.angle(np.exp(1j * (X[:, 5] - DIAG[:, 6]))))[held]
    h = he if len(he) else np.zeros(1)
    return {"position_rms_m": float(np.sqrt(np.mean(p ** 2))), "position_max_m": float(p.max()),
            "heading_rms_deg": float(np.sqrt(np.mean(h ** 2))), "heading_max_deg": float(np.abs(h).max()),
            "effort": float(np.mean(np.sum((U / tau_max) ** 2, axis=1))),
            "saturation_share": float(np.mean(np.any(saturated(U, tau_max), axis=1)))}


def fit_controller_on_dives(base, runs: list, model, est, seed: int = 0, maxfev: int = 40, progress=None) -> FitResult:
    """The Lambda gains that would have flown these dives best: the cost of
    ``fit_controller`` (without the tether-release term) on each dive's own
    recovered disturbance, pilot inputs and modes (``dpreplay.whatif``), one
    seeded noise draw (the same for every gain set: comparable)."""
    dives = [(forcing(r, est, model), resolution_of(r)) for r in runs]
    tau_max = limits(model.thrusters)

    def evaluate_dives(ctrl) -> dict:
        per = [loop_terms(fly(f, Settings(est, ctrl, model), seed, 0, res), tau_max) for f, res in dives]
        terms = {k: float(np.mean([t[k] for t in per])) for k in per[0]}
        terms["cost"] = _cost(terms)
        return terms

    return _fit(base, evaluate_dives, maxfev, progress, {"dives": len(runs), "seed": seed,
                                                          "source": "the dives' recovered disturbance (whatif)"})


def fit_controller(base, model, seed: int = 0, maxfev: int = 40, est=None, progress=None) -> FitResult:
    return _fit(base, lambda c: evaluate(c, model, seed, est), maxfev, progress,
                {"scenarios": [s for s, _ in SCENARIOS], "seed": seed})


def _fit(base, evaluate_gains, maxfev: int, progress, about: dict) -> FitResult:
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
        return evaluate_gains(_gains(base, th))["cost"]

    simplex = np.vstack([theta0] + [theta0 + 0.3 * e for e in np.eye(3)])  # +35 % steps in each Lambda
    r = minimize(cost, theta0, method="Nelder-Mead",
                 options={"maxfev": maxfev, "xatol": 0.02, "fatol": 0.01, "initial_simplex": simplex})
    th = np.clip(r.x, lo, hi)
    before = evaluate_gains(base)
    tuned = _gains(base, th)
    after = evaluate_gains(tuned)
    converged = bool(r.success)  # the optimiser's own criterion; a lower cost after a stopped search is not one
    frag = {"control": {"lambda_eta": [round(x, 4) for x in tuned.lambda_eta],
                        "lambda_nu": [round(x, 4) for x in tuned.lambda_nu]}}
    summary = {**about, "evaluations": int(r.nfev), "optimizer": str(r.message), "weights": WEIGHTS,
               "lambda_before": {"position": base.lambda_eta[0], "heading": base.lambda_eta[5], "velocity": base.lambda_nu[0]},
               "lambda_after": {"position": float(np.exp(th[0])), "heading": float(np.exp(th[1])), "velocity": float(np.exp(th[2]))},
               "before": before, "after": after, "reference_model_omega": w_ref}
    warnings = [] if r.success else [f"Nelder-Mead stopped: {r.message} (after {r.nfev} closed-loop evaluations)"]
    return FitResult("controller", frag, summary, converged, warnings)
