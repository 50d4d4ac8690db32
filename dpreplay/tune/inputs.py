"""Glue between Runs and the fits: the tables each target needs (pure: Runs in)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dpreplay.errors import InputError, UsageError
from dpreplay.replay import estimator_inputs, replay


TRUTH_COLUMNS = ("t", "N", "E", "u_s", "v_s", "D", "D_dot")


def truth_on(df: pd.DataFrame, truth: pd.DataFrame, name: str = "--truth") -> dict:
    """Truth columns interpolated onto a Run's estimator time base (the table
    ``simulate`` writes as LOG.truth.csv: t [s], N, E [m], u_s, v_s [m/s], D [m], D_dot [m/s])."""
    missing = [c for c in TRUTH_COLUMNS if c not in truth.columns]
    if missing:
        raise UsageError(f"{name}: not a truth table: no column {', '.join(missing)} (it needs {', '.join(TRUTH_COLUMNS)}, "
                         "as simulate's LOG.truth.csv)")
    tt = pd.to_numeric(truth["t"], errors="coerce").to_numpy(float)
    if len(tt) < 2 or not np.isfinite(tt).all() or (np.diff(tt) <= 0).any():
        raise UsageError(f"{name}: column t must be at least two finite, increasing times in seconds")
    t = df["t"].to_numpy(float)
    return {c: np.interp(t, tt, pd.to_numeric(truth[c], errors="coerce").to_numpy(float)) for c in TRUTH_COLUMNS[1:]}


def dynamics_table(run, cfg, model, window_s: float = 1.0) -> pd.DataFrame:
    """Rows for ``fit_log_dynamics``: over windows of ``window_s`` the mean force
    tau_X, tau_Y, the mean relative velocity (the smoothed velocity minus the
    smoothed current), the acceleration as the velocity change of the raw
    bottom track across the window, and the mean r v and r u (the rigid-body
    Coriolis force of a turning vehicle, m r v and -m r u), all in the
    body-seabed frame.

    Why a window and the raw DVL: a smoothed estimate would carry the model's own
    damping into the fit, and a one-step difference correlates with the force the
    closed loop computed from the same noisy sample (the controller reacts to the
    noise), which biases the thrust gain. Over a second both effects are small."""
    out = replay(run, cfg, model, smooth=True)
    inp = estimator_inputs(out)
    if "smoothed" not in out.streams or not np.isfinite(inp.get("u_bt", pd.Series(dtype=float)).to_numpy(float)).any():
        raise InputError("nothing to fit the damping from: the Run has no bottom-track velocity (u_bt, v_bt)")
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

    r = np.gradient(psi, t) if len(t) > 1 else np.zeros(len(t))  # psi_dot (eq. 3.9)
    tab = pd.DataFrame({"t": t, "u_r": mean(ur), "v_r": mean(vr), "u_dot": diff(col("u_bt", us)), "v_dot": diff(col("v_bt", vs)),
                        "r_v": mean(r * vs), "r_u": mean(r * us)})  # the rigid-body Coriolis terms m r v, m r u
    for a in ("tau_X", "tau_Y"):
        tab[a] = mean(inp[a].to_numpy(float)) if a in inp else np.nan
    return tab
