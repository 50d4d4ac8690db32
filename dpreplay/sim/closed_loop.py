"""Closed-loop simulation of the sea trials (thesis ch. 8): plant + TOGSNAV sensor
models + the DVL logic + both EKFs + the DP controller + thrust allocation, all in
one compiled loop. The plant runs at 50 Hz, the DP cycle at the log rate."""

from __future__ import annotations

import numpy as np
from numba import njit

from dpreplay.control.controller import N_DIAG, allocate_step, controller_inputs, controller_step
from dpreplay.estimators.ekf import (H_GROUPS, NX_H, NX_V, NZ_H, NZ_V, V_GROUPS, H_horizontal, H_vertical,
                                     horizontal_predict, update, vertical_predict, workspace)
from dpreplay.estimators.lock import DEAD_RECKONING, LOCKED, dvl_step, lock_memory
from dpreplay.model.dynamics import rk4_step

# measurement columns (SI) of the in-loop sensors
M_PSI, M_PHI, M_THETA, M_P, M_Q, M_R, M_DEPTH, M_UBT, M_VBT, M_UWT, M_VWT, M_ALT = range(12)
N_MEAS = 12
QUANT = np.array([np.radians(0.01), np.radians(0.01), np.radians(0.01), 5e-4, 5e-4, 5e-4, 1e-3, 0.01, 0.01, 0.01, 0.01,
                  0.01])  # the decimals of the $IKM1 string (gyro: 1e-5 rad/sample at 50 Hz)


@njit(cache=True, inline="always")
def _q(v, res):
    return np.round(v / res) * res


@njit(cache=True)
def closed_loop(x0, sub, dt_sim, current, ext, wave, raw, mode_req, lost, noise, seabed, alt_lim,
                p_plant, p_ctrl, cp, cs0, hprm, hq, hr, hP0, wt_on, vprm, vq, vr, vP0, tau_on, h_max, lockp,
                Tp, T, tau_max, map_kind, map_a, map_b, tab_F, tab_f, thrust_gain):
    """Simulate n = raw.shape[0] DP cycles of ``sub`` plant steps each.

    current, ext: (n * sub, 3) and (n * sub, 6) per plant step; wave = [A_Z, A_K, A_M,
    omega, k]: first-order wave forces attenuated with depth as exp(-k D);
    thrust_gain: the true thrust per commanded thrust of each thruster (1 = the map is right)."""
    n = raw.shape[0]
    h = dt_sim * sub
    X = np.zeros((n, 12))
    NUD = np.zeros((n, 6))
    MEAS = np.full((n, N_MEAS), np.nan)
    LOCK = np.zeros(n, np.bool_)
    XH, XV = np.zeros((n, NX_H)), np.zeros((n, NX_V))
    STATE = np.zeros(n, np.int8)
    TAU, ACH = np.zeros((n, 6)), np.zeros((n, 6))
    U, FREQ = np.zeros((n, T.shape[1])), np.zeros((n, T.shape[1]))
    DIAG = np.zeros((n, N_DIAG))
    x = x0.copy()
    xh, Ph = np.zeros(NX_H), hP0.copy()
    xv, Pv = np.zeros(NX_V), vP0.copy()
    wsh, wsv = workspace(NX_H, NZ_H), workspace(NX_V, NZ_V)
    H_vertical(wsv[1])
    gh, gv = H_GROUPS.copy(), V_GROUPS.copy()
    innov_h, S_h, nis_h = np.zeros(NZ_H), np.zeros(NZ_H), np.zeros(2)
    innov_v, S_v, nis_v = np.zeros(NZ_V), np.zeros(NZ_V), np.zeros(2)
    mem = lock_memory(int(lockp[3]))
    cs = cs0.copy()
    tau, u, freq, ach = np.zeros(6), np.zeros(T.shape[1]), np.zeros(T.shape[1]), np.zeros(6)
    eta, eta_dot, nu, nu_c = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6)
    zh, zokh = np.zeros(NZ_H), np.zeros(NZ_H, np.bool_)
    zv, zokv = np.zeros(NZ_V), np.zeros(NZ_V, np.bool_)
    pqr = np.zeros(3)
    ll = np.zeros(1)
    applied = np.zeros(6)
    psi_prev = 0.0
    for k in range(n):
        t = k * h
        X[k] = x
        # ---- sensors (what the TOGSNAV prints, quantised to the string's decimals)
        c, s = np.cos(x[5]), np.sin(x[5])
        cf, sf, ct, st = np.cos(x[3]), np.sin(x[3]), np.cos(x[4]), np.sin(x[4])
        # body velocity -> NED (first two rows of R_b^n) -> body-seabed frame
        Nd = c * ct * x[6] + (-s * cf + c * st * sf) * x[7] + (s * sf + c * cf * st) * x[8]
        Ed = s * ct * x[6] + (c * cf + sf * st * s) * x[7] + (-c * sf + st * s * cf) * x[8]
        us, vs = c * Nd + s * Ed, -s * Nd + c * Ed
        cur = current[k * sub]
        ucs, vcs = c * cur[0] + s * cur[1], -s * cur[0] + c * cur[1]
        alt = seabed - x[2]
        m = MEAS[k]
        m[M_PSI] = np.mod(_q(x[5] + noise[k, M_PSI], QUANT[M_PSI]), 2 * np.pi)
        m[M_PHI] = _q(x[3] + noise[k, M_PHI], QUANT[M_PHI])
        m[M_THETA] = _q(x[4] + noise[k, M_THETA], QUANT[M_THETA])
        for i in range(3):
            m[M_P + i] = _q(x[9 + i] + noise[k, M_P + i], QUANT[M_P + i])
        m[M_DEPTH] = _q(x[2] + noise[k, M_DEPTH], QUANT[M_DEPTH])
        bottom = (not lost[k]) and alt_lim[0] <= alt <= alt_lim[1]
        LOCK[k] = bottom
        if bottom:
            m[M_UBT] = _q(us + noise[k, M_UBT], QUANT[M_UBT])
            m[M_VBT] = _q(vs + noise[k, M_VBT], QUANT[M_VBT])
            m[M_ALT] = _q(alt + noise[k, M_ALT], QUANT[M_ALT])
        m[M_UWT] = _q(us - ucs + noise[k, M_UWT], QUANT[M_UWT])
        m[M_VWT] = _q(vs - vcs + noise[k, M_VWT], QUANT[M_VWT])
        # ---- DVL logic and the two EKF updates (Table 5)
        st_k = dvl_step(mem, t, bottom, lockp[0], lockp[1], lockp[2], int(lockp[3]))
        STATE[k] = st_k
        zh[0], zh[1], zh[2], zh[3] = m[M_UBT], m[M_VBT], m[M_UWT], m[M_VWT]
        zokh[0] = zokh[1] = bottom
        zokh[2] = zokh[3] = wt_on
        for j in range(NZ_H):
            if not zokh[j]:
                zh[j] = 0.0
        H_horizontal(m[M_PSI], wsh[1])
        update(xh, Ph, zh, zokh, wsh[1], hr, gh, wsh, innov_h, S_h, nis_h, ll)
        zv[0], zv[1] = m[M_DEPTH], m[M_ALT] if bottom else 0.0
        zokv[0], zokv[1] = True, bottom
        if k == 0:
            xv[0] = m[M_DEPTH]
            xv[2] = m[M_ALT] if bottom else 0.0
            psi_prev = m[M_PSI]
        update(xv, Pv, zv, zokv, wsv[1], vr, gv, wsv, innov_v, S_v, nis_v, ll)
        XH[k], XV[k] = xh, xv
        # ---- the DP controller and the allocation
        pqr[0], pqr[1], pqr[2] = m[M_P], m[M_Q], m[M_R]
        controller_inputs(xh, xv, m[M_PHI], m[M_THETA], m[M_PSI], pqr, eta, eta_dot, nu, nu_c)
        suitable = st_k == LOCKED or st_k == DEAD_RECKONING
        controller_step(cs, cp, p_ctrl, h if k > 0 else 0.0, eta, eta_dot, nu, nu_c, suitable, raw[k], mode_req[k],
                        tau, DIAG[k])
        TAU[k] = tau
        allocate_step(tau, Tp, T, tau_max, map_kind, map_a, map_b, tab_F, tab_f, u, freq, ach)
        U[k], FREQ[k], ACH[k] = u, freq, ach
        # the thrust the water really gives (thruster-map error), through T (3.32)
        for i in range(6):
            sacc = 0.0
            for j in range(u.shape[0]):
                sacc += T[i, j] * u[j] * thrust_gain[j]
            applied[i] = sacc
        # ---- estimator propagation with the commanded force (corrected: tau known)
        dpsi = np.mod(m[M_PSI] - psi_prev + np.pi, 2 * np.pi) - np.pi
        r_est = dpsi / h if k > 0 else 0.0
        psi_prev = m[M_PSI]
        horizontal_predict(xh, Ph, m[M_PSI], r_est, tau[0] * tau_on, tau[1] * tau_on, h, hprm, hq, h_max, wsh, False)
        vertical_predict(xv, Pv, tau[2] * tau_on, h, vprm, vq, h_max, wsv, False)
        # ---- plant
        for j in range(sub):
            kk = k * sub + j
            att = np.exp(-wave[4] * max(x[2], 0.0))
            ph = wave[3] * kk * dt_sim
            f = applied + ext[kk]
            f[2] += wave[0] * att * np.sin(ph)
            f[3] += wave[1] * att * np.sin(ph + 0.7)
            f[4] += wave[2] * att * np.cos(ph)
            x = rk4_step(x, current[kk], f, p_plant, dt_sim)
        NUD[k] = (x[6:] - X[k, 6:]) / h
    return X, NUD, MEAS, LOCK, XH, XV, STATE, TAU, U, FREQ, ACH, DIAG
