"""DP capability (thesis 3.5, app. E): the largest current the thrusters can hold
the vehicle against, per direction.

Holding still in a current of speed V from direction beta needs the thrust that
cancels the quadratic drag, tau = [X(beta) V^2 c|c|, Y V^2 s|s|, 0, 0, 0, 0]
(c, s of beta; X is surge+ or surge- by the sign of c). The allocation is linear
(3.34), so the thruster peak grows with V^2 and the limit is
V_max = sqrt(1 / peak(V = 1)), peak the largest share of its own limit a
thruster needs, with no search."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpreplay.control.allocation import pseudo_inverse
from dpreplay.model.params import VehicleModel
from dpreplay.model.thrusters import configuration_matrix, limits


@dataclass(frozen=True)
class Capability:
    beta: np.ndarray  # rad, direction of the force the thrusters must give (0 = surge+, pi/2 = sway+)
    v_max: np.ndarray  # m/s, largest current that can be held
    available: tuple

    def as_dict(self) -> dict:
        return {"beta_deg": np.degrees(self.beta).round(3).tolist(), "v_max_m_s": self.v_max.round(4).tolist(),
                "min_m_s": float(self.v_max.min()), "max_m_s": float(self.v_max.max()),
                "available": list(self.available)}


def capability(model: VehicleModel, n_dir: int = 72, available=None, weights=None) -> Capability:
    T = configuration_matrix(model.thrusters)
    avail = np.ones(T.shape[1], bool) if available is None else np.asarray(available, bool)
    Tp = pseudo_inverse(T, avail, weights)
    beta = np.linspace(0.0, 2 * np.pi, n_dir, endpoint=False)
    c, s = np.cos(beta), np.sin(beta)
    X = np.where(c >= 0, model.D_q[0], model.D_q_neg[0])
    Y = np.where(s >= 0, model.D_q[1], model.D_q_neg[1])
    tau = np.zeros((n_dir, 6))
    tau[:, 0] = X * c * np.abs(c)  # at V = 1 m/s
    tau[:, 1] = Y * s * np.abs(s)
    u = tau @ Tp.T
    peak = np.max(np.abs(u) / limits(model.thrusters), axis=1)  # the share of its limit the busiest thruster needs
    achieved = u @ T.T
    feasible = np.all(np.isclose(achieved, tau, atol=1e-6 * np.abs(tau).max()), axis=1)
    v = np.where(feasible, np.sqrt(1.0 / np.where(peak > 0, peak, np.inf)), 0.0)
    return Capability(beta, v, tuple(bool(a) for a in avail))
