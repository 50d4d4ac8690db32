"""The estimator stack on arrays: checks -> DVL logic -> horizontal and vertical
EKF -> (smoother) -> diagnostics. Pure: arrays and tables in, tables out."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pandas as pd

from dpreplay.estimators import diagnostics as dg
from dpreplay.estimators.checks import check_signals
from dpreplay.estimators.ekf import horizontal_filter, vertical_filter
from dpreplay.estimators.kalman import rts_smooth
from dpreplay.estimators.lock import DEAD_RECKONING, LOCKED, dvl_logic
from dpreplay.estimators.params import EstimatorConfig, horizontal_prm, vertical_prm
from dpreplay.model.params import VehicleModel

H_STATES = ("N_hat", "u_s_hat", "E_hat", "v_s_hat", "N_c_hat", "E_c_hat", "b_X_hat", "b_Y_hat")
V_STATES = ("D_hat", "D_dot_hat", "A_hat", "b_Z_hat")
H_MEAS = ("u_bt", "v_bt", "u_wt", "v_wt")
V_MEAS = ("depth", "altitude")
CHECKED = ("psi", "phi", "theta", "depth", "u_bt", "v_bt", "u_wt", "v_wt", "altitude", "acc_x", "acc_y", "acc_z")
INPUTS = ("psi", "u_bt", "v_bt", "u_wt", "v_wt", "depth", "altitude", "bottom_lock", "tau_X", "tau_Y", "tau_Z")


@dataclass(frozen=True)
class StackResult:
    estimates: pd.DataFrame
    innovations: pd.DataFrame
    dvl_lock: pd.DataFrame
    checks: pd.DataFrame  # codes per checked signal
    findings: pd.DataFrame
    smoothed: pd.DataFrame | None
    diagnostics: dict


def heading_rate(t: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """psi_dot from the logged heading (the rotation rate of the body-seabed
    frame, eq. 3.9): forward differences of the unwrapped heading, 0 across
    repeated timestamps; NaN headings are bridged by interpolation."""
    ok = np.isfinite(psi)
    if ok.sum() < 2:
        return np.zeros(len(t))
    un = np.interp(t, t[ok], np.unwrap(psi[ok]))
    dt = np.diff(t)
    rate = np.where(dt > 0, np.diff(un) / np.where(dt > 0, dt, 1.0), 0.0)
    return np.append(rate, rate[-1] if len(rate) else 0.0)


def _fill_heading(t: np.ndarray, psi: np.ndarray) -> np.ndarray:
    ok = np.isfinite(psi)
    if not ok.any():
        return np.zeros(len(t))
    return np.interp(t, t[ok], np.unwrap(psi[ok])) if ok.sum() > 1 else np.full(len(t), psi[ok][0])


def _first(x: np.ndarray, default: float = 0.0) -> float:
    ok = np.flatnonzero(np.isfinite(x))
    return float(x[ok[0]]) if len(ok) else default


@dataclass(frozen=True)
class FilterInputs:
    """Everything the two filters take, built once from a Run's table (tuning
    re-runs the filters on it with other Q and R)."""

    h_args: tuple  # horizontal_filter(*h_args): t, psi, r, z, zok, tau, prm, q, r, x0, P0, h_max, store
    v_args: tuple  # vertical_filter(*v_args)
    state: np.ndarray  # DVL logic state per sample
    codes: pd.DataFrame
    findings: pd.DataFrame


def prepare(df: pd.DataFrame, cfg: EstimatorConfig, model: VehicleModel, smooth: bool = False) -> FilterInputs:
    """Signal checks, DVL logic and the filter arguments. ``df``: t and the ``INPUTS``
    columns present (missing ones are treated as never measured)."""
    n = len(df)
    t = df["t"].to_numpy(float)
    col = lambda c: df[c].to_numpy(float) if c in df.columns else np.full(n, np.nan)  # noqa: E731
    clean, codes, findings = check_signals(df, [c for c in CHECKED if c in df.columns], cfg.checks)
    cc = lambda c: clean[c].to_numpy(float) if c in clean.columns else np.full(n, np.nan)  # noqa: E731
    psi = _fill_heading(t, cc("psi"))
    r = heading_rate(t, psi)
    lock = (col("bottom_lock") > 0.5) & np.isfinite(cc("u_bt")) & np.isfinite(cc("v_bt"))
    lp = cfg.lock
    state = dvl_logic(t, lock, lp.uptime_s, lp.max_dropout_s, lp.stutter_window_s, lp.stutter_max_drops)

    hp, vp = cfg.horizontal, cfg.vertical
    zh = np.column_stack([cc(c) for c in H_MEAS])
    zok = np.column_stack([lock, lock, np.isfinite(zh[:, 2]) & hp.use_water_track, np.isfinite(zh[:, 3]) & hp.use_water_track])
    zh = np.where(zok, zh, 0.0)
    tau_xy = np.column_stack([col("tau_X"), col("tau_Y")])
    tau_xy = np.where(np.isfinite(tau_xy) & hp.use_tau, tau_xy, 0.0)
    x0h = np.zeros(8)
    x0h[1], x0h[3] = _first(np.where(lock, zh[:, 0], np.nan)), _first(np.where(lock, zh[:, 1], np.nan))
    h_args = (t, psi, r, zh, zok, tau_xy, horizontal_prm(model, cfg.variant), np.array(hp.q, float),
              np.array(hp.r, float), x0h, np.diag(np.array(hp.P0, float)), cfg.h_max, smooth)

    zv = np.column_stack([cc("depth"), cc("altitude")])
    zvok = np.isfinite(zv)
    zv = np.where(zvok, zv, 0.0)
    tau_z = np.where(np.isfinite(col("tau_Z")) & vp.use_tau, col("tau_Z"), 0.0)
    x0v = np.array([_first(np.where(zvok[:, 0], zv[:, 0], np.nan)), 0.0, _first(np.where(zvok[:, 1], zv[:, 1], np.nan)), 0.0])
    v_args = (t, zv, zvok, tau_z, vertical_prm(model, cfg.variant), np.array(vp.q, float), np.array(vp.r, float),
              x0v, np.diag(np.array(vp.P0, float)), cfg.h_max, smooth)
    return FilterInputs(h_args, v_args, state, codes, findings)


def run_stack(df: pd.DataFrame, cfg: EstimatorConfig, model: VehicleModel, smooth: bool = False) -> StackResult:
    """The whole stack on one table (see ``prepare``)."""
    fi = prepare(df, cfg, model, smooth)
    h_args, v_args, state, codes, findings = fi.h_args, fi.v_args, fi.state, fi.codes, fi.findings
    t = df["t"].to_numpy(float)
    n = len(t)
    # the two filters are independent: run them side by side (compiled, GIL released)
    with ThreadPoolExecutor(max_workers=2) as pool:
        fh = pool.submit(horizontal_filter, *h_args)
        Xv, Pdv, innv, Sdv, nisv, XPv, PPv, PFv, PHIv, LLv = vertical_filter(*v_args)
        Xh, Pdh, innh, Sdh, nish, XPh, PPh, PFh, PHIh, LLh = fh.result()

    est = {"t": t}
    for names, X, Pd in ((H_STATES, Xh, Pdh), (V_STATES, Xv, Pdv)):
        for i, nm in enumerate(names):
            est[nm] = X[:, i]
            est[f"{nm}_std"] = np.sqrt(np.maximum(Pd[:, i], 0.0))
    inn = {"t": t}
    for names, I, Sd in ((H_MEAS, innh, Sdh), (V_MEAS, innv, Sdv)):
        for i, nm in enumerate(names):
            inn[f"nu_{nm}"] = I[:, i]
            inn[f"S_{nm}"] = Sd[:, i]
    inn["nis_bt"], inn["nis_wt"] = nish[:, 0], nish[:, 1]
    inn["nis_depth"], inn["nis_altitude"] = nisv[:, 0], nisv[:, 1]
    lock_df = pd.DataFrame({"t": t, "dvl_state": state.astype(np.int64),
                            "dvl_suitable": (state == LOCKED) | (state == DEAD_RECKONING),
                            "dead_reckoning": state == DEAD_RECKONING})
    checks_df = pd.DataFrame({"t": t, **{f"check_{c}": codes[c].to_numpy(np.int64) for c in codes.columns}})

    smoothed = None
    if smooth and n > 1:
        sm = {"t": t}
        for names, XF, PF, XP, PP, PHI in ((H_STATES, Xh, PFh, XPh, PPh, PHIh), (V_STATES, Xv, PFv, XPv, PPv, PHIv)):
            xs, ss = rts_smooth(XF, PF, XP, PP, PHI)
            for i, nm in enumerate(names):
                sm[f"{nm}_smooth"] = xs[:, i]
                sm[f"{nm}_smooth_std"] = ss[:, i]
        smoothed = pd.DataFrame(sm)

    diag = {
        "bottom_track": dg.measurement_summary(t, {"u_bt": innh[:, 0], "v_bt": innh[:, 1]}, nish[:, 0], 2),
        "water_track": dg.measurement_summary(t, {"u_wt": innh[:, 2], "v_wt": innh[:, 3]}, nish[:, 1], 2),
        "depth": dg.measurement_summary(t, {"depth": innv[:, 0]}, nisv[:, 0], 1),
        "altitude": dg.measurement_summary(t, {"altitude": innv[:, 1]}, nisv[:, 1], 1),
        "dvl": dg.lock_summary(t, state),
        "finite": bool(np.isfinite(Xh).all() and np.isfinite(Xv).all()),
        "nll_horizontal": float(np.nansum(LLh)), "nll_vertical": float(np.nansum(LLv)),
        "checks": {k: int(v) for k, v in findings.groupby("kind")["samples"].sum().items()} if len(findings) else {},
    }
    levels = []
    for k in ("bottom_track", "water_track", "depth", "altitude"):
        d = diag[k]
        levels += [d.get("nis_outside_level", "n/a"), d.get("longest_gap_level", "n/a")]
        levels += [w.get("whiteness_level", "n/a") for w in d.get("whiteness", {}).values()]
    levels += [diag["dvl"]["dead_reckoning_level"], diag["dvl"]["unsuitable_level"]]
    diag["overall"] = dg.worst(levels) if diag["finite"] else "fail"
    return StackResult(pd.DataFrame(est, copy=False), pd.DataFrame(inn, copy=False), lock_df, checks_df, findings, smoothed, diag)
