"""RDI velocity coordinate systems and the rotations between them (pure numpy).

Teledyne RDI, "ADCP Coordinate Transformation: Formulas and Calculations":

- **beam**: the radial velocity along each of the four Janus beams;
- **instrument** (X, Y, Z): fixed to the transducer head, Y towards beam 3;
  from beam velocities b1..b4 with the beam angle theta and c = +1 convex /
  -1 concave head::

      a = 1 / (2 sin theta),  b = 1 / (4 cos theta),  d = a / sqrt(2)
      X = c a (b1 - b2),  Y = c a (b4 - b3),  Z = b (b1 + b2 + b3 + b4)
      e = d (b1 + b2 - b3 - b4)                       (the error velocity)

  With one beam bad RDI forms a 3-beam solution: the missing beam is the one
  that makes e = 0, and there is no error velocity.
- **ship** (starboard, forward, up): instrument coordinates rotated about Z by
  the heading alignment EA, the clockwise angle from the ship's forward axis
  to beam 3 (an up-looking head is turned over: X and Z change sign);
- **earth** (East, North, Up).

RDI reports the velocity of the bottom (or of the water layer) relative to the
instrument; the vehicle's velocity over the bottom (or through the water) is its
negative. dpreplay's vehicle frame is x forward, y starboard, z down, and the
estimators want the body-seabed frame of thesis 3.1 (horizontal, x along the
heading): ship-frame velocities are levelled with the ensemble's pitch and
roll, earth-frame velocities are rotated by the heading (eq. 3.9)."""

from __future__ import annotations

import numpy as np


def beam_to_instrument(b: np.ndarray, beam_angle_deg, convex) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """b: (n, 4) beam velocities (NaN where bad); beam_angle_deg, convex: scalars or (n,).

    Returns (xyz (n, 3), e (n,), beams_used (n,)): four-beam solutions with their
    error velocity, three-beam solutions (e NaN) where exactly one beam is bad,
    NaN where two or more are."""
    b = np.asarray(b, float)
    th = np.radians(np.asarray(beam_angle_deg, float))
    c = np.where(np.asarray(convex, bool), 1.0, -1.0)
    a = 1.0 / (2.0 * np.sin(th))
    bb = 1.0 / (4.0 * np.cos(th))
    d = a / np.sqrt(2.0)
    bad = ~np.isfinite(b)
    nbad = bad.sum(axis=1)
    full = b.copy()
    one = nbad == 1
    # 3-beam solution: e = d (b1 + b2 - b3 - b4) = 0 gives the missing beam
    sgn = np.array([1.0, 1.0, -1.0, -1.0])
    known = np.where(bad, 0.0, b * sgn)
    missing = -known.sum(axis=1)  # = sgn_k * b_k for the missing k
    for k in range(4):
        m = one & bad[:, k]
        full[m, k] = missing[m] * sgn[k]
    X = c * a * (full[:, 0] - full[:, 1])
    Y = c * a * (full[:, 3] - full[:, 2])
    Z = bb * full.sum(axis=1)
    e = d * (full[:, 0] + full[:, 1] - full[:, 2] - full[:, 3])
    ok = nbad <= 1
    xyz = np.where(ok[:, None], np.column_stack([X, Y, Z]), np.nan)
    e = np.where(nbad == 0, e, np.nan)
    return xyz, e, np.where(ok, 4 - nbad, 0)


def instrument_to_ship(xyz: np.ndarray, ea_deg, up) -> np.ndarray:
    """Rotate by the heading alignment EA (clockwise from the ship's forward axis
    to beam 3); an up-looking head first turned over (X, Z -> -X, -Z)."""
    xyz = np.asarray(xyz, float)
    flip = np.where(np.asarray(up, bool), -1.0, 1.0)
    X, Y, Z = xyz[:, 0] * flip, xyz[:, 1], xyz[:, 2] * flip
    a = np.radians(np.asarray(ea_deg, float))
    ca, sa = np.cos(a), np.sin(a)
    return np.column_stack([X * ca + Y * sa, Y * ca - X * sa, Z])


def ship_to_body_seabed(ship: np.ndarray, phi, theta, mounting_yaw_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ship-frame velocity of the bottom (starboard, forward, up) -> the vehicle's
    velocity (u_s, v_s, w) in the body-seabed frame.

    The DVL's forward axis sits ``mounting_yaw_deg`` clockwise from the vehicle's
    x axis (the rig file); the body velocity [u, v, w] (x fwd, y stbd, z down) is
    levelled with roll phi and pitch theta: [u_s, v_s, w_n] = R_y(theta) R_x(phi) [u, v, w]."""
    ship = np.asarray(ship, float)
    fwd, stbd, up = -ship[:, 1], -ship[:, 0], -ship[:, 2]  # the vehicle's velocity is minus the bottom's
    m = np.radians(mounting_yaw_deg)
    u = fwd * np.cos(m) - stbd * np.sin(m)
    v = fwd * np.sin(m) + stbd * np.cos(m)
    w = -up
    phi = np.nan_to_num(np.asarray(phi, float) * np.ones(len(u)))
    theta = np.nan_to_num(np.asarray(theta, float) * np.ones(len(u)))
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    # R_y(theta) R_x(phi) applied to [u, v, w] (the first rows of R_b^n without R_z, eq. 3.2)
    us = ct * u + st * sf * v + st * cf * w
    vs = cf * v - sf * w
    wn = -st * u + ct * sf * v + ct * cf * w
    return us, vs, wn


def earth_to_body_seabed(enu: np.ndarray, psi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Earth-frame velocity of the bottom (East, North, Up) -> the vehicle's
    (u_s, v_s, w) in the body-seabed frame: [u_s, v_s] = R_z(psi)^T [N_dot, E_dot] (3.9)."""
    enu = np.asarray(enu, float)
    E, N, U = -enu[:, 0], -enu[:, 1], -enu[:, 2]
    c, s = np.cos(psi), np.sin(psi)
    return c * N + s * E, -s * N + c * E, -U
