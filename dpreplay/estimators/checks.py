"""Signal checks before the filters (thesis 2.4, 5.3): wild points, frozen
signals and unstable (stuttering) signals.

Each check returns a boolean mask; ``check_signals`` applies them to a table and
says what it found. Wild points and frozen stretches are removed (NaN, reason
WILD_POINT / FROZEN); unstable stretches are kept and marked UNSTABLE.

What reaches the filters is causal up to ``look_ahead_s`` (one wild-point
window): a sample's verdict never changes once the samples of the next second
are in, so ``live`` and ``replay`` give the filters the same values. With
``CheckParams(causal=True)`` (``replay --causal``, ``live --causal``) every
verdict is made from the past only and is final at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from dpreplay._jit import map_two, njit
from dpreplay.signals import Invalid

ANGLES = ("psi",)


@dataclass(frozen=True)
class CheckParams:
    wild_window_s: float = 1.0  # the running median's window (centred), seconds
    wild_min_samples: int = 5  # fewer samples in a window (slow logs): no wild-point test there
    wild_k: float = 8.0  # a wild point is further than k robust sigmas from the median...
    wild_floor: float = 0.0  # ...and further than this absolute margin (per-signal override below)
    frozen_s: float = 10.0  # identical values for this long are a frozen signal (from then on)
    stutter_window_s: float = 10.0
    stutter_toggles: int = 6  # valid/invalid changes within the window that make a signal unstable
    causal: bool = False  # True: every verdict from the past only (a trailing median; live settles at once)


# margins below which a jump is never wild (about the sensors' resolution times a few)
# (accelerations: 0.5 m/s^2, about what the thrusters give the vehicle; they print 1e-5)
WILD_FLOOR = {"psi": np.radians(2.0), "phi": np.radians(2.0), "theta": np.radians(2.0), "depth": 0.3,
              "u_bt": 0.15, "v_bt": 0.15, "u_wt": 0.3, "v_wt": 0.3, "altitude": 1.0, "r": 0.2,
              "acc_x": 0.5, "acc_y": 0.5, "acc_z": 0.5}
# signals checked for freezing, and the unit each belongs to: a run of identical
# values is frozen only when the unit's other outputs stopped changing too (a
# gripped vehicle prints the same 0.01 deg heading for minutes while its
# accelerometers, five decimals, never repeat)
FROZEN_SIGNALS = ("psi", "phi", "theta", "acc_x", "acc_y", "acc_z")
SENSOR_UNITS = (("psi", "phi", "theta", "p", "q", "r", "acc_x", "acc_y", "acc_z"),)


@njit(cache=True, nogil=True)
def running_median(t: np.ndarray, x: np.ndarray, back_s: float, ahead_s: float, min_count: int) -> np.ndarray:
    """Running median over t_i - back_s <= t_j <= t_i + ahead_s of the finite values
    (NaN with fewer than min_count). The window is kept sorted and updated by
    insertions and removals as it slides (time stamps must not decrease)."""
    n = x.shape[0]
    out = np.full(n, np.nan)
    buf = np.empty(n + 1)
    m = 0
    lo = 0
    hi = 0  # the window holds samples lo .. hi - 1
    for i in range(n):
        while hi < n and t[hi] <= t[i] + ahead_s:
            m = _insert(buf, m, x[hi])
            hi += 1
        while lo < hi and t[lo] < t[i] - back_s:
            m = _remove(buf, m, x[lo])
            lo += 1
        if m >= min_count:
            out[i] = buf[m // 2] if m % 2 else 0.5 * (buf[m // 2 - 1] + buf[m // 2])
    return out


@njit(cache=True, nogil=True)
def medians_at(t: np.ndarray, x: np.ndarray, idx: np.ndarray, back_s: float, ahead_s: float,
               min_count: int) -> np.ndarray:
    """``running_median`` at the samples ``idx`` only (the same windows and values),
    each window's median found on its own: cheaper when few samples need it."""
    out = np.full(idx.shape[0], np.nan)
    buf = np.empty(x.shape[0])
    for j in range(idx.shape[0]):
        i = idx[j]
        lo = np.searchsorted(t, t[i] - back_s, side="left")
        hi = np.searchsorted(t, t[i] + ahead_s, side="right")
        m = 0
        for a in range(lo, hi):
            if x[a] == x[a]:
                buf[m] = x[a]
                m += 1
        if m >= min_count:  # the median by a partition (O(m), not a sort): the same order statistics
            v = np.partition(buf[:m], m // 2)
            out[j] = v[m // 2] if m % 2 else 0.5 * (v[:m // 2].max() + v[m // 2])
    return out


TREND_SAMPLES = 64  # the causal level is fitted on at most this many of the window's latest samples


@njit(cache=True, nogil=True)
def trailing_level(t: np.ndarray, x: np.ndarray, back_s: float, min_count: int, start: int = 0) -> np.ndarray:
    """The causal counterpart of a centred median: for each sample, the level at its
    time of a line through the finite values of the ``back_s`` before it (itself
    included; at most ``TREND_SAMPLES`` of them): its slope the median of the
    slopes between neighbours, its level the median of the values carried along
    that slope to the sample's time. A trend (a turn, a descent) is followed, not
    lagged, and one wild value moves neither median (NaN with fewer than
    ``min_count`` values). ``start``: the samples from there on only (NaN before)."""
    n = x.shape[0]
    out = np.full(n, np.nan)
    vals = np.empty(TREND_SAMPLES)
    times = np.empty(TREND_SAMPLES)
    slopes = np.empty(TREND_SAMPLES)
    lo = 0
    for i in range(start, n):
        while lo < i and t[lo] < t[i] - back_s:
            lo += 1
        m = 0
        for a in range(i, lo - 1, -1):  # newest first
            if x[a] == x[a]:
                vals[m] = x[a]
                times[m] = t[a]
                m += 1
                if m == TREND_SAMPLES:
                    break
        if m < min_count:
            continue
        k = 0
        for a in range(m - 1):
            dt = times[a] - times[a + 1]
            if dt > 0:
                slopes[k] = (vals[a] - vals[a + 1]) / dt
                k += 1
        s = 0.0
        if k > 0:
            sv = np.sort(slopes[:k])
            s = sv[k // 2] if k % 2 else 0.5 * (sv[k // 2 - 1] + sv[k // 2])
        for a in range(m):
            vals[a] = vals[a] + s * (t[i] - times[a])
        v = np.sort(vals[:m])
        out[i] = v[m // 2] if m % 2 else 0.5 * (v[m // 2 - 1] + v[m // 2])
    return out


@njit(cache=True, inline="always")
def _insert(buf, m, v):
    if v != v:  # NaN stays out
        return m
    k = np.searchsorted(buf[:m], v)
    for a in range(m, k, -1):
        buf[a] = buf[a - 1]
    buf[k] = v
    return m + 1


@njit(cache=True, inline="always")
def _remove(buf, m, v):
    if v != v:
        return m
    k = np.searchsorted(buf[:m], v)
    for a in range(k, m - 1):
        buf[a] = buf[a + 1]
    return m - 1


MAD_WINDOWS = 50  # the robust spread is the median absolute deviation over this many windows before a sample


def unwrap_finite(x: np.ndarray) -> np.ndarray:
    """An angle's finite values unwrapped (NaN kept where they are): ``np.unwrap``'s
    values, bit for bit (``unwrap_on``)."""
    return unwrap_on(x)[0]


#: where an angle's unwrapping stands after some samples: the last finite raw
#: value and the correction summed up to it (NaN, 0: before the first)
UNWRAP_START = (float("nan"), 0.0)


def unwrap_on(x: np.ndarray, at: tuple = UNWRAP_START) -> tuple[np.ndarray, tuple]:
    """(``x``'s finite values unwrapped, where it stands after them), going on from
    ``at``: unwrapping a log piece by piece gives what unwrapping it whole gives,
    bit for bit, since the corrections are summed in the same order. The
    corrections are ``np.unwrap``'s (period 2 pi): each difference brought into
    [-pi, pi), +pi for a rise of exactly pi, none below pi."""
    v = np.array(x, float)
    ok = np.isfinite(v)
    p = v[ok]
    if not len(p):
        return v, at
    p0, c0 = at
    dd = np.diff(np.concatenate([[p0 if p0 == p0 else p[0]], p]))
    ddmod = np.mod(dd + np.pi, 2.0 * np.pi) - np.pi
    np.copyto(ddmod, np.pi, where=(ddmod == -np.pi) & (dd > 0))
    corr = ddmod - dd
    np.copyto(corr, 0.0, where=np.abs(dd) < np.pi)
    c = np.cumsum(np.concatenate([[c0], corr]))[1:]
    up = p + c
    if p0 != p0:
        up[0] = p[0]  # the first value as it is (numpy keeps a -0.0)
    v[ok] = up
    return v, (float(p[-1]), float(c[-1]))


def wild_points(t: np.ndarray, x: np.ndarray, window_s: float, min_samples: int, k: float, floor: float,
                angle: bool = False, unwrapped: np.ndarray | None = None, causal: bool = False) -> np.ndarray:
    """|x - running median| > max(k * 1.4826 * MAD, floor) over a centred window of
    ``window_s`` seconds, the MAD (median absolute deviation from the running
    median) taken over the ``MAD_WINDOWS`` windows before the sample and its own
    half window after, without the samples that repeat their predecessor (else a
    hung sensor's minute of zeros would call every later sample wild). The verdict on a sample needs the samples up to
    ``window_s`` after it and none later (``look_ahead_s``): a live run knows it a
    second after the sample, as the DP system would. Where a window holds fewer than
    ``min_samples`` samples (a log slower than the test can judge) nothing is wild.
    ``unwrapped``: an angle already unwrapped over a longer log (``x`` a window of it).
    ``causal``: the level of the ``window_s`` before the sample carried along its
    trend (``trailing_level``) and the MAD over the windows before: no sample
    after it is needed. A causal check cannot tell a step from a spike at its
    first sample; a sample far off that agrees with the one before it, far off
    too, is the step's second and is kept (so a step costs one sample)."""
    return wild_and_level(t, x, window_s, min_samples, k, floor, angle, unwrapped, causal)[0]


def wild_and_level(t: np.ndarray, x: np.ndarray, window_s: float, min_samples: int, k: float, floor: float,
                   angle: bool = False, unwrapped: np.ndarray | None = None, causal: bool = False, start: int = 0,
                   level: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(``wild_points``' verdicts, the level each sample was judged against). With
    ``causal``, ``start`` and ``level`` (the levels of the samples before ``start``,
    judged already): only the samples from ``start`` on are judged, each from its
    window, so a stream's new samples cost themselves and not the window (the
    verdicts before ``start`` are not made: False)."""
    v = np.asarray(x, float)
    if angle:
        v = unwrap_finite(v) if unwrapped is None else np.asarray(unwrapped, float)
    tt = np.maximum.accumulate(np.asarray(t, float)) if len(t) else np.asarray(t, float)
    half = 0.0 if causal else 0.5 * window_s
    start = start if causal and level is not None else 0
    if causal:
        med = trailing_level(tt, v, window_s, min_samples, start)
        if start:
            med[:start] = level[:start]
    else:
        med = running_median(tt, v, half, half, min_samples)
    dev = np.abs(v - med)
    spread = dev.copy()  # a value repeating its predecessor (a hung sensor, a still one at its print step)
    spread[1:][v[1:] == v[:-1]] = np.nan  # says nothing of the noise: it stays out of the MAD
    cand = np.flatnonzero(np.isfinite(dev) & (dev > floor))  # only these can be wild: the MAD is needed there
    cand = cand[cand >= start - 1]  # the sample before ``start`` too: a step is told by it
    back = MAD_WINDOWS * window_s
    if len(cand) > 0.05 * len(v) and not start:
        mad = running_median(tt, spread, back, half, min_samples)[cand]
    else:
        mad = medians_at(tt, spread, cand, back, half, min_samples)
    out = np.zeros(len(v), bool)
    thr = np.maximum(k * 1.4826 * np.nan_to_num(mad, nan=0.0), floor)
    out[cand] = dev[cand] > thr
    if causal and len(v) > 1:  # a step, not a spike: far off, but with the sample before (far off too)
        lim = np.full(len(v), np.inf)
        lim[cand] = thr
        out[1:] &= ~(out[:-1] & (np.abs(v[1:] - v[:-1]) <= lim[1:]))
    return out, med


def look_ahead_s(params: CheckParams) -> float:
    """How far past a sample the checks that remove values look (the wild-point
    median's half window, and the half window of the last deviation in its MAD;
    none when causal)."""
    return 0.0 if params.causal else float(params.wild_window_s)


SETTLE_MARGIN_S = 0.05  # beyond the look-ahead: the rounding of the window edges


def settle_s(params: CheckParams) -> float:
    """How much older than the newest sample a sample must be for its verdict to be
    final (causal checks: none, a verdict is final as it is made)."""
    return 0.0 if params.causal else look_ahead_s(params) + SETTLE_MARGIN_S


def changes(x: np.ndarray) -> np.ndarray:
    """changed[i]: sample i holds another finite value than sample i - 1."""
    x = np.asarray(x, float)
    out = np.zeros(len(x), bool)
    if len(x) > 1:
        out[1:] = np.isfinite(x[1:]) & np.isfinite(x[:-1]) & (x[1:] != x[:-1])
    return out


def frozen(t: np.ndarray, x: np.ndarray, frozen_s: float, alive: np.ndarray | None = None,
           lookback_s: float = 60.0) -> np.ndarray:
    """The samples of a run of identical finite values from the moment it has lasted
    ``frozen_s`` (as the DP system knows it: the run's first ``frozen_s`` seconds
    went to the filters before anyone could tell), while the sensor shows no sign
    of life beyond this signal's resolution. The verdict on a sample needs no later
    sample.

    ``alive[i]``: another output of the same unit changed at sample i; a run during
    which the unit stayed alive is a still vehicle, not a hung sensor. Without
    companions (``alive`` None) a run is frozen only if the signal was changing in
    most samples of the ``lookback_s`` before it (its noise exceeded its resolution,
    then it stopped)."""
    n = len(x)
    out = np.zeros(n, bool)
    if n < 2:
        return out
    same = np.isfinite(x[1:]) & (x[1:] == x[:-1])
    if alive is not None:  # stuck: neither this signal nor any other output of its unit changed
        same &= ~alive[1:]
    start = np.flatnonzero(np.diff(np.concatenate([[0], same.astype(np.int8), [0]])) == 1)
    stop = np.flatnonzero(np.diff(np.concatenate([[0], same.astype(np.int8), [0]])) == -1)
    ch = changes(x) if alive is None else None
    for a, b in zip(start, stop):  # samples a+1 .. b repeat sample a
        late = np.flatnonzero(t[a + 1:b + 1] - t[a] >= frozen_s)  # known frozen once it has lasted frozen_s
        if not len(late):
            continue
        if alive is None:
            lo = np.searchsorted(t, t[a] - lookback_s)
            if a - lo < 3 or ch[lo + 1:a + 1].mean() <= 0.5:
                continue
        out[a + 1 + late[0]:b + 1] = True
    return out


def companions(df, name: str) -> list:
    """The other outputs of ``name``'s sensor unit that ``df`` (a table, or a mapping
    of signal -> values) has."""
    have = df.columns if isinstance(df, pd.DataFrame) else df
    for unit in SENSOR_UNITS:
        if name in unit:
            return [c for c in unit if c != name and c in have]
    return []


def unit_alive(df, name: str, changed: dict | None = None) -> np.ndarray | None:
    """Where another output of ``name``'s sensor unit changed (None: no companion).
    ``changed``: each signal's ``changes`` when known already (filled as found)."""
    comp = companions(df, name)
    if not comp:
        return None
    changed = {} if changed is None else changed
    alive = np.zeros(len(np.asarray(df[comp[0]])), bool)
    for c in comp:
        if c not in changed:
            changed[c] = changes(np.asarray(df[c], float))
        alive |= changed[c]
    return alive


def unstable(t: np.ndarray, valid: np.ndarray, window_s: float, toggles: int, causal: bool = False) -> np.ndarray:
    """Samples inside a window with more than ``toggles`` valid/invalid changes
    (``causal``: samples with more than ``toggles`` changes in the ``window_s``
    before them, themselves included: known when they come)."""
    n = len(valid)
    out = np.zeros(n, bool)
    if n < 2:
        return out
    ch = np.flatnonzero(valid[1:] != valid[:-1]) + 1
    if len(ch) <= toggles:
        return out
    tc = t[ch]
    if causal:
        return np.searchsorted(tc, t, side="right") - np.searchsorted(tc, t - window_s, side="right") > toggles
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


def judge(t: np.ndarray, x: np.ndarray, name: str, params: CheckParams, alive: np.ndarray | None, unwrapped=None,
          start: int = 0, level: np.ndarray | None = None):
    """One signal's verdicts: (cleaned values, codes, (wild, frozen, unstable) masks,
    the wild-point levels). ``t``: the time stamps, never decreasing; ``alive``: its
    unit's other outputs changing (``unit_alive``); ``start``, ``level``: causal
    checks judge the samples from ``start`` on only (``wild_and_level``)."""
    code = np.zeros(len(x), np.int8)
    w, med = wild_and_level(t, x, params.wild_window_s, params.wild_min_samples, params.wild_k,
                            WILD_FLOOR.get(name, params.wild_floor), name in ANGLES, unwrapped, params.causal, start,
                            level)
    fz = frozen(t, x, params.frozen_s, alive) if name in FROZEN_SIGNALS else np.zeros(len(x), bool)
    us = unstable(t, np.isfinite(x), params.stutter_window_s, params.stutter_toggles, params.causal)
    code[us] = Invalid.UNSTABLE
    code[fz] = Invalid.FROZEN
    code[w] = Invalid.WILD_POINT
    return np.where(w | fz, np.nan, x), code, (w, fz, us), med


def check_signal(t: np.ndarray, df: pd.DataFrame, name: str, params: CheckParams, unwrapped=None):
    """One signal's checks: (cleaned values, codes, findings rows). ``t``: the time
    stamps, never decreasing (``check_signals`` takes their running maximum)."""
    clean, code, (w, fz, us), _ = judge(t, df[name].to_numpy(float), name, params, unit_alive(df, name), unwrapped)
    raw = df["t"].to_numpy(float)
    rows = [(name, kind, a, b, c) for kind, mask in (("wild_point", w), ("frozen", fz), ("unstable", us))
            for a, b, c in _runs(raw, mask)]
    return clean, code, rows


def check_window(tt: np.ndarray, cols: dict, names, params: CheckParams, start: int, levels: dict,
                 unwrapped: dict | None = None):
    """Causal checks of a window's samples from ``start`` on, the samples before
    judged already (``levels``: signal -> their wild-point levels): (cleaned values,
    codes, levels), signal -> an array over the window, valid from ``start`` on
    (levels: over all of it). ``tt``: the window's running-maximum stamps; ``cols``:
    signal -> its values. Each value and code is what ``check_signals`` gives on the
    whole log (``params.causal``), at a cost of the new samples and the window's
    arrays, not of judging the window again."""
    assert params.causal, "only causal verdicts are final as they are made"
    un, changed = unwrapped or {}, {}
    clean, codes, out = {}, {}, {}
    for n in names:
        x = np.asarray(cols[n], float)
        lv = levels.get(n)
        s0 = start if lv is not None and len(lv) >= start else 0  # a signal new in this window: judged whole
        clean[n], codes[n], _, out[n] = judge(tt, x, n, params, unit_alive(cols, n, changed), un.get(n), s0, lv)
    return clean, codes, out


def check_signals(df: pd.DataFrame, signals, params: CheckParams = CheckParams(), unwrapped: dict | None = None):
    """Apply the checks (signals side by side: the compiled parts release the GIL).
    Returns (cleaned table, codes table int8, findings table). ``unwrapped``: angles
    already unwrapped over a longer log, when ``df`` is a window of it."""
    t = df["t"].to_numpy(float)
    tt = np.maximum.accumulate(t) if len(t) else t  # a stamp that went back: the windows keep to the latest
    names = [n for n in signals if n in df.columns]
    un = unwrapped or {}
    results = map_two(lambda n: check_signal(tt, df, n, params, un.get(n)), names, len(df) * len(names))
    cleaned = {n: r[0] for n, r in zip(names, results)}
    codes = pd.DataFrame({n: r[1] for n, r in zip(names, results)}, index=df.index)
    rows = [row for r in results for row in r[2]]
    clean = df.assign(**cleaned)
    findings = pd.DataFrame(rows, columns=["signal", "kind", "t_start", "t_end", "samples"])
    return clean, codes, findings


def run_start(x: np.ndarray, k: int) -> int:
    """The first sample of the run of identical finite values that holds sample ``k``."""
    same = np.isfinite(x[1:k + 1]) & (x[1:k + 1] == x[:k])
    breaks = np.flatnonzero(~same)
    return int(breaks[-1]) + 1 if len(breaks) else 0


def reach(tt: np.ndarray, df: pd.DataFrame, names, k: int, params: CheckParams, lookback_s: float = 60.0) -> int:
    """The first sample a window must start at for the checks on it to judge sample
    ``k`` and later as they judge them on the whole log (``tt``: its running-maximum
    stamps): the wild-point MAD's window and the medians of its deviations, the
    unstable windows, and for a signal frozen without companions, the minute before
    the run that holds sample ``k``. Causal checks look half as far: no window
    reaches past its sample, so the MAD's windows and the level's one are all."""
    if params.causal:
        back = max((MAD_WINDOWS + 1) * params.wild_window_s, params.stutter_window_s, params.frozen_s)
    else:
        back = max(2.0 * (MAD_WINDOWS + 1) * params.wild_window_s, 2.0 * params.stutter_window_s,
                   2.0 * params.frozen_s)
    w0 = int(np.searchsorted(tt, tt[k] - back)) - 1
    for name in names:
        if name in FROZEN_SIGNALS and not companions(df, name):
            a = run_start(np.asarray(df[name], float), k)
            w0 = min(w0, int(np.searchsorted(tt, tt[a] - lookback_s)) - 1)
    return max(w0, 0)
