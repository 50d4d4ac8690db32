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


def dynamics_table(run, cfg, model, window_s: float = 1.0) -> pd.DataFrame:
    """Rows for ``fit_log_dynamics``: over windows of ``window_s`` the mean force
    tau_X, tau_Y, the mean relative velocity (the smoothed velocity minus the
    smoothed current) and the acceleration as the velocity change of the raw
    bottom track across the window, all in the body-seabed frame.

    Why a window and the raw DVL: a smoothed estimate would carry the model's own
    damping into the fit, and a one-step difference correlates with the force the
    closed loop computed from the same noisy sample (the controller reacts to the
    noise), which biases the thrust gain. Over a second both effects are small."""
    out = replay(run, cfg, model, smooth=True)
    inp = estimator_inputs(out)
    s = out.streams["smoothed"]
    t = inp["t"].to_numpy(float)
    psi = np.unwrap(np.nan_to_num(inp["psi"].to_numpy(float)))
    c, sn = np.cos(psi), np.sin(psi)
    us, vs = s["u_s_hat_smooth"].to_numpy(), s["v_s_hat_smooth"].to_numpy()
    uc = c * s["N_c_hat_smooth"].to_numpy() + sn * s["E_c_hat_smooth"].to_numpy()
    vc = -sn * s["N_c_hat_smooth"].to_numpy() + c * s["E_c_hat_smooth"].to_numpy()
    col = lambda name, fallback: inp[name].to_numpy(float) if name in inp else fallback  # noqa: E731
    # the velocity through the water: the smoothed velocity over ground (bottom track, a few
    # mm/s) minus the smoothed current (water track over minutes); the raw water track is a
    # regressor ten times noisier, and the errors-in-variables bias it gives is the size of
    # the effect being fitted (40 mm/s: damping 5-13 % low, thrust gain 5-10 % low)
    ur, vr = us - uc, vs - vc
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
    m = max(1, int(round(window_s / dt)))

    def diff(x):
        d = np.full(len(x), np.nan)
        if len(x) > m:
            d[:-m] = (x[m:] - x[:-m]) / (t[m:] - t[:-m])
        return d

    def mean(x):
        out_ = np.full(len(x), np.nan)
        if len(x) > m:
            cs = np.concatenate([[0.0], np.cumsum(np.nan_to_num(x))])
            out_[:-m] = (cs[m:-1] - cs[:-m - 1]) / m if m > 1 else x[:-1]
        return out_

    tab = pd.DataFrame({"t": t, "u_r": mean(ur), "v_r": mean(vr), "u_dot": diff(col("u_bt", us)), "v_dot": diff(col("v_bt", vs))})
    for a in ("tau_X", "tau_Y"):
        tab[a] = mean(inp[a].to_numpy(float)) if a in inp else np.nan
    return tab
