"""Equations of motion of thesis 3.2 as compiled kernels.

M nu_dot + C(nu) nu + D(nu_r) nu_r + g(eta) = tau      (3.14 with 3.12)

Parameters travel as one flat float array (``pack``) so the kernels compile once
for every vehicle."""

from __future__ import annotations

import numpy as np
from numba import njit

from dpreplay.model.kinematics import J
from dpreplay.model.params import VehicleModel

# layout of the packed parameter vector
_D_Q, _D_QN, _D_L, _W, _B, _RG, _RB, _MINV, _M = 0, 6, 12, 18, 19, 20, 23, 26, 62
N_PACK = 98


def pack(model: VehicleModel) -> np.ndarray:
    p = np.empty(N_PACK)
    p[_D_Q:_D_Q + 6] = model.D_q
    p[_D_QN:_D_QN + 6] = model.D_q_neg
    p[_D_L:_D_L + 6] = model.D_l
    p[_W], p[_B] = model.W, model.B
    p[_RG:_RG + 3] = model.r_g
    p[_RB:_RB + 3] = model.r_b
    p[_MINV:_MINV + 36] = np.linalg.inv(model.M).ravel()
    p[_M:_M + 36] = np.asarray(model.M, float).ravel()
    return p


@njit(cache=True, inline="always")
def damping_axis(v, lin, quad, quad_neg):
    """Damping force on one axis, d(v) = lin v + quad |v| v, quad by the sign of v
    (3.19-3.23; surge asymmetric, app. C). The one damping law of dpreplay."""
    return lin * v + (quad if v >= 0.0 else quad_neg) * abs(v) * v


@njit(cache=True, inline="always")
def damping_axis_slope(v, lin, quad, quad_neg):
    """d'(v) = lin + 2 quad |v| (the Jacobian of ``damping_axis``)."""
    return lin + 2.0 * (quad if v >= 0.0 else quad_neg) * abs(v)


@njit(cache=True)
def damping(nu_r: np.ndarray, p: np.ndarray) -> np.ndarray:
    """D(nu_r) nu_r: linear plus quadratic, surge asymmetric (3.22-3.23, app. C)."""
    out = np.empty(6)
    for i in range(6):
        out[i] = damping_axis(nu_r[i], p[_D_L + i], p[_D_Q + i], p[_D_QN + i])
    return out


@njit(cache=True)
def restoring(eta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """g(eta), the general form 3.24 (CG and CB anywhere)."""
    W, B = p[_W], p[_B]
    xg, yg, zg = p[_RG], p[_RG + 1], p[_RG + 2]
    xb, yb, zb = p[_RB], p[_RB + 1], p[_RB + 2]
    sf, cf, st, ct = np.sin(eta[3]), np.cos(eta[3]), np.sin(eta[4]), np.cos(eta[4])
    g = np.empty(6)
    g[0] = (W - B) * st
    g[1] = -(W - B) * ct * sf
    g[2] = -(W - B) * ct * cf
    g[3] = -(yg * W - yb * B) * ct * cf + (zg * W - zb * B) * ct * sf
    g[4] = (zg * W - zb * B) * st + (xg * W - xb * B) * ct * cf
    g[5] = -(xg * W - xb * B) * ct * sf - (yg * W - yb * B) * st
    return g


@njit(cache=True)
def coriolis(nu: np.ndarray, p: np.ndarray) -> np.ndarray:
    """C(nu) nu with the translational mass isotropic (M11 = M22 = M33, 3.4):
    [m omega x v ; omega x (I omega)]. The thesis drops it (3.2, low speed); the
    simulated plant keeps it so that turning while moving is physical."""
    m = p[_M]
    v0, v1, v2, w0, w1, w2 = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    Iw = np.empty(3)
    for i in range(3):
        Iw[i] = p[_M + (3 + i) * 6 + 3] * w0 + p[_M + (3 + i) * 6 + 4] * w1 + p[_M + (3 + i) * 6 + 5] * w2
    out = np.empty(6)
    out[0] = m * (w1 * v2 - w2 * v1)
    out[1] = m * (w2 * v0 - w0 * v2)
    out[2] = m * (w0 * v1 - w1 * v0)
    out[3] = w1 * Iw[2] - w2 * Iw[1]
    out[4] = w2 * Iw[0] - w0 * Iw[2]
    out[5] = w0 * Iw[1] - w1 * Iw[0]
    return out


@njit(cache=True)
def hydro_force(eta: np.ndarray, nu: np.ndarray, nu_c: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The forces of the model other than tau: -(C(nu) nu + D(nu_r) nu_r + g(eta)), nu_r = nu - nu_c (3.14)."""
    return -(coriolis(nu, p) + damping(nu - nu_c, p) + restoring(eta, p))


@njit(cache=True)
def mass(p: np.ndarray, i: int, j: int) -> float:
    """M[i, j] of the packed model (rigid body plus added mass, 3.15)."""
    return p[_M + i * 6 + j]


@njit(cache=True)
def nu_dot(eta: np.ndarray, nu: np.ndarray, nu_c: np.ndarray, tau: np.ndarray, p: np.ndarray) -> np.ndarray:
    """M^-1 (tau - C(nu) nu - D(nu_r) nu_r - g(eta)), nu_r = nu - nu_c (3.12, 3.14)."""
    rhs = tau + hydro_force(eta, nu, nu_c, p)
    out = np.zeros(6)
    for i in range(6):
        for k in range(6):
            out[i] += p[_MINV + i * 6 + k] * rhs[k]
    return out


@njit(cache=True)
def plant_derivative(x: np.ndarray, current_ned: np.ndarray, tau: np.ndarray, p: np.ndarray) -> np.ndarray:
    """State x = [eta, nu]; the current is irrotational and horizontal in NED (3.12)."""
    eta, nu = x[:6], x[6:]
    Jm = J(eta)
    R = Jm[:3, :3]
    nu_c = np.zeros(6)
    for i in range(3):
        nu_c[i] = R[0, i] * current_ned[0] + R[1, i] * current_ned[1] + R[2, i] * current_ned[2]  # R^T v_c
    out = np.empty(12)
    out[:6] = Jm @ nu  # eq. 3.5
    out[6:] = nu_dot(eta, nu, nu_c, tau, p)
    return out


@njit(cache=True)
def rk4_step(x: np.ndarray, current_ned: np.ndarray, tau: np.ndarray, p: np.ndarray, h: float) -> np.ndarray:
    k1 = plant_derivative(x, current_ned, tau, p)
    k2 = plant_derivative(x + 0.5 * h * k1, current_ned, tau, p)
    k3 = plant_derivative(x + 0.5 * h * k2, current_ned, tau, p)
    k4 = plant_derivative(x + h * k3, current_ned, tau, p)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
