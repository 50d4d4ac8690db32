"""The estimator stack on arrays: checks -> DVL logic -> horizontal and vertical
EKF -> (smoother) -> diagnostics. Pure: arrays and tables in, tables out."""

from __future__ import annotations

from collections import namedtuple
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pandas as pd

from dpreplay._jit import njit
from dpreplay.estimators import diagnostics as dg
from dpreplay.estimators.checks import check_signals
from dpreplay.estimators.declare import HORIZONTAL, VERTICAL, Z_UBT, Z_VBT
from dpreplay.estimators.ekf import (ACCEPTED, EV_COAST, EV_GAP, EV_SOFT_RESET, FLAG_NAMES, NONE, NX_H, NX_V, NZ_H,
                                     NZ_V, READMITTED, REJECTED, horizontal_filter, horizontal_run, measurements_log,
                                     new_memory, new_state_h, new_state_v, options_record, outputs, vertical_filter,
                                     vertical_run)
from dpreplay.estimators.kalman import rts_pass
from dpreplay.estimators.instrument import BtNoise, accelerometer_sigma, bt_noise
from dpreplay.estimators.lock import SUITABLE, DEAD_RECKONING, dvl_logic_on, lock_memory, transitions
from dpreplay.estimators.params import (EstimatorConfig, LockParams, horizontal_model, relative_lock, step_options,
                                        vertical_model)
from dpreplay.model.kinematics import body_to_level_log
from dpreplay.model.params import VehicleModel
from dpreplay.estimators.ping import DVL_REPORT, PING_READINGS, first_readings, ping_interval
from dpreplay.signals import Invalid

H_STATES = HORIZONTAL.columns()
V_STATES = VERTICAL.columns()
CHECKED = ("psi", "phi", "theta", "depth", "u_bt", "v_bt", "u_wt", "v_wt", "altitude", "acc_x", "acc_y", "acc_z")
INPUTS = ("psi", "u_bt", "v_bt", "u_wt", "v_wt", "depth", "altitude", "bottom_lock", "tau_X", "tau_Y", "tau_Z", "e_bt")

#: the arguments of one filter run: ``run_filter`` unpacks them by name
FilterArgs = namedtuple("FilterArgs", ["decl", "t", "psi", "z", "zok", "u", "model", "opts"])
#: what a filter carries from one stretch to the next
_Carry = namedtuple("_Carry", ["mem", "x", "P", "ws", "row", "o"])


@dataclass(frozen=True)
class StackResult:
    estimates: pd.DataFrame
    innovations: pd.DataFrame
    dvl_lock: pd.DataFrame
    checks: pd.DataFrame  # codes per checked signal
    findings: pd.DataFrame
    smoothed: pd.DataFrame | None
    diagnostics: dict
    events: list  # (t, stream, kind, detail)


@dataclass(frozen=True)
class FilterInputs:
    """Everything the two filters take, built once from a Run's table (tuning
    re-runs the filters on it with other Q and R)."""

    horizontal: FilterArgs
    vertical: FilterArgs
    state: np.ndarray  # DVL logic state per sample
    t_unsuitable: np.ndarray  # instants the DVL logic became unsuitable between samples
    codes: pd.DataFrame
    findings: pd.DataFrame
    ping_s: float = float("nan")  # the DVL's ping interval found in the data (``ping.ping_interval``)
    lock: LockParams | None = None  # the lock limits that ran (``params.relative_lock``)
    ping_final: bool = True  # the ping interval (and the noise figure, on the same readings) cannot change
    bt_noise: BtNoise | None = None  # bottom track's noise found in the log (``instrument.bt_noise``)
    acc_s: float = np.inf  # the accelerometers' sample interval (inf: none)
    acc_sigma: float = float("nan")  # their white noise per sample found in the log


def held(x: np.ndarray, last: float = float("nan")) -> np.ndarray:
    """Causal zero-order hold of the last finite value (``last``: the one before
    ``x``, for a piece of a log); 0 before the first."""
    v = np.concatenate([[last], np.asarray(x, float)])
    return pd.Series(v).ffill().fillna(0.0).to_numpy()[1:]


ACC = ("acc_x", "acc_y", "acc_z")  # the accelerometers (the inertial model's input)
#: the held inputs a piece of a log takes from the one before (``held``)
HELD = ("tau_X", "tau_Y", "tau_Z", "phi", "theta")


@dataclass(frozen=True)
class LogFacts:
    """What the filters' set-up takes from the log as a whole: the DVL's ping
    interval and the lock limits built on it, bottom track's noise (all three
    judged on its first readings), whether the filters get a force input, the
    accelerometers' sample interval (inf: none) and whether it has a heading at all."""

    ping_s: float
    lock: LockParams
    ping_final: bool
    noise: BtNoise
    has_tau: tuple[bool, bool]
    heading: bool
    acc_s: float = np.inf
    acc_sigma: float = float("nan")  # their white noise per sample (``instrument.accelerometer_sigma``)


def log_facts(t, col, cc, cfg: EstimatorConfig, instrument: dict | None, has_tau: tuple[bool, bool],
              heading: bool) -> LogFacts:
    """``LogFacts`` from a log's first rows on (``col``/``cc``: raw and checked columns;
    the accelerometers are judged on the rows the ping interval is, so a log fed a
    piece at a time gets the same set-up as the whole)."""
    dvl = np.column_stack([col(c) for c in DVL_REPORT])
    first = first_readings(dvl)  # what the ping interval and bottom track's noise are judged on
    ping = ping_interval(t, dvl, first)
    m = int(np.flatnonzero(first)[-1]) + 1 if first.any() else 0  # the rows up to the last of them
    psi_ok = np.isfinite(cc("psi")[:m]) if heading else np.ones(m, bool)
    zh, zok, _, _ = measurements_log(*(cc(c)[:m] for c in ("u_bt", "v_bt", "u_wt", "v_wt")), col("bottom_lock")[:m] > 0.5,
                                     cfg.horizontal.use_water_track, psi_ok, cc("depth")[:m], cc("altitude")[:m])
    inst = instrument or {}
    sel = np.flatnonzero(first[:m] & zok[:, Z_UBT])  # bottom track among the first readings
    noise = bt_noise(col("e_bt")[sel], zh[sel, Z_UBT], zh[sel, Z_VBT], inst.get("frequency_khz"), inst.get("bt_pings"))
    k = m if m > 1 else len(t)  # the accelerometers judged on the same first rows (all, before any DVL reading)
    acc = np.column_stack([cc(c)[:k] for c in ACC])
    return LogFacts(ping, relative_lock(cfg.lock, ping), int(first.sum()) > PING_READINGS, noise, tuple(has_tau),
                    bool(heading), sample_interval(t[:k], acc), accelerometer_sigma(acc[:, :2]))


def filter_rows(t, col, cc, cfg: EstimatorConfig, model: VehicleModel, resolution: dict | None, facts: LogFacts,
                lock_mem=None, held_at: dict | None = None):
    """The DVL logic's states (and the instants it became unsuitable between
    samples) and both filters' ``FilterArgs`` for rows whose checks are done;
    ``lock_mem`` (``lock.lock_memory``) and ``held_at`` (the last finite value of
    each ``HELD`` input) go on from the rows before, for a piece of a log."""
    n = len(t)
    lp, hp, vp = facts.lock, cfg.horizontal, cfg.vertical
    lock = (col("bottom_lock") > 0.5) & np.isfinite(cc("u_bt")) & np.isfinite(cc("v_bt"))
    state, t_uns = dvl_logic_on(lock_memory() if lock_mem is None else lock_mem, t, lock, lp.uptime_s,
                                lp.max_dropout_s, lp.stutter_window_s, lp.stutter_max_drops)
    psi = cc("psi")
    # a frozen (or wild) heading invalidates the velocities of its samples; a log without any heading keeps them
    psi_ok = np.isfinite(psi) if facts.heading else np.ones(n, bool)
    zh, zok, zv, zvok = measurements_log(cc("u_bt"), cc("v_bt"), cc("u_wt"), cc("v_wt"), col("bottom_lock") > 0.5,
                                         hp.use_water_track, psi_ok, cc("depth"), cc("altitude"))
    at = held_at or {}
    hold = lambda c, x: held(x, at.get(c, np.nan))  # noqa: E731
    has_tau_h = hp.use_tau and facts.has_tau[0]
    tau = np.column_stack([hold(c, col(c)) for c in ("tau_X", "tau_Y", "tau_Z")])
    phi, theta = hold("phi", cc("phi")), hold("theta", cc("theta"))
    if cfg.variant != "as-flown":  # corrected: the commanded body force in the level frame of 6.3 and 6.1.3
        tau = body_to_level_log(phi, theta, tau)
    hm = horizontal_model(model, cfg.variant)
    ho = step_options(HORIZONTAL, hp, cfg, has_tau_h, resolution, facts.ping_s, facts.noise.sigma, facts.acc_s,
                      (hm.m_u, hm.m_v), facts.acc_sigma)
    if ho.inertial:  # the input is the accelerometers' acceleration in the level frame (NaN where not measured)
        u_xy = level_acceleration(phi, theta, np.column_stack([cc(c) for c in ACC]))
    else:
        u_xy = tau[:, :2].copy() if has_tau_h else np.zeros((n, 2))
    h = FilterArgs("horizontal", t, psi, zh, zok, u_xy, hm, ho)
    has_tau_v = vp.use_tau and facts.has_tau[1]
    tau_z = tau[:, 2].copy() if has_tau_v else np.zeros(n)
    v = FilterArgs("vertical", t, None, zv, zvok, tau_z, vertical_model(model, cfg.variant, vp.phi_bias),
                   step_options(VERTICAL, vp, cfg, has_tau_v, resolution, facts.ping_s))
    return state, t_uns, h, v


def sample_interval(t: np.ndarray, x: np.ndarray) -> float:
    """The median interval between the rows where every column of x (n, k) is
    finite; inf with fewer than two."""
    tk = t[np.isfinite(x).all(axis=1)]
    return float(np.median(np.diff(tk))) if len(tk) > 1 else np.inf


def model_name(opts) -> str:
    """The horizontal process model a filter's options run (``params.process_model``)."""
    return "inertial" if opts.inertial else "kinematic" if opts.kinematic else "kinetic"


def level_acceleration(phi, theta, f) -> np.ndarray:
    """(n, 2): the accelerometers' specific force f (n, 3, body axes) in the level
    frame of the body-seabed velocity (rotated by roll and pitch; gravity, along the
    level z axis, drops out of the two horizontal rows)."""
    return body_to_level_log(phi, theta, f)[:, :2].copy()


def prepare(df: pd.DataFrame, cfg: EstimatorConfig, model: VehicleModel, resolution: dict | None = None,
            has_tau: tuple[bool, bool] | None = None, checked: tuple | None = None,
            instrument: dict | None = None) -> FilterInputs:
    """Signal checks, DVL logic and the filter arguments. ``df``: t and the ``INPUTS``
    columns present (missing ones are treated as never measured); ``resolution``:
    the print step of each signal in its source (quantisation is added to R);
    ``has_tau``: whether the (horizontal, vertical) filter gets a force input
    (default: where the table has a finite one; ``live`` says so before it comes);
    ``checked``: the checks' (cleaned values, codes, findings) when known already;
    ``instrument``: what the source says of the DVL (``frequency_khz``, ``bt_pings``),
    for bottom track's published noise figure (``instrument.bt_noise``)."""
    n = len(df)
    t = df["t"].to_numpy(float)
    col = lambda c: df[c].to_numpy(float) if c in df.columns else np.full(n, np.nan)  # noqa: E731
    clean, codes, findings = checked or check_signals(df, [c for c in CHECKED if c in df.columns], cfg.checks)
    cc = lambda c: clean[c].to_numpy(float) if c in clean.columns else np.full(n, np.nan)  # noqa: E731
    facts = log_facts(t, col, cc, cfg, instrument, force_seen(df) if has_tau is None else has_tau,
                      bool(np.isfinite(cc("psi")).any()))
    state, t_uns, h, v = filter_rows(t, col, cc, cfg, model, resolution, facts)
    return FilterInputs(h, v, state, t_uns, codes, findings, facts.ping_s, facts.lock, facts.ping_final, facts.noise,
                        facts.acc_s, facts.acc_sigma)


def force_seen(df: pd.DataFrame) -> tuple[bool, bool]:
    """Whether the table gives the (horizontal, vertical) filter a force input: a finite tau."""
    fin = lambda c: c in df.columns and bool(np.isfinite(df[c].to_numpy(float)).any())  # noqa: E731
    return fin("tau_X") and fin("tau_Y"), fin("tau_Z")


def run_filter(args: FilterArgs, store: bool = False):
    """(FilterOutput, memory) of one filter over its log."""
    o = options_record(args.opts)
    if args.decl == "horizontal":
        return horizontal_filter(args.t, args.psi, args.z, args.zok, args.u, args.model, o, store)
    return vertical_filter(args.t, args.z, args.zok, args.u, args.model, o, store)


def hindsight(zok: np.ndarray, out, groups: np.ndarray) -> np.ndarray:
    """The measurements the filter judged real once it had seen what followed:
    every one it used, and a run of gated ones only where it ended in a
    re-admission or in an accepted measurement nearer the run's mean innovation
    than the prediction (the rejected ones were a real change, ``ekf._like_rejected``);
    an isolated rejection that the next measurement contradicts is an outlier."""
    zok = zok.copy()
    for g, (first, cnt) in enumerate(groups):
        _drop_outliers(out.flag[:, g], out.innov, int(first), int(cnt), zok)
    return zok


@njit(cache=True, nogil=True)
def _drop_outliers(fl, innov, first, cnt, zok):
    """``hindsight`` for one group (rows ``first`` .. ``first + cnt`` of the
    measurements): each run of rejections (unmeasured samples inside it skipped)
    judged by the measured sample after it; ``zok`` cleared where it was not real."""
    n = fl.shape[0]
    mu = np.empty(cnt)
    k = 0
    while k < n:
        if fl[k] != REJECTED:
            k += 1
            continue
        j = k
        while j < n and (fl[j] == REJECTED or fl[j] == NONE):
            j += 1
        nxt = fl[j] if j < n else NONE
        real = nxt == READMITTED
        if nxt == ACCEPTED:  # nearer the run's mean innovation than the prediction: a real change
            for c in range(cnt):
                s, m = 0.0, 0
                for i in range(k, j):
                    v = innov[i, first + c]
                    if fl[i] == REJECTED and v == v:
                        s += v
                        m += 1
                mu[c] = s / m if m else np.nan
            d2, y2 = 0.0, 0.0
            for c in range(cnt):
                y = innov[j, first + c]
                y = 0.0 if y != y else y
                d2 += (y - mu[c]) ** 2
                y2 += y ** 2
            real = d2 < y2
        if not real:
            for i in range(k, j):
                if fl[i] == REJECTED:
                    for c in range(cnt):
                        zok[i, first + c] = False
        k = j


def smoother_args(args: FilterArgs, out) -> FilterArgs:
    """The filter run the RTS pass smooths: the filter's inputs with its outliers
    removed in hindsight (``hindsight``) and no gate, reset or re-admission, so
    the forward pass is one linear-Gaussian chain the backward pass can invert
    (a reset or a jump the model does not know of would be smeared backwards)."""
    o = args.opts
    zok = hindsight(args.zok, out, o.groups)
    return args._replace(zok=zok, opts=o._replace(gate2=np.full_like(o.gate2, np.inf), reset_after_s=np.inf))


#: samples per stretch of the smoother's passes: the horizontal filter's stored priors
#: take 1.7 kB a sample, so a stretch holds ~14 MB of them whatever the log's length
SMOOTH_STRETCH = 8192


def smoothed_states(args: FilterArgs, stretch: int = SMOOTH_STRETCH) -> tuple[np.ndarray, np.ndarray]:
    """(smoothed x, standard deviations) of one filter run (``smoother_args``) in
    memory bounded by ``stretch`` samples, not by the log. A forward pass keeps the
    filter's carried state where each stretch begins (a checkpoint: memory, x, P,
    workspace; a few kB each); then the stretches are stepped again from their
    checkpoints, last first, with the priors (x, P and Phi per sample) stored for
    that stretch alone, and the RTS recursion (``kalman.rts_pass``) carried from
    each stretch into the one before. A step is deterministic from its carried
    state (``live`` relies on the same), so this is the one stored pass over the
    whole log bit for bit (tested) at the cost of one more forward pass, and needs
    no temporary file (a 30-day log's stored priors would be ~45 GB)."""
    n = len(args.t)
    starts = list(range(0, n, max(int(stretch), 1)))
    carry = _start(args)
    checkpoints = []
    for k0 in starts:
        checkpoints.append(_copy(carry))
        _stretch(args, carry, k0, min(k0 + stretch, n), False)
    nx = len(args.opts.q)
    xs, sd = np.empty((n, nx)), np.empty((n, nx))
    end = None  # the smoothed (x, P) where the stretch after the current one begins
    for k0, c in zip(reversed(starts), reversed(checkpoints)):
        k1 = min(k0 + stretch, n)
        o = _stretch(args, c, k0, min(k1 + 1, n), True)  # one sample more: the next stretch's prior
        x_end, P_end = (o.x[-1].copy(), o.Pf[-1].copy()) if end is None else end
        xs_c, sd_c, P0 = rts_pass(o.x, o.Pf, o.xp, o.Pp, o.Phi, x_end, P_end)
        xs[k0:k1], sd[k0:k1] = xs_c[:k1 - k0], sd_c[:k1 - k0]
        end = (xs_c[0].copy(), P0)
    return xs, sd


def _start(args: FilterArgs) -> _Carry:
    """A filter's carried state at its first sample."""
    o = options_record(args.opts)
    x, P, ws, row = (new_state_h if args.decl == "horizontal" else new_state_v)(o[0]["P0"])
    return _Carry(new_memory(), x, P, ws, row, o)


def _copy(c: _Carry) -> _Carry:
    return _Carry(*(a.copy() for a in c[:5]), c.o)


def _stretch(args: FilterArgs, c: _Carry, k0: int, k1: int, store: bool):
    """Samples k0 .. k1 - 1 of one filter stepped from its carried state ``c``
    (updated in place) through the log loops' compiled code; their FilterOutput."""
    lo = max(k0 - 1, 0)  # a stretch starts one sample early: the force of the sample before acts
    sl = slice(lo, k1)
    if args.decl == "horizontal":
        out = outputs(k1 - lo, NX_H, NZ_H, store)
        horizontal_run(c.mem, c.x, c.P, c.ws, c.row, args.model, c.o, args.t[sl], args.psi[sl], args.z[sl],
                       args.zok[sl], args.u[sl], out, k0 - lo, k1 - lo, store)
    else:
        out = outputs(k1 - lo, NX_V, NZ_V, store)
        vertical_run(c.mem, c.x, c.P, c.ws, c.row, args.model, c.o, args.t[sl], args.z[sl], args.zok[sl],
                     args.u[sl], out, k0 - lo, k1 - lo, store)
    return out._replace(**{f: a[k0 - lo:] for f, a in out._asdict().items() if len(a) == k1 - lo})


def _filter_events(t, out, decl, name) -> list:
    rows = []
    ev = out.event
    for bit, kind, what in ((EV_GAP, "gap_restart", "a hole in the log: velocity, current and bias restarted"),
                            (EV_SOFT_RESET, "soft_reset", "bottom track back after an outage: velocity reset, position decorrelated")):
        for k in np.flatnonzero(ev & bit):
            dt = t[k] - t[k - 1] if k > 0 else 0.0
            rows.append((float(t[k]), "estimates", kind, f"{name}: {what} ({dt:.1f} s)" if bit == EV_GAP else f"{name}: {what}"))
    coast = (ev & EV_COAST) > 0
    edges = np.diff(np.concatenate([[0], coast.astype(np.int8), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        rows.append((float(t[max(a - 1, 0)]), "estimates", "coasting",
                     f"{name}: no velocity over ground: coasting until t={t[b - 1]:.1f}"))
    for g, grp in enumerate(decl.groups):
        fl = out.flag[:, g]
        for k in np.flatnonzero(fl == 3):
            rows.append((float(t[k]), "estimates", "readmitted", f"{grp.name}: gated out for too long, re-admitted with a reset"))
    return rows


def run_stack(df: pd.DataFrame, cfg: EstimatorConfig, model: VehicleModel, smooth: bool = False,
              resolution: dict | None = None, instrument: dict | None = None) -> StackResult:
    """The whole stack on one table (see ``prepare``)."""
    fi = prepare(df, cfg, model, resolution, instrument=instrument)
    t = df["t"].to_numpy(float)
    n = len(t)
    store = smooth and n > 1
    # the two filters are independent: run them side by side (compiled, GIL released)
    with ThreadPoolExecutor(max_workers=2) as pool:
        fh = pool.submit(run_filter, fi.horizontal, False)
        ov, mv = run_filter(fi.vertical, False)
        oh, mh = fh.result()
        if store:  # the smoother: the measurements the filter judged real in hindsight
            fs = pool.submit(smoothed_states, smoother_args(fi.horizontal, oh))
            sv = smoothed_states(smoother_args(fi.vertical, ov))
            sh = fs.result()

    state = fi.state
    est, inn, lock_df = estimate_table(t, oh, ov), innovation_table(t, oh, ov), lock_table(t, state)
    checks_df = pd.DataFrame({"t": t, **{f"check_{c}": fi.codes[c].to_numpy(np.int64) for c in fi.codes.columns}})

    smoothed = None
    if store:
        sm = {"t": t}
        for names, (xs, ss) in ((H_STATES, sh), (V_STATES, sv)):
            for i, nm in enumerate(names):
                sm[f"{nm}_smooth"] = xs[:, i]
                sm[f"{nm}_smooth_std"] = ss[:, i]
        smoothed = pd.DataFrame(sm, copy=False)

    sensors = {}
    for decl, o, mem in ((HORIZONTAL, oh, mh), (VERTICAL, ov, mv)):
        for g, grp in enumerate(decl.groups):
            dof = len(grp.measurements)
            rows = [decl.meas_index(m) for m in grp.measurements]
            sensors[grp.name] = dg.measurement_summary(
                t, {m: o.innov[:, r] for m, r in zip(grp.measurements, rows)}, o.nis[:, g], dof, o.flag[:, g],
                gate_sigma=float(getattr(cfg, decl.name).gate_sigma[grp.name]),
                gap_limits_s=dg.gap_limits(fi.lock.max_dropout_s, fi.lock.stutter_window_s))
            sensors[grp.name]["r"] = r_summary(fi.horizontal.opts if decl is HORIZONTAL else fi.vertical.opts,
                                               mem[0], g, grp, rows)
    finite = bool(np.isfinite(oh.x).all() and np.isfinite(ov.x).all())
    diag = {**sensors,
            "dvl": dg.lock_summary(t, state, fi.lock.max_dropout_s),
            "dvl_ping_s": fi.ping_s if np.isfinite(fi.ping_s) else None,
            "lock_limits_s": {"uptime_s": fi.lock.uptime_s, "max_dropout_s": fi.lock.max_dropout_s,
                              "stutter_window_s": fi.lock.stutter_window_s},
            "horizontal_model": model_name(fi.horizontal.opts),
            "accelerometers": accelerometer_summary(fi),
            "velocity_density": velocity_density_summary(fi.horizontal.opts, mh[0]),
            "bottom_track_noise": noise_summary(fi, cfg.horizontal),
            "finite": finite,
            "skipped_updates": int(mh[0]["n_skipped"] + mv[0]["n_skipped"]),
            "gap_restarts": int(mh[0]["n_gaps"]),
            "coasting_s": float(mh[0]["coast_s"]),
            "nll_horizontal": float(np.nansum(oh.ll)), "nll_vertical": float(np.nansum(ov.ll)),
            "checks": {k: int(v) for k, v in fi.findings.groupby("kind")["samples"].sum().items()} if len(fi.findings) else {},
            "position_std_max_m": float(np.nanmax(np.hypot(est["N_hat_std"], est["E_hat_std"]))) if n else None}
    diag["overall"] = dg.overall(diag) if finite else "fail"
    events = [(a, "dvl_lock", "dvl_state", f"{b} -> {c}") for a, b, c in transitions(t, state, fi.t_unsuitable)]
    events += [(r.t_start, "checks", r.kind, f"{r.signal}: {r.samples} samples until t={r.t_end:.2f}")
               for r in fi.findings.itertuples()]
    events += _filter_events(t, oh, HORIZONTAL, "horizontal") + _filter_events(t, ov, VERTICAL, "vertical")
    return StackResult(est, inn, lock_df, checks_df, fi.findings, smoothed, diag, events)


def accelerometer_summary(fi: FilterInputs) -> dict | None:
    """What the inertial model took from the log's accelerometers (None: it did not run)."""
    o = fi.horizontal.opts
    if not o.inertial:
        return None
    return {"interval_s": float(fi.acc_s), "noise_m_s2": float(fi.acc_sigma) if np.isfinite(fi.acc_sigma) else None,
            "q_v": float(o.q[HORIZONTAL.state_index("u_s")])}


def velocity_density_summary(opts, rec) -> dict | None:
    """The kinematic model's velocity density: configured, matched to bottom track
    (``ekf._adapt_q``; None when matching is off or nothing was counted), the
    updates counted (None: the kinematic model did not run)."""
    if not opts.kinematic:
        return None
    q, n = float(opts.q[HORIZONTAL.state_index("u_s")]), int(rec["q_n"])
    return {"configured": q, "matched": max(float(rec["q_hat"]), q) if opts.q_window > 0 and n > 0 else None,
            "updates": n}


def noise_summary(fi: FilterInputs, hp) -> dict:
    """Bottom track's noise figure: what the log gave, whether it ran (``bt_noise``
    "instrument") and the R that ran."""
    nz = fi.bt_noise
    used = nz is not None and np.isfinite(nz.sigma) and getattr(hp, "bt_noise", "config") == "instrument"
    return {"sigma_mps": float(nz.sigma) if nz is not None and np.isfinite(nz.sigma) else None,
            "source": (nz.source or None) if nz is not None else None, "readings": nz.readings if nz is not None else 0,
            "why": nz.why if nz is not None else "", "used": bool(used),
            "r_used_sigma_mps": float(np.sqrt(fi.horizontal.opts.r[Z_UBT]))}


def r_summary(opts, rec, g, grp, rows) -> dict:
    """Per measurement: the configured R, the matched one the filter ended with
    (None when matching is off or nothing was counted) and the updates counted."""
    out = {}
    for m, j in zip(grp.measurements, rows):
        n = int(rec["r_n"][j])
        on = opts.r_window[g] > 0 and n > 0
        out[m] = {"configured": float(opts.r[j]), "matched": float(max(rec["r_hat"][j], opts.r[j])) if on else None,
                  "updates": n}
    return out


def estimate_table(t: np.ndarray, oh, ov) -> pd.DataFrame:
    """The estimates table: each state and its standard deviation, per sample."""
    est = {"t": t}
    for names, o in ((H_STATES, oh), (V_STATES, ov)):
        for i, nm in enumerate(names):
            est[nm] = o.x[:, i]
            est[f"{nm}_std"] = np.sqrt(np.maximum(o.Pd[:, i], 0.0))
    return pd.DataFrame(est, copy=False)


def innovation_table(t: np.ndarray, oh, ov) -> pd.DataFrame:
    """Innovations, their variances, each group's NIS and gate outcome, per sample."""
    inn = {"t": t}
    for decl, o in ((HORIZONTAL, oh), (VERTICAL, ov)):
        for i, nm in enumerate(decl.meas_names):
            inn[f"nu_{nm}"] = o.innov[:, i]
            inn[f"S_{nm}"] = o.S[:, i]
        for g, grp in enumerate(decl.groups):
            inn[f"nis_{grp.nis_name}"] = o.nis[:, g]
            inn[f"gate_{grp.nis_name}"] = o.flag[:, g].astype(np.int8)
    return pd.DataFrame(inn, copy=False)


def lock_table(t: np.ndarray, state: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({"t": t, "dvl_state": state.astype(np.int64), "dvl_suitable": np.isin(state, SUITABLE),
                         "dead_reckoning": state == DEAD_RECKONING})


def innovation_flags(inn: pd.DataFrame) -> pd.DataFrame:
    """Why an innovation column is NaN: NOT_MEASURED where its group had no
    measurement (gate flag "none"), NO_UPDATE where the filter made none from it
    (reset, skipped)."""
    out = {}
    for decl in (HORIZONTAL, VERTICAL):
        for grp in decl.groups:
            flag = inn[f"gate_{grp.nis_name}"].to_numpy()
            code = np.where(flag == FLAG_NAMES.index("none"), Invalid.NOT_MEASURED, Invalid.NO_UPDATE).astype(np.int8)
            cols = [f"nis_{grp.nis_name}"] + [f"{k}_{m}" for m in grp.measurements for k in ("nu", "S")]
            for c in cols:
                nan = inn[c].isna().to_numpy()
                if nan.any():
                    out[c] = np.where(nan, code, Invalid.VALID).astype(np.int8)
    return pd.DataFrame(out, index=inn.index)
