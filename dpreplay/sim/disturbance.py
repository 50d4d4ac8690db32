"""What a dive's estimates say the vehicle fought, in the terms of a plant model;
and the sensor noise a dive's own data show. Pure: arrays in, arrays out.

The horizontal and vertical EKFs (thesis 6.1.1, 6.1.3) explain the motion with
their own simplified model plus a bias force b_X, b_Y, b_Z. The plant of the
closed-loop simulation (3.14) has more terms (Coriolis, restoring, coupled
mass). The external force that makes the plant accelerate as the filters'
models say, at the estimated state, is

    tau_ext = M_ii a_filter(x_hat, tau) - tau - F_plant(eta, nu, nu_c)     (3.14 solved for tau_ext)

with F_plant = -(C nu + D(nu_r) nu_r + g(eta)). Roll, pitch and yaw have no
filter bias; their moments are the plant's inverse dynamics on the measured
rates (low-passed by the caller)."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit
from dpreplay.control.controller import controller_inputs
from dpreplay.estimators.ekf import f_horizontal, f_vertical
from dpreplay.model.dynamics import hydro_force, mass


@njit(cache=True)
def plant_disturbance(XH, XV, phi, theta, psi, pqr, pqr_dot, tau, hm, vm, p):
    """(n, 6) external body force and moment: X, Y from the horizontal filter's model
    (6.3), Z from the vertical one (6.1.3), K, M, N from the plant's rotational
    equations with the measured rates pqr and their derivatives pqr_dot. XH (n, 8)
    and XV (n, 4) are the (smoothed) states, tau (n, 6) the force the thrusters gave."""
    n = XH.shape[0]
    out = np.zeros((n, 6))
    xd, xdv = np.zeros(8), np.zeros(4)
    eta, eta_dot, nu, nu_c = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6)
    for k in range(n):
        f_horizontal(XH[k], psi[k], pqr[k, 2], tau[k, 0], tau[k, 1], hm, xd)
        f_vertical(XV[k], tau[k, 2], vm, xdv)
        controller_inputs(XH[k], XV[k], phi[k], theta[k], psi[k], pqr[k], eta, eta_dot, nu, nu_c)  # Table 7, exact
        F = hydro_force(eta, nu, nu_c, p)
        out[k, 0] = mass(p, 0, 0) * xd[1] - tau[k, 0] - F[0]
        out[k, 1] = mass(p, 1, 1) * xd[3] - tau[k, 1] - F[1]
        out[k, 2] = mass(p, 2, 2) * xdv[1] - tau[k, 2] - F[2]
        for i in range(3):  # M nu_dot = tau + tau_ext + F (3.14), rotational rows
            acc = 0.0
            for j in range(3):
                acc += mass(p, 3 + i, 3 + j) * pqr_dot[k, j]
            out[k, 3 + i] = acc - tau[k, 3 + i] - F[3 + i]
    return out


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (odd), the ends on the samples there are."""
    w = max(1, int(window) | 1)
    if w == 1 or len(x) < 2:
        return np.asarray(x, float).copy()
    k = np.ones(w)
    num = np.convolve(np.asarray(x, float), k, mode="same")
    den = np.convolve(np.ones(len(x)), k, mode="same")
    return num / den


def rate_of(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Central difference (one-sided at the ends) on a possibly irregular grid."""
    return np.gradient(np.asarray(x, float), np.asarray(t, float)) if len(t) > 1 else np.zeros(len(t))


def white_noise_std(x: np.ndarray, step: float = 0.0) -> float:
    """Standard deviation of the white noise on a smooth signal from its second
    differences: var(Delta^2 x) = 6 sigma^2 (von Neumann); the print step's own
    quantisation noise (step^2 / 12) taken out. NaN with fewer than 10 triples."""
    v = np.asarray(x, float)
    d2 = v[2:] - 2 * v[1:-1] + v[:-2]
    d2 = d2[np.isfinite(d2)]
    if len(d2) < 10:
        return float("nan")
    var = float(np.mean(d2 ** 2)) / 6.0 - step * step / 12.0
    return float(np.sqrt(max(var, 0.0)))


def innovation_noise_std(nu: np.ndarray, S: np.ndarray, r: float) -> float:
    """A measurement's noise (before printing) from the filter's innovations:
    E[nu^2] = H P H' + sigma^2 + step^2/12 and S = H P H' + r + step^2/12
    (params.step_options), so sigma^2 = E[nu^2] - S + r. NaN with fewer than 10 updates."""
    ok = np.isfinite(nu) & np.isfinite(S)
    if ok.sum() < 10:
        return float("nan")
    var = float(np.mean(nu[ok] ** 2) - np.mean(S[ok])) + r
    return float(np.sqrt(max(var, 0.0)))
