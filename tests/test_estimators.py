"""EKFs against finite differences, a linear Kalman filter, and filterpy; the
DVL logic against its transition table; the signal checks on planted faults."""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from dpreplay.config import replay_settings
from dpreplay.estimators.checks import check_signals, frozen, unstable, wild_points
from dpreplay.estimators.ekf import (H_horizontal, f_horizontal, f_vertical, horizontal_filter, jac_horizontal,
                                     jac_vertical, vertical_filter)
from dpreplay.estimators.lock import ACQUIRING, DEAD_RECKONING, LOCKED, NO_LOCK, UNSUITABLE, dvl_logic
from dpreplay.estimators.params import AS_FLOWN, EstimatorConfig, horizontal_prm, vertical_prm


@pytest.fixture(scope="module")
def merlin():
    return replay_settings()[1]


def _fd(fun, x, eps=1e-6):
    n = len(x)
    out = np.empty((n, n))
    for j in range(n):
        a, b = x.copy(), x.copy()
        a[j] += eps
        b[j] -= eps
        out[:, j] = (fun(a) - fun(b)) / (2 * eps)
    return out


@pytest.mark.parametrize("variant", ["corrected", "as-flown"])
def test_horizontal_jacobian_matches_finite_differences(merlin, variant):
    prm = horizontal_prm(merlin, variant)
    rng = np.random.default_rng(11)
    for _ in range(200):
        x = rng.normal(0, [5, 0.8, 5, 0.8, 0.4, 0.4, 300, 300])
        psi, r = rng.uniform(0, 2 * np.pi), rng.normal(0, 0.1)
        F = np.zeros((8, 8))
        jac_horizontal(x, psi, r, prm, F)

        def f(xx):
            out = np.zeros(8)
            f_horizontal(xx, psi, r, 120.0, -80.0, prm, out)
            return out

        assert np.allclose(F, _fd(f, x), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("variant", ["corrected", "as-flown"])
def test_vertical_jacobian_matches_finite_differences(merlin, variant):
    prm = vertical_prm(merlin, variant)
    rng = np.random.default_rng(12)
    for _ in range(200):
        x = rng.normal(0, [20, 0.6, 5, 400])
        F = np.zeros((4, 4))
        jac_vertical(x, prm, F)

        def f(xx):
            out = np.zeros(4)
            f_vertical(xx, 50.0, prm, out)
            return out

        assert np.allclose(F, _fd(f, x), rtol=1e-6, atol=1e-7)


def _synthetic(n=600, seed=5):
    """Arrays the horizontal filter eats: a turning vehicle, lock dropouts, water track."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    psi = np.mod(0.3 + 0.02 * t + 0.3 * np.sin(0.05 * t), 2 * np.pi)
    r = np.gradient(np.unwrap(psi), t)
    u, v = 0.3 * np.sin(0.02 * t), 0.1 * np.cos(0.03 * t)
    z = np.column_stack([u + rng.normal(0, 0.01, n), v + rng.normal(0, 0.01, n), u - 0.1 + rng.normal(0, 0.02, n),
                         v + 0.05 + rng.normal(0, 0.02, n)])
    lock = rng.uniform(size=n) > 0.1
    lock[200:260] = False
    zok = np.column_stack([lock, lock, np.ones(n, bool), rng.uniform(size=n) > 0.05])
    tau = np.column_stack([200 * np.sin(0.02 * t), 100 * np.cos(0.03 * t)])
    return t, psi, r, np.where(zok, z, 0.0), zok, tau


def test_horizontal_filter_agrees_with_filterpy_to_1e9(merlin):
    """filterpy's ExtendedKalmanFilter driven with the same f, F, H, Q, R."""
    t, psi, r, z, zok, tau = _synthetic()
    cfg = EstimatorConfig()
    prm = horizontal_prm(merlin, "corrected")
    q, rv = np.array(cfg.horizontal.q), np.array(cfg.horizontal.r)
    x0, P0 = np.zeros(8), np.diag(np.array(cfg.horizontal.P0) + 0.01)
    X, Pd, innov, *_, LL = horizontal_filter(t, psi, r, z, zok, tau, prm, q, rv, x0, P0, 0.2, False)

    from scipy.stats import multivariate_normal

    nll = 0.0
    ekf = ExtendedKalmanFilter(dim_x=8, dim_z=4)
    ekf.x, ekf.P = x0.copy(), P0.copy()
    ref = np.empty_like(X)
    Hfull = np.zeros((4, 8))
    for k in range(len(t)):
        H_horizontal(psi[k], Hfull)
        rows = zok[k]
        if rows.any():
            H = Hfull[rows].copy()
            ekf.update(z[k, rows], HJacobian=lambda _x, H=H: H, Hx=lambda x, H=H: H @ x, R=np.diag(rv[rows]))
            nll -= multivariate_normal.logpdf(ekf.y, cov=ekf.S)
        ref[k] = ekf.x
        if k == len(t) - 1:
            break
        h = t[k + 1] - t[k]
        F = np.zeros((8, 8))
        jac_horizontal(ekf.x, psi[k], r[k], prm, F)
        xd = np.zeros(8)
        f_horizontal(ekf.x, psi[k], r[k], tau[k, 0], tau[k, 1], prm, xd)
        ekf.F = np.eye(8) + h * F  # eq. 5.6
        ekf.Q = np.diag(h * h * q)  # Gamma Q Gamma^T, Gamma = h E (5.7)
        x_next = ekf.x + h * xd  # eq. 5.5
        ekf.predict_x = lambda u=0, x_next=x_next: setattr(ekf, "x", x_next)
        ekf.predict()
    assert np.max(np.abs(X - ref) / (1 + np.abs(ref))) < 1e-9
    assert np.allclose(Pd[-1], np.diag(ekf.P), rtol=1e-9, atol=1e-12)
    assert np.nansum(LL) == pytest.approx(nll, rel=1e-9)  # the likelihood the tuner maximises


def test_linear_special_case_equals_a_linear_kalman_filter(merlin):
    """No damping, no frame rotation: f is linear and the EKF is a Kalman filter."""
    t, psi, _, z, zok, tau = _synthetic(seed=8)
    psi = np.full_like(psi, 0.7)  # constant heading: F constant
    r = np.zeros_like(t)
    prm = horizontal_prm(merlin, "corrected")
    prm[3:9] = 0.0
    prm[10] = 0.0
    cfg = EstimatorConfig()
    q, rv = np.array(cfg.horizontal.q), np.array(cfg.horizontal.r)
    x0, P0 = np.zeros(8), np.eye(8)
    X, *_ = horizontal_filter(t, psi, r, z, zok, tau, prm, q, rv, x0, P0, 0.2, False)
    F = np.zeros((8, 8))
    jac_horizontal(x0, 0.7, 0.0, prm, F)
    h = 0.1
    Phi = np.eye(8) + h * F
    B = np.zeros((8, 2))
    B[1, 0] = B[3, 1] = h / prm[2]
    Hfull = np.zeros((4, 8))
    H_horizontal(0.7, Hfull)
    x, P = x0.copy(), P0.copy()
    for k in range(len(t)):
        rows = zok[k]
        if rows.any():
            H, R = Hfull[rows], np.diag(rv[rows])
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
            x = x + K @ (z[k, rows] - H @ x)
            P = (np.eye(8) - K @ H) @ P  # the short form: equal to Joseph's in exact arithmetic
        assert np.allclose(X[k], x, rtol=1e-8, atol=1e-9)
        x = Phi @ x + B @ tau[k]
        P = Phi @ P @ Phi.T + np.diag(h * h * q)


def test_covariances_stay_symmetric_positive_definite_through_a_long_outage(merlin):
    t, psi, r, z, zok, tau = _synthetic(n=3000, seed=9)
    zok[:, :2] = zok[:, :2] & ~((t > 50) & (t < 250))[:, None]  # 200 s without bottom track
    zok[:, 2:] = False
    cfg = EstimatorConfig()
    out = horizontal_filter(t, psi, r, z, zok, tau, horizontal_prm(merlin, "corrected"), np.array(cfg.horizontal.q),
                            np.array(cfg.horizontal.r), np.zeros(8), np.diag(cfg.horizontal.P0), 0.2, True)
    X, Pd, PF = out[0], out[1], out[7]
    assert np.isfinite(X).all() and np.isfinite(PF).all()
    for k in range(0, len(t), 50):
        P = PF[k]
        assert np.allclose(P, P.T)
        assert np.linalg.eigvalsh(P).min() > -1e-9 * max(1.0, np.abs(P).max())
    # position uncertainty grows while dead reckoning and shrinks... never below what it was
    i_in, i_out = np.searchsorted(t, 60), np.searchsorted(t, 240)
    assert Pd[i_out, 0] > Pd[i_in, 0]


def test_vertical_filter_tracks_a_constant_descent(merlin):
    n = 2000
    t = np.arange(n) * 0.1
    rng = np.random.default_rng(2)
    D = 5 + 0.25 * t
    z = np.column_stack([D + rng.normal(0, 0.01, n), 60 - D + rng.normal(0, 0.05, n)])
    zok = np.ones((n, 2), bool)
    zok[:, 1] = (60 - D) < 30
    cfg = EstimatorConfig()
    X, Pd, innov, Sd, nis, *_ = vertical_filter(t, np.where(zok, z, 0), zok, np.zeros(n), vertical_prm(merlin, "corrected"),
                                                np.array(cfg.vertical.q), np.array(cfg.vertical.r),
                                                np.array([5.0, 0, 0, 0]), np.diag(cfg.vertical.P0), 0.2, False)
    assert X[-1, 1] == pytest.approx(0.25, abs=0.01)
    assert abs(X[-1, 0] - D[-1]) < 0.02 and abs(X[-1, 2] - (60 - D[-1])) < 0.1


# ------------------------------------------------------------------ DVL logic
LOCK_TABLE = [
    # (lock pattern as (seconds, lock) segments, expected states at the end of each segment)
    ([(1.0, False)], [NO_LOCK]),
    ([(2.0, True)], [ACQUIRING]),
    ([(6.0, True)], [LOCKED]),
    ([(6.0, True), (1.0, False)], [LOCKED, DEAD_RECKONING]),
    ([(6.0, True), (1.0, False), (1.0, True)], [LOCKED, DEAD_RECKONING, LOCKED]),
    ([(6.0, True), (4.0, False)], [LOCKED, UNSUITABLE]),
    ([(6.0, True), (4.0, False), (1.0, True)], [LOCKED, UNSUITABLE, ACQUIRING]),
    ([(6.0, True), (4.0, False), (6.0, True)], [LOCKED, UNSUITABLE, LOCKED]),
    ([(2.0, True), (0.5, False)], [ACQUIRING, NO_LOCK]),
    # stuttering: five short losses within 30 s make it unsuitable although each is short
    ([(6.0, True)] + [(0.3, False), (1.0, True)] * 5, [LOCKED] + [DEAD_RECKONING, LOCKED] * 4 + [UNSUITABLE, ACQUIRING]),
]


@pytest.mark.parametrize("pattern,expected", LOCK_TABLE)
def test_dvl_logic_follows_the_transition_table(pattern, expected):
    dt = 0.1
    lock, ends = [], []
    for secs, lk in pattern:
        lock += [lk] * int(round(secs / dt))
        ends.append(len(lock) - 1)
    lock = np.array(lock)
    t = np.arange(len(lock)) * dt
    lp = EstimatorConfig().lock
    s = dvl_logic(t, lock, lp.uptime_s, lp.max_dropout_s, lp.stutter_window_s, lp.stutter_max_drops)
    assert [int(s[i]) for i in ends] == expected


# ------------------------------------------------------------------ checks
def test_wild_points_frozen_and_unstable_are_found():
    rng = np.random.default_rng(1)
    n = 3000
    t = np.arange(n) * 0.1
    x = 0.2 * np.sin(0.01 * t) + rng.normal(0, 0.005, n)
    x[[400, 1234, 2001]] += [3.0, -2.0, 5.0]
    assert set(np.flatnonzero(wild_points(x, 11, 8.0, 0.15))) == {400, 1234, 2001}
    y = rng.normal(0, 0.01, n)
    y[1000:1200] = y[1000]
    fz = frozen(t, y, 10.0)
    assert fz[1001:1200].all() and not fz[1000] and fz.sum() == 199
    valid = np.ones(n, bool)
    valid[2000:2100:7] = False  # toggling every 0.7 s
    us = unstable(t, valid, 10.0, 6)
    assert us[2000:2090].all() and not us[:1900].any()


def test_check_signals_removes_wild_points_and_reports_them():
    import pandas as pd

    rng = np.random.default_rng(6)
    n = 1000
    t = np.arange(n) * 0.1
    df = pd.DataFrame({"t": t, "psi": np.mod(6.2 + 0.001 * t + rng.normal(0, 1e-4, n), 2 * np.pi),
                       "depth": 20 + rng.normal(0, 0.005, n)})
    df.loc[500, "depth"] = 35.0
    clean, codes, findings = check_signals(df, ["psi", "depth"])
    assert np.isnan(clean.loc[500, "depth"]) and codes.loc[500, "depth"] == 9
    assert codes["psi"].sum() == 0  # the 2 pi wrap of the heading is no wild point
    assert list(findings["kind"]) == ["wild_point"] and findings.iloc[0].t_start == 50.0


def test_as_flown_configuration_is_the_thesis_weights():
    assert AS_FLOWN.horizontal.r[:2] == (0.01, 0.01)
    assert AS_FLOWN.horizontal.q == (0.001, 1e-6, 0.001, 1e-6, 0.0, 0.0, 100.0, 100.0)
    assert AS_FLOWN.vertical.r == (0.01, 1.5) and AS_FLOWN.vertical.q == (0.001, 1e-6, 0.001, 1.5)
    assert not AS_FLOWN.horizontal.use_tau and not AS_FLOWN.horizontal.use_water_track


def test_heading_rate_across_the_wrap_and_repeated_timestamps():
    from dpreplay.estimators.stack import heading_rate

    t = np.array([0.0, 0.1, 0.2, 0.2, 0.3, 0.4])
    psi = np.mod(6.2 + 0.5 * t, 2 * np.pi)  # crosses 2 pi -> 0
    psi[3] = np.nan
    r = heading_rate(t, psi)
    assert r[2] == 0.0  # the repeated timestamp
    assert np.allclose(np.delete(r, 2), 0.5)
