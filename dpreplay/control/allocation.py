"""Thrust allocation of thesis 3.3.2 with what it left out: an availability mask
and weights.

tau_u = T_w^+ tau,  T_w^+ = W^-1 T^T (T W^-1 T^T)^-1   (3.34, weighted; W = I in the thesis)
infinity-norm scaling to the thruster limit keeps the direction of tau (3.35-3.36).
A failed thruster's column is removed and the others re-allocated."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Allocation:
    tau_u: np.ndarray  # (n, r) thruster forces, N
    achieved: np.ndarray  # (n, 6) T tau_u
    residual: np.ndarray  # (n, 6) commanded minus achievable generalized force
    saturated: np.ndarray  # (n, r) bool: the thruster sits at its limit
    scale: np.ndarray  # (n,) the factor of 3.36 (1 when feasible)


#: a thruster at this share of its limit or above is saturated: one threshold for the allocation, replay,
#: metrics and tune; 1.9 mN below 1900 N, under a PLC trace's 1 mN print step
SATURATED_SHARE = 1.0 - 1e-6


def saturated(u, tau_max: float):
    """Which thrust commands sit at their limit (``SATURATED_SHARE``)."""
    return np.abs(u) >= tau_max * SATURATED_SHARE


def pseudo_inverse(T: np.ndarray, available=None, weights=None) -> np.ndarray:
    """Weighted Moore-Penrose inverse (r x 6) of T with unavailable columns zeroed."""
    r = T.shape[1]
    a = np.ones(r, bool) if available is None else np.asarray(available, bool)
    w = np.ones(r) if weights is None else np.asarray(weights, float)
    if np.any(w <= 0):
        raise ValueError("thruster weights must be > 0")
    Ta = T[:, a]
    Wi_sqrt = np.diag(1.0 / np.sqrt(w[a]))
    out = np.zeros((r, T.shape[0]))
    out[a] = Wi_sqrt @ np.linalg.pinv(Ta @ Wi_sqrt)  # = W^-1 T^T (T W^-1 T^T)^-1 at full rank
    return out


def allocate(tau: np.ndarray, T: np.ndarray, tau_max: float, available=None, weights=None) -> Allocation:
    """Allocate generalized forces tau (n, 6) or (6,) to the thrusters."""
    tau = np.atleast_2d(np.asarray(tau, float))
    Tp = pseudo_inverse(T, available, weights)
    u = tau @ Tp.T  # eq. 3.34
    peak = np.max(np.abs(u), axis=1)
    scale = np.where(peak > tau_max, tau_max / np.where(peak > 0, peak, 1.0), 1.0)  # eq. 3.36
    u = u * scale[:, None]
    achieved = u @ T.T
    return Allocation(u, achieved, tau - achieved, saturated(u, tau_max), scale)
