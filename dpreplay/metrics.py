"""Sea-trial metrics (thesis ch. 9) as small pure functions of arrays, and
``run_metrics`` that computes them from a replayed Run."""

from __future__ import annotations

import numpy as np

from dpreplay.control.params import DP, HOLDS_ATTITUDE, HOLDS_DEPTH, HOLDS_HEADING, MODES

#: every metric ``run_metrics`` gives: unit and definition (reports print them; plans are checked against it)
METRICS = {
    "duration_s": ("s", "time span of the estimates"),
    "drift_max_m": ("m", "largest horizontal distance of the estimated position from where it started"),
    "drift_rate_m_per_min": ("m/min", "horizontal distance from the start at the end, per minute of the Run"),
    "return_to_start_m": ("m", "distance between the mean estimated positions of the first and last 10 s"),
    "sk_r50_m": ("m", "station keeping in DP: median horizontal distance from the setpoint"),
    "sk_r95_m": ("m", "station keeping in DP: 95th percentile of the horizontal distance from the setpoint"),
    "sk_max_m": ("m", "station keeping in DP: largest horizontal distance from the setpoint"),
    "sk_sphere_max_m": ("m", "station keeping in DP: largest 3-D distance from the setpoint (N, E, D)"),
    "overshoot_m": ("m", "after the largest excursion in DP, how far past the setpoint the vehicle went"),
    "final_error_m": ("m", "largest horizontal distance from the setpoint over the last window in DP"),
    "heading_error_max_deg": ("deg", "largest |psi - psi_d| over the last window with heading held"),
    "heading_error_rms_deg": ("deg", "RMS of psi - psi_d over the last window with heading held"),
    "depth_error_max_m": ("m", "largest |D - D_d| over the last window with depth held"),
    "depth_error_rms_m": ("m", "RMS of D - D_d over the last window with depth held"),
    "attitude_error_max_deg": ("deg", "largest roll or pitch error against the low-passed knob setpoints"),
    "saturation_share": ("-", "share of samples with any thruster at its limit"),
    "thrust_used_share": ("-", "mean |thrust| over the thrusters and samples, per thruster limit"),
    "allocation_residual_rms_N": ("N", "RMS of the horizontal force the allocation could not give"),
    "dvl_availability": ("-", "share of navigation samples with bottom lock"),
    "dvl_longest_outage_s": ("s", "longest time without bottom lock"),
    "dvl_suitable_share": ("-", "share of the time the DVL logic calls the DVL suitable (locked or dead reckoning)"),
    "depth_innovation_rms_m": ("m", "RMS of the depth filter's innovations"),
    "estimator_level": ("level", "the replay diagnostics' overall verdict (NIS, whiteness, gaps, DVL logic)"),
    **{f"mode_share_{m}": ("-", f"share of samples in mode {m}") for m in MODES},
}


def footprint(dN: np.ndarray, dE: np.ndarray) -> dict:
    """Station-keeping footprint: 50 % and 95 % radius and the largest excursion."""
    r = np.hypot(dN, dE)
    r = r[np.isfinite(r)]
    if len(r) == 0:
        return {}
    return {"r50": float(np.percentile(r, 50)), "r95": float(np.percentile(r, 95)), "max": float(r.max())}


def last_window(t: np.ndarray, mask: np.ndarray, window_s: float | None) -> np.ndarray:
    """``mask`` restricted to the last ``window_s`` seconds in which it holds."""
    if window_s is None or not mask.any():
        return mask
    t_end = t[mask][-1]
    return mask & (t >= t_end - window_s)


def wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a, float) + 180.0) % 360.0 - 180.0


def longest_run(t: np.ndarray, mask: np.ndarray) -> float:
    """Duration (s) of the longest stretch where ``mask`` holds (sample spacing counted)."""
    if not mask.any():
        return 0.0
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    dt = np.median(np.diff(t)) if len(t) > 1 else 0.0
    return float(max(t[j - 1] - t[i] + dt for i, j in zip(a, b)))


def drift(t: np.ndarray, N: np.ndarray, E: np.ndarray) -> dict:
    d = np.hypot(N - N[0], E - E[0])
    span_min = (t[-1] - t[0]) / 60.0 if len(t) > 1 else 0.0
    return {"max": float(np.nanmax(d)), "rate_per_min": float(d[-1] / span_min) if span_min > 0 else float("nan")}


def return_to_start(t: np.ndarray, N: np.ndarray, E: np.ndarray, avg_s: float = 10.0) -> float:
    a, b = t <= t[0] + avg_s, t >= t[-1] - avg_s
    return float(np.hypot(np.nanmean(N[b]) - np.nanmean(N[a]), np.nanmean(E[b]) - np.nanmean(E[a])))


def overshoot(dN: np.ndarray, dE: np.ndarray) -> float:
    """After the largest excursion, how far the vehicle goes past the setpoint on
    the other side (projection on the direction opposite the excursion)."""
    r = np.hypot(dN, dE)
    if not np.isfinite(r).any() or np.nanmax(r) == 0:
        return 0.0
    k = int(np.nanargmax(r))
    u = np.array([dN[k], dE[k]]) / r[k]
    after = -(dN[k:] * u[0] + dE[k:] * u[1])
    return float(max(np.nanmax(after), 0.0))


def _col(df, c):
    return df[c].to_numpy(float) if df is not None and c in df.columns else None


STATION = ("drift_max_m", "drift_rate_m_per_min", "return_to_start_m")  # of a vehicle meant to stay or come back


def run_metrics(run, windows: dict | None = None, wanted=()) -> dict:
    """Every metric the Run allows (a replayed Run: estimates, control, dvl_lock).
    The drift and return figures (``STATION``) only for a Run with a control
    stream or whose test asks for them (``wanted``): an instrument's log alone
    (an AUV's DVL file) does not say that it was meant to hold station."""
    windows = windows or {}
    est, ctl, lock = run.streams.get("estimates"), run.streams.get("control"), run.streams.get("dvl_lock")
    inn = run.streams.get("innovations")
    nav = run.streams.get(run.primary) if run.primary else None
    m: dict = {}
    if est is None or len(est) == 0:
        return m
    t = est["t"].to_numpy(float)
    N, E, D = _col(est, "N_hat"), _col(est, "E_hat"), _col(est, "D_hat")
    m["duration_s"] = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if ctl is not None or set(STATION) & set(wanted):
        dr = drift(t, N, E)
        m["drift_max_m"], m["drift_rate_m_per_min"] = dr["max"], dr["rate_per_min"]
        m["return_to_start_m"] = return_to_start(t, N, E)
    counterfactual = bool(run.meta.get("replay", {}).get("control", {}).get("counterfactual"))
    if ctl is not None and len(ctl) == len(est):
        mode = ctl["mode"].to_numpy()
        for i, nm in enumerate(MODES):
            m[f"mode_share_{nm}"] = float(np.mean(mode == i))
        # station keeping is judged where the vehicle was in DP, never on a counterfactual
        # controller replayed over a log that had no DP (``replay --control hold``)
        dp = (mode == DP) & (not counterfactual)
        dN, dE, dD = N - _col(ctl, "N_d"), E - _col(ctl, "E_d"), D - _col(ctl, "D_d")
        if dp.any():
            fp = footprint(dN[dp], dE[dp])
            m.update({f"sk_{k}_m": v for k, v in fp.items()})
            m["sk_sphere_max_m"] = float(np.nanmax(np.sqrt(dN[dp] ** 2 + dE[dp] ** 2 + dD[dp] ** 2)))
            m["overshoot_m"] = overshoot(dN[dp], dE[dp])
            w = last_window(t, dp, windows.get("final_error_m", 20.0))
            m["final_error_m"] = float(np.nanmax(np.hypot(dN[w], dE[w])))
        held_psi = np.isin(mode, HOLDS_HEADING)
        psi = _col(nav, "psi") if nav is not None and len(nav) == len(est) else None
        if held_psi.any() and psi is not None:
            w = last_window(t, held_psi, windows.get("heading_error_max_deg", 90.0))
            he = wrap_deg(np.degrees(psi - _col(ctl, "psi_d")))[w]
            m["heading_error_max_deg"] = float(np.nanmax(np.abs(he)))
            m["heading_error_rms_deg"] = float(np.sqrt(np.nanmean(he ** 2)))
        held_d = np.isin(mode, HOLDS_DEPTH)
        if held_d.any():
            w = last_window(t, held_d, windows.get("depth_error_max_m", 90.0))
            m["depth_error_max_m"] = float(np.nanmax(np.abs(dD[w])))
            m["depth_error_rms_m"] = float(np.sqrt(np.nanmean(dD[w] ** 2)))
        held_att = np.isin(mode, HOLDS_ATTITUDE)
        if held_att.any() and nav is not None and len(nav) == len(est) and "phi" in nav:
            ep = np.degrees(np.abs(_col(nav, "phi") - _col(ctl, "phi_d_lp")))[held_att]
            et = np.degrees(np.abs(_col(nav, "theta") - _col(ctl, "theta_d_lp")))[held_att]
            m["attitude_error_max_deg"] = float(np.nanmax(np.concatenate([ep, et])))
        sat = np.column_stack([ctl[c].to_numpy(bool) for c in ctl.columns if c.startswith("sat_")])
        m["saturation_share"] = float(np.mean(sat.any(axis=1)))
        about = run.meta.get("replay", {}).get("control", {})
        thr = [c for c in ctl.columns if c.startswith("thrust_")]
        lim = about.get("thruster_limits") or ([about["tau_max"]] * len(thr) if about.get("tau_max") else None)
        if lim and thr and len(lim) == len(thr):  # the mean share of its own limit a thruster gives
            m["thrust_used_share"] = float(np.mean(np.abs(ctl[thr].to_numpy(float)) / np.asarray(lim, float)))
        m["allocation_residual_rms_N"] = float(np.sqrt(np.nanmean(_col(ctl, "res_X") ** 2 + _col(ctl, "res_Y") ** 2)))
    if lock is not None and nav is not None and "bottom_lock" in nav:
        bl = nav["bottom_lock"].to_numpy(float) > 0.5
        tn = nav["t"].to_numpy(float)
        m["dvl_availability"] = float(np.mean(bl))
        m["dvl_longest_outage_s"] = longest_run(tn, ~bl)
        st = lock["dvl_state"].to_numpy()
        m["dvl_suitable_share"] = float(np.mean(np.isin(st, (2, 3))))
    if inn is not None:
        v = _col(inn, "nu_depth")
        if v is not None and np.isfinite(v).any():
            m["depth_innovation_rms_m"] = float(np.sqrt(np.nanmean(v ** 2)))
    diag = run.meta.get("replay", {}).get("diagnostics", {})
    if diag:
        m["estimator_level"] = diag.get("overall", "n/a")
    return m
