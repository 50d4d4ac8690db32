"""Reference models of thesis 5.6 (Table 6, Table 8).

Velocity commands (surge, sway, heave rate, yaw rate) pass a second-order
mass-damper-spring model with saturated acceleration (Fossen 2011, 12.1):

    nu_d_ddot + 2 Delta Omega nu_d_dot + Omega^2 nu_d = Omega^2 r      (5.8)

giving a smooth desired velocity nu_d and its acceleration (the feed-forward);
roll and pitch knobs pass a first-order low-pass filter."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit


@njit(cache=True, inline="always")
def velocity_reference_step(nu_d, a_d, r, h, omega, zeta, acc_max):
    """One step of 5.8 for a velocity command r: the desired velocity nu_d and its
    acceleration a_d = nu_d_dot, semi-implicit Euler, with the acceleration
    saturated to +-acc_max (5.6; Fossen 2011, 12.1.1). Returns (nu_d, a_d)."""
    jerk = omega * omega * (r - nu_d) - 2.0 * zeta * omega * a_d  # 5.8
    a_d = min(max(a_d + h * jerk, -acc_max), acc_max)
    return nu_d + h * a_d, a_d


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
