"""Consistency diagnostics of a filter run, in the spirit of PX4's EKF analysis.

Per measurement group: the share of updates with NIS above the chi-square 95%
quantile (a consistent filter has about 5%), the mean NIS against its 95% band,
the whiteness of the innovations (autocorrelation at lags 1..L against the
+-1.96/sqrt(n) band), the longest gap between updates; and for the DVL the
dead-reckoning and unsuitable time. Each figure gets a pass / warn / fail level
with the limits written next to it, so a report can quote both."""

from __future__ import annotations

import numpy as np
from scipy import stats

from dpreplay.estimators.lock import DEAD_RECKONING, LOCKED, UNSUITABLE

LIMITS = {
    "nis_outside_share": (0.10, 0.25),  # pass <=, warn <=, else fail (expected 0.05)
    "whiteness_outside_share": (0.20, 0.50),  # share of lags 1..L outside the band (expected 0.05)
    "longest_gap_s": (5.0, 30.0),
    "dead_reckoning_share": (0.05, 0.20),
    "unsuitable_share": (0.02, 0.10),
}


def level(name: str, value: float) -> str:
    if value is None or not np.isfinite(value):
        return "n/a"
    p, w = LIMITS[name]
    return "pass" if value <= p else ("warn" if value <= w else "fail")


def autocorrelation(x: np.ndarray, lags: int) -> np.ndarray:
    """Normalised autocorrelation rho(1..lags) of a zero-mean-ised sequence."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if len(x) <= lags + 1:
        return np.full(lags, np.nan)
    x = x - x.mean()
    c0 = float(x @ x)
    if c0 == 0.0:
        return np.zeros(lags)
    return np.array([float(x[:-k] @ x[k:]) / c0 for k in range(1, lags + 1)])


def nis_summary(nis: np.ndarray, dof: int) -> dict:
    v = nis[np.isfinite(nis)]
    n = len(v)
    if n == 0:
        return {"updates": 0}
    upper = float(stats.chi2.ppf(0.95, dof))
    share = float(np.mean(v > upper))
    lo, hi = stats.chi2.ppf([0.025, 0.975], dof * n) / n  # band of the mean NIS
    return {
        "updates": int(n),
        "dof": dof,
        "chi2_95": upper,
        "nis_outside_share": share,
        "nis_outside_level": level("nis_outside_share", share),
        "nis_mean": float(v.mean()),
        "nis_mean_band": [float(lo), float(hi)],
    }


def whiteness(innov: np.ndarray, lags: int = 20) -> dict:
    v = innov[np.isfinite(innov)]
    rho = autocorrelation(v, lags)
    if not np.isfinite(rho).all():
        return {"lags": lags, "rho": [], "whiteness_outside_share": float("nan"), "whiteness_level": "n/a"}
    band = 1.96 / np.sqrt(len(v))
    share = float(np.mean(np.abs(rho) > band))
    return {"lags": lags, "band": float(band), "rho_1": float(rho[0]), "whiteness_outside_share": share,
            "whiteness_level": level("whiteness_outside_share", share)}


def longest_gap(t: np.ndarray, used: np.ndarray) -> float:
    tu = t[used]
    if len(tu) == 0:
        return float(t[-1] - t[0]) if len(t) else 0.0
    edges = np.concatenate([[t[0]], tu, [t[-1]]])
    return float(np.max(np.diff(edges)))


def _time_share(t: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    if len(t) < 2:
        return 0.0, 0.0
    dt = np.diff(t, append=t[-1])
    total = float(t[-1] - t[0])
    s = float(dt[mask].sum())
    return s, (s / total if total > 0 else 0.0)


def lock_summary(t: np.ndarray, state: np.ndarray) -> dict:
    dr_s, dr = _time_share(t, state == DEAD_RECKONING)
    un_s, un = _time_share(t, state == UNSUITABLE)
    ok_s, ok = _time_share(t, (state == LOCKED) | (state == DEAD_RECKONING))
    return {
        "suitable_s": ok_s, "suitable_share": ok,
        "dead_reckoning_s": dr_s, "dead_reckoning_share": dr, "dead_reckoning_level": level("dead_reckoning_share", dr),
        "unsuitable_s": un_s, "unsuitable_share": un, "unsuitable_level": level("unsuitable_share", un),
    }


def measurement_summary(t, innov_cols: dict, nis: np.ndarray, dof: int) -> dict:
    """innov_cols: name -> innovation array (NaN where not updated)."""
    used = np.zeros(len(t), bool)
    for v in innov_cols.values():
        used |= np.isfinite(v)
    out = nis_summary(nis, dof)
    out["whiteness"] = {k: whiteness(v) for k, v in innov_cols.items()}
    gap = longest_gap(t, used) if len(t) else 0.0
    out["longest_gap_s"] = gap
    out["longest_gap_level"] = level("longest_gap_s", gap) if out.get("updates") else "n/a"
    return out


_ORDER = {"n/a": 0, "pass": 1, "warn": 2, "fail": 3}


def worst(levels) -> str:
    levels = [x for x in levels if x != "n/a"]
    return max(levels, key=_ORDER.get) if levels else "n/a"
