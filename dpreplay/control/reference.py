"""Reference models of thesis 5.6 (Table 6, Table 8).

Velocity commands (surge, sway, heave rate, yaw rate) pass a second-order
mass-damper-spring model with saturated acceleration (Fossen 2011, 12.1):

    nu_d_ddot + 2 Delta Omega nu_d_dot + Omega^2 nu_d = Omega^2 r      (5.8)

giving a smooth desired velocity nu_d and its acceleration (the feed-forward);
roll and pitch knobs pass a first-order low-pass filter."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def second_order(r, h, omega, zeta, acc_max, x0=0.0, v0=0.0):
    """Discrete 5.8 (semi-implicit Euler). Returns (x_d, x_d_dot, x_d_ddot) per sample;
    the acceleration is clipped to +-acc_max (np.inf for none)."""
    n = r.shape[0]
    x, v = x0, v0
    X, V, A = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        a = omega * omega * (r[k] - x) - 2.0 * zeta * omega * v
        a = min(max(a, -acc_max), acc_max)
        X[k], V[k], A[k] = x, v, a
        v += h * a
        x += h * v
    return X, V, A


@njit(cache=True)
def low_pass(r, h, T, x0=0.0):
    """First-order low-pass x_dot = (r - x) / T (roll and pitch knobs), exact discretisation."""
    n = r.shape[0]
    a = np.exp(-h / T)
    out = np.empty(n)
    x = x0
    for k in range(n):
        out[k] = x
        x = a * x + (1.0 - a) * r[k]
    return out
