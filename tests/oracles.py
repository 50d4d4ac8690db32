"""Readable references the compiled kernels are checked against: the whole-series
forms of what the product runs one sample at a time."""

from dataclasses import dataclass

import numpy as np

from dpreplay.control.allocation import pseudo_inverse, saturated
from dpreplay.control.reference import velocity_reference_step


@dataclass(frozen=True)
class Allocation:
    tau_u: np.ndarray  # (n, r) thruster forces, N
    achieved: np.ndarray  # (n, 6) T tau_u
    residual: np.ndarray  # (n, 6) commanded minus achievable generalized force
    saturated: np.ndarray  # (n, r) bool: the thruster sits at its limit
    scale: np.ndarray  # (n,) the factor of 3.36 (1 when feasible)


def allocate(tau: np.ndarray, T: np.ndarray, tau_max, available=None, weights=None) -> Allocation:
    """Allocate generalized forces tau (n, 6) or (6,) to the thrusters; ``tau_max``
    one limit or one per thruster."""
    tau = np.atleast_2d(np.asarray(tau, float))
    Tp = pseudo_inverse(T, available, weights)
    u = tau @ Tp.T  # eq. 3.34
    ratio = np.max(np.abs(u) / np.broadcast_to(np.asarray(tau_max, float), (T.shape[1],)), axis=1)
    scale = np.where(ratio > 1.0, 1.0 / np.where(ratio > 0, ratio, 1.0), 1.0)  # eq. 3.36
    u = u * scale[:, None]
    achieved = u @ T.T
    return Allocation(u, achieved, tau - achieved, saturated(u, tau_max), scale)


def velocity_reference(r, h, omega, zeta, acc_max, nu0=0.0, a0=0.0):
    """5.8 over a command series (one sample per step h): (nu_d, nu_d_dot) per sample,
    each before the step is taken (``controller_step`` takes the same steps)."""
    nu, a = nu0, a0
    NU, A = np.empty(len(r)), np.empty(len(r))
    for k in range(len(r)):
        NU[k], A[k] = nu, a
        nu, a = velocity_reference_step(nu, a, r[k], h, omega, zeta, acc_max)
    return NU, A
