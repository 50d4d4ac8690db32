"""Closed-loop simulation of the sea trials (thesis ch. 8): plant + TOGSNAV sensor
models + the DVL logic + both EKFs + the DP controller + thrust allocation, all in
one compiled loop. The plant runs at 50 Hz, the DP cycle at the log rate."""

from __future__ import annotations

import numpy as np

from collections import namedtuple

from dpreplay._jit import njit
from dpreplay.control.controller import N_DIAG, allocate_step, controller_inputs, controller_step
from dpreplay.estimators.ekf import (NX_H, NX_V, NZ_H, NZ_V, horizontal_step, measurements_h, measurements_v, new_memory,
                                     new_state_h, new_state_v, vertical_step)
from dpreplay.estimators.lock import DEAD_RECKONING, LOCKED, dvl_step, lock_memory
from dpreplay.model.dynamics import rk4_step
from dpreplay.model.kinematics import body_to_level, to_level

#: what a closed-loop run gives, per plant step (X: plant state [eta, nu], NUD: nu_dot, LOCK: bottom lock)
#: and per DP cycle (MEAS: sensor readings, XH, XV: the filters' states, STATE: DVL logic, TAU, U, FREQ, ACH:
#: the command, thrust, frequency and achieved force, DIAG: mode and setpoints, ``controller.N_DIAG``)
LoopOutput = namedtuple("LoopOutput", ["X", "NUD", "MEAS", "LOCK", "XH", "XV", "STATE", "TAU", "U", "FREQ", "ACH", "DIAG"])
#: and the commanded force is used, and turned from the body to the level frame (corrected)
EstimatorSetup = namedtuple("EstimatorSetup", ["hm", "ho", "vm", "vo", "lock", "wt_on", "tau_on", "tau_level"])

# measurement columns (SI) of the in-loop sensors
M_PSI, M_PHI, M_THETA, M_P, M_Q, M_R, M_DEPTH, M_UBT, M_VBT, M_UWT, M_VWT, M_ALT = range(12)
N_MEAS = 12
QUANT = np.array([np.radians(0.01), np.radians(0.01), np.radians(0.01), 5e-4, 5e-4, 5e-4, 1e-3, 0.01, 0.01, 0.01, 0.01,
                  0.01])  # the decimals of the $IKM1 string (gyro: 1e-5 rad/sample at 50 Hz)


@njit(cache=True, inline="always")
def _q(v, res):
    return np.round(v / res) * res


@njit(cache=True, nogil=True)  # whatif flies its draws side by side in threads
def closed_loop(x0, sub, dt_sim, current, ext, wave, raw, mode_req, lost, noise, seabed, alt_lim,
                p_plant, p_ctrl, cp, cs0, est, al, thrust_gain):
    """Simulate n = raw.shape[0] DP cycles of ``sub`` plant steps each.

    current, ext: (n * sub, 3) and (n * sub, 6) per plant step; seabed: (n,) its depth; wave = [A_Z, A_K, A_M,
    omega, k]: first-order wave forces attenuated with depth as exp(-k D); est: an
    ``EstimatorSetup``; al: an ``AllocSetup``; thrust_gain: the true thrust per
    commanded thrust of each thruster (1 = the map is right). The estimators run
    through the same step functions as ``replay``."""
    n = raw.shape[0]
    h = dt_sim * sub
    r = al.T.shape[1]
    X = np.zeros((n, 12))
    NUD = np.zeros((n, 6))
    MEAS = np.full((n, N_MEAS), np.nan)
    LOCK = np.zeros(n, np.bool_)
    XH, XV = np.zeros((n, NX_H)), np.zeros((n, NX_V))
    STATE = np.zeros(n, np.int8)
    TAU, ACH = np.zeros((n, 6)), np.zeros((n, 6))
    U, FREQ = np.zeros((n, r)), np.zeros((n, r))
    DIAG = np.zeros((n, N_DIAG))
    x = x0.copy()
    xh, Ph, wsh, rowh = new_state_h(est.ho[0].P0)
    xv, Pv, wsv, rowv = new_state_v(est.vo[0].P0)
    memh, memv = new_memory(), new_memory()
    mem = lock_memory()
    lk = est.lock
    cs = cs0.copy()
    tau, u, freq, ach = np.zeros(6), np.zeros(r), np.zeros(r), np.zeros(6)
    tau_prev = np.zeros(6)
    eta, eta_dot, nu, nu_c = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6)
    zh, zokh = np.zeros(NZ_H), np.zeros(NZ_H, np.bool_)
    zv, zokv = np.zeros(NZ_V), np.zeros(NZ_V, np.bool_)
    pqr = np.zeros(3)
    applied = np.zeros(6)
    for k in range(n):
        t = k * h
        X[k] = x
        # ---- sensors (what the TOGSNAV prints, quantised to the string's decimals)
        c, s = np.cos(x[5]), np.sin(x[5])
        cf, sf, ct, st = np.cos(x[3]), np.sin(x[3]), np.cos(x[4]), np.sin(x[4])
        # body velocity -> NED (first two rows of R_b^n) -> body-seabed frame
        Nd = c * ct * x[6] + (-s * cf + c * st * sf) * x[7] + (s * sf + c * cf * st) * x[8]
        Ed = s * ct * x[6] + (c * cf + sf * st * s) * x[7] + (-c * sf + st * s * cf) * x[8]
        us, vs = to_level(c, s, Nd, Ed)
        cur = current[k * sub]
        ucs, vcs = c * cur[0] + s * cur[1], -s * cur[0] + c * cur[1]
        alt = seabed[k] - x[2]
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
        m[M_UWT] = _q(us - ucs + noise[k, M_UWT], QUANT[M_UWT])  # through the water, body-seabed frame
        m[M_VWT] = _q(vs - vcs + noise[k, M_VWT], QUANT[M_VWT])
        # ---- DVL logic and the two EKF steps (Table 5), the force of the last cycle held
        st_k = dvl_step(mem, t, bottom, lk.uptime_s, lk.max_dropout_s, lk.stutter_window_s, lk.stutter_max_drops)
        STATE[k] = st_k
        measurements_h(m[M_UBT], m[M_VBT], m[M_UWT], m[M_VWT], bottom, est.wt_on, True, zh, zokh)  # the AHRS always measures
        horizontal_step(memh, xh, Ph, wsh[0], est.hm, est.ho[0], t, m[M_PSI], tau_prev[0] * est.tau_on,
                        tau_prev[1] * est.tau_on, zh, zokh, rowh[0], False)
        measurements_v(m[M_DEPTH], m[M_ALT] if bottom else np.nan, zv, zokv)
        vertical_step(memv, xv, Pv, wsv[0], est.vm, est.vo[0], t, tau_prev[2] * est.tau_on, zv, zokv, rowv[0], False)
        XH[k], XV[k] = xh, xv
        # ---- the DP controller and the allocation
        pqr[0], pqr[1], pqr[2] = m[M_P], m[M_Q], m[M_R]
        controller_inputs(xh, xv, m[M_PHI], m[M_THETA], m[M_PSI], pqr, eta, eta_dot, nu, nu_c)
        suitable = st_k == LOCKED or st_k == DEAD_RECKONING
        controller_step(cs, cp, p_ctrl, h if k > 0 else 0.0, eta, eta_dot, nu, nu_c, suitable, raw[k], mode_req[k],
                        tau, DIAG[k])
        TAU[k] = tau
        for i in range(6):
            tau_prev[i] = tau[i]
        if est.tau_level:  # what the filters take: the body force in the level frame, as replay's prepare gives it
            cf, sf, ct, st = np.cos(m[M_PHI]), np.sin(m[M_PHI]), np.cos(m[M_THETA]), np.sin(m[M_THETA])
            tau_prev[0], tau_prev[1], tau_prev[2] = body_to_level(cf, sf, ct, st, tau[0], tau[1], tau[2])
        allocate_step(tau, al.Tp, al.T, al.tau_max, al.map_kind, al.map_a, al.map_b, al.tab_F, al.tab_f, al.tab_n, u, freq,
                      ach)
        U[k], FREQ[k], ACH[k] = u, freq, ach
        # the thrust the water really gives (thruster-map error), through T (3.32)
        for i in range(6):
            sacc = 0.0
            for j in range(r):
                sacc += al.T[i, j] * u[j] * thrust_gain[j]
            applied[i] = sacc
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
    return LoopOutput(X, NUD, MEAS, LOCK, XH, XV, STATE, TAU, U, FREQ, ACH, DIAG)
