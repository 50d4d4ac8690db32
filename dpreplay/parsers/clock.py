"""Logger time stamps that lie: implausible stamps, isolated outliers and clock
steps, found and repaired on the line's sample slot (pure functions, no I/O).

A capture's stamps are checked in three steps:

1. *Plausible range.* A capture whose median stamp lies in the absolute range
   (default 1990-01-01 .. 2100-01-01) is on a wall clock: a stamp outside it is
   rejected (a clock reset to the epoch, a year-5138 bit error). A capture on a
   relative clock (seconds since the logger started) rejects stamps that look
   absolute.
2. *Neighbours.* A short run of stamps (at most ``SHORT_RUN`` lines) that leaves
   the interval between the stamps around it is an outlier, rejected.
3. *Clock steps.* What is left and still jumps backwards by more than
   ``back_tol_s`` or forwards by more than ``max_jump_s`` is a discontinuity of
   the logger clock, not a gap to integrate: the later stamps are shifted so that
   the step is one nominal period, and the step is recorded.

A rejected stamp does not lose its line: the line's samples get a time
interpolated on their slot between the accepted stamps around them (one
nominal period per slot at the ends of the capture)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpreplay.parsers.fastscan import NO_TIME

SHORT_RUN = 5  # a run of at most this many stamps that leaves its neighbours' interval is an outlier
NS = 1_000_000_000


@dataclass(frozen=True)
class ClockLimits:
    absolute_min_ns: int = 631_152_000 * NS  # 1990-01-01T00:00:00Z
    absolute_max_ns: int = 4_102_444_800 * NS  # 2100-01-01T00:00:00Z
    max_jump_s: float = 86_400.0  # a forward step longer than this is a clock step, not a pause of the logger
    back_tol_s: float = 1.0  # backward steps up to this are logger jitter (kept, counted)


def _period(ts: np.ndarray, slot: np.ndarray, fallback_ns: int) -> int:
    """The median stamp step per slot between consecutive good stamps."""
    if len(ts) < 2:
        return fallback_ns
    d = np.diff(ts)
    ds = np.diff(slot)
    ok = (d > 0) & (ds > 0)
    return int(np.median(d[ok] // ds[ok])) if ok.any() else fallback_ns


def _runs(breaks: np.ndarray, n: int) -> list[tuple[int, int]]:
    """[a, b) index ranges between break positions (a break at i sits between i-1 and i)."""
    edges = np.concatenate([[0], breaks, [n]])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _outlier_runs(k: np.ndarray, runs: list, limits: ClockLimits) -> np.ndarray:
    """Short runs of stamps that leave the interval of the accepted runs around
    them, shortest first (a rejected run is no longer a neighbour)."""
    bad = np.zeros(len(k), bool)
    if len(runs) < 2:
        return bad
    ok = [True] * len(runs)
    for j in sorted(range(len(runs)), key=lambda i: runs[i][1] - runs[i][0]):
        a, b = runs[j]
        if b - a > SHORT_RUN:
            break
        prev = next((runs[i] for i in range(j - 1, -1, -1) if ok[i]), None)
        nxt = next((runs[i] for i in range(j + 1, len(runs)) if ok[i]), None)
        seg = k[a:b]
        before = k[prev[1] - 1] if prev else None
        after = k[nxt[0]] if nxt else None
        if before is not None and after is not None:
            span = after - before
            out = 0 <= span <= limits.max_jump_s * NS and bool(((seg < before) | (seg > after)).any())
        elif before is None and after is None:
            out = False
        else:  # at an end of the capture: only a step the rest of the capture would call a clock step
            step = after - seg[-1] if after is not None else seg[0] - before
            out = step < -limits.back_tol_s * NS or step > limits.max_jump_s * NS
        if out:
            ok[j] = False
            bad[a:b] = True
    return bad


def check_stamps(ts: np.ndarray, slot: np.ndarray, limits: ClockLimits, fallback_period_ns: int,
                 present: np.ndarray | None = None):
    """Repair one capture's stamps (int64 ns, ``NO_TIME`` where a line has none).

    Returns ``(t_ns, rejected, why, steps)``: the repaired stamps (every row
    known), a mask of the stamps that were rejected, the reason of each
    (``"outside plausible range"``, ``"inconsistent with neighbours"``, or
    ``"unreadable"`` for a ``NO_TIME`` where ``present`` says the line had a
    stamp), and the clock steps as ``(row, jump_ns)`` pairs."""
    ts = np.asarray(ts, np.int64).copy()
    slot = np.asarray(slot, np.int64)
    n = len(ts)
    rejected = np.zeros(n, bool)
    why = np.array([""] * n, dtype=object)
    known = ts != NO_TIME
    if present is not None:
        unread = np.asarray(present, bool) & ~known
        rejected |= unread
        why[unread] = "unreadable"
    if not known.any():
        return slot * fallback_period_ns, rejected, why, []
    med = int(np.median(ts[known]))
    absolute = limits.absolute_min_ns <= med < limits.absolute_max_ns
    if absolute:
        out = known & ((ts < limits.absolute_min_ns) | (ts >= limits.absolute_max_ns))
    else:
        out = known & (ts >= limits.absolute_min_ns)
    rejected |= out
    why[out] = "outside plausible range"
    known &= ~out

    idx = np.flatnonzero(known)
    if len(idx) >= 2:
        k = ts[idx]
        p = _period(k, slot[idx], fallback_period_ns)
        d = np.diff(k)
        jump_ns = max(NS, 20 * p)
        brk = np.flatnonzero((d < -limits.back_tol_s * NS) | (d > jump_ns)) + 1
        runs = _runs(brk, len(k))
        bad = _outlier_runs(k, runs, limits)
        if bad.any() and (~bad).sum() >= 1:
            rejected[idx[bad]] = True
            why[idx[bad]] = "inconsistent with neighbours"
            known[idx[bad]] = False
    elif len(idx) == 0:
        return slot * fallback_period_ns, rejected, why, []

    # clock steps between the accepted stamps: shifted to one period
    idx = np.flatnonzero(known)
    steps = []
    if len(idx) >= 2:
        k = ts[idx]
        p = _period(k, slot[idx], fallback_period_ns)
        d = np.diff(k)
        st = np.flatnonzero((d < -limits.back_tol_s * NS) | (d > limits.max_jump_s * NS))
        if len(st):
            shift = np.zeros(len(k), np.int64)
            for i in st:
                want = p * max(int(slot[idx[i + 1]] - slot[idx[i]]), 1)
                shift[i + 1:] += want - int(d[i])
                steps.append((int(idx[i + 1]), int(d[i])))
            ts[idx] = k + shift

    # rejected and missing stamps: interpolated on the slot, one period per slot beyond the ends
    if (~known).any():
        kk = ts[known]
        ks = slot[known]
        p = _period(kk, ks, fallback_period_ns)
        miss = ~known
        s = slot[miss]
        base = kk[0]
        val = np.interp(s, ks, (kk - base).astype(float))
        val = np.where(s < ks[0], (s - ks[0]) * p + 0.0, val)
        val = np.where(s > ks[-1], (kk[-1] - base) + (s - ks[-1]) * p + 0.0, val)
        ts[miss] = np.rint(val).astype(np.int64) + base
    return ts, rejected, why, steps


def stamp_report(rejected: np.ndarray, why: np.ndarray, lines: np.ndarray, examples: int = 20) -> dict:
    """The rejected stamps of a capture for its parser statistics (reason ``bad_timestamp``)."""
    by = {}
    for w in why[rejected]:
        by[w] = by.get(w, 0) + 1
    return {"count": int(rejected.sum()), "by_detail": by, "at_lines": [int(x) for x in lines[rejected][:examples]]}
