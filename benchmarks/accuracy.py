"""The accuracy cells of ``bench_accuracy.py`` and ``tests/test_accuracy.py``:
simulated dives x degradations, each estimated by dpreplay (corrected, corrected +
smoother, as flown), by plain dead reckoning from bottom track, and by a reference
6-state linear Kalman filter + RTS smoother written with filterpy, all scored
against the simulator's truth.

The logs are made so that they do not share the filter's assumptions: the sensors
are noisier than the filter's defaults say (bottom track 5 mm/s where the filter
assumes the WHN 1200's 3 mm/s, water track 60 mm/s), bottom track drops out as a
Markov process (three times the default rate, 1.5 s mean), the accelerometers
are twice as noisy as the simulator's default (0.02 m/s^2) with a bias the filter
is not told (0.03 m/s^2 per axis and dive, walking 2e-4 m/s^2 per root second:
nine times the density it assumes), and the degradations
(1 Hz, holes, a noisier water track, a heading bias, a slow DVL, no PLC trace)
are applied to the ingested table, which the filter sees as it would see a log.
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from dpreplay.estimators.ping import DVL_REPORT

#: the sensors of the simulated logs: not the filter's defaults
LOG_SENSORS = dict(bt_mm_s=5.0, wt_mm_s=60.0, dropout_per_s=0.03, dropout_mean_s=1.5, heading_deg=0.05,
                   acc_m_s2=0.02, acc_bias_m_s2=0.03, acc_bias_walk=2e-4)

DOGS = ("10 Hz", "1 Hz", "hole 20 s", "hole 600 s", "no PLC trace", "WT 3x noise", "heading +2 deg", "DVL 1 per 5 s")


@dataclass(frozen=True)
class Log:
    name: str
    inputs: pd.DataFrame  # the estimator inputs as replay builds them (t from 0)
    truth: pd.DataFrame  # on the same t
    resolution: dict


def _north_crossing():
    from dpreplay.sim.scenarios import Scenario

    return Scenario("north_crossing", "movement estimator test", "held 20 s, 120 m north at 0.4 m/s, held", 360.0,
                    ((0, 0, 0, 20, 0), (20, 0, 0, 20, 0), (320, 120, 0, 20, 0), (360, 120, 0, 20, 0)), 22.0,
                    held=((0.0, 20.0), (320.0, 360.0)))


def simulate_log(kind: str, seed: int = 0, duration_s: float | None = None) -> Log:
    """A simulated dive, written as the TOGSNAV log and PLC trace ``simulate`` writes
    and ingested from them (the parsers in the loop), with the noisier sensors of
    ``LOG_SENSORS``. ``kind``: station_keeping (closed loop, a 30 s outage), tour,
    north_crossing (pilot-flown), forced_disturbance (closed loop, a tether pull)."""
    import tomllib

    from dpreplay.config import rig_from_dict
    from dpreplay.ingest import ingest_files
    from dpreplay.replay import estimator_inputs, resolution_of
    from dpreplay.sim.scenarios import SCENARIOS, rig_toml, run_scenario
    from dpreplay.sim.sensors import SensorModel
    from dpreplay.sim.trials import TRIALS, plc_signals, run_trial

    model = vehicle()
    sensors = SensorModel(**LOG_SENSORS)
    if kind == "station_keeping":
        sc = replace(TRIALS["station_keeping_seabed"], sensors=sensors, outages=((120.0, 150.0),))
        res = run_trial(sc, model, seed=seed, duration_s=duration_s or 300.0)
        signals = plc_signals(model)
    elif kind == "forced_disturbance":
        sc = replace(TRIALS["forced_disturbance"], sensors=sensors)
        res = run_trial(sc, model, seed=seed, duration_s=duration_s)
        signals = plc_signals(model)
    else:
        base = _north_crossing() if kind == "north_crossing" else SCENARIOS[kind]
        sc = replace(base, sensors=sensors)
        res = run_scenario(sc, model, seed=seed, duration_s=duration_s)
        from dpreplay.sim.scenarios import TAU_NAMES

        signals = TAU_NAMES + ("psi",)
    rig_text = rig_toml(sc, 10.0, 58.5, "ikm1", signals)
    with tempfile.TemporaryDirectory() as d:
        log, plc = os.path.join(d, "dive.log"), os.path.join(d, "dive.plc.csv")
        with open(log, "w") as fh:
            fh.write("\n".join(res.lines) + "\n")
        res.plc.to_csv(plc, index=False)
        run = ingest_files([log, plc], rig_from_dict(tomllib.loads(rig_text), os.path.join(d, "rig.toml")))
    inputs = estimator_inputs(run)
    t0 = float(inputs["t"].iloc[0])
    inputs = inputs.assign(t=inputs["t"] - t0)
    truth = res.truth.copy()
    truth["t"] = truth["t"] - float(truth["t"].iloc[0])
    truth = truth.set_index("t").reindex(inputs["t"].to_numpy(), method="nearest", tolerance=0.02).reset_index()
    return Log(kind, inputs.reset_index(drop=True), truth, resolution_of(run))


def vehicle():
    from dpreplay.config import replay_settings

    return replay_settings()[1]


def degrade(log: Log, dog: str, seed: int = 0, plc: bool | None = None) -> Log:
    """The log as the degradation ``dog`` (one of ``DOGS``) leaves it; ``plc``: keep
    the PLC trace's force input (default: every degradation but 'no PLC trace')."""
    rng = np.random.default_rng(seed + 1000)
    df, tr = log.inputs.copy(), log.truth.copy()
    t = df["t"].to_numpy()
    keep = np.ones(len(df), bool)
    if dog == "1 Hz":
        keep = np.isclose(np.mod(t + 1e-6, 1.0), 0.0, atol=0.02)
    elif dog.startswith("hole"):
        span = float(dog.split()[1])
        mid = 0.55 * t[-1]
        keep = (t < mid - span / 2) | (t >= mid + span / 2)
    elif dog == "WT 3x noise":
        s = np.sqrt(8.0) * LOG_SENSORS["wt_mm_s"] / 1000.0
        for c in ("u_wt", "v_wt"):
            df[c] = df[c] + rng.normal(0.0, s, len(df))
    elif dog == "heading +2 deg":
        df["psi"] = np.mod(df["psi"] + np.radians(2.0), 2 * np.pi)
    elif dog == "DVL 1 per 5 s":
        ping = np.isclose(np.mod(t + 1e-6, 5.0), 0.0, atol=0.02)
        for c in DVL_REPORT:  # between pings the DVL says nothing
            if c in df.columns:
                df.loc[~ping, c] = np.nan
    if not (has_plc(dog) if plc is None else plc):
        df = df.drop(columns=[c for c in df.columns if c.startswith("tau_")] + ["mode"], errors="ignore")
    return Log(log.name, df[keep].reset_index(drop=True), tr[keep].reset_index(drop=True), log.resolution)


def has_plc(dog: str) -> bool:
    """The cells with a PLC trace (the force input): every degradation but 'no PLC trace'."""
    return dog != "no PLC trace"


# ------------------------------------------------------------------ baselines

def dead_reckoning(df: pd.DataFrame) -> np.ndarray:
    """N, E from bottom track rotated by the logged heading (trapezoid; across a
    loss the last velocity is held, as a plain DR does)."""
    t = df["t"].to_numpy(float)
    psi = df["psi"].ffill().bfill().to_numpy(float)
    ok = (df["bottom_lock"].to_numpy(float) > 0.5) & np.isfinite(df["u_bt"].to_numpy(float))
    u = pd.Series(np.where(ok, df["u_bt"], np.nan)).ffill().fillna(0.0).to_numpy()
    v = pd.Series(np.where(ok, df["v_bt"], np.nan)).ffill().fillna(0.0).to_numpy()
    c, s = np.cos(psi), np.sin(psi)
    vn, ve = c * u - s * v, s * u + c * v
    dt = np.diff(t, prepend=t[0])
    N = np.cumsum(np.concatenate([[0.0], 0.5 * (vn[1:] + vn[:-1]) * dt[1:]]))
    E = np.cumsum(np.concatenate([[0.0], 0.5 * (ve[1:] + ve[:-1]) * dt[1:]]))
    return np.column_stack([N, E])


#: the reference filter's noise: what a user would pick in an afternoon from the data sheet
REF_Q_V, REF_Q_C, REF_R_BT, REF_R_WT = 1e-3, 1e-6, 0.005 ** 2, 0.05 ** 2


def reference_kf(df: pd.DataFrame, smooth: bool = False):
    """The 6-state linear KF x = [N, E, v_N, v_E, N_c, E_c] in filterpy: velocity and
    current random walks, bottom track R^T v and water track R^T (v - c) with the
    logged heading; with ``smooth`` filterpy's RTS. Returns (x (n, 6), P diag (n, 6)),
    with ``smooth`` the filter's and the smoother's: ((x, P), (xs, Ps))."""
    from filterpy.kalman import KalmanFilter

    t = df["t"].to_numpy(float)
    psi = df["psi"].ffill().bfill().to_numpy(float)
    n = len(t)
    ok_bt = (df["bottom_lock"].to_numpy(float) > 0.5) & np.isfinite(df["u_bt"].to_numpy(float)) & np.isfinite(
        df["v_bt"].to_numpy(float))
    z_bt = df[["u_bt", "v_bt"]].to_numpy(float)
    z_wt = df[["u_wt", "v_wt"]].to_numpy(float) if "u_wt" in df.columns else np.full((n, 2), np.nan)
    ok_wt = np.isfinite(z_wt).all(axis=1)
    kf = KalmanFilter(dim_x=6, dim_z=4)
    kf.x = np.zeros(6)
    kf.P = np.diag([0.0, 0.0, 0.1, 0.1, 0.04, 0.04])
    xs, Ps, Fs, Qs = np.zeros((n, 6)), np.zeros((n, 6, 6)), np.zeros((n, 6, 6)), np.zeros((n, 6, 6))
    for k in range(n):
        h = t[k] - t[k - 1] if k else 0.0
        F = np.eye(6)
        F[0, 2] = F[1, 3] = h
        Q = np.zeros((6, 6))
        Q[np.ix_([0, 2], [0, 2])] = REF_Q_V * np.array([[h ** 3 / 3, h ** 2 / 2], [h ** 2 / 2, h]])
        Q[np.ix_([1, 3], [1, 3])] = Q[np.ix_([0, 2], [0, 2])]
        Q[4, 4] = Q[5, 5] = REF_Q_C * h
        if k:
            kf.predict(F=F, Q=Q)
        c, s = np.cos(psi[k]), np.sin(psi[k])
        RT = np.array([[c, s], [-s, c]])
        rows, zz, rr = [], [], []
        if ok_bt[k]:
            H = np.zeros((2, 6))
            H[:, 2:4] = RT
            rows.append(H)
            zz.append(z_bt[k])
            rr += [REF_R_BT] * 2
        if ok_wt[k]:
            H = np.zeros((2, 6))
            H[:, 2:4], H[:, 4:6] = RT, -RT
            rows.append(H)
            zz.append(z_wt[k])
            rr += [REF_R_WT] * 2
        if rows:
            H = np.vstack(rows)
            kf.dim_z = H.shape[0]
            kf.update(np.concatenate(zz), R=np.diag(rr), H=H)
        xs[k], Ps[k], Fs[k], Qs[k] = kf.x, kf.P, F, Q
    if not smooth:
        return xs, np.einsum("kii->ki", Ps)
    Fn = np.concatenate([Fs[1:], np.eye(6)[None]])
    Qn = np.concatenate([Qs[1:], np.zeros((1, 6, 6))])
    xr, Pr, _, _ = kf.rts_smoother(xs, Ps, Fs=Fn, Qs=Qn)
    return (xs, np.einsum("kii->ki", Ps)), (xr, np.einsum("kii->ki", Pr))


# ------------------------------------------------------------------ scoring

def chi2_95(dof: int) -> float:
    from dpreplay.estimators.declare import chi2_isf

    return float(chi2_isf(0.05, dof))


def score(ne: np.ndarray, truth: pd.DataFrame, vel=None, cur=None, std=None) -> dict:
    """Position RMSE and max error (m); velocity over ground (body-seabed, m/s) and
    current (NED, m/s) RMSE; the share of position NEES above its 95 % bound."""
    e = ne - truth[["N", "E"]].to_numpy() + truth[["N", "E"]].to_numpy()[0]
    r = np.hypot(e[:, 0], e[:, 1])
    out = {"pos_rmse": float(np.sqrt(np.mean(r ** 2))), "pos_max": float(r.max())}
    if vel is not None:
        ev = vel - truth[["u_s", "v_s"]].to_numpy()
        out["vel_rmse"] = float(np.sqrt(np.mean(np.sum(ev ** 2, axis=1))))
    if cur is not None:
        ec = cur - truth[["N_c", "E_c"]].to_numpy()
        out["cur_rmse"] = float(np.sqrt(np.mean(np.sum(ec ** 2, axis=1))))
    if std is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            nees = (e[:, 0] / std[:, 0]) ** 2 + (e[:, 1] / std[:, 1]) ** 2
        nees = nees[1:]  # the first sample is known exactly
        out["nees_above"] = float(np.mean(nees > chi2_95(2)))
    return out


def body(ned: np.ndarray, psi: np.ndarray) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.column_stack([c * ned[:, 0] + s * ned[:, 1], -s * ned[:, 0] + c * ned[:, 1]])


def dpreplay_estimates(log: Log, variant: str = "corrected", smooth: bool = False, cfg=None):
    """dpreplay's estimates and (smoothed) of the log, and its diagnostics."""
    from dpreplay.estimators.params import default_config
    from dpreplay.estimators.stack import run_stack

    cfg = cfg or default_config(variant)
    return run_stack(log.inputs, cfg, vehicle(), smooth=smooth, resolution=log.resolution)


def cell(log: Log, dog: str, seed: int = 0, plc: bool | None = None, full: bool = True) -> dict:
    """Every estimator's scores on one degraded log (``plc``: as ``degrade``);
    ``full=False``: only what the bars judge (corrected, dead reckoning, reference KF)."""
    lg = degrade(log, dog, seed, plc)
    tr = lg.truth
    psi = lg.inputs["psi"].ffill().bfill().to_numpy()
    out = {}
    res = dpreplay_estimates(lg, smooth=full)
    est, sm = res.estimates, res.smoothed
    out["corrected"] = score(est[["N_hat", "E_hat"]].to_numpy(), tr, est[["u_s_hat", "v_s_hat"]].to_numpy(),
                             est[["N_c_hat", "E_c_hat"]].to_numpy(), est[["N_hat_std", "E_hat_std"]].to_numpy())
    out["corrected"]["model"] = res.diagnostics.get("horizontal_model", "kinetic")
    out["dead reckoning"] = score(dead_reckoning(lg.inputs), tr)
    if not full:
        x, pd_ = reference_kf(lg.inputs)
        out["reference KF"] = score(x[:, :2], tr, body(x[:, 2:4], psi), x[:, 4:6], np.sqrt(pd_[:, :2]))
        return out
    out["smoothed"] = score(sm[["N_hat_smooth", "E_hat_smooth"]].to_numpy(), tr,
                            sm[["u_s_hat_smooth", "v_s_hat_smooth"]].to_numpy(),
                            sm[["N_c_hat_smooth", "E_c_hat_smooth"]].to_numpy(),
                            sm[["N_hat_smooth_std", "E_hat_smooth_std"]].to_numpy())
    af = dpreplay_estimates(lg, "as-flown").estimates
    out["as flown"] = score(af[["N_hat", "E_hat"]].to_numpy(), tr, af[["u_s_hat", "v_s_hat"]].to_numpy())
    for name, (x, pd_) in zip(("reference KF", "reference RTS"), reference_kf(lg.inputs, smooth=True)):
        out[name] = score(x[:, :2], tr, body(x[:, 2:4], psi), x[:, 4:6], np.sqrt(pd_[:, :2]))
    return out


#: the seeds the bars are judged on: where the position is unobservable its error is one random-walk draw,
#: and one realisation cannot rank two estimators within a centimetre (docs/estimators.md, "Accuracy")
BAR_SEEDS = tuple(range(20, 28))


def pooled_cell(kind: str, dog: str, seeds=BAR_SEEDS, plc: bool | None = None, full: bool = True,
                duration_s: float | None = None) -> dict:
    """``cell`` over the logs of several seeds, pooled: each RMSE the root of the
    mean squared error over every sample of every seed (the logs are equally long),
    the maximum error the largest, the NEES share the mean; ``model`` the first's."""
    cells = [cell(_seed_log(kind, s, duration_s), dog, s, plc, full) for s in seeds]
    out = {}
    for name in cells[0]:
        per = [c[name] for c in cells]
        d = {k: float(np.sqrt(np.mean([p[k] ** 2 for p in per]))) for k in ("pos_rmse", "vel_rmse", "cur_rmse")
             if k in per[0]}
        d["pos_max"] = max(p["pos_max"] for p in per)
        if "nees_above" in per[0]:
            d["nees_above"] = float(np.mean([p["nees_above"] for p in per]))
        if "model" in per[0]:
            d["model"] = per[0]["model"]
        out[name] = d
    return out


@functools.lru_cache(maxsize=32)
def _seed_log(kind: str, seed: int, duration_s: float | None = None) -> Log:
    """``simulate_log``, once per (kind, seed): an ensemble degrades each log several ways."""
    return simulate_log(kind, seed=seed, duration_s=duration_s)


def ensemble_scores(kind: str, dog: str, seeds) -> dict:
    """Pooled over the seeds' logs, without the PLC trace: position and velocity RMSE
    of the filter (pf, vf) and the smoother (ps, vs), and the share of position
    NEES above its 95 % bound (one realisation cannot judge the smoother or sigma
    where the position is unobservable: the error is one random-walk draw)."""
    acc = {k: [] for k in ("pf", "ps", "vf", "vs", "nees")}
    for s in seeds:
        d = degrade(_seed_log(kind, s), dog, s, plc=False)
        r = dpreplay_estimates(d, smooth=True)
        e, sm, tr = r.estimates, r.smoothed, d.truth
        N, E = tr["N"] - tr["N"].iloc[0], tr["E"] - tr["E"].iloc[0]
        acc["pf"].append(np.hypot(e["N_hat"] - N, e["E_hat"] - E))
        acc["ps"].append(np.hypot(sm["N_hat_smooth"] - N, sm["E_hat_smooth"] - E))
        acc["vf"].append(np.hypot(e["u_s_hat"] - tr["u_s"], e["v_s_hat"] - tr["v_s"]))
        acc["vs"].append(np.hypot(sm["u_s_hat_smooth"] - tr["u_s"], sm["v_s_hat_smooth"] - tr["v_s"]))
        acc["nees"].append((((e["N_hat"] - N) / e["N_hat_std"]) ** 2 + ((e["E_hat"] - E) / e["E_hat_std"]) ** 2)[1:])
    out = {k: float(np.sqrt(np.mean(np.concatenate(x) ** 2))) for k, x in acc.items() if k != "nees"}
    out["nees_above"] = float(np.mean(np.concatenate(acc["nees"]) > chi2_95(2)))
    return out
