"""Thruster map fits (thesis 3.3.1, Table 3, app. C; dpreplay fits app. C's raw
pull test by default, docs/thesis-deviations.md).

Propeller theory: thrust ~ n |n|. The fitted map is F = k (|f| - f0)^2 sign(f)
for |f| > f0 (a dead band f0), with k and f0 per direction when both directions
were measured. The thesis' sine map f = 83 sin(0.0007909 F) (3.29), fitted to
three points, is scored on the same points."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from dpreplay.tune import FitResult


def square_map(f, k, f0):
    f = np.asarray(f, float)
    return np.sign(f) * k * np.maximum(np.abs(f) - f0, 0.0) ** 2


def sine_thrust(f, a=83.0, b=0.0007909):
    """Thrust the thesis' map assumes for a frequency: the inverse of 3.29."""
    return np.arcsin(np.clip(np.asarray(f, float) / a, -1, 1)) / b


def fit_square(f: np.ndarray, F: np.ndarray) -> dict:
    f, F = np.abs(np.asarray(f, float)), np.abs(np.asarray(F, float))
    k0 = float(np.sum(F * f ** 2) / np.sum(f ** 4))
    r = least_squares(lambda p: square_map(f, p[0], p[1]) - F, x0=[k0, 1.0], bounds=([0, 0], [np.inf, 0.5 * f.max()]))
    res = square_map(f, *r.x) - F
    J = r.jac
    cov = np.linalg.pinv(J.T @ J) * float(res @ res) / max(len(f) - 2, 1)
    return {"k": float(r.x[0]), "f0": float(r.x[1]), "k_std": float(np.sqrt(cov[0, 0])), "f0_std": float(np.sqrt(cov[1, 1])),
            "rmse_N": float(np.sqrt(np.mean(res ** 2))), "max_abs_error_N": float(np.max(np.abs(res))),
            "converged": bool(r.success)}


def fit_pull_test(f: np.ndarray, F: np.ndarray, tau_max: float = 1900.0, n_table: int = 41) -> FitResult:
    """Frequency (Hz) and thrust (N) per thruster -> a monotone table map for the allocation."""
    f, F = np.asarray(f, float), np.asarray(F, float)
    fits, table_F, table_f = {}, None, None
    sine_err = sine_thrust(f) - F
    summary = {"points": int(len(f)), "sine_map": {"rmse_N": float(np.sqrt(np.mean(sine_err ** 2))),
                                                   "max_abs_error_N": float(np.max(np.abs(sine_err)))}}
    for sign, name in ((1, "positive"), (-1, "negative")):
        m = sign * f > 0
        if m.sum() < 3:
            continue
        fit = fit_square(f[m], F[m])
        fits[name] = fit
    if not fits:
        raise ValueError("need at least 3 pull-test points with a non-zero frequency")
    fit = fits.get("positive") or fits["negative"]
    # the allocation's table: thrust 0..tau_max and the frequency that gives it
    table_F = np.linspace(0.0, tau_max, n_table)
    table_f = np.where(table_F > 0, fit["f0"] + np.sqrt(table_F / fit["k"]), 0.0)
    pred = np.concatenate([square_map(f[sign * f > 0], fits[nm]["k"], fits[nm]["f0"]) for sign, nm in
                           ((1, "positive"), (-1, "negative")) if nm in fits])
    summary.update({"fits": fits, "fitted_map": {"rmse_N": fit["rmse_N"], "max_abs_error_N": fit["max_abs_error_N"]},
                    "f": f.tolist(), "F": F.tolist(), "predicted_N": pred.tolist()})
    frag = {"vehicle": {"thrusters": {"map": "table", "table_thrust": [round(x, 3) for x in table_F],
                                      "table_freq": [round(x, 4) for x in table_f]}}}
    why, warnings = [], []
    for name, v in fits.items():
        if not v["converged"]:
            why.append(f"{name}: the least-squares fit did not converge")
        if not v["k_std"] < v["k"]:
            why.append(f"{name}: k = {v['k']:.3g} +- {v['k_std']:.2g} N/Hz^2, less certain than itself")
        if not v["f0_std"] < v["f0"]:  # a dead band is >= 0: one within its uncertainty of 0 is an answer
            warnings.append(f"{name}: the dead band f0 = {v['f0']:.2f} +- {v['f0_std']:.2f} Hz is indistinguishable "
                            "from none in these points")
    summary["not_converged"] = why
    return FitResult("thruster", frag, summary, not why, warnings + why)
