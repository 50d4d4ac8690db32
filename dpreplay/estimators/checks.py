"""Signal checks before the filters (thesis 2.4, 5.3): wild points, frozen
signals and unstable (stuttering) signals.

Each check returns a boolean mask; ``check_signals`` applies them to a table and
says what it found. Wild points and frozen stretches are removed (NaN, reason
WILD_POINT / FROZEN); unstable stretches are kept and marked UNSTABLE."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit

from dpreplay.signals import Invalid

ANGLES = ("psi",)


@dataclass(frozen=True)
class CheckParams:
    wild_window: int = 11  # samples of the running median
    wild_k: float = 8.0  # a wild point is further than k robust sigmas from the median...
    wild_floor: float = 0.0  # ...and further than this absolute margin (per-signal override below)
    frozen_s: float = 10.0  # identical values for this long are a frozen signal
    stutter_window_s: float = 10.0
    stutter_toggles: int = 6  # valid/invalid changes within the window that make a signal unstable


# margins below which a jump is never wild (about the sensors' resolution times a few)
WILD_FLOOR = {"psi": np.radians(2.0), "phi": np.radians(2.0), "theta": np.radians(2.0), "depth": 0.3,
              "u_bt": 0.15, "v_bt": 0.15, "u_wt": 0.3, "v_wt": 0.3, "altitude": 1.0, "r": 0.2}
# signals whose noise makes long identical runs impossible unless the sensor hangs
FROZEN_SIGNALS = ("psi", "phi", "theta", "acc_x", "acc_y", "acc_z")


@njit(cache=True)
def running_median(x: np.ndarray, window: int, min_count: int) -> np.ndarray:
    """Centred running median of the finite values in each window (NaN if fewer
    than min_count). The window is kept sorted and updated by one insertion and
    one removal per sample."""
    n = x.shape[0]
    half = window // 2
    out = np.full(n, np.nan)
    buf = np.empty(window + 1)
    m = 0
    for j in range(min(half, n)):  # prime with x[0 .. half-1]
        m = _insert(buf, m, x[j])
    for i in range(n):
        j = i + half
        if j < n:
            m = _insert(buf, m, x[j])
        j = i - half - 1
        if j >= 0:
            m = _remove(buf, m, x[j])
        if m >= min_count:
            out[i] = buf[m // 2] if m % 2 else 0.5 * (buf[m // 2 - 1] + buf[m // 2])
    return out


@njit(cache=True, inline="always")
def _insert(buf, m, v):
    if v != v:  # NaN stays out
        return m
    k = m
    while k > 0 and buf[k - 1] > v:
        buf[k] = buf[k - 1]
        k -= 1
    buf[k] = v
    return m + 1


@njit(cache=True, inline="always")
def _remove(buf, m, v):
    if v != v:
        return m
    k = 0
    while k < m and buf[k] != v:
        k += 1
    for a in range(k, m - 1):
        buf[a] = buf[a + 1]
    return m - 1


def block_median(x: np.ndarray, block: int) -> np.ndarray:
    """Median of the finite values per block of ``block`` samples, spread back over the block."""
    n = len(x)
    nb = -(-n // block)
    pad = np.full(nb * block, np.nan)
    pad[:n] = x
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(pad.reshape(nb, block), axis=1)
    return np.repeat(med, block)[:n]


def wild_points(x: np.ndarray, window: int, k: float, floor: float, angle: bool = False) -> np.ndarray:
    """|x - running median| > max(k * 1.4826 * MAD, floor), the MAD (median absolute
    deviation from the running median) taken per block of 50 windows."""
    v = np.asarray(x, float)
    if angle:
        ok = np.isfinite(v)
        v = v.copy()
        v[ok] = np.unwrap(v[ok])
    med = running_median(v, window, max(3, window // 2))
    dev = np.abs(v - med)
    mad = block_median(dev, 50 * window)
    thr = np.maximum(k * 1.4826 * np.nan_to_num(mad, nan=0.0), floor)
    return np.isfinite(dev) & (dev > thr)


def frozen(t: np.ndarray, x: np.ndarray, frozen_s: float) -> np.ndarray:
    """Runs of identical finite values lasting at least ``frozen_s`` (first sample kept)."""
    n = len(x)
    out = np.zeros(n, bool)
    if n < 2:
        return out
    same = np.isfinite(x[1:]) & (x[1:] == x[:-1])
    start = np.flatnonzero(np.diff(np.concatenate([[0], same.astype(np.int8), [0]])) == 1)
    stop = np.flatnonzero(np.diff(np.concatenate([[0], same.astype(np.int8), [0]])) == -1)
    for a, b in zip(start, stop):  # samples a+1 .. b repeat sample a
        if t[b] - t[a] >= frozen_s:
            out[a + 1:b + 1] = True
    return out


def unstable(t: np.ndarray, valid: np.ndarray, window_s: float, toggles: int) -> np.ndarray:
    """Samples inside a window with more than ``toggles`` valid/invalid changes."""
    n = len(valid)
    out = np.zeros(n, bool)
    if n < 2:
        return out
    ch = np.flatnonzero(valid[1:] != valid[:-1]) + 1
    if len(ch) <= toggles:
        return out
    tc = t[ch]
    # for each change i, the changes within window_s after it
    j = np.searchsorted(tc, tc + window_s, side="right")
    for i in np.flatnonzero(j - np.arange(len(tc)) > toggles):
        a, b = ch[i], ch[j[i] - 1]
        out[a:b + 1] = True
    return out


def _runs(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float, int]]:
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return [(float(t[i]), float(t[j]), int(j - i + 1)) for i, j in zip(a, b)]


def check_signals(df: pd.DataFrame, signals, params: CheckParams = CheckParams()):
    """Apply the checks. Returns (cleaned table, codes table int8, findings table)."""
    t = df["t"].to_numpy(float)
    cleaned, code_cols, rows = {}, {}, []
    for name in signals:
        if name not in df.columns:
            continue
        x = df[name].to_numpy(float)
        code = np.zeros(len(x), np.int8)
        w = wild_points(x, params.wild_window, params.wild_k, WILD_FLOOR.get(name, params.wild_floor), name in ANGLES)
        fz = frozen(t, x, params.frozen_s) if name in FROZEN_SIGNALS else np.zeros(len(x), bool)
        us = unstable(t, np.isfinite(x), params.stutter_window_s, params.stutter_toggles)
        code[us] = Invalid.UNSTABLE
        code[fz] = Invalid.FROZEN
        code[w] = Invalid.WILD_POINT
        cleaned[name] = np.where(w | fz, np.nan, x)
        code_cols[name] = code
        for kind, mask in (("wild_point", w), ("frozen", fz), ("unstable", us)):
            rows += [(name, kind, a, b, c) for a, b, c in _runs(t, mask)]
    clean = df.assign(**cleaned)
    codes = pd.DataFrame(code_cols, index=df.index)
    findings = pd.DataFrame(rows, columns=["signal", "kind", "t_start", "t_end", "samples"])
    return clean, codes, findings
