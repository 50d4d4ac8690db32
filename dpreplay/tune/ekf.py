"""Fitting Q and R of both EKFs (the thesis tuned them by hand in Simulink).

Without ground truth: maximise the innovation log-likelihood (the prediction
error decomposition) summed over one or several Runs. With ground truth (a
simulation): minimise the estimation error. Parameters are diagonal entries in
log10 space, within bounds; u/v (and N/E) pairs share one value. The curvature
of the objective gives each value's uncertainty; a flat direction is reported
as not identifiable from the data."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
from scipy.optimize import minimize

from dpreplay.estimators.ekf import horizontal_filter, vertical_filter
from dpreplay.tune import FitResult

# parameter -> (filter, "q" or "r", indices)
H_PARAMS = {"q_position": ("q", (0, 2)), "q_velocity": ("q", (1, 3)), "q_current": ("q", (4, 5)),
            "q_bias": ("q", (6, 7)), "r_bottom_track": ("r", (0, 1)), "r_water_track": ("r", (2, 3))}
V_PARAMS = {"q_depth": ("q", (0,)), "q_depth_rate": ("q", (1,)), "q_altitude": ("q", (2,)), "q_bias_z": ("q", (3,)),
            "r_depth": ("r", (0,)), "r_altitude": ("r", (1,))}
BOUNDS = (-9.0, 7.0)  # log10
FLAT = 0.5  # NLL change over one decade below this: not identifiable


def _with(args: tuple, spec: dict, theta: np.ndarray) -> tuple:
    """Filter arguments with q and r replaced according to log10 parameters."""
    a = list(args)
    qi, ri = (7, 8) if len(args) == 13 else (5, 6)  # horizontal / vertical argument positions
    q, r = a[qi].copy(), a[ri].copy()
    for (kind, idx), v in zip(spec.values(), theta):
        for i in idx:
            (q if kind == "q" else r)[i] = 10.0 ** v
    a[qi], a[ri] = q, r
    return tuple(a)


def _current(args: tuple, spec: dict) -> np.ndarray:
    qi, ri = (7, 8) if len(args) == 13 else (5, 6)
    out = []
    for kind, idx in spec.values():
        v = (args[qi] if kind == "q" else args[ri])[idx[0]]
        out.append(np.log10(max(v, 10.0 ** BOUNDS[0])))
    return np.array(out)


def _run(args):
    return horizontal_filter(*args) if len(args) == 13 else vertical_filter(*args)


def nll(theta, spec, runs_args) -> float:
    """Negative log-likelihood of the innovations over all Runs."""
    total = 0.0
    for args in runs_args:
        LL = _run(_with(args, spec, theta))[-1]
        total += float(np.nansum(LL))
    return total if np.isfinite(total) else 1e300


def updates(runs_args) -> int:
    return int(sum(np.isfinite(_run(a)[-1]).sum() for a in runs_args))


def curvature(fun, theta, h: float = 0.25) -> np.ndarray:
    """Diagonal second differences of ``fun`` (per decade squared)."""
    f0 = fun(theta)
    out = np.empty(len(theta))
    for i in range(len(theta)):
        e = np.zeros(len(theta))
        e[i] = h
        out[i] = (fun(theta + e) - 2 * f0 + fun(theta - e)) / (h * h)
    return out


def _free(spec, active_rows) -> dict:
    """Drop parameters of measurements a filter never uses (they are exactly flat)."""
    return {k: v for k, v in spec.items() if not (v[0] == "r" and not any(active_rows[i] for i in v[1]))}


def fit_filter(runs_args: list, spec: dict, truth_fun=None, seed: int = 0) -> dict:
    """Minimise the NLL (or ``truth_fun``) over the log10 parameters of ``spec``,
    from the configured values (deterministic: no random start; ``seed`` is kept
    for reproducible extensions)."""
    zok_pos = 4 if len(runs_args[0]) == 13 else 2
    active = np.any(np.vstack([a[zok_pos].any(axis=0) for a in runs_args]), axis=0)
    spec = _free(spec, active)
    theta0 = _current(runs_args[0], spec)
    fun = (lambda th: truth_fun(th, spec)) if truth_fun else (lambda th: nll(th, spec, runs_args))
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # the filters release the GIL

        def fun_grad(th):
            """Objective and forward-difference gradient, the p + 1 filter runs in parallel."""
            h = 1e-4
            pts = [th] + [th + h * e for e in np.eye(len(th))]
            vals = list(pool.map(fun, pts))
            return vals[0], (np.array(vals[1:]) - vals[0]) / h

        best = minimize(fun_grad, theta0, jac=True, method="L-BFGS-B", bounds=[BOUNDS] * len(theta0),
                        options={"maxiter": 200, "ftol": 1e-9})
    curv = curvature(fun, best.x)
    out = {}
    for (name, _), v, c in zip(spec.items(), best.x, curv):
        at_bound = v <= BOUNDS[0] + 1e-3 or v >= BOUNDS[1] - 1e-3
        flat = c * 1.0 < 2 * FLAT  # 0.5 c (1 decade)^2 < FLAT
        out[name] = {"value": float(10 ** v), "log10": float(v), "log10_std": float(1 / np.sqrt(c)) if c > 0 else None,
                     "identifiable": bool(not flat), "at_bound": bool(at_bound)}
    return {"params": out, "objective": float(best.fun), "objective_start": float(fun(theta0)),
            "converged": bool(best.success), "message": str(best.message), "evaluations": int(best.nfev),
            "spec": spec, "theta": best.x}


def _apply(cfg, hfit, vfit):
    hq, hr = list(cfg.horizontal.q), list(cfg.horizontal.r)
    vq, vr = list(cfg.vertical.q), list(cfg.vertical.r)
    for fit, q, r, specs in ((hfit, hq, hr, H_PARAMS), (vfit, vq, vr, V_PARAMS)):
        for name, p in (fit or {}).get("params", {}).items():
            kind, idx = specs[name]
            for i in idx:
                (q if kind == "q" else r)[i] = p["value"]
    return replace(cfg, horizontal=replace(cfg.horizontal, q=tuple(hq), r=tuple(hr)),
                   vertical=replace(cfg.vertical, q=tuple(vq), r=tuple(vr)))


def _nis_summary(prepared, cfg):
    """NIS consistency per measurement group for the weights of ``cfg``."""
    from scipy.stats import chi2

    groups = {"bottom_track": (0, 0, 2), "water_track": (0, 1, 2), "depth": (1, 0, 1), "altitude": (1, 1, 1)}
    runs = []
    for p in prepared:
        h = list(p.h_args)
        h[7], h[8] = np.array(cfg.horizontal.q), np.array(cfg.horizontal.r)
        v = list(p.v_args)
        v[5], v[6] = np.array(cfg.vertical.q), np.array(cfg.vertical.r)
        runs.append((_run(tuple(h))[4], _run(tuple(v))[4]))
    out = {}
    for name, (f, col, dof) in groups.items():
        vals = np.concatenate([r[f][:, col] for r in runs])
        vals = vals[np.isfinite(vals)]
        if len(vals):
            out[name] = {"updates": int(len(vals)), "dof": dof, "nis_mean": float(vals.mean()),
                         "nis_outside_share": float(np.mean(vals > chi2.ppf(0.95, dof)))}
    return out


def _truth_objective(prepared, truths, which):
    """Mean squared estimation error, position and velocity weighted by their
    error with the starting values, so both count."""
    def errors(th, spec):
        e_pos, e_vel = [], []
        for fi, tr in zip(prepared, truths):
            args = fi.h_args if which == "h" else fi.v_args
            X = _run(_with(args, spec, th))[0]
            if which == "h":
                e_pos.append((X[:, 0] - tr["N"]) ** 2 + (X[:, 2] - tr["E"]) ** 2)
                e_vel.append((X[:, 1] - tr["u_s"]) ** 2 + (X[:, 3] - tr["v_s"]) ** 2)
            else:
                e_pos.append((X[:, 0] - tr["D"]) ** 2)
                e_vel.append((X[:, 1] - tr["D_dot"]) ** 2)
        return float(np.mean(np.concatenate(e_pos))), float(np.mean(np.concatenate(e_vel)))

    scale = {}

    def fun(th, spec):
        p, v = errors(th, spec)
        if not scale:
            scale["p"], scale["v"] = max(p, 1e-12), max(v, 1e-12)
        return p / scale["p"] + v / scale["v"]
    return fun, errors


def nees(prepared, truths, cfg_args_h):
    """Mean NEES of [N, u_s, E, v_s] with the diagonal of P (expected 4)."""
    vals = []
    for args, tr in zip(cfg_args_h, truths):
        X, Pd = _run(args)[:2]
        e = np.column_stack([X[:, 0] - tr["N"], X[:, 1] - tr["u_s"], X[:, 2] - tr["E"], X[:, 3] - tr["v_s"]])
        P = Pd[:, :4]
        ok = (P > 0).all(axis=1)
        vals.append(np.sum(e[ok] ** 2 / P[ok], axis=1))
    return float(np.mean(np.concatenate(vals))) if vals else float("nan")


def fit_ekf(inputs_list: list, cfg, model, truths: list | None = None, holdout: list | None = None, seed: int = 0) -> FitResult:
    """inputs_list: estimator-input tables (``replay.estimator_inputs``) of the Runs
    to fit on; ``holdout`` tables are only scored (cross-validation);
    ``truths``: per fitted Run, dict of truth arrays on its time base (N, E, u_s, v_s, D, D_dot)."""
    from dpreplay.estimators.stack import prepare

    prepared = [prepare(df, cfg, model) for df in inputs_list]
    hargs, vargs = [p.h_args for p in prepared], [p.v_args for p in prepared]
    warnings = []
    if truths:
        fh, _ = _truth_objective(prepared, truths, "h")
        fv, _ = _truth_objective(prepared, truths, "v")
        hfit = fit_filter(hargs, H_PARAMS, fh, seed)
        vfit = fit_filter(vargs, V_PARAMS, fv, seed)
    else:
        hfit = fit_filter(hargs, H_PARAMS, None, seed)
        vfit = fit_filter(vargs, V_PARAMS, None, seed)
    fitted = _apply(cfg, hfit, vfit)
    for which, fit in (("horizontal", hfit), ("vertical", vfit)):
        for name, p in fit["params"].items():
            if not p["identifiable"]:
                warnings.append(f"{which} {name}: not identifiable from these data (the objective is flat); kept "
                                f"at {p['value']:.3g} but it means little")
            elif p["at_bound"]:
                warnings.append(f"{which} {name}: at the bound 1e{p['log10']:.0f}")
    summary = {"runs": len(inputs_list), "seed": seed,
               "horizontal": {k: v for k, v in hfit.items() if k not in ("spec", "theta")},
               "vertical": {k: v for k, v in vfit.items() if k not in ("spec", "theta")},
               "nis_before": _nis_summary(prepared, cfg), "nis_after": _nis_summary(prepared, fitted)}
    if not truths:
        n_up = updates(hargs) + updates(vargs)
        summary["nll_per_update"] = {"before": (hfit["objective_start"] + vfit["objective_start"]) / max(n_up, 1),
                                     "after": (hfit["objective"] + vfit["objective"]) / max(n_up, 1)}
    else:
        summary["nees_before"] = nees(prepared, truths, hargs)
        summary["nees_after"] = nees(prepared, truths, [prepare(df, fitted, model).h_args for df in inputs_list])
        _, errs = _truth_objective(prepared, truths, "h")
        summary["rmse_before"] = dict(zip(("position_m", "velocity_m_s"), np.sqrt(errs(_current(hargs[0], hfit["spec"]), hfit["spec"]))))
        summary["rmse_after"] = dict(zip(("position_m", "velocity_m_s"), np.sqrt(errs(hfit["theta"], hfit["spec"]))))
    if holdout:
        hp = [prepare(df, cfg, model) for df in holdout]
        hp2 = [prepare(df, fitted, model) for df in holdout]
        n_up = updates([p.h_args for p in hp]) + updates([p.v_args for p in hp])
        before = sum(float(np.nansum(_run(a)[-1])) for p in hp for a in (p.h_args, p.v_args))
        after = sum(float(np.nansum(_run(a)[-1])) for p in hp2 for a in (p.h_args, p.v_args))
        summary["holdout"] = {"runs": len(holdout), "nll_per_update_before": before / max(n_up, 1),
                              "nll_per_update_after": after / max(n_up, 1)}
    frag = {"estimators": {"horizontal": {"q": list(fitted.horizontal.q), "r": list(fitted.horizontal.r)},
                           "vertical": {"q": list(fitted.vertical.q), "r": list(fitted.vertical.r)}}}
    return FitResult("ekf", frag, summary, hfit["converged"] and vfit["converged"], warnings)
