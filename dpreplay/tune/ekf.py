"""Fitting Q and R of both EKFs (the thesis tuned them by hand in Simulink).

Without ground truth: maximise the innovation log-likelihood (the prediction
error decomposition) summed over one or several Runs. With ground truth (a
simulation): minimise the estimation error. The parameters are the fit groups of
the filter declarations (``declare.FitGroup``: u and v share one value), in
log10 space within bounds. The gates are off while fitting (a gate would hide
the very misfit the likelihood must see) and the quantisation of each source
stays in R as a known part. The curvature of the objective gives each value's
uncertainty; a flat direction is reported as not identifiable."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
from scipy.optimize import minimize
from scipy.stats import chi2

from dpreplay.estimators.declare import FILTERS
from dpreplay.estimators.diagnostics import LIMITS
from dpreplay.estimators.stack import run_filter, prepare
from dpreplay.tune import FitResult

BOUNDS = (-9.0, 7.0)  # log10
FLAT = 0.5  # NLL change over one decade below this: not identifiable
TOL_NLL = 0.01  # the search stops when a step improves the NLL by less (a likelihood ratio of 1.01)
COARSE_MIN = 12000  # samples over all Runs from which a first search runs on excerpts of the logs
COARSE_SHARE = 0.15  # the excerpts' share of the samples
COARSE_CHUNKS = 2  # excerpts per Run, spread over it
LR_95 = 3.841  # chi-square(1) at 95 %: twice the NLL change a parameter must make to matter


def _decl(args):
    return FILTERS[args.decl]


def _apply_theta(args, groups, theta, quant):
    """Filter arguments with the fit groups set to 10^theta (R plus the source's
    quantisation ``quant``) and no gate."""
    decl = _decl(args)
    q, r = args.opts.q.copy(), args.opts.r.copy()
    for g, v in zip(groups, theta):
        for name in g.members:
            if g.kind == "q":
                q[decl.state_index(name)] = 10.0 ** v
            else:
                i = decl.meas_index(name)
                r[i] = 10.0 ** v + quant[i]
    return _ungated(args._replace(opts=args.opts._replace(q=q, r=r)))


def _theta0(args, groups, quant) -> np.ndarray:
    decl = _decl(args)
    out = []
    for g in groups:
        name = g.members[0]
        v = args.opts.q[decl.state_index(name)] if g.kind == "q" else args.opts.r[decl.meas_index(name)] - quant[decl.meas_index(name)]
        out.append(np.log10(max(v, 10.0 ** BOUNDS[0])))
    return np.clip(np.array(out), *BOUNDS)


def _ll(out) -> float:
    return float(np.nansum(out.ll))


def _run(args):
    return run_filter(args)[0]


def nll(theta, groups, runs_args, quants) -> float:
    """Negative log-likelihood of the innovations over all Runs."""
    total = 0.0
    for args, qz in zip(runs_args, quants):
        total += _ll(_run(_apply_theta(args, groups, theta, qz)))
    return total if np.isfinite(total) else 1e300


def curvature(fun, theta, h: float = 0.25, pool=None) -> tuple[np.ndarray, float]:
    """Diagonal second differences of ``fun`` (per decade squared) and ``fun(theta)``;
    the 2 p + 1 evaluations in ``pool`` when given."""
    p = len(theta)
    pts = [theta] + [theta + s * h * e for e in np.eye(p) for s in (1.0, -1.0)]
    vals = list(pool.map(fun, pts)) if pool is not None else [fun(x) for x in pts]
    f0 = vals[0]
    return np.array([(vals[1 + 2 * i] - 2 * f0 + vals[2 + 2 * i]) / (h * h) for i in range(p)]), f0


def active_groups(decl, runs_args) -> list:
    """Fit groups of measurements that some Run has (the others are exactly flat),
    and not the bias density where every Run ran the kinematic model (it has no bias)."""
    seen = np.any(np.vstack([a.zok.any(axis=0) for a in runs_args]), axis=0)
    no_bias = all(getattr(a.opts, "kinematic", False) for a in runs_args)
    return [g for g in decl.fit_groups
            if (g.kind == "q" and not (no_bias and all(m.startswith("b_") for m in g.members)))
            or (g.kind == "r" and any(seen[decl.meas_index(m)] for m in g.members))]


def excerpts(args, share: float = COARSE_SHARE, chunks: int = COARSE_CHUNKS) -> list:
    """``chunks`` stretches of one filter's log, spread evenly over it, together
    ``share`` of its samples, each run as a log of its own."""
    n = len(args.t)
    m = max(int(n * share / chunks), 1)
    starts = np.linspace(0, n - m, chunks).astype(int)
    cut = lambda a, k: None if a is None else a[k:k + m]  # noqa: E731
    return [args._replace(t=cut(args.t, k), psi=cut(args.psi, k), z=cut(args.z, k), zok=cut(args.zok, k),
                          u=cut(args.u, k)) for k in starts]


def _search(fun, theta0, pool, curv_f0, tol: float):
    """L-BFGS-B in log10 space from theta0, each coordinate scaled by the inverse
    square root of the objective's curvature there (``curv_f0``: ``curvature``'s
    answer there, and the objective's value; at least a decade per unit), with a forward-difference gradient whose p + 1 filter passes run in
    parallel; stops when a step gains less than ``tol``. Returns (theta, result)."""
    curv, f0 = curv_f0
    s = 1.0 / np.sqrt(np.maximum(np.abs(curv), 1.0))
    lo, hi = BOUNDS

    def fun_grad(z):
        th, h = theta0 + s * z, 1e-4
        vals = list(pool.map(fun, [th] + [th + h * si * e for si, e in zip(s, np.eye(len(th)))]))
        return vals[0], (np.array(vals[1:]) - vals[0]) / h

    res = minimize(fun_grad, np.zeros(len(theta0)), jac=True, method="L-BFGS-B",
                   bounds=[((lo - t) / si, (hi - t) / si) for t, si in zip(theta0, s)],
                   options={"maxiter": 200, "ftol": tol / max(abs(f0), 1e-300), "gtol": 1e-3})
    return np.clip(theta0 + s * res.x, lo, hi), res


def _workers(threads: int | None) -> int:
    """Filter passes run in parallel (None: one per core); the answer does not depend on it."""
    return threads or os.cpu_count() or 1


def fit_filter(runs_args: list, quants: list, truth_fun=None, progress=None, staged: bool = True,
               threads: int | None = None) -> dict:
    """Minimise the NLL (or ``truth_fun(theta, groups)``) over the log10 values of
    the filter's fit groups, from the configured values (deterministic: no random
    start; the objective is a pure function of theta, so thread timing cannot
    change the answer).

    The likelihood search runs twice: first on excerpts of the logs (two
    stretches, ``COARSE_SHARE`` of the samples, when there are ``COARSE_MIN`` or
    more; else on the whole logs), scaled by the curvature at the start; then on
    the whole logs from that optimum, scaled by the excerpts' curvature there.
    The second search ends by the same stopping rule on the whole logs, so the
    answer is their optimum; it takes a few steps instead of thirty.
    ``staged=False``: one unscaled search on the whole logs (the former method, kept
    as the benchmark's baseline)."""
    decl = _decl(runs_args[0])
    groups = active_groups(decl, runs_args)
    theta0 = _theta0(runs_args[0], groups, quants[0])
    objective = (lambda th: truth_fun(th, groups)) if truth_fun else (lambda th: nll(th, groups, runs_args, quants))

    def counted(f):
        def g(th):
            v = f(th)
            if progress:
                progress(decl.name)  # one pass of the filters over every Run (or its excerpts)
            return v
        return g
    fun = counted(objective)
    n = sum(len(a.t) for a in runs_args)
    with ThreadPoolExecutor(max_workers=_workers(threads)) as pool:  # the filters release the GIL
        start = pool.submit(fun, theta0)  # the objective at the configured values, for the record
        if not staged:
            x, best = _search(fun, theta0, pool, (np.ones(len(theta0)), start.result()), 1e-8 * abs(start.result()))
        elif truth_fun is not None:
            c0 = curvature(fun, theta0, pool=pool)
            x, best = _search(fun, theta0, pool, c0, 1e-8 * abs(c0[1]))
        else:
            ex = [(e, qz) for a, qz in zip(runs_args, quants) for e in (excerpts(a) if n >= COARSE_MIN else [a])]
            share = sum(len(e.t) for e, _ in ex) / max(n, 1)
            efun = counted(lambda th: nll(th, groups, [e for e, _ in ex], [qz for _, qz in ex]))
            per_log = lambda c: (c[0] / share, c[1] / share)  # noqa: E731  (the excerpts' curvature, whole-log scale)
            x1, first = _search(efun, theta0, pool, per_log(curvature(efun, theta0, pool=pool)), TOL_NLL)
            c1 = per_log(curvature(efun, x1, pool=pool))
            x, best = _search(fun, x1, pool, c1, TOL_NLL)
            best.nfev += first.nfev
        curv, f_best = curvature(fun, x, pool=pool)
        # what matters: a likelihood-ratio test at 95 %; 1 % of a truth objective (a normalised error)
        worse = LR_95 / 2 if truth_fun is None else 0.01 * abs(start.result())

        def reset_cost(i):
            th = x.copy()
            th[i] = theta0[i]
            return fun(th) - f_best
        flat = [i for i, c in enumerate(curv) if abs(c) < 2 * FLAT]  # 0.5 c (1 decade)^2 < FLAT
        cost = dict(zip(flat, pool.map(reset_cost, flat)))
    theta = x.copy()
    out = {}
    for i, (g, v, c) in enumerate(zip(groups, x, curv)):
        at_bound = v <= BOUNDS[0] + 1e-3 or v >= BOUNDS[1] - 1e-3
        is_flat = i in cost
        bound_only = is_flat and cost[i] > worse  # flat here, but the configured value is rejected by the data
        if is_flat and not bound_only:  # no fit for what the data cannot tell: the configured value stays
            theta[i] = theta0[i]
        out[g.name] = {"value": float(10 ** theta[i]), "log10": float(theta[i]),
                       "log10_std": float(1 / np.sqrt(c)) if c > 0 else None, "curvature": float(c),
                       "identifiable": bool(not is_flat), "bound_only": bool(bound_only),
                       "configured_worse_by": float(cost[i]) if is_flat else None,
                       "at_bound": bool(at_bound and not is_flat), "kind": g.kind}
    obj = float(fun(theta)) if (theta != x).any() else float(f_best)
    return {"params": out, "objective": obj, "objective_start": float(start.result()),
            "converged": bool(best.success), "message": str(best.message), "evaluations": int(best.nfev),
            "groups": groups, "theta": theta, "theta0": theta0}


MIN_NIS_UPDATES = 50  # fewer updates of a group after the fit: its NIS is not judged
LOG10_STD_MAX = 1 / np.log(10)  # a standard deviation larger than the value itself (linearised)


def not_converged(fits: dict, nis_after: dict) -> list[str]:
    """Why a fit is not an answer, by the optimiser's own criterion and by checks
    on the answer: a value at its upper bound, a curvature that is not a minimum, a
    value less certain than itself, a mean NIS after the fit that the replay
    diagnostics would call a fail. A noise density at its lower bound (1e-9) is an
    answer: indistinguishable from zero (a warning says so)."""
    why = []
    for which, fit in fits.items():
        if not fit["converged"]:
            why.append(f"{which}: the optimiser stopped without converging ({fit['message']})")
        for name, p in fit["params"].items():
            if not p["identifiable"]:
                continue
            if p["at_bound"] and p["log10"] > 0:
                why.append(f"{which} {name}: at the upper bound 1e{p['log10']:.0f} of the search (the model asks for "
                           "unbounded noise there: it does not fit the data)")
            elif p["curvature"] <= 0:
                why.append(f"{which} {name}: the objective curves down there (not a minimum)")
            elif p["log10_std"] is not None and p["log10_std"] > LOG10_STD_MAX:
                why.append(f"{which} {name}: its uncertainty (x/ {10 ** p['log10_std']:.1f}) is larger than the value")
    lo, hi = 1 / LIMITS["nis_mean_under"][1], LIMITS["nis_mean_over"][1]
    for g, n in nis_after.items():
        r = n["nis_mean"] / n["dof"]
        if n["updates"] >= MIN_NIS_UPDATES and not lo <= r <= hi:
            why.append(f"{g}: mean NIS per degree of freedom {r:.2f} after the fit, outside {lo:g}-{hi:g} where the "
                       "replay diagnostics call it a fail (the fitted filter does not explain its innovations)")
    return why


#: the kinematic and inertial models' own densities (``params.step_options`` puts them in place of q)
KINEMATIC_Q = {"u_s": "kinematic_q_v", "v_s": "kinematic_q_v", "N_c": "kinematic_q_current", "E_c": "kinematic_q_current"}
INERTIAL_Q = {**KINEMATIC_Q, "u_s": "inertial_q_v", "v_s": "inertial_q_v"}


def _apply(cfg, hfit, vfit, no_tau: dict, kinematic: bool = False, inertial_mass: float | None = None):
    """The estimator config with the fitted values (names from the declarations);
    ``kinematic``: the horizontal filter ran the kinematic model, whose velocity and
    current densities are its own settings (its bias is not fitted: ``active_groups``);
    ``inertial_mass``: it ran the inertial model (M11), whose velocity, current and
    accelerometer-bias densities are its own settings (the bias state's N^2/s over M11^2)."""
    parts = {}
    for name, fit in (("horizontal", hfit), ("vertical", vfit)):
        p = getattr(cfg, name)
        q, r = dict(p.q), dict(p.r)
        kw = {}
        for g in (fit or {}).get("groups", []):
            v = fit["params"][g.name]["value"]
            for m in g.members:
                if g.kind == "r":
                    r[m] = v
                elif name == "horizontal" and kinematic and m in KINEMATIC_Q:
                    kw[KINEMATIC_Q[m]] = v
                elif name == "horizontal" and inertial_mass and m in INERTIAL_Q:
                    kw[INERTIAL_Q[m]] = v
                    if INERTIAL_Q[m] == "inertial_q_v":
                        kw["acc_noise"] = "config"  # the fitted density, not the log's figure over it
                elif name == "horizontal" and inertial_mass and m.startswith("b_"):
                    kw["inertial_q_bias"] = v / (inertial_mass * inertial_mass)
                elif m.startswith("b_") and no_tau.get(name):
                    kw["q_bias_no_tau"] = v  # a Run without tau: the bias density that applies then
                else:
                    q[m] = v
        parts[name] = replace(p, q=q, r=r, **kw)
    return replace(cfg, **parts)


def _ungated(args):
    """The filter the likelihood fit runs: no gate, and R as given (the fit is what
    sets R: matching it to the innovations on top would make the likelihood flat
    below the matched value)."""
    o = args.opts
    return args._replace(opts=o._replace(gate2=np.full(len(o.gate2), np.inf), r_window=np.zeros(len(o.r_window))))


def _nis_summary(prepared: list, threads: int | None = None) -> dict:
    """NIS consistency per measurement group of the filters in ``prepared``
    (``FilterInputs``, gates off), and the number of likelihood terms; the passes
    in parallel."""
    jobs = [(which, getattr(p, which)) for which in ("horizontal", "vertical") for p in prepared]
    with ThreadPoolExecutor(max_workers=_workers(threads)) as pool:
        outs = list(pool.map(lambda j: _run(_ungated(j[1])), jobs))
    out, terms = {}, 0
    for which in ("horizontal", "vertical"):
        decl = FILTERS[which]
        mine = [o for (w, _), o in zip(jobs, outs) if w == which]
        terms += sum(int(np.isfinite(o.ll).sum()) for o in mine)
        for i, g in enumerate(decl.groups):
            v = np.concatenate([o.nis[:, i] for o in mine])
            v = v[np.isfinite(v)]
            dof = len(g.measurements)
            if len(v):
                out[g.name] = {"updates": int(len(v)), "dof": dof, "nis_mean": float(v.mean()),
                               "nis_outside_share": float(np.mean(v > chi2.ppf(0.95, dof)))}
    return out, terms


def _truth_objective(args_list, truths, quants, which):
    """Mean squared estimation error of position and velocity, each normalised by
    its error with the starting values (computed once, before any evaluation, so
    the objective is the same function in every thread)."""
    def errors(th, groups):
        e_pos, e_vel = [], []
        for args, tr, qz in zip(args_list, truths, quants):
            X = _run(_apply_theta(args, groups, th, qz)).x
            if which == "horizontal":
                e_pos.append((X[:, 0] - tr["N"]) ** 2 + (X[:, 2] - tr["E"]) ** 2)
                e_vel.append((X[:, 1] - tr["u_s"]) ** 2 + (X[:, 3] - tr["v_s"]) ** 2)
            else:
                e_pos.append((X[:, 0] - tr["D"]) ** 2)
                e_vel.append((X[:, 1] - tr["D_dot"]) ** 2)
        return float(np.mean(np.concatenate(e_pos))), float(np.mean(np.concatenate(e_vel)))

    decl = _decl(args_list[0])
    groups = active_groups(decl, args_list)
    p0, v0 = errors(_theta0(args_list[0], groups, quants[0]), groups)
    sp, sv = max(p0, 1e-12), max(v0, 1e-12)

    def fun(th, groups):
        p, v = errors(th, groups)
        return p / sp + v / sv
    return fun, errors


def nees(args_list, truths):
    """Mean NEES of [N, u_s, E, v_s] with the diagonal of P (expected 4)."""
    vals = []
    for args, tr in zip(args_list, truths):
        o = _run(args)
        X, Pd = o.x, o.Pd
        e = np.column_stack([X[:, 0] - tr["N"], X[:, 1] - tr["u_s"], X[:, 2] - tr["E"], X[:, 3] - tr["v_s"]])
        P = Pd[:, :4]
        ok = (P > 0).all(axis=1)
        vals.append(np.sum(e[ok] ** 2 / P[ok], axis=1))
    return float(np.mean(np.concatenate(vals))) if vals else float("nan")


def _quant(args, cfg_params, decl) -> np.ndarray:
    """The part of each R that is the source's quantisation (known, not fitted)."""
    return args.opts.r - decl.pack(cfg_params.r, "r")


def fit_ekf(inputs_list: list, cfg, model, truths: list | None = None, holdout: list | None = None, seed: int = 0,
            resolutions: list | None = None, progress=None, staged: bool = True, threads: int | None = None,
            instruments: list | None = None) -> FitResult:
    """inputs_list: estimator-input tables (``replay.estimator_inputs``) of the Runs
    to fit on; ``holdout`` tables are only scored (cross-validation);
    ``truths``: per fitted Run, dict of truth arrays on its time base (N, E, u_s, v_s, D, D_dot);
    ``resolutions``: per Run, the print step of its signals (``replay.resolution_of``);
    ``instruments``: per Run, what its source says of the DVL (``replay.instrument_of``), for
    the figures before the fit and when bottom track's R is not fitted."""
    res = resolutions or [None] * len(inputs_list)
    inst = instruments or [None] * len(inputs_list)
    given = cfg
    # the fit starts from the configured bottom-track R, not each log's own figure (one R is fitted for all),
    # and fits constant densities: the kinematic one is not matched to the innovations while it is fitted
    cfg = replace(cfg, horizontal=replace(cfg.horizontal, bt_noise="config", kinematic_q_window=0.0))
    prepared = [prepare(df, cfg, model, r) for df, r in zip(inputs_list, res)]
    fits, warnings, args_of = {}, [], {}
    no_tau = {}
    for which in ("horizontal", "vertical"):
        decl = FILTERS[which]
        args = [getattr(p, which) for p in prepared]
        args_of[which] = args
        quants = [_quant(a, getattr(cfg, which), decl) for a in args]
        no_tau[which] = not np.any([np.any(a.u != 0) for a in args])
        tf = _truth_objective(args, truths, quants, which)[0] if truths else None
        fits[which] = fit_filter(args, quants, tf, progress, staged, threads)
    kinematic = all(a.opts.kinematic for a in args_of["horizontal"])
    inertial = all(a.opts.inertial for a in args_of["horizontal"])
    mass = args_of["horizontal"][0].model.m_u if inertial else None
    fitted = _apply(cfg, fits["horizontal"], fits["vertical"], no_tau, kinematic, mass)
    for which, fit in fits.items():
        for name, p in fit["params"].items():
            if p["bound_only"]:
                warnings.append(f"{which} {name}: only bounded by these data: the objective is flat at {p['value']:.2g} "
                                f"(smaller fits as well), while the configured value is worse by "
                                f"{p['configured_worse_by']:.0f} in log-likelihood; {p['value']:.2g} is written")
            elif not p["identifiable"]:
                warnings.append(f"{which} {name}: not identifiable from these data (the objective is flat): no fit, "
                                f"the configured {p['value']:.3g} is kept")
            elif p["at_bound"] and p["log10"] < 0:
                warnings.append(f"{which} {name}: at the lower bound 1e{p['log10']:.0f} of the search: "
                                "indistinguishable from zero in these data")
    bt_fitted = any(g.kind == "r" and "u_bt" in g.members and fits["horizontal"]["params"][g.name]["identifiable"]
                    for g in fits["horizontal"].get("groups", []))
    if not bt_fitted:  # bottom track's R keeps each log's own figure, as before the fit
        fitted = replace(fitted, horizontal=replace(fitted.horizontal, bt_noise=given.horizontal.bt_noise))
    pairs = list(zip(inputs_list, res, inst))
    nis_before, n_up = _nis_summary([prepare(df, given, model, r, instrument=i) for df, r, i in pairs], threads)
    summary = {"runs": len(inputs_list), "seed": seed,
               **{w: {k: v for k, v in f.items() if k not in ("groups", "theta", "theta0")} for w, f in fits.items()},
               "nis_before": nis_before, "nis_after": _nis_summary([prepare(df, fitted, model, r, instrument=i) for df, r, i in pairs], threads)[0]}
    if not truths:
        summary["nll_per_update"] = {"before": sum(f["objective_start"] for f in fits.values()) / max(n_up, 1),
                                     "after": sum(f["objective"] for f in fits.values()) / max(n_up, 1)}
    else:
        summary["nees_before"] = nees(args_of["horizontal"], truths)
        summary["nees_after"] = nees([prepare(df, fitted, model, r, instrument=i).horizontal for df, r, i in pairs], truths)
        hq = [_quant(a, cfg.horizontal, FILTERS["horizontal"]) for a in args_of["horizontal"]]
        _, errs = _truth_objective(args_of["horizontal"], truths, hq, "horizontal")
        fh = fits["horizontal"]
        summary["rmse_before"] = dict(zip(("position_m", "velocity_m_s"), np.sqrt(errs(fh["theta0"], fh["groups"]))))
        summary["rmse_after"] = dict(zip(("position_m", "velocity_m_s"), np.sqrt(errs(fh["theta"], fh["groups"]))))
    if holdout:
        hp = [prepare(df, given, model) for df in holdout]
        hp2 = [prepare(df, fitted, model) for df in holdout]
        n_up = _nis_summary(hp, threads)[1]  # the objective of the fit, gates off
        before = sum(_ll(_run(_ungated(a))) for p in hp for a in (p.horizontal, p.vertical))
        after = sum(_ll(_run(_ungated(a))) for p in hp2 for a in (p.horizontal, p.vertical))
        summary["holdout"] = {"runs": len(holdout), "nll_per_update_before": before / max(n_up, 1),
                              "nll_per_update_after": after / max(n_up, 1)}
    frag = {"estimators": {}}
    for which in ("horizontal", "vertical"):
        p = getattr(fitted, which)
        part = {"q": dict(p.q), "r": dict(p.r)}
        if which == "horizontal":  # explicit: a fragment that gives r.u_bt would otherwise turn it to "config"
            part["bt_noise"] = p.bt_noise
        if which == "horizontal" and kinematic:  # the densities the kinematic model runs with
            part.update(kinematic_q_v=p.kinematic_q_v, kinematic_q_current=p.kinematic_q_current,
                        kinematic_q_window=p.kinematic_q_window)
        elif which == "horizontal" and inertial:  # the densities the inertial model runs with
            part.update(inertial_q_v=p.inertial_q_v, kinematic_q_current=p.kinematic_q_current,
                        inertial_q_bias=p.inertial_q_bias, acc_noise=p.acc_noise)
        elif no_tau[which]:
            part["q_bias_no_tau"] = p.q_bias_no_tau
        frag["estimators"][which] = part
    why = not_converged(fits, summary["nis_after"])
    summary["not_converged"] = why
    return FitResult("ekf", frag, summary, not why, warnings + why)
