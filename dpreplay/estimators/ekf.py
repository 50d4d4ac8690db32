"""The two EKFs of thesis 6.1 (discrete form of Table 5, Joseph update).

Horizontal, 6.1.1:  x = [N, u_s, E, v_s, N_c, E_c, b_X, b_Y]
    N_dot = c(psi) u_s - s(psi) v_s,   E_dot = s(psi) u_s + c(psi) v_s      (6.1)
    m_u u_s_dot = -d_X(u) + b_X + tau_X  (+ m_u r v_s, corrected)           (6.3)
    m_v v_s_dot = -d_Y(v) + b_Y + tau_Y  (- m_v r u_s, corrected)
    current and bias: random walks.
  as flown: d_X(u) = X|u|u |u_s| u_s - X|u|u |u_c| u_c (6.3 as printed), m = 1.1 m,
            input tau / m, bottom track only;
  corrected: d_X(u) = X_u u_r + X|u|u |u_r| u_r on u_r = u_s - u_c (3.12), M11/M22 of
            3.4, input tau / M11, rotation of the body-seabed frame (r), water track.
  Measurements: rows 0, 1 bottom track [u_s, v_s]; rows 2, 3 water track
  [u_s - u_c, v_s - v_c] with [u_c, v_c] = R_z(psi)^T [N_c, E_c].

Vertical, 6.1.3:  x = [D, D_dot, A, b_Z]
    D_dot' = (-d_Z(D_dot) + b_Z + tau_Z) / m_w,   A_dot = -D_dot (flat seabed)
  Measurements: depth D and altitude A.

All parameters arrive as flat arrays (see ``HPRM`` / ``VPRM``) so the loops
compile once for every configuration."""

from __future__ import annotations

import numpy as np
from numba import njit

from dpreplay.estimators.kalman import cholesky_inplace, group_nis, joseph_update, propagate_P

# horizontal parameter layout
HPRM = ("m_u", "m_v", "m_in", "X_u", "X_uu", "X_uu_neg", "Y_v", "Y_vv", "Y_vv_neg", "relative", "coupling")
VPRM = ("m_w", "m_in", "Z_w", "Z_ww", "Z_ww_neg")
NX_H, NZ_H, NX_V, NZ_V = 8, 4, 4, 2


@njit(cache=True, inline="always")
def _d(v, lin, quad, quad_neg):
    """Damping force on one axis, d(v) = lin v + quad |v| v (asymmetric)."""
    return lin * v + (quad if v >= 0.0 else quad_neg) * abs(v) * v


@njit(cache=True, inline="always")
def _dd(v, lin, quad, quad_neg):
    """d'(v) = lin + 2 quad |v|."""
    return lin + 2.0 * (quad if v >= 0.0 else quad_neg) * abs(v)


@njit(cache=True)
def f_horizontal(x, psi, r, tau_x, tau_y, prm, out):
    """x_dot = f(x) + B u of 6.1.1 (variant chosen by prm)."""
    c, s = np.cos(psi), np.sin(psi)
    u, v, Nc, Ec, bX, bY = x[1], x[3], x[4], x[5], x[6], x[7]
    uc, vc = c * Nc + s * Ec, -s * Nc + c * Ec  # R_z^T [N_c, E_c]
    if prm[9] > 0.0:  # corrected: damping on relative velocity (3.12)
        dX = _d(u - uc, prm[3], prm[4], prm[5])
        dY = _d(v - vc, prm[6], prm[7], prm[8])
    else:  # as printed in 6.3
        dX = _d(u, prm[3], prm[4], prm[5]) - _d(uc, prm[3], prm[4], prm[5])
        dY = _d(v, prm[6], prm[7], prm[8]) - _d(vc, prm[6], prm[7], prm[8])
    out[0] = c * u - s * v  # 6.1
    out[1] = (-dX + bX) / prm[0] + tau_x / prm[2] + prm[10] * r * v  # 6.3
    out[2] = s * u + c * v
    out[3] = (-dY + bY) / prm[1] + tau_y / prm[2] - prm[10] * r * u
    for i in range(4, 8):
        out[i] = 0.0


@njit(cache=True)
def jac_horizontal(x, psi, r, prm, F):
    """df/dx of ``f_horizontal`` (the continuous Jacobian; Phi = I + h F, eq. 5.6)."""
    c, s = np.cos(psi), np.sin(psi)
    u, v, Nc, Ec = x[1], x[3], x[4], x[5]
    uc, vc = c * Nc + s * Ec, -s * Nc + c * Ec
    for i in range(8):
        for j in range(8):
            F[i, j] = 0.0
    F[0, 1], F[0, 3] = c, -s
    F[2, 1], F[2, 3] = s, c
    if prm[9] > 0.0:
        gu = _dd(u - uc, prm[3], prm[4], prm[5]) / prm[0]
        gv = _dd(v - vc, prm[6], prm[7], prm[8]) / prm[1]
        F[1, 1] = -gu
        F[1, 4], F[1, 5] = gu * c, gu * s  # d u_r / d N_c = -c, d u_r / d E_c = -s
        F[3, 3] = -gv
        F[3, 4], F[3, 5] = -gv * s, gv * c  # d v_r / d N_c = s, d v_r / d E_c = -c
    else:
        gu = _dd(u, prm[3], prm[4], prm[5]) / prm[0]
        gv = _dd(v, prm[6], prm[7], prm[8]) / prm[1]
        guc = _dd(uc, prm[3], prm[4], prm[5]) / prm[0]
        gvc = _dd(vc, prm[6], prm[7], prm[8]) / prm[1]
        F[1, 1] = -gu
        F[1, 4], F[1, 5] = guc * c, guc * s
        F[3, 3] = -gv
        F[3, 4], F[3, 5] = -gvc * s, gvc * c
    F[1, 3] = prm[10] * r
    F[3, 1] = -prm[10] * r
    F[1, 6] = 1.0 / prm[0]
    F[3, 7] = 1.0 / prm[1]


@njit(cache=True)
def H_horizontal(psi, H):
    """Rows: bottom track u_s, v_s; water track u_s - u_c, v_s - v_c (linear in x)."""
    c, s = np.cos(psi), np.sin(psi)
    for i in range(4):
        for j in range(8):
            H[i, j] = 0.0
    H[0, 1] = 1.0
    H[1, 3] = 1.0
    H[2, 1], H[2, 4], H[2, 5] = 1.0, -c, -s
    H[3, 3], H[3, 4], H[3, 5] = 1.0, s, -c


@njit(cache=True)
def f_vertical(x, tau_z, prm, out):
    out[0] = x[1]
    out[1] = (-_d(x[1], prm[2], prm[3], prm[4]) + x[3]) / prm[0] + tau_z / prm[1]  # 6.1.3
    out[2] = -x[1]
    out[3] = 0.0


@njit(cache=True)
def jac_vertical(x, prm, F):
    for i in range(4):
        for j in range(4):
            F[i, j] = 0.0
    F[0, 1] = 1.0
    F[1, 1] = -_dd(x[1], prm[2], prm[3], prm[4]) / prm[0]
    F[1, 3] = 1.0 / prm[0]
    F[2, 1] = -1.0


@njit(cache=True)
def H_vertical(H):
    for i in range(2):
        for j in range(4):
            H[i, j] = 0.0
    H[0, 0] = 1.0
    H[1, 2] = 1.0


_FAST = dict(cache=True, error_model="numpy", fastmath=True)


@njit(**_FAST)
def workspace(nx: int, nz: int):
    """Scratch arrays of one filter (allocated once per run)."""
    return (np.zeros((nz, nx)), np.zeros((nz, nx)), np.zeros(nz), np.zeros(nz), np.zeros(nz), np.zeros(nz, np.int64),
            np.zeros((nz, nz)), np.zeros((nx, nz)), np.zeros((nx, nx)), np.zeros((nx, nx)), np.zeros((nx, nx)),
            np.zeros((2, 2)), np.zeros(nx), np.zeros(nx), np.eye(nx))


@njit(inline="always", **_FAST)
def update(x, P, z, zok, Hfull, rvar, groups, ws, innov, Sd, nis_out, ll_out):
    """Stack the valid rows of one step, update jointly (Table 5, Joseph form), and
    write innovations, their variances, the per-group NIS and the step's negative
    log-likelihood 0.5 (log det S + nu^T S^-1 nu + m log 2 pi) into the given rows."""
    H, _, y, rr, col, rows, S, K, A, tmp, _, work, _, _, _ = ws
    nx = x.shape[0]
    m = 0
    for j in range(z.shape[0]):
        if zok[j]:
            rows[m] = j
            s = 0.0
            for i in range(nx):
                H[m, i] = Hfull[j, i]
                s += Hfull[j, i] * x[i]
            y[m] = z[j] - s
            rr[m] = rvar[j]
            m += 1
    if m == 0:
        return
    nis = joseph_update(x, P, y, H, rr, m, S, K, A, tmp, col)
    if nis < 0.0:
        return
    for a in range(m):
        for b in range(m):
            tmp[a, b] = S[a, b]
    cholesky_inplace(tmp, m)
    logdet = 0.0
    for a in range(m):
        logdet += 2.0 * np.log(tmp[a, a])
    ll_out[0] = 0.5 * (logdet + nis + m * np.log(2.0 * np.pi))
    for a in range(m):
        innov[rows[a]] = y[a]
        Sd[rows[a]] = S[a, a]
    for g in range(groups.shape[0]):  # groups[g] = (first row, count) in measurement numbering
        i0 = -1
        cnt = 0
        for a in range(m):
            if groups[g, 0] <= rows[a] < groups[g, 0] + groups[g, 1]:
                if i0 < 0:
                    i0 = a
                cnt += 1
        if cnt > 0:
            nis_out[g] = group_nis(S, y, i0, cnt, work, col)


@njit(inline="always", **_FAST)
def horizontal_predict(x, P, psi, r, tau_x, tau_y, h, prm, q, h_max, ws, store):
    """Propagate 6.1.1 over h seconds (Euler sub-steps of at most h_max, eq. 5.5-5.7).
    With ``store`` the transition matrix of the whole step is left in ws[-1]."""
    F, xd, qd, Phit, G = ws[10], ws[12], ws[13], ws[14], ws[9]
    nx = x.shape[0]
    if store:
        Phit[:] = np.eye(nx)
    if not h > 0.0:
        return
    nsub = max(1, int(np.ceil(h / h_max)))
    hs = h / nsub
    for _ in range(nsub):
        jac_horizontal(x, psi, r, prm, F)
        for i in range(nx):
            qd[i] = hs * hs * q[i]  # Gamma Q Gamma^T, Gamma = h E (5.7)
        f_horizontal(x, psi, r, tau_x, tau_y, prm, xd)
        for i in range(nx):
            x[i] += hs * xd[i]  # eq. 5.5
        propagate_P(P, F, hs, qd, G)  # Phi = I + h F (5.6)
        if store:
            Phit[:] = (np.eye(nx) + hs * F) @ Phit


@njit(inline="always", **_FAST)
def vertical_predict(x, P, tau_z, h, prm, q, h_max, ws, store):
    """Propagate 6.1.3 over h seconds."""
    F, xd, qd, Phit, G = ws[10], ws[12], ws[13], ws[14], ws[9]
    nx = x.shape[0]
    if store:
        Phit[:] = np.eye(nx)
    if not h > 0.0:
        return
    nsub = max(1, int(np.ceil(h / h_max)))
    hs = h / nsub
    for _ in range(nsub):
        jac_vertical(x, prm, F)
        for i in range(nx):
            qd[i] = hs * hs * q[i]
        f_vertical(x, tau_z, prm, xd)
        for i in range(nx):
            x[i] += hs * xd[i]
        propagate_P(P, F, hs, qd, G)
        if store:
            Phit[:] = (np.eye(nx) + hs * F) @ Phit


@njit(**_FAST)
def _outputs(n, nx, nz, store):
    """Per-sample results of a filter run; the smoother's arrays only with ``store``."""
    ns = n if store else 1
    return (np.empty((n, nx)), np.empty((n, nx)), np.full((n, nz), np.nan), np.full((n, nz), np.nan),
            np.full((n, 2), np.nan), np.full(n, np.nan), np.zeros((ns, nx)), np.zeros((ns, nx, nx)),
            np.zeros((ns, nx, nx)), np.zeros((ns, nx, nx)))


H_GROUPS = np.array([[0, 2], [2, 2]])  # bottom track, water track
V_GROUPS = np.array([[0, 1], [1, 1]])  # depth, altitude


@njit(nogil=True, **_FAST)
def horizontal_filter(t, psi, r, z, zok, tau, prm, q, rvar, x0, P0, h_max, store):
    """Run 6.1.1 over a log. z: (n, 4) measurements, zok: which are valid, tau:
    (n, 2) generalized force in the body-seabed frame (zeros when not used).
    Returns estimates, P diagonals, innovations, innovation variances, NIS
    (bt, wt), if ``store`` what the RTS smoother needs, and the negative
    log-likelihood of each update (NaN without one)."""
    n = t.shape[0]
    X, Pd, innov, Sd, nis, LL, XP, PP, PF, PHI = _outputs(n, NX_H, NZ_H, store)
    groups = H_GROUPS.copy()
    x, P = x0.copy(), P0.copy()
    ws = workspace(NX_H, NZ_H)
    Hfull = ws[1]
    for k in range(n):
        H_horizontal(psi[k], Hfull)
        update(x, P, z[k], zok[k], Hfull, rvar, groups, ws, innov[k], Sd[k], nis[k], LL[k:k + 1])
        for i in range(NX_H):
            X[k, i] = x[i]
            Pd[k, i] = P[i, i]
        if store:
            PF[k] = P
        if k == n - 1:
            break
        horizontal_predict(x, P, psi[k], r[k], tau[k, 0], tau[k, 1], t[k + 1] - t[k], prm, q, h_max, ws, store)
        if store:
            XP[k], PP[k], PHI[k] = x, P, ws[14]
    return X, Pd, innov, Sd, nis, XP, PP, PF, PHI, LL


@njit(nogil=True, **_FAST)
def vertical_filter(t, z, zok, tau_z, prm, q, rvar, x0, P0, h_max, store):
    """Run 6.1.3 over a log. z: (n, 2) depth and altitude."""
    n = t.shape[0]
    X, Pd, innov, Sd, nis, LL, XP, PP, PF, PHI = _outputs(n, NX_V, NZ_V, store)
    groups = V_GROUPS.copy()
    x, P = x0.copy(), P0.copy()
    ws = workspace(NX_V, NZ_V)
    Hfull = ws[1]
    H_vertical(Hfull)
    for k in range(n):
        update(x, P, z[k], zok[k], Hfull, rvar, groups, ws, innov[k], Sd[k], nis[k], LL[k:k + 1])
        for i in range(NX_V):
            X[k, i] = x[i]
            Pd[k, i] = P[i, i]
        if store:
            PF[k] = P
        if k == n - 1:
            break
        vertical_predict(x, P, tau_z[k], t[k + 1] - t[k], prm, q, h_max, ws, store)
        if store:
            XP[k], PP[k], PHI[k] = x, P, ws[14]
    return X, Pd, innov, Sd, nis, XP, PP, PF, PHI, LL
