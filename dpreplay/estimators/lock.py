"""DVL bottom-lock and suitability logic of thesis 5.3.4 / Figure 5.3.

States (``dvl_state``):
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
  ACQUIRING     --lock for uptime_s-->   LOCKED
  ACQUIRING     --loss-->                NO_LOCK
  LOCKED        --loss-->                DEAD_RECKONING (or UNSUITABLE if stuttering)
  DEAD_RECKONING --lock-->               LOCKED
  DEAD_RECKONING --loss > max_dropout_s--> UNSUITABLE
  UNSUITABLE    --lock-->                ACQUIRING
"""

from __future__ import annotations

import numpy as np
from numba import njit

NO_LOCK, ACQUIRING, LOCKED, DEAD_RECKONING, UNSUITABLE = 0, 1, 2, 3, 4
STATE_NAMES = ("no_lock", "acquiring", "locked", "dead_reckoning", "unsuitable")


@njit(cache=True)
def lock_memory(stutter_max_drops):
    """State of the logic: [state, t_mark, ring head, loss times...]."""
    m = np.full(3 + max(stutter_max_drops, 1) + 1, -np.inf)
    m[0], m[1], m[2] = NO_LOCK, 0.0, 0.0
    return m


@njit(cache=True, inline="always")
def dvl_step(mem, tk, lk, uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops):
    """Advance the logic by one sample (time tk, bottom lock lk); returns the state."""
    s = int(mem[0])
    ring = mem.shape[0] - 3
    if s == NO_LOCK or s == UNSUITABLE:
        if lk:
            s = ACQUIRING
            mem[1] = tk
    elif s == ACQUIRING:
        if not lk:
            s = NO_LOCK
        elif tk - mem[1] >= uptime_s:
            s = LOCKED
    elif s == LOCKED:
        if not lk:
            head = int(mem[2])
            mem[3 + head] = tk
            mem[2] = (head + 1) % ring
            recent = 0
            for i in range(ring):
                if tk - mem[3 + i] <= stutter_window_s:
                    recent += 1
            s = UNSUITABLE if recent > stutter_max_drops else DEAD_RECKONING
            mem[1] = tk
    elif s == DEAD_RECKONING:
        if lk:
            s = LOCKED
        elif tk - mem[1] > max_dropout_s:
            s = UNSUITABLE
    mem[0] = s
    return s


@njit(cache=True)
def dvl_logic(t, lock, uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops):
    """State per sample. ``lock``: bottom lock (bool array)."""
    n = t.shape[0]
    state = np.empty(n, np.int8)
    mem = lock_memory(stutter_max_drops)
    for k in range(n):
        state[k] = dvl_step(mem, t[k], lock[k], uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops)
    return state


def transitions(t: np.ndarray, state: np.ndarray) -> list[tuple[float, str, str]]:
    """(time, from, to) for every change of state."""
    idx = np.flatnonzero(np.diff(state.astype(np.int16))) + 1
    out = [(float(t[0]), "start", STATE_NAMES[int(state[0])])] if len(state) else []
    out += [(float(t[i]), STATE_NAMES[int(state[i - 1])], STATE_NAMES[int(state[i])]) for i in idx]
    return out
