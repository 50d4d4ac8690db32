"""Glue between Runs and the fits: the tables each target needs (pure: Runs in)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dpreplay.replay import estimator_inputs, replay


def truth_on(df: pd.DataFrame, truth: pd.DataFrame) -> dict:
    """Truth columns interpolated onto a Run's estimator time base."""
    t = df["t"].to_numpy(float)
    return {c: np.interp(t, truth["t"].to_numpy(float), truth[c].to_numpy(float))
            for c in ("N", "E", "u_s", "v_s", "D", "D_dot") if c in truth.columns}


def dynamics_table(run, cfg, model) -> pd.DataFrame:
    """t, tau_X, tau_Y, relative velocity (water track where the DVL gives it,
    else the estimate minus the estimated current) and the acceleration, in the
    body-seabed frame. The acceleration is the forward difference of the raw
    bottom-track velocity, which pairs it with the force of the same step and
    does not lean on the model (a smoothed estimate would carry the model's own
    damping into the fit)."""
    out = replay(run, cfg, model, smooth=True)
    inp = estimator_inputs(out)
    s = out.streams["smoothed"]
    t = s["t"].to_numpy(float)
    psi = np.interp(t, inp["t"], np.unwrap(np.nan_to_num(inp["psi"].to_numpy(float))))
    c, sn = np.cos(psi), np.sin(psi)
    us, vs = s["u_s_hat_smooth"].to_numpy(), s["v_s_hat_smooth"].to_numpy()
    uc = c * s["N_c_hat_smooth"].to_numpy() + sn * s["E_c_hat_smooth"].to_numpy()
    vc = -sn * s["N_c_hat_smooth"].to_numpy() + c * s["E_c_hat_smooth"].to_numpy()
    ur = inp["u_wt"].to_numpy(float) if "u_wt" in inp else np.full(len(t), np.nan)
    vr = inp["v_wt"].to_numpy(float) if "v_wt" in inp else np.full(len(t), np.nan)
    ur = np.where(np.isfinite(ur), ur, us - uc)
    vr = np.where(np.isfinite(vr), vr, vs - vc)
    def fwd(x):
        d = np.full(len(t), np.nan)
        d[:-1] = np.diff(x) / np.diff(t)
        return d

    ubt = inp["u_bt"].to_numpy(float) if "u_bt" in inp else us
    vbt = inp["v_bt"].to_numpy(float) if "v_bt" in inp else vs
    tab = pd.DataFrame({"t": t, "u_r": ur, "v_r": vr, "u_dot": fwd(ubt), "v_dot": fwd(vbt)})
    for a in ("tau_X", "tau_Y"):
        tab[a] = inp[a].to_numpy(float) if a in inp else np.nan
    return tab
