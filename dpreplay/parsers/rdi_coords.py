"""RDI velocity coordinate systems and the rotations between them (pure numpy).

Teledyne RDI, "ADCP Coordinate Transformation: Formulas and Calculations"
(January 2008; cited below as *the booklet*):

- **beam**: the radial velocity along each of the four Janus beams;
- **instrument** (X, Y, Z): fixed to the transducer head, Y towards beam 3,
  X towards beam 1, Z up out of a down-looking head; from beam velocities
  b1..b4 with the beam angle theta and c = +1 convex / -1 concave (the booklet's
  beam matrix)::

      a = 1 / (2 sin theta),  b = 1 / (4 cos theta),  d = a / sqrt(2)
      X = c a (b1 - b2),  Y = c a (b4 - b3),  Z = b (b1 + b2 + b3 + b4)
      e = d (b1 + b2 - b3 - b4)                       (the error velocity)

  With one beam bad and 3-beam solutions allowed (EX bit 1), the missing beam
  is the one that makes e = 0 and there is no error velocity (the booklet's
  3-beam solution); any
  one of the four may be the missing one. Two bad beams: no solution.
- **ship** (starboard, forward, up): instrument coordinates rotated about Z by
  the heading alignment EA, the clockwise angle from the ship's forward axis
  to beam 3 (an up-looking head is turned over first: X and Z change sign,
  the booklet's "add 180 degrees to the roll"); levelled by pitch and roll
  when EX bit 2 (tilts) is set;
- **earth** (East, North, Up): M = H P R applied to the ship frame (booklet 5.6
  eq. 17), with H the heading, P the pitch and R the roll; with the internal
  tilt sensor (EZ pitch source) P is the gimbal pitch
  ``arctan(tan(Tilt1) cos(Tilt2))`` (eq. 18); without EX tilts, P = R = 0.

RDI's M is exactly the SNAME zyx rotation R_z(H) R_y(P) R_x(R) once its axes
are renamed (X, Y, Z) = (y, x, -z) and (E, N, U) = (E, N, -D): RDI's
pitch is bow up positive, its roll starboard down positive, as thesis 3.1's
theta and phi (``test_rdi_matrix_is_the_sname_zyx_rotation``).

RDI reports the velocity of the bottom (or of the water layer) relative to the
instrument; the vehicle's velocity is its negative. dpreplay brings every frame
to the DVL's velocity in NED (``dvl_ned``), then to the vehicle origin (the
rig's mounting rotation and lever arm, ``lever_arm_velocity``) and into the
body-seabed frame of thesis 3.1 (horizontal, x along the vehicle's heading,
eq. 3.9)."""

from __future__ import annotations

import numpy as np

RDI_TO_BODY = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # (stbd, fwd, up) <-> (fwd, stbd, down)
ENU_TO_NED = RDI_TO_BODY  # (E, N, U) <-> (N, E, D): the same swap, its own inverse


def beam_to_instrument(b: np.ndarray, beam_angle_deg, convex, three_beam=True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """b: (n, 4) beam velocities (NaN where bad); beam_angle_deg, convex,
    three_beam (EX bit 1): scalars or (n,).

    Returns (xyz (n, 3), e (n,), beams_used (n,)): four-beam solutions with their
    error velocity, three-beam solutions (e NaN) where exactly one beam is bad and
    they are allowed, NaN otherwise."""
    b = np.asarray(b, float)
    th = np.radians(np.asarray(beam_angle_deg, float))
    c = np.where(np.asarray(convex, bool), 1.0, -1.0)
    a = 1.0 / (2.0 * np.sin(th))
    bb = 1.0 / (4.0 * np.cos(th))
    d = a / np.sqrt(2.0)
    bad = ~np.isfinite(b)
    nbad = bad.sum(axis=1)
    full = b.copy()
    one = (nbad == 1) & np.broadcast_to(np.asarray(three_beam, bool), nbad.shape)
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
    ok = (nbad == 0) | one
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


def gimbal_pitch(tilt1, tilt2):
    """The Euler pitch from an internal tilt sensor's Tilt1 (pitch) and Tilt2 (roll),
    radians: P = arctan(tan(Tilt1) cos(Tilt2)) (booklet 5.6 eq. 18)."""
    return np.arctan(np.tan(tilt1) * np.cos(tilt2))


def rot_zyx(phi, theta, psi) -> np.ndarray:
    """(n, 3, 3) R_z(psi) R_y(theta) R_x(phi): body -> NED (thesis eq. 3.2)."""
    phi, theta, psi = np.broadcast_arrays(*(np.asarray(a, float) for a in (phi, theta, psi)))
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    R = np.empty(phi.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -st, ct * sf, ct * cf
    return R


def euler_zyx(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(phi, theta, psi) of (n, 3, 3) body -> NED rotations (psi in [0, 2 pi))."""
    phi = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    theta = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    psi = np.mod(np.arctan2(R[..., 1, 0], R[..., 0, 0]), 2 * np.pi)
    return phi, theta, psi


def apply(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row by row R[i] @ v[i] (R (n, 3, 3) or (3, 3), v (n, 3))."""
    return np.einsum("...ij,...j->...i", R, v)


def dvl_ned(frame: str, vel: np.ndarray, R_nd: np.ndarray, psi_d, tilts_used: bool) -> np.ndarray:
    """The DVL's own velocity in NED (n, 3) from the bottom's velocity ``vel`` (n, 3)
    as the instrument wrote it.

    ``frame``: "ship" (starboard, forward, up; beam and instrument velocities are
    brought there first) or "earth" (East, North, Up); ``R_nd``: the DVL ship
    frame's attitude (n, 3, 3) from the ensemble's heading, pitch and roll;
    ``psi_d``: that heading; ``tilts_used``: EX bit 2, whether the instrument
    levelled the velocity itself.

    - ship, levelled by the instrument: only the heading turns it to NED;
    - ship, not levelled: the attitude levels it (booklet eq. 17);
    - earth with tilts: taken as it is;
    - earth without tilts: the instrument turned it by the heading only, so it is
      turned back to the ship frame and levelled."""
    v = -np.asarray(vel, float)  # the vehicle's velocity is minus the bottom's
    if frame == "earth":
        ned = v @ ENU_TO_NED.T
        if tilts_used:
            return ned
        v_d = apply(np.swapaxes(rot_zyx(0.0, 0.0, psi_d), -1, -2), ned)
        return apply(R_nd, v_d)
    v_d = v @ RDI_TO_BODY.T  # (fwd, stbd, down) of the DVL's ship frame
    if tilts_used:
        return apply(rot_zyx(0.0, 0.0, psi_d), v_d)
    return apply(R_nd, v_d)


def body_rates(t, phi, theta, psi) -> np.ndarray:
    """(n, 3) body rates [p, q, r] from an attitude series by central differences:
    omega = T(Theta)^-1 Theta_dot (the Euler-angle rate transformation, Fossen
    2011 ch. 2, inverted); 0 where the
    series has fewer than two samples."""
    t = np.asarray(t, float)
    n = len(t)
    if n < 2:
        return np.zeros((n, 3))
    ang = np.column_stack([np.unwrap(np.nan_to_num(a)) for a in (phi, theta, psi)])
    dt = np.gradient(t)
    rate = np.gradient(ang, axis=0) / np.where(dt > 0, dt, np.inf)[:, None]
    f, th = ang[:, 0], ang[:, 1]
    fd, td, pd_ = rate.T
    p = fd - np.sin(th) * pd_
    q = np.cos(f) * td + np.sin(f) * np.cos(th) * pd_
    r = -np.sin(f) * td + np.cos(f) * np.cos(th) * pd_
    return np.column_stack([p, q, r])


def lever_arm_velocity(omega: np.ndarray, r_dvl) -> np.ndarray:
    """omega x r: the DVL's velocity relative to the vehicle origin, body frame
    (rigid-body kinematics): v_dvl = v_origin + omega x r."""
    return np.cross(np.asarray(omega, float), np.asarray(r_dvl, float))


def body_seabed(v_ned: np.ndarray, psi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NED velocity -> (u_s, v_s, w) of the body-seabed frame: R_z(psi)^T v (eq. 3.9)."""
    v = np.asarray(v_ned, float)
    c, s = np.cos(psi), np.sin(psi)
    return c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]
