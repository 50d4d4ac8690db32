"""Damping fits (thesis 3.2.2, app. C).

From tow-tank tables: least squares through the origin, F = d |u| u (the thesis'
curve fits C.1-C.3), or F = d_l u + d_q |u| u. From logs: eq. 3.14 as a linear
regression with M known (``fit_log_dynamics``)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dpreplay.errors import UsageError
from dpreplay.tune import FitResult

TOW_COLUMNS = {"drag_surge_pos_N": (0, "quadratic"), "drag_surge_neg_N": (0, "quadratic_negative"),
               "drag_sway_pos_N": (1, "quadratic")}


def fit_quadratic(u: np.ndarray, F: np.ndarray, linear: bool = False) -> dict:
    """Least squares of F = d_q |u| u (+ d_l u). Returns coefficients, R^2, RMSE, residuals."""
    u, F = np.abs(np.asarray(u, float)), np.abs(np.asarray(F, float))
    A = np.column_stack([u * u, u]) if linear else (u * u)[:, None]
    coef, *_ = np.linalg.lstsq(A, F, rcond=None)
    pred = A @ coef
    res = F - pred
    ss_tot = float(np.sum((F - F.mean()) ** 2))
    out = {"d_q": float(coef[0]), "r2": 1.0 - float(res @ res) / ss_tot if ss_tot > 0 else float("nan"),
           "rmse_N": float(np.sqrt(np.mean(res ** 2))), "points": int(len(u)), "u": u.tolist(), "F": F.tolist(),
           "residual_N": res.tolist()}
    if linear:
        out["d_l"] = float(coef[1])
    # standard error of d_q from the residual variance
    dof = max(len(u) - A.shape[1], 1)
    cov = np.linalg.pinv(A.T @ A) * float(res @ res) / dof
    out["d_q_std"] = float(np.sqrt(cov[0, 0]))
    return out


def fit_tow_tank(df: pd.DataFrame, linear: bool = False) -> FitResult:
    """A tow-tank table (velocity column and drag columns per direction, as
    datasets/thesis/tow-tank-drag.csv) -> damping fragment."""
    vcol = next((c for c in df.columns if c.startswith("velocity")), None)
    drags = [c for c in df.columns if c in TOW_COLUMNS]
    if vcol is None or not drags:
        raise UsageError(f"not a tow-tank table (columns: {', '.join(map(str, df.columns))}): --target damping needs "
                         f"velocity_m_s and one of {', '.join(TOW_COLUMNS)} (as datasets/thesis/tow-tank-drag.csv); "
                         "a pull-test table is --target thruster")
    fits, damping = {}, {}
    for c in df.columns:
        if c not in TOW_COLUMNS:
            continue
        m = df[c].notna() & df[vcol].notna()
        if m.sum() < 2:
            continue
        f = fit_quadratic(df[vcol][m].to_numpy(), df[c][m].to_numpy(), linear)
        fits[c] = f
        axis, key = TOW_COLUMNS[c]
        damping.setdefault(key, {})[axis] = round(f["d_q"], 1)
    if not fits:
        raise ValueError(f"no drag column found (expected some of {', '.join(TOW_COLUMNS)})")
    return FitResult("damping", {"damping_axes": damping}, {"source": "tow-tank table", "fits": fits})


def fit_log_dynamics(table: pd.DataFrame, model, min_points: int = 200, fit_gain: bool = False) -> FitResult:
    """From a replayed Run (rows with t, tau_X, tau_Y, u_r, v_r, u_dot, v_dot and,
    when known, r_v, r_u): per axis the regression of 3.14 with M and m known,

        M_ii nu_dot - C_i = k tau - d+ |u_r| u_r [u_r > 0] - d- |u_r| u_r [u_r < 0] - c,

    C_i the rigid-body Coriolis force (m r v in surge, -m r u in sway: a turning
    vehicle's sway acceleration is mostly r u, which left in the residual made the
    tour's sway damping 20-50 % off),

    giving the quadratic damping per direction and a constant force c (tether,
    bias); the thrust gain k (1 = the thruster map is right) only with
    ``fit_gain``. A direction the log does not excite is reported and left out."""
    fits, damping, warnings, gains = {}, {}, [], {}
    for axis, (tau, ur, acc, cor, sign_c) in enumerate((("tau_X", "u_r", "u_dot", "r_v", 1.0),
                                                        ("tau_Y", "v_r", "v_dot", "r_u", -1.0))):
        name = "surge" if axis == 0 else "sway"
        F = table[tau].to_numpy(float)
        u = table[ur].to_numpy(float)
        c_rb = sign_c * model.m * table[cor].to_numpy(float) if cor in table else 0.0  # m r v, -m r u (3.14)
        y = model.M[axis, axis] * table[acc].to_numpy(float) - c_rb
        ok = np.isfinite(F) & np.isfinite(u) & np.isfinite(y)
        F, u, y = F[ok], u[ok], y[ok]
        cols, names, used = [], [], {}
        for sign, key in ((1, "quadratic"), (-1, "quadratic_negative")):
            m = sign * u > 0.05
            if m.sum() >= min_points and np.ptp(np.abs(u[m])) >= 0.1:
                cols.append(-np.where(m, np.abs(u) * u, 0.0))
                names.append(key)
                used[key] = {"samples": int(m.sum()), "speed_m_s": [float(np.abs(u[m]).min()), float(np.abs(u[m]).max())]}
            else:
                warnings.append(f"{name}{'+' if sign > 0 else '-'}: the log does not excite this direction enough "
                                f"({int(m.sum())} samples above 0.05 m/s, speed range "
                                f"{np.ptp(np.abs(u[m])) if m.any() else 0.0:.2f} m/s): no fit, and its samples are "
                                "left out of the other direction's")
                drop = m
                F, u, y = F[~drop], u[~drop], y[~drop]
                cols = [c[~drop] for c in cols]
        if not names:
            continue
        # k and d are collinear in steady motion (tau k = d |u| u); the accelerations
        # of the speed steps tell them apart. Without a varying tau k stays 1.
        # An unexcited direction leaves its damping in the data unmodelled, and k takes it up
        # (0.52 instead of 1.0 on a tour): k is fitted only with both directions excited.
        k_free = fit_gain and len(names) == 2 and np.std(F) > 10.0
        if fit_gain and not k_free:
            warnings.append(f"{name} thrust gain: not identifiable from this log (it needs both directions excited "
                            "and a varying force): no fit, 1 is kept")
        A = np.column_stack(([F] if k_free else []) + cols + [-np.ones(len(F))])
        rhs = y if k_free else y - F
        coef, *_ = np.linalg.lstsq(A, rhs, rcond=None)
        res = rhs - A @ coef
        cov = np.linalg.pinv(A.T @ A) * float(res @ res) / max(len(rhs) - A.shape[1], 1)
        rho = float(res[:-1] @ res[1:] / (res @ res)) if len(res) > 2 and res @ res > 0 else 0.0
        cov *= (1 + max(rho, 0.0)) / (1 - min(max(rho, 0.0), 0.99))  # AR(1) residuals: fewer independent samples
        std = np.sqrt(np.diag(cov))
        i0 = 1 if k_free else 0
        k = float(coef[0]) if k_free else 1.0
        # the damping the thruster map sees: divide by k so that the model's tau (map units) balances it
        for j, key in enumerate(names):
            d_true = float(coef[i0 + j])
            damping.setdefault(key, {})[axis] = round(d_true, 1)
            fits[f"{name} {key}"] = {"d_q": d_true, "d_q_std": float(std[i0 + j]), **used[key]}
        gains[name] = {"k": k, "k_std": float(std[0]) if k_free else None, "identifiable": bool(k_free)}
        fits[f"{name} constant force"] = {"c_N": float(coef[-1]), "c_std": float(std[-1])}
        fits[f"{name} residual_rms_N"] = float(np.sqrt(np.mean(res ** 2)))
    summary = {"source": "log", "fits": fits, "thrust_gain": gains}
    frag = {"damping_axes": damping, "thrust_gain": gains}
    return FitResult("damping", frag, summary, bool(fits), warnings)


def damping_scale(summary: dict, model) -> tuple[float | None, float | None]:
    """The fitted quadratic damping per the vehicle file's, averaged over the axes and
    directions the dive excited, with its standard error: one number for fouling."""
    ratios, var = [], []
    for axis, name in enumerate(("surge", "sway")):
        for key, ref in (("quadratic", model.D_q[axis]), ("quadratic_negative", model.D_q_neg[axis])):
            f = summary.get("fits", {}).get(f"{name} {key}")
            if f and ref > 0:
                ratios.append(f["d_q"] / ref)
                var.append((f["d_q_std"] / ref) ** 2)
    if not ratios:
        return None, None
    return float(np.mean(ratios)), float(np.sqrt(np.sum(var)) / len(var))


def damping_fragment(model, axes: dict) -> dict:
    """Turn {"quadratic": {axis: d}} into full 6-vectors on top of the model's."""
    out = {}
    for key, attr in (("quadratic", "D_q"), ("quadratic_negative", "D_q_neg"), ("linear", "D_l")):
        if key in axes:
            v = np.array(getattr(model, attr), float)
            for axis, d in axes[key].items():
                v[int(axis)] = d
            out[key] = [float(x) for x in v]
    return {"vehicle": {"damping": out}}
