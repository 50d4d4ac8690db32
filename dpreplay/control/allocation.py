"""Thrust allocation of thesis 3.3.2 with what it left out: an availability mask
and weights.

tau_u = T_w^+ tau,  T_w^+ = W^-1 T^T (T W^-1 T^T)^-1   (3.34, weighted; W = I in the thesis)
infinity-norm scaling to the thruster limit keeps the direction of tau (3.35-3.36).
A failed thruster's column is removed and the others re-allocated."""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from dpreplay.errors import ConfigError, UsageError
from dpreplay.model.thrusters import configuration_matrix, limits, map_args

#: what ``controller.allocate_step`` takes: T^+, T, each thruster's limit and the thruster map
AllocSetup = namedtuple("AllocSetup", ["Tp", "T", "tau_max", "map_kind", "map_a", "map_b", "tab_F", "tab_f", "tab_n"])


#: a thruster at this share of its limit or above is saturated: one threshold for the allocation, replay,
#: metrics and tune; 1.9 mN below 1900 N, under a PLC trace's 1 mN print step
SATURATED_SHARE = 1.0 - 1e-6


def saturated(u, tau_max):
    """Which thrust commands sit at their limit (``SATURATED_SHARE``); ``tau_max``
    one limit or one per thruster (the last axis of u)."""
    return np.abs(u) >= tau_max * SATURATED_SHARE


def mask_and_weights(available, weights, r: int) -> tuple[np.ndarray, np.ndarray]:
    """The control config's availability and weights for a vehicle with r thrusters
    (empty: all available, weight 1). Raises ConfigError when a list has another length."""
    out = []
    for name, v, default in (("available", available, True), ("weights", weights, 1.0)):
        if len(v) and len(v) != r:
            raise ConfigError(f"has {len(v)} entries; the vehicle has {r} thrusters", "the control settings",
                              f"control.{name}")
        out.append(np.asarray(v if len(v) else [default] * r, bool if name == "available" else float))
    return out[0], out[1]


def failed_out(ctrl, model, failed) -> list[bool]:
    """The control config's availability with the ``failed`` thrusters (1-based, in
    the vehicle's order) taken out; UsageError for a thruster the vehicle has not."""
    r = len(model.thrusters.units)
    bad = [i for i in failed if not 1 <= i <= r]
    if bad:
        raise UsageError(f"--failed {bad[0]}: the vehicle has thrusters 1 to {r}")
    avail, _ = mask_and_weights(ctrl.available, ctrl.weights, r)
    return [bool(a) and (i + 1) not in failed for i, a in enumerate(avail)]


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


def alloc_setup(model, ctrl) -> AllocSetup:
    """Thrust allocation (3.31-3.34) of the vehicle's thrusters with the control
    config's availability and weights, and its thruster map, for ``allocate_step``
    (replay, the closed-loop simulation and whatif alike)."""
    tp = model.thrusters
    T = configuration_matrix(tp)
    Tp = pseudo_inverse(T, *mask_and_weights(ctrl.available, ctrl.weights, T.shape[1]))
    return AllocSetup(Tp, T, limits(tp), *map_args(tp))
