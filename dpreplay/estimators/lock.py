"""DVL bottom-lock and suitability logic of thesis 5.4.1 / Figure 5.3, on time
stamps: every limit is in seconds whatever the sample rate.

States (``dvl_state``, the table ``DVL_STATES``):
  0 NO_LOCK       no bottom lock and the estimates were never approved (or lost
                  while still acquiring)
  1 ACQUIRING     lock present, waiting for ``uptime_s`` of stable lock
  2 LOCKED        approved: the estimates may be used (station keeping possible)
  3 DEAD_RECKONING lock lost for at most ``max_dropout_s``: still approved
  4 UNSUITABLE    the dropout lasted too long, or the lock stuttered (more than
                  ``stutter_max_drops`` losses within ``stutter_window_s``);
                  a new stable uptime is needed

Transitions (the table the tests follow):
  NO_LOCK       --lock-->                ACQUIRING
  ACQUIRING     --lock for uptime_s-->   LOCKED (the loss memory is cleared)
  ACQUIRING     --loss, or a hole longer than max_dropout_s--> NO_LOCK
  LOCKED        --loss-->                DEAD_RECKONING (or UNSUITABLE if stuttering)
  DEAD_RECKONING --lock within max_dropout_s--> LOCKED
  DEAD_RECKONING --max_dropout_s since the loss--> UNSUITABLE (at that instant,
                                         even if no sample falls there)
  LOCKED/DEAD_RECKONING --a hole in the log longer than max_dropout_s--> UNSUITABLE
  UNSUITABLE    --lock-->                ACQUIRING

Two decisions the thesis leaves open (Figure 5.3 is missing from the text):
a hole in the log is a loss that began at the last sample; and re-approval
clears the loss memory, so one dropout after a stutter episode that ended with
a full stable uptime is a dropout, not a new stutter (docs/thesis-deviations.md).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from dpreplay._jit import njit

NO_LOCK, ACQUIRING, LOCKED, DEAD_RECKONING, UNSUITABLE = 0, 1, 2, 3, 4
STATE_NAMES = ("no_lock", "acquiring", "locked", "dead_reckoning", "unsuitable")
#: the exported table: code -> (name, estimates approved)
DVL_STATES = {i: (n, i in (LOCKED, DEAD_RECKONING)) for i, n in enumerate(STATE_NAMES)}
SUITABLE = (LOCKED, DEAD_RECKONING)
RING = 64  # losses remembered (stutter_max_drops must be below this)

#: the logic's limits for the compiled callers
LockOptions = namedtuple("LockOptions", ["uptime_s", "max_dropout_s", "stutter_window_s", "stutter_max_drops"])


def lock_options(p) -> "LockOptions":
    return LockOptions(float(p.uptime_s), float(p.max_dropout_s), float(p.stutter_window_s), int(p.stutter_max_drops))


LOCK_MEMORY = np.dtype([("state", "i8"), ("started", "?"), ("t_mark", "f8"), ("t_last", "f8"),
                        ("t_unsuitable", "f8"), ("head", "i8"), ("losses", "f8", (RING,))], align=True)


@njit(cache=True)
def lock_memory():
    m = np.zeros(1, LOCK_MEMORY)
    m[0].state = NO_LOCK
    m[0].t_unsuitable = np.nan
    for i in range(RING):
        m[0].losses[i] = -np.inf
    return m


@njit(cache=True, inline="always")
def _clear_losses(r):
    for i in range(RING):
        r.losses[i] = -np.inf


@njit(cache=True, inline="always")
def dvl_step(mem, tk, lk, uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops):
    """Advance the logic to time tk with bottom lock lk; returns the state. When the
    state passed through UNSUITABLE between samples, mem[0].t_unsuitable holds the
    instant (else NaN)."""
    r = mem[0]
    r.t_unsuitable = np.nan
    s = r.state
    if r.started and tk - r.t_last > max_dropout_s:  # a hole in the log: a loss since the last sample
        if s == LOCKED or s == DEAD_RECKONING:
            loss = r.t_last if s == LOCKED else r.t_mark
            s = UNSUITABLE
            r.t_unsuitable = loss + max_dropout_s
        elif s == ACQUIRING:
            s = NO_LOCK
    r.started = True
    r.t_last = tk
    if s == DEAD_RECKONING and tk - r.t_mark > max_dropout_s:
        s = UNSUITABLE
        r.t_unsuitable = r.t_mark + max_dropout_s
    if s == NO_LOCK or s == UNSUITABLE:
        if lk:
            s = ACQUIRING
            r.t_mark = tk
    elif s == ACQUIRING:
        if not lk:
            s = NO_LOCK
        elif tk - r.t_mark >= uptime_s:
            s = LOCKED
            _clear_losses(r)
    elif s == LOCKED:
        if not lk:
            r.losses[r.head] = tk
            r.head = (r.head + 1) % RING
            recent = 0
            for i in range(RING):
                if tk - r.losses[i] <= stutter_window_s:
                    recent += 1
            s = UNSUITABLE if recent > stutter_max_drops else DEAD_RECKONING
            if s == UNSUITABLE:
                r.t_unsuitable = tk
            r.t_mark = tk
    elif s == DEAD_RECKONING:
        if lk:
            s = LOCKED
    r.state = s
    return s


@njit(cache=True)
def dvl_logic(t, lock, uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops):
    """State per sample and the instant each sample's step passed through
    UNSUITABLE (NaN if it did not). ``lock``: bottom lock (bool array)."""
    return dvl_logic_on(lock_memory(), t, lock, uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops)


@njit(cache=True)
def dvl_logic_on(mem, t, lock, uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops):
    """``dvl_logic`` going on from the logic's memory ``mem`` (``lock_memory``,
    updated): a log stepped piece by piece gives what it gives whole."""
    n = t.shape[0]
    state = np.empty(n, np.int8)
    t_uns = np.full(n, np.nan)
    for k in range(n):
        state[k] = dvl_step(mem, t[k], lock[k], uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops)
        t_uns[k] = mem[0].t_unsuitable
    return state, t_uns


def transitions(t: np.ndarray, state: np.ndarray, t_unsuitable: np.ndarray | None = None) -> list[tuple[float, str, str]]:
    """(time, from, to) for every change of state, with the UNSUITABLE episodes that
    began between two samples at the instant they began."""
    if not len(state):
        return []
    state = np.asarray(state, np.int64)
    tu = np.full(len(state), np.nan) if t_unsuitable is None else np.asarray(t_unsuitable, float)
    out = [(float(t[0]), "start", STATE_NAMES[int(state[0])])]
    idx = np.flatnonzero((np.diff(state) != 0) | np.isfinite(tu[1:])) + 1  # only where something happened
    prev = int(state[0])
    for k in idx:
        s = int(state[k])
        if np.isfinite(tu[k]) and prev != UNSUITABLE and s != UNSUITABLE:
            out.append((float(tu[k]), STATE_NAMES[prev], STATE_NAMES[UNSUITABLE]))
            prev = UNSUITABLE
        if s != prev:
            out.append((float(tu[k]) if (s == UNSUITABLE and np.isfinite(tu[k])) else float(t[k]), STATE_NAMES[prev],
                        STATE_NAMES[s]))
            prev = s
    return out
