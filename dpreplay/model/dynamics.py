"""Equations of motion of thesis 3.2 as compiled kernels.

M nu_dot + C(nu) nu + D(nu_r) nu_r + g(eta) = tau      (3.14 with 3.12)

Parameters travel as one record (``VEHICLE``, built by ``pack``) so the kernels
compile once for every vehicle."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit
from dpreplay.model.kinematics import J
from dpreplay.model.params import VehicleModel

#: a vehicle's model as the kernels take it: damping (linear, quadratic, quadratic astern, per DOF),
#: weight and buoyancy (N), CG and CB (m from CO), M and its inverse (3.15)
VEHICLE = np.dtype([("D_q", "f8", (6,)), ("D_q_neg", "f8", (6,)), ("D_l", "f8", (6,)), ("W", "f8"), ("B", "f8"),
                    ("r_g", "f8", (3,)), ("r_b", "f8", (3,)), ("M_inv", "f8", (6, 6)), ("M", "f8", (6, 6))], align=True)


def pack(model: VehicleModel) -> np.ndarray:
    """``model`` as a 1-element ``VEHICLE`` record array (a recarray: plain numpy reads it by name too)."""
    p = np.zeros(1, VEHICLE).view(np.recarray)
    v = p[0]
    v.D_q, v.D_q_neg, v.D_l = model.D_q, model.D_q_neg, model.D_l
    v.W, v.B = model.W, model.B
    v.r_g, v.r_b = model.r_g, model.r_b
    v.M_inv = np.linalg.inv(model.M)
    v.M = np.asarray(model.M, float)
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
    v = p[0]
    out = np.empty(6)
    for i in range(6):
        out[i] = damping_axis(nu_r[i], v.D_l[i], v.D_q[i], v.D_q_neg[i])
    return out


@njit(cache=True)
def restoring(eta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """g(eta), the general form 3.24 (CG and CB anywhere)."""
    v = p[0]
    W, B = v.W, v.B
    xg, yg, zg = v.r_g[0], v.r_g[1], v.r_g[2]
    xb, yb, zb = v.r_b[0], v.r_b[1], v.r_b[2]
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
    M = p[0].M
    m = M[0, 0]
    v0, v1, v2, w0, w1, w2 = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    Iw = np.empty(3)
    for i in range(3):
        Iw[i] = M[3 + i, 3] * w0 + M[3 + i, 4] * w1 + M[3 + i, 5] * w2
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
    return p[0].M[i, j]


@njit(cache=True)
def nu_dot(eta: np.ndarray, nu: np.ndarray, nu_c: np.ndarray, tau: np.ndarray, p: np.ndarray) -> np.ndarray:
    """M^-1 (tau - C(nu) nu - D(nu_r) nu_r - g(eta)), nu_r = nu - nu_c (3.12, 3.14)."""
    rhs = tau + hydro_force(eta, nu, nu_c, p)
    Mi = p[0].M_inv
    out = np.zeros(6)
    for i in range(6):
        for k in range(6):
            out[i] += Mi[i, k] * rhs[k]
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
