"""The simulated vehicle: the model of ch. 3 integrated with RK4, driven by a
"pilot" (a PID on the true state towards a reference path) or held still
(gripped to an installation, as in the ch. 8 drift test)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpreplay._jit import njit
from dpreplay.model.dynamics import nu_dot, rk4_step
from dpreplay.model.kinematics import to_level, wrap_pi
from dpreplay.model.params import VehicleModel


@dataclass(frozen=True)
class PilotGains:
    """PID per axis (X, Y, Z, N) on the true position error in the body-seabed frame.
    Chosen by pole placement on the model: omega_n 0.3 rad/s (0.5 in yaw), zeta 0.9."""

    kp: tuple
    kd: tuple
    ki: tuple
    tau_limit: tuple = (2500.0, 2500.0, 3000.0, 1500.0)


def pilot_gains(model: VehicleModel, wn=(0.3, 0.3, 0.3, 0.5), zeta: float = 0.9) -> PilotGains:
    m = (model.M[0, 0], model.M[1, 1], model.M[2, 2], model.M[5, 5])
    kp = tuple(mi * w * w for mi, w in zip(m, wn))
    kd = tuple(2 * zeta * w * mi for mi, w in zip(m, wn))
    ki = tuple(0.1 * w * k for k, w in zip(kp, wn))
    return PilotGains(kp, kd, ki)


@njit(cache=True)
def _pilot(x, ref, integ, kp, kd, ki, lim, dt):
    """tau (6) from the true state x = [eta, nu] and ref = [N, E, D, psi]."""
    c, s = np.cos(x[5]), np.sin(x[5])
    eN, eE = ref[0] - x[0], ref[1] - x[1]
    eu, ev = to_level(c, s, eN, eE)
    e = np.array([eu, ev, ref[2] - x[2], wrap_pi(ref[3] - x[5])])
    vel = np.array([x[6], x[7], x[8], x[11]])
    tau = np.zeros(6)
    axis = (0, 1, 2, 5)
    for i in range(4):
        integ[i] += ki[i] * e[i] * dt
        integ[i] = min(max(integ[i], -0.5 * lim[i]), 0.5 * lim[i])
        v = kp[i] * e[i] - kd[i] * vel[i] + integ[i]
        tau[axis[i]] = min(max(v, -lim[i]), lim[i])
    return tau


@njit(cache=True)
def simulate(x0, dt, refs, held, current, ext, p, kp, kd, ki, lim):
    """Integrate n steps. refs (n, 4), held (n,) bool, current (n, 3) NED,
    ext (n, 6) external body force (tether pull, waves). Returns states (n, 12),
    the thruster force tau (n, 6) and nu_dot (n, 6)."""
    n = refs.shape[0]
    X = np.empty((n, 12))
    T = np.zeros((n, 6))
    A = np.zeros((n, 6))
    x = x0.copy()
    integ = np.zeros(4)
    for k in range(n):
        X[k] = x
        if held[k]:
            for i in range(6, 12):
                x[i] = 0.0
            X[k] = x
            continue
        tau = _pilot(x, refs[k], integ, kp, kd, ki, lim, dt)
        T[k] = tau
        A[k] = nu_dot(x[:6], x[6:], _nu_c(x, current[k]), tau + ext[k], p)
        x = rk4_step(x, current[k], tau + ext[k], p, dt)
    return X, T, A


@njit(cache=True)
def _nu_c(x, cur):
    """Current in body axes, nu_c = R_b^n(Theta)^T v_c (3.12)."""
    out = np.zeros(6)
    cf, sf, ct, st, cp, sp = np.cos(x[3]), np.sin(x[3]), np.cos(x[4]), np.sin(x[4]), np.cos(x[5]), np.sin(x[5])
    R00, R01, R02 = cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st
    R10, R11, R12 = sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf
    R20, R21, R22 = -st, ct * sf, ct * cf
    out[0] = R00 * cur[0] + R10 * cur[1] + R20 * cur[2]
    out[1] = R01 * cur[0] + R11 * cur[1] + R21 * cur[2]
    out[2] = R02 * cur[0] + R12 * cur[1] + R22 * cur[2]
    return out


def gauss_markov_current(rng, n: int, dt: float, speed: float, direction_deg: float, tau_s: float = 300.0,
                         sigma_speed: float = 0.02, sigma_dir_deg: float = 10.0) -> np.ndarray:
    """Slowly varying current (first-order Gauss-Markov on speed and direction, Fossen 8.2)."""
    a = np.exp(-dt / tau_s)
    ws = rng.normal(0, sigma_speed * np.sqrt(1 - a * a), n)
    wd = rng.normal(0, np.radians(sigma_dir_deg) * np.sqrt(1 - a * a), n)
    V = np.empty(n)
    b = np.empty(n)
    v, d = 0.0, 0.0
    for k in range(n):
        v = a * v + ws[k]
        d = a * d + wd[k]
        V[k], b[k] = max(speed + v, 0.0), np.radians(direction_deg) + d
    return np.column_stack([V * np.cos(b), V * np.sin(b), np.zeros(n)])
