"""Discrete EKF building blocks of thesis Table 5, compiled, allocation-free.

Every function works in place on caller-owned arrays so the filter loops run
without touching the allocator (the hot loop of a 10-hour replay). No fast-math
flags: IEEE semantics are kept, so a NaN guard means what it says and a step
gives the same bits whether it is called from a log loop, a live stream or the
closed-loop simulator.

The kernels are compiled without numba's reference counting (``_nrt=False``):
they never allocate, and a call that passes a filter's named containers (two
dozen arrays) would otherwise spend ~0.3 us per call on reference counts."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit

#: options of every allocation-free kernel of the filters (no reference counting, see above)
KERNEL = dict(cache=True, _nrt=False)


@njit(**KERNEL)
def sparsity(F, nzc, nnz):
    """Column indices of the non-zeros of each row of F (nzc) and their count (nnz)."""
    n = F.shape[0]
    for i in range(n):
        c = 0
        for k in range(F.shape[1]):
            if F[i, k] != 0.0:
                nzc[i, c] = k
                c += 1
        nnz[i] = c


@njit(**KERNEL)
def propagate_P(P, F, hs, q, taylor, G, nzc, nnz):
    """P <- Phi P Phi^T + Q_d over one sub-step of hs seconds, Phi = I + hs F (eq. 5.6).

    ``q`` is the diagonal spectral density Q (Gamma = E, per second). Euler
    (``taylor`` False, the PLC's form): Q_d = Q hs. Otherwise Van Loan's series
    to first order in F: Q_d = Q hs + (F Q + Q F^T) hs^2 / 2 + F Q F^T hs^3 / 3,
    which is exact for a kinematic chain (position driven by a random-walk
    velocity), so the covariance after a gap does not depend on the sub-step.

    Phi P Phi^T is expanded as P + hs (F P + P F^T) + hs^2 F P F^T; the sparse
    continuous Jacobian is walked by its non-zeros only (``nzc``, ``nnz``)."""
    n = P.shape[0]
    sparsity(F, nzc, nnz)
    for i in range(n):  # G = F P
        for j in range(n):
            s = 0.0
            for a in range(nnz[i]):
                k = nzc[i, a]
                s += F[i, k] * P[k, j]
            G[i, j] = s
    h2 = hs * hs
    for i in range(n):
        for j in range(i, n):
            s = 0.0  # (F P F^T)_ij = sum_k G_ik F_jk
            fqf = 0.0  # (F Q F^T)_ij = sum_k F_ik q_k F_jk
            for a in range(nnz[j]):
                k = nzc[j, a]
                s += G[i, k] * F[j, k]
                fqf += F[i, k] * q[k] * F[j, k]
            v = P[i, j] + hs * (G[i, j] + G[j, i]) + h2 * s
            if taylor:
                v += 0.5 * h2 * (F[i, j] * q[j] + q[i] * F[j, i]) + h2 * hs * fqf / 3.0
            P[i, j] = v
            P[j, i] = v
        P[i, i] += q[i] * hs


@njit(**KERNEL)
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


@njit(**KERNEL)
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


@njit(**KERNEL)
def innovation_stats(P, y, H, r, m, S, L, v, A, hc, hn):
    """A = H P and S = H P H^T + R for the first m rows of H, whose non-zeros are
    at columns hc[i, :hn[i]]; returns (NIS y^T S^-1 y, log det S), or (-1, 0) when
    S is not positive definite. L holds the Cholesky factor of S."""
    n = P.shape[0]
    for i in range(m):  # A = H P (rows of H have one to three non-zeros)
        for j in range(n):
            s = 0.0
            for a in range(hn[i]):
                k = hc[i, a]
                s += H[i, k] * P[k, j]
            A[i, j] = s
    for i in range(m):
        for j in range(i, m):
            s = 0.0
            for a in range(hn[j]):
                k = hc[j, a]
                s += A[i, k] * H[j, k]
            S[i, j] = s
            S[j, i] = s
        S[i, i] += r[i]
    for i in range(m):
        for j in range(m):
            L[i, j] = S[i, j]
    if not cholesky_inplace(L, m):
        return -1.0, 0.0
    for j in range(m):
        v[j] = y[j]
    chol_solve_vec(L, m, v)
    nis = 0.0
    logdet = 0.0
    for j in range(m):
        nis += y[j] * v[j]
        logdet += 2.0 * np.log(L[j, j])
    return nis, logdet


@njit(**KERNEL)
def joseph_update(x, P, y, H, r, m, L, K, A, B, col, kmask, hc, hn, C):
    """Measurement update of Table 5 with the Joseph form, for the first ``m``
    rows of H (m x n, non-zeros at hc[i, :hn[i]]), innovation y, diagonal
    R = diag(r), and A = H P and the Cholesky factor L of S from
    ``innovation_stats``.

    K = P H^T S^-1 = (S^-1 A)^T;  x <- x + K y;  P <- (I - K H) P (I - K H)^T + K R K^T,
    evaluated as B = P - K A, P <- B - (B H^T) K^T + K R K^T. Rows of K whose
    state is not in ``kmask`` are zero (Schmidt's consider filter): those states
    are not corrected, and the Joseph form keeps P the covariance of the estimate
    for any such K."""
    n = P.shape[0]
    for i in range(n):  # K_i = S^-1 (H P)_:,i
        if not kmask[i]:
            for j in range(m):
                K[i, j] = 0.0
            continue
        for j in range(m):
            col[j] = A[j, i]
        chol_solve_vec(L, m, col)
        for j in range(m):
            K[i, j] = col[j]
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += K[i, j] * y[j]
        x[i] += s
    for i in range(n):  # B = P - K (H P)
        for j in range(n):
            s = P[i, j]
            for k in range(m):
                s -= K[i, k] * A[k, j]
            B[i, j] = s
    for i in range(n):  # C = B H^T (sparse H)
        for k in range(m):
            s = 0.0
            for a in range(hn[k]):
                c = hc[k, a]
                s += B[i, c] * H[k, c]
            C[i, k] = s
    for i in range(n):
        for j in range(i, n):
            s = B[i, j]
            for k in range(m):
                s += K[j, k] * (r[k] * K[i, k] - C[i, k])
            P[i, j] = s
            P[j, i] = s


#: the smallest share of a state's prior variance its Cholesky pivot may keep in ``smoother_gain``
PIVOT_MIN = 1e-12


@njit(**KERNEL)
def smoother_gain(Pf, Phi, Pp, C, G, L, idx):
    """C = Pf Phi^T Pp^+ (the RTS gain) by a Cholesky solve on the states whose prior
    variance is positive: a positive semi-definite Pp with a zero on its diagonal
    has that row and column zero, so its pseudo-inverse is the inverse of the rest
    bordered by zeros. False (C unset) when the rest is not positive definite, or
    a pivot keeps less than ``PIVOT_MIN`` of its state's variance (rounding);
    G, L: (d, d) workspaces, idx: (d,) integers."""
    d = Pf.shape[0]
    m = 0
    for i in range(d):
        if Pp[i, i] > 0.0:
            idx[m] = i
            m += 1
    for a in range(m):
        for b in range(m):
            L[a, b] = Pp[idx[a], idx[b]]
    if not cholesky_inplace(L, m):
        return False
    for a in range(m):  # a pivot this small is rounding: the block is singular, pinv decides
        if not L[a, a] * L[a, a] > PIVOT_MIN * Pp[idx[a], idx[a]]:
            return False
    for j in range(d):  # column j of G = (Phi Pf)[idx, j], then Pp_JJ^-1 of it
        for a in range(m):
            s = 0.0
            for k in range(d):
                s += Phi[idx[a], k] * Pf[k, j]
            G[a, j] = s
        chol_solve_vec(L, m, G[:, j])
    for i in range(d):
        for b in range(d):
            C[i, b] = 0.0
        for a in range(m):
            C[i, idx[a]] = G[a, i]  # C = (Pp_JJ^-1 Phi_J Pf)^T, Pf symmetric
    return True


@njit(nogil=True, cache=True)
def rts_pass(xf, Pf, xp, Pp, Phi, xs_end, Ps_end):
    """The Rauch-Tung-Striebel recursion over one stretch of a filter run, from the
    smoothed estimate (xs_end, Ps_end) of its last row back to its first. xf, Pf:
    filtered (posterior) at k; xp[k], Pp[k]: the prior at k propagated from k-1
    with Phi[k] (row 0 unused). C_k = Pf_k Phi_{k+1}^T Pp_{k+1}^+ (``smoother_gain``;
    states with zero variance, like the as-flown current, make Pp singular; the
    pseudo-inverse by SVD where the rest is not positive definite);
    xs_k = xf_k + C_k (xs_{k+1} - xp_{k+1}); Ps_k = Pf_k + C_k (Ps_{k+1} - Pp_{k+1}) C_k^T.
    Returns the smoothed x, its standard deviations and Ps of the first row (where
    the stretch before this one ends). A whole log is one stretch ending at its
    filtered estimate (``rts_smooth``); a stretch that a later one follows carries
    that one's first row (``stack.smoothed_states``)."""
    n, d = xf.shape
    xs = np.empty((n, d))
    sd = np.empty((n, d))
    Ps = Ps_end.copy()
    C, G, L = np.empty((d, d)), np.empty((d, d)), np.empty((d, d))
    idx = np.empty(d, np.int64)
    xs[n - 1] = xs_end
    for i in range(d):
        sd[n - 1, i] = np.sqrt(max(Ps[i, i], 0.0))
    for k in range(n - 2, -1, -1):
        if not smoother_gain(Pf[k], Phi[k + 1], Pp[k + 1], C, G, L, idx):
            C[:, :] = Pf[k] @ Phi[k + 1].T @ np.linalg.pinv(Pp[k + 1])
        xs[k] = xf[k] + C @ (xs[k + 1] - xp[k + 1])
        Ps = Pf[k] + C @ (Ps - Pp[k + 1]) @ C.T
        for i in range(d):
            sd[k, i] = np.sqrt(max(Ps[i, i], 0.0))
    return xs, sd, Ps


@njit(nogil=True, cache=True)
def rts_smooth(xf, Pf, xp, Pp, Phi):
    """The RTS pass over a whole filter run held in memory (``rts_pass`` from the
    last filtered estimate). Returns the smoothed x and the standard deviations."""
    n = xf.shape[0]
    xs, sd, _ = rts_pass(xf, Pf, xp, Pp, Phi, xf[n - 1].copy(), Pf[n - 1].copy())
    return xs, sd
