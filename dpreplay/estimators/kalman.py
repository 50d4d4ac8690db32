"""Discrete EKF building blocks of thesis Table 5, compiled, allocation-free.

Every function works in place on caller-owned arrays so the filter loops run
without touching the allocator (the hot loop of a 10-hour replay)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def propagate_P(P, F, hs, qd, G):
    """P <- Phi P Phi^T + Gamma Q Gamma^T with Phi = I + h F (eq. 5.6) and
    Gamma = h E, E = I (eq. 5.7); ``qd`` holds the diagonal h^2 Q.

    Expanded as P + h (F P + P F^T) + h^2 F P F^T so the sparse continuous
    Jacobian F is walked once per row (the same product, fewer operations)."""
    n = P.shape[0]
    for i in range(n):  # G = F P
        for j in range(n):
            G[i, j] = 0.0
        for k in range(n):
            f = F[i, k]
            if f != 0.0:
                for j in range(n):
                    G[i, j] += f * P[k, j]
    for i in range(n):
        for j in range(i, n):
            s = 0.0  # (F P F^T)_ij = sum_k G_ik F_jk
            for k in range(n):
                f = F[j, k]
                if f != 0.0:
                    s += G[i, k] * f
            v = P[i, j] + hs * (G[i, j] + G[j, i]) + hs * hs * s
            P[i, j] = v
            P[j, i] = v
        P[i, i] += qd[i]


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def cholesky_inplace(S, m):
    """Lower Cholesky factor of the leading m x m block of S, in place. False if not SPD."""
    for j in range(m):
        d = S[j, j]
        for k in range(j):
            d -= S[j, k] * S[j, k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        S[j, j] = d
        for i in range(j + 1, m):
            s = S[i, j]
            for k in range(j):
                s -= S[i, k] * S[j, k]
            S[i, j] = s / d
    return True


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def chol_solve_vec(L, m, b):
    """Solve (L L^T) a = b in place for the leading m entries of b."""
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]
    for i in range(m - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, m):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def joseph_update(x, P, y, H, r, m, S, K, A, tmp, col):
    """Measurement update of Table 5 with the Joseph form, for the first ``m`` rows
    of H (m x n), innovation y and diagonal R = diag(r).

    S = H P H^T + R;  K = P H^T S^-1;  x <- x + K y;
    P <- (I - K H) P (I - K H)^T + K R K^T.
    On return S holds S (not its factor); returns y^T S^-1 y (the NIS) or -1.0 if S
    is not positive definite (the update is then skipped)."""
    n = P.shape[0]
    # PHt (n x m) into K, S = H PHt + R
    for i in range(n):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += P[i, k] * H[j, k]
            K[i, j] = s
    for i in range(m):
        for j in range(m):
            s = 0.0
            for k in range(n):
                s += H[i, k] * K[k, j]
            S[i, j] = s
        S[i, i] += r[i]
    L = tmp  # reuse tmp's leading block for the factor
    for i in range(m):
        for j in range(m):
            L[i, j] = S[i, j]
    if not cholesky_inplace(L, m):
        return -1.0
    # K = PHt S^-1: solve S k_i^T = PHt_i^T row by row (S symmetric)
    for i in range(n):
        for j in range(m):
            col[j] = K[i, j]
        chol_solve_vec(L, m, col)
        for j in range(m):
            K[i, j] = col[j]
    for j in range(m):
        col[j] = y[j]
    chol_solve_vec(L, m, col)
    nis = 0.0
    for j in range(m):
        nis += y[j] * col[j]
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += K[i, j] * y[j]
        x[i] += s
    # Joseph form (I - K H) P (I - K H)^T + K R K^T, evaluated as
    # B = P - K (H P);  P <- B - (B H^T) K^T + K R K^T
    for k in range(m):
        for j in range(n):
            s = 0.0
            for l in range(n):
                s += H[k, l] * P[l, j]
            A[k, j] = s  # rows 0..m-1 of A hold H P
    for i in range(n):
        for j in range(n):
            s = P[i, j]
            for k in range(m):
                s -= K[i, k] * A[k, j]
            tmp[i, j] = s
    for i in range(n):  # B H^T into A[:, :m] (H P no longer needed)
        for k in range(m):
            s = 0.0
            for l in range(n):
                s += tmp[i, l] * H[k, l]
            A[i, k] = s
    for i in range(n):
        for j in range(i, n):
            s = tmp[i, j]
            for k in range(m):
                s += K[j, k] * (r[k] * K[i, k] - A[i, k])
            P[i, j] = s
            P[j, i] = s
    return nis


@njit(cache=True, inline="always")
def group_nis(S, y, i0, cnt, work, v):
    """y_g^T S_gg^-1 y_g for the rows i0..i0+cnt of a joint update (per-sensor NIS)."""
    for i in range(cnt):
        for j in range(cnt):
            work[i, j] = S[i0 + i, i0 + j]
    if not cholesky_inplace(work, cnt):
        return np.nan
    for i in range(cnt):
        v[i] = y[i0 + i]
    chol_solve_vec(work, cnt, v)
    s = 0.0
    for i in range(cnt):
        s += y[i0 + i] * v[i]
    return s


@njit(cache=True)
def rts_smooth(xf, Pf, xp, Pp, Phi):
    """Rauch-Tung-Striebel pass. xf, Pf: filtered (posterior) at k; xp, Pp: the
    prior at k+1 propagated from k with Phi[k]. Returns smoothed x and P diagonal.
    C_k = Pf_k Phi_k^T Pp_{k+1}^-1 (pseudo-inverse: states with zero variance,
    like the as-flown current, make Pp singular)."""
    n, d = xf.shape
    xs = xf.copy()
    Ps = Pf.copy()
    for k in range(n - 2, -1, -1):
        C = Pf[k] @ Phi[k].T @ np.linalg.pinv(Pp[k])
        xs[k] = xf[k] + C @ (xs[k + 1] - xp[k])
        Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k]) @ C.T
    out = np.empty((n, d))
    for k in range(n):
        for i in range(d):
            out[k, i] = np.sqrt(max(Ps[k, i, i], 0.0))
    return xs, out
