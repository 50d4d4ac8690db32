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
def dvl_logic(t, lock, uptime_s, max_dropout_s, stutter_window_s, stutter_max_drops):
    """State per sample. ``lock``: bottom lock (bool array)."""
    n = t.shape[0]
    state = np.empty(n, np.int8)
    drops = np.full(max(stutter_max_drops, 1) + 1, -np.inf)  # ring of recent loss times
    head = 0
    s = NO_LOCK
    t_mark = 0.0
    for k in range(n):
        tk = t[k]
        lk = lock[k]
        if s == NO_LOCK or s == UNSUITABLE:
            if lk:
                s = ACQUIRING
                t_mark = tk
        elif s == ACQUIRING:
            if not lk:
                s = NO_LOCK
            elif tk - t_mark >= uptime_s:
                s = LOCKED
        elif s == LOCKED:
            if not lk:
                drops[head] = tk
                head = (head + 1) % drops.shape[0]
                recent = 0
                for d in drops:
                    if tk - d <= stutter_window_s:
                        recent += 1
                s = UNSUITABLE if recent > stutter_max_drops else DEAD_RECKONING
                t_mark = tk
        elif s == DEAD_RECKONING:
            if lk:
                s = LOCKED
            elif tk - t_mark > max_dropout_s:
                s = UNSUITABLE
        state[k] = s
    return state


def transitions(t: np.ndarray, state: np.ndarray) -> list[tuple[float, str, str]]:
    """(time, from, to) for every change of state."""
    idx = np.flatnonzero(np.diff(state.astype(np.int16))) + 1
    out = [(float(t[0]), "start", STATE_NAMES[int(state[0])])] if len(state) else []
    out += [(float(t[i]), STATE_NAMES[int(state[i - 1])], STATE_NAMES[int(state[i])]) for i in idx]
    return out
