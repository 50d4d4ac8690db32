"""The DP controller of thesis 5.7 as one compiled step.

Per step: mode logic (5.7.3, Figure 5.4), reference models (5.8, low-pass knobs),
the "active" test (5.6.4) with lock-on-release of position, depth and heading,
position/attitude PID in NED through J^-1 (5.14-5.20), velocity PI with
acceleration feed-forward (5.11-5.13), force control (5.27-5.28), feedback of
damping on relative velocity and of restoring forces (5.21), all summed in the
control law 5.29:

    tau = M (a^b + J^-1 a^n + a_F) + D(nu + nu_F - nu_c)(nu + nu_F - nu_c) + g(eta)

Integral soft reset and anti-windup as app. D. Parameters and memory are one
record each (``params.CONTROL_PARAMS``, ``CONTROL_MEMORY``) so a Run is replayed
with no Python in the loop."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit
from dpreplay.control.params import AUTO_ATTITUDE_DEPTH, AUTO_DEPTH, AUTO_HEADING, DP
from dpreplay.control.reference import velocity_reference_step
from dpreplay.estimators.declare import S_D, S_DD, S_E, S_EC, S_N, S_NC, S_U, S_V
from dpreplay.model.dynamics import damping, restoring
from dpreplay.model.kinematics import heading_error, to_level, to_ned
from dpreplay.model.thrusters import map_freq

#: the controller's memory between cycles: the reference models' states per channel, the low-passed roll
#: and pitch knobs, the setpoints and whether each DOF is locked (1 or 0: numba has no bool subarrays), the
#: integrators, and the setpoints given for the first lock of each DOF (``fixed``; NaN: where the vehicle is)
CONTROL_MEMORY = np.dtype([
    ("ref_x", "f8", (4,)), ("ref_v", "f8", (4,)), ("knob", "f8", (2,)), ("eta_d", "f8", (6,)), ("locked", "u1", (6,)),
    ("I_eta", "f8", (6,)), ("I_nu", "f8", (6,)), ("mode_prev", "i8"), ("started", "?"), ("fixed", "f8", (6,))],
    align=True)
# per-step diagnostics layout
D_MODE, D_ETA_D, D_NU_D, D_ACTIVE = 0, 1, 7, 11
N_DIAG = 15

_CH = (0, 1, 2, 5)  # reference-model channels -> body DOF (surge, sway, heave, yaw)


@njit(cache=True, inline="always")
def effective_mode(requested: int, suitable: bool) -> int:
    """DP needs a suitable DVL; without it: auto attitude and depth with force control (5.7.3)."""
    if requested == DP and not suitable:
        return AUTO_ATTITUDE_DEPTH
    return requested


@njit(cache=True, inline="always")
def _soft_reset(I, i, prm, dt, hard):
    """App. D: I -= I * 0.5 * dt, zero below 0.01 (roll and pitch as flown: zeroed at once)."""
    if hard:
        I[i] = 0.0
        return
    I[i] -= I[i] * prm.reset_rate * dt
    if abs(I[i]) < prm.reset_zero:
        I[i] = 0.0


@njit(cache=True, inline="always")
def _pi_antiwindup(I, i, P, inc, lim, as_flown):
    """P + I limited to +-lim (the anti-windup of app. D, 6.2.3); returns P + I.
    As flown: integrate, then move I so that P + I sits on the limit (I can
    then grow to lim - P). Corrected: integrate only while the output is not
    saturated in the same direction, keep |I| <= lim, and saturate the sum."""
    if as_flown:
        I[i] += inc
        if P + I[i] < -lim:
            I[i] = -lim - P
        elif P + I[i] > lim:
            I[i] = lim - P
        return P + I[i]
    trial = I[i] + inc
    if abs(P + trial) <= lim or (P + trial) * inc < 0.0:
        I[i] = trial  # conditional integration
    I[i] = min(max(I[i], -lim), lim)
    return min(max(P + I[i], -lim), lim)


@njit(cache=True)
def controller_step(cs, cp, p, dt, eta, eta_dot, nu, nu_c, suitable, raw, mode_req, tau, diag):
    """One PLC cycle. eta: estimated [N, E, D, phi, theta, psi]; eta_dot its rate;
    nu: body velocity [u, v, w, p, q, r]; nu_c: current in body axes; raw: pilot
    [u_s_d, v_s_d, D_dot_d, phi_d, theta_d, psi_dot_d]; writes tau (6) and diag.
    cs: ``CONTROL_MEMORY`` (1 element, changed in place); cp: ``params.CONTROL_PARAMS``."""
    mem, prm = cs[0], cp[0]
    as_flown = prm.as_flown
    mode = effective_mode(mode_req, suitable)
    if not mem.started:
        mem.knob[0], mem.knob[1] = raw[3], raw[4]
        mem.started = True
    # -- reference models (5.8) on the raw stick input, and the knob low-pass
    r4 = (raw[0], raw[1], raw[2], raw[5])
    active = np.zeros(4, np.bool_)
    for c in range(4):
        mem.ref_x[c], mem.ref_v[c] = velocity_reference_step(mem.ref_x[c], mem.ref_v[c], r4[c], dt, prm.omega[c],
                                                             prm.zeta[c], prm.acc[c])
        active[c] = abs(mem.ref_x[c]) > prm.v_thr[c] or abs(mem.ref_v[c]) > prm.a_thr[c]  # 5.6.4
    lp = 1.0 - np.exp(-dt / prm.knob_T)
    mem.knob[0] += lp * (raw[3] - mem.knob[0])
    mem.knob[1] += lp * (raw[4] - mem.knob[1])
    # -- which DOF the mode holds, and which the pilot is moving
    hold = np.zeros(6, np.bool_)
    hold[0] = hold[1] = mode == DP
    hold[2] = mode == AUTO_DEPTH or mode == AUTO_ATTITUDE_DEPTH or mode == DP
    hold[3] = hold[4] = mode == AUTO_ATTITUDE_DEPTH or mode == DP
    hold[5] = mode == AUTO_HEADING or mode == AUTO_ATTITUDE_DEPTH or mode == DP
    moving = np.zeros(6, np.bool_)
    moving[0] = moving[1] = active[0] or active[1]
    moving[2] = active[2]
    moving[5] = active[3]
    # -- position and attitude PID in NED (5.20), lock on release (5.25-5.26)
    a_n = np.zeros(6)
    for i in range(6):
        if hold[i] and not moving[i]:
            if i == 3 or i == 4:
                mem.eta_d[i] = mem.knob[i - 3]
            elif not mem.locked[i]:
                fixed = mem.fixed[i]
                mem.eta_d[i] = fixed if fixed == fixed else eta[i]  # lock where the stick was released
                mem.fixed[i] = np.nan  # a given setpoint holds until the pilot moves the axis
            mem.locked[i] = 1
            if i == 5:
                e = heading_error(eta[5], mem.eta_d[5], prm.wrap_as_flown)
            else:
                e = eta[i] - mem.eta_d[i]
            PI = _pi_antiwindup(mem.I_eta, i, prm.Kp_eta[i] * e, prm.Ki_eta[i] * e * dt, prm.lim_eta[i], as_flown)
            a_n[i] = -PI - prm.Kd_eta[i] * eta_dot[i]  # 5.20
        else:
            mem.locked[i] = 0
            mem.eta_d[i] = eta[i]
            _soft_reset(mem.I_eta, i, prm, dt, as_flown and (i == 3 or i == 4))
    # a = J^-1 a^n (5.18): R^T for the translation, T_Theta^-1 for the rotation
    cf, sf, ct, st, cp_, sp = np.cos(eta[3]), np.sin(eta[3]), np.cos(eta[4]), np.sin(eta[4]), np.cos(eta[5]), np.sin(eta[5])
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = cp_ * ct, -sp * cf + cp_ * st * sf, sp * sf + cp_ * cf * st
    R[1, 0], R[1, 1], R[1, 2] = sp * ct, cp_ * cf + sf * st * sp, -cp_ * sf + st * sp * cf
    R[2, 0], R[2, 1], R[2, 2] = -st, ct * sf, ct * cf
    a_J = np.zeros(6)
    for i in range(3):
        a_J[i] = R[0, i] * a_n[0] + R[1, i] * a_n[1] + R[2, i] * a_n[2]
    a_J[3] = a_n[3] - st * a_n[5]
    a_J[4] = cf * a_n[4] + ct * sf * a_n[5]
    a_J[5] = -sf * a_n[4] + ct * cf * a_n[5]
    # -- desired body velocity and acceleration from the body-seabed reference (Table 8)
    nu_d = np.zeros(6)
    nu_dd = np.zeros(6)
    # level frame -> body: (R_y(theta) R_x(phi))^T
    for i in range(3):
        Ry0, Ry1, Ry2 = (ct, 0.0, -st) if i == 0 else ((st * sf, cf, ct * sf) if i == 1 else (st * cf, -sf, ct * cf))
        nu_d[i] = Ry0 * mem.ref_x[0] + Ry1 * mem.ref_x[1] + Ry2 * mem.ref_x[2]
        nu_dd[i] = Ry0 * mem.ref_v[0] + Ry1 * mem.ref_v[1] + Ry2 * mem.ref_v[2]
    nu_d[5] = mem.ref_x[3] * ct * cf
    nu_dd[5] = mem.ref_v[3] * ct * cf
    # -- velocity PI with feed-forward (5.13) on the DOF the pilot moves and can be measured
    velctl = np.zeros(6, np.bool_)
    velctl[0] = velctl[1] = mode == DP and moving[0]
    velctl[2] = hold[2] and moving[2]
    velctl[5] = hold[5] and moving[5]
    forced = np.zeros(6, np.bool_)  # force control (5.27-5.28): no measurement, no hold
    forced[0] = forced[1] = mode != DP
    forced[2] = not hold[2]
    forced[5] = not hold[5]
    a_b = np.zeros(6)
    a_F = np.zeros(6)
    nu_fb = np.zeros(6)
    for j in range(6):
        if velctl[j]:
            e = nu[j] - nu_d[j]
            PI = _pi_antiwindup(mem.I_nu, j, prm.Kp_nu[j] * e, prm.Ki_nu[j] * e * dt, prm.lim_nu[j], as_flown)
            a_b[j] = nu_dd[j] - PI  # 5.13
        else:
            _soft_reset(mem.I_nu, j, prm, dt, False)
        if forced[j]:
            a_F[j] = nu_dd[j]
            nu_fb[j] = nu_d[j]  # nu_F, with the unmeasured nu set to zero (5.7.5)
        else:
            nu_fb[j] = nu[j]
        if j < 3 and prm.use_current:
            nu_fb[j] -= nu_c[j]  # damping on the velocity relative to the water (5.21)
    # -- the control law 5.29
    d = damping(nu_fb, p)
    g = restoring(eta, p)
    if not as_flown and not hold[3]:
        g[3] = 0.0  # corrected: a free roll/pitch keeps its natural righting moment
        g[4] = 0.0
    M = p[0].M
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += M[i, k] * (a_b[k] + a_J[k] + a_F[k])
        tau[i] = s + d[i] + g[i]
    mem.mode_prev = mode
    diag[D_MODE] = mode
    for i in range(6):
        diag[D_ETA_D + i] = mem.eta_d[i]
    for c in range(4):
        diag[D_NU_D + c] = mem.ref_x[c]
        diag[D_ACTIVE + c] = 1.0 if active[c] else 0.0


@njit(cache=True, inline="always")
def allocate_step(tau, Tp, T, tau_max, map_kind, map_a, map_b, tab_F, tab_f, tab_n, u, freq, achieved):
    """tau_u = T^+ tau (3.34), infinity-norm scaling (3.36) against each thruster's
    limit ``tau_max[i]``, each thruster's map (3.37; ``thrusters.map_args``).
    Returns the scale factor (1 when feasible)."""
    r = u.shape[0]
    ratio = 0.0  # the largest |u_i| / tau_max_i
    for i in range(r):
        s = 0.0
        for k in range(6):
            s += Tp[i, k] * tau[k]
        u[i] = s
        ratio = max(ratio, abs(s) / tau_max[i])
    scale = 1.0 / ratio if ratio > 1.0 else 1.0  # eq. 3.36
    for i in range(r):
        u[i] *= scale
        n = tab_n[i]
        freq[i] = map_freq(u[i], map_kind[i], map_a[i], map_b[i], tab_F[i, :n], tab_f[i, :n])  # eq. 3.37
    for k in range(6):
        s = 0.0
        for i in range(r):
            s += T[k, i] * u[i]
        achieved[k] = s
    return scale


@njit(cache=True)
def run_controller(t, eta, eta_dot, nu, nu_c, suitable, raw, mode_req, cp, p, Tp, T, tau_max, map_kind, map_a, map_b,
                   tab_F, tab_f, tab_n, cs0):
    """The controller and allocation over a whole log (what the PLC would have computed)."""
    n = t.shape[0]
    r = T.shape[1]
    TAU, ACH = np.zeros((n, 6)), np.zeros((n, 6))
    U, FREQ = np.zeros((n, r)), np.zeros((n, r))
    DIAG = np.zeros((n, N_DIAG))
    SCALE = np.ones(n)
    cs = cs0.copy()
    tau = np.zeros(6)
    for k in range(n):
        dt = t[k] - t[k - 1] if k > 0 else 0.0
        if not dt > 0.0:
            dt = 0.0
        controller_step(cs, cp, p, dt, eta[k], eta_dot[k], nu[k], nu_c[k], suitable[k], raw[k], mode_req[k], tau, DIAG[k])
        TAU[k] = tau
        SCALE[k] = allocate_step(tau, Tp, T, tau_max, map_kind, map_a, map_b, tab_F, tab_f, tab_n, U[k], FREQ[k], ACH[k])
    return TAU, U, FREQ, ACH, SCALE, DIAG


@njit(cache=True, inline="always")
def controller_inputs(xh, xv, phi, theta, psi, pqr, eta, eta_dot, nu, nu_c):
    """Table 7 from the estimates: xh = [N, u_s, E, v_s, N_c, E_c, b_X, b_Y],
    xv = [D, D_dot, A, b_Z], attitude and body rates from the AHRS."""
    c, s = np.cos(psi), np.sin(psi)
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    eta[0], eta[1], eta[2], eta[3], eta[4], eta[5] = xh[S_N], xh[S_E], xv[S_D], phi, theta, psi
    eta_dot[0], eta_dot[1] = to_ned(c, s, xh[S_U], xh[S_V])  # 6.1
    eta_dot[2] = xv[S_DD]
    tt = st / ct
    eta_dot[3] = pqr[0] + sf * tt * pqr[1] + cf * tt * pqr[2]  # T_Theta (5.1)
    eta_dot[4] = cf * pqr[1] - sf * pqr[2]
    eta_dot[5] = (sf * pqr[1] + cf * pqr[2]) / ct
    uc, vc = to_level(c, s, xh[S_NC], xh[S_EC])
    for i, (a, b, d) in enumerate(((xh[S_U], xh[S_V], xv[S_DD]), (uc, vc, 0.0))):
        out = nu if i == 0 else nu_c
        out[0] = ct * a - st * d  # (R_y(theta) R_x(phi))^T [level frame]
        out[1] = st * sf * a + cf * b + ct * sf * d
        out[2] = st * cf * a - sf * b + ct * cf * d
    nu[3], nu[4], nu[5] = pqr[0], pqr[1], pqr[2]
    nu_c[3] = nu_c[4] = nu_c[5] = 0.0


@njit(cache=True)
def controller_inputs_log(XH, XV, phi, theta, psi, pqr):
    n = XH.shape[0]
    eta, eta_dot, nu, nu_c = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
    for k in range(n):
        controller_inputs(XH[k], XV[k], phi[k], theta[k], psi[k], pqr[k], eta[k], eta_dot[k], nu[k], nu_c[k])
    return eta, eta_dot, nu, nu_c


def initial_memory(cfg) -> np.ndarray:
    """Controller memory at the start, with the configured setpoints
    (``--set control.setpoint_N=...``) waiting for the first lock."""
    cs = np.zeros(1, CONTROL_MEMORY).view(np.recarray)  # by name in plain numpy (no JIT) too
    cs[0]["fixed"] = (cfg.setpoint_N, cfg.setpoint_E, cfg.setpoint_D, np.nan, np.nan, np.radians(cfg.setpoint_psi_deg))
    return cs
