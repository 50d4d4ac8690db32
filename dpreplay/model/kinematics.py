"""Kinematics of thesis 3.1 (Fossen 2011 notation). Angles in rad, SNAME axes."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit


@njit(cache=True)
def R_b_n(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation body -> NED, R_b^n = R_z(psi) R_y(theta) R_x(phi) (eq. 3.2)."""
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    R = np.empty((3, 3))
    R[0, 0] = cp * ct
    R[0, 1] = -sp * cf + cp * st * sf
    R[0, 2] = sp * sf + cp * cf * st
    R[1, 0] = sp * ct
    R[1, 1] = cp * cf + sf * st * sp
    R[1, 2] = -cp * sf + st * sp * cf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf
    return R


@njit(cache=True)
def T_theta(phi: float, theta: float) -> np.ndarray:
    """Euler-angle rate transform, Theta_dot = T_Theta(Theta) omega (eq. 3.4, 5.1)."""
    cf, sf, ct, tt = np.cos(phi), np.sin(phi), np.cos(theta), np.tan(theta)
    T = np.empty((3, 3))
    T[0, 0], T[0, 1], T[0, 2] = 1.0, sf * tt, cf * tt
    T[1, 0], T[1, 1], T[1, 2] = 0.0, cf, -sf
    T[2, 0], T[2, 1], T[2, 2] = 0.0, sf / ct, cf / ct
    return T


@njit(cache=True)
def J(eta: np.ndarray) -> np.ndarray:
    """eta_dot = J(eta) nu (eq. 3.5)."""
    out = np.zeros((6, 6))
    out[:3, :3] = R_b_n(eta[3], eta[4], eta[5])
    out[3:, 3:] = T_theta(eta[3], eta[4])
    return out


@njit(cache=True)
def R_z(psi: float) -> np.ndarray:
    """Body-seabed frame -> NED in the horizontal plane (eq. 3.7-3.9, 6.4)."""
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty((2, 2))
    out[0, 0], out[0, 1], out[1, 0], out[1, 1] = c, -s, s, c
    return out


@njit(cache=True, inline="always")
def to_ned(c: float, s: float, a: float, b: float) -> tuple:
    """R_z(psi) [a, b] with c, s = cos psi, sin psi: body-seabed to NED (eq. 3.9, 6.1).
    The one horizontal rotation of the compiled kernels (filters, controller, closed loop)."""
    return c * a - s * b, s * a + c * b


@njit(cache=True, inline="always")
def to_level(c: float, s: float, n: float, e: float) -> tuple:
    """R_z(psi)^T [n, e]: NED to the body-seabed frame."""
    return c * n + s * e, -s * n + c * e


@njit(cache=True, inline="always")
def body_to_level(cf: float, sf: float, ct: float, st: float, X: float, Y: float, Z: float) -> tuple:
    """R_y(theta) R_x(phi) [X, Y, Z] (eq. 3.2 without the yaw), c/s of phi and theta
    given: a body-frame force in the level (body-seabed) frame the filters' 6.3 and
    6.1.3 are written in."""
    return ct * X + st * sf * Y + st * cf * Z, cf * Y - sf * Z, -st * X + ct * sf * Y + ct * cf * Z


@njit(cache=True)
def body_to_level_log(phi, theta, F):
    """``body_to_level`` per sample: F (n, 3) body forces, phi, theta (n,) in rad."""
    out = np.empty_like(F)
    for k in range(F.shape[0]):
        cf, sf, ct, st = np.cos(phi[k]), np.sin(phi[k]), np.cos(theta[k]), np.sin(theta[k])
        out[k, 0], out[k, 1], out[k, 2] = body_to_level(cf, sf, ct, st, F[k, 0], F[k, 1], F[k, 2])
    return out


@njit(cache=True)
def wrap_pi(a: float) -> float:
    """Angle in (-pi, pi]."""
    w = np.fmod(a + np.pi, 2.0 * np.pi)
    if w <= 0.0:
        w += 2.0 * np.pi
    return w - np.pi


@njit(cache=True)
def heading_error(psi: float, psi_d: float, as_flown: bool = False) -> float:
    """psi - psi_d wrapped to (-pi, pi]. ``as_flown`` reproduces Algorithm 1 / app. D:
    an error <= -pi becomes 2 pi - error (the sign error DESIGN.md lists), so it
    lands outside (-pi, pi]."""
    e = psi - psi_d
    if as_flown:
        if e > np.pi:
            return e - 2.0 * np.pi
        if e <= -np.pi:
            return 2.0 * np.pi - e
        return e
    return wrap_pi(e)


def quaternion_xyzw(phi, theta, psi) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of R_b^n = R_z(psi) R_y(theta) R_x(phi)."""
    cf, sf = np.cos(phi / 2), np.sin(phi / 2)
    ct, st = np.cos(theta / 2), np.sin(theta / 2)
    cp, sp = np.cos(psi / 2), np.sin(psi / 2)
    w = cf * ct * cp + sf * st * sp
    x = sf * ct * cp - cf * st * sp
    y = cf * st * cp + sf * ct * sp
    z = cf * ct * sp - sf * st * cp
    return np.column_stack([x, y, z, w])
