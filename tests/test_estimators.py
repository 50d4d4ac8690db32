"""EKFs against finite differences, a linear Kalman filter, closed forms and
filterpy; time, not samples (resampled logs, holes, sub-steps); the gates; the
DVL logic against its transition table; the signal checks on planted faults."""

import os

import numpy as np
import pandas as pd
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from dpreplay.config import replay_settings
from dpreplay.estimators.checks import check_signals, frozen, unit_alive, unstable, wild_points
from dpreplay.estimators.declare import HORIZONTAL, VERTICAL
from dpreplay.estimators import ekf
from dpreplay.estimators.ekf import (ACCEPTED, REJECTED, H_horizontal, f_horizontal, f_vertical, jac_horizontal,
                                     jac_vertical, options_record)
from dpreplay.estimators.lock import (ACQUIRING, DEAD_RECKONING, LOCKED, NO_LOCK, STATE_NAMES, UNSUITABLE, dvl_logic,
                                      transitions)
from dpreplay.estimators.params import (AS_FLOWN, EstimatorConfig, HModel, horizontal_model, step_options,
                                        vertical_model)
from dpreplay.estimators.stack import prepare, run_filter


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
    m = horizontal_model(merlin, variant)
    rng = np.random.default_rng(11)
    for _ in range(200):
        x = rng.normal(0, [5, 0.8, 5, 0.8, 0.4, 0.4, 300, 300])
        psi, r = rng.uniform(0, 2 * np.pi), rng.normal(0, 0.1)
        F = np.zeros((8, 8))
        jac_horizontal(x, psi, r, m, F)

        def f(xx):
            out = np.zeros(8)
            f_horizontal(xx, psi, r, 120.0, -80.0, m, out)
            return out

        assert np.allclose(F, _fd(f, x), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("variant", ["corrected", "as-flown"])
def test_vertical_jacobian_matches_finite_differences(merlin, variant):
    m = vertical_model(merlin, variant)
    rng = np.random.default_rng(12)
    for _ in range(200):
        x = rng.normal(0, [20, 0.6, 5, 400])
        F = np.zeros((4, 4))
        jac_vertical(x, m, F)

        def f(xx):
            out = np.zeros(4)
            f_vertical(xx, 50.0, m, out)
            return out

        assert np.allclose(F, _fd(f, x), rtol=1e-6, atol=1e-7)


def _synthetic(n=600, seed=5, dt=0.1):
    """Arrays the horizontal filter eats: a turning vehicle, lock dropouts, water track."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    psi = np.mod(0.3 + 0.02 * t + 0.3 * np.sin(0.05 * t), 2 * np.pi)
    u, v = 0.3 * np.sin(0.02 * t), 0.1 * np.cos(0.03 * t)
    z = np.column_stack([u + rng.normal(0, 0.01, n), v + rng.normal(0, 0.01, n), u - 0.1 + rng.normal(0, 0.02, n),
                         v + 0.05 + rng.normal(0, 0.02, n)])
    lock = rng.uniform(size=n) > 0.1
    lock[200:225] = False  # 2.5 s: dead reckoning, no soft reset
    zok = np.column_stack([lock, lock, np.ones(n, bool), rng.uniform(size=n) > 0.05])
    tau = np.column_stack([200 * np.sin(0.02 * t), 100 * np.cos(0.03 * t)])
    return t, psi, np.where(zok, z, 0.0), zok, tau


def _opts(decl, cfg, **kw):
    return step_options(decl, getattr(cfg, decl.name), cfg)._replace(**kw)


def horizontal_filter(t, psi, z, zok, tau, m, o, store):
    return ekf.horizontal_filter(t, psi, z, zok, tau, m, options_record(o), store)


def vertical_filter(t, z, zok, tau, m, o, store):
    return ekf.vertical_filter(t, z, zok, tau, m, options_record(o), store)


def _taylor_Q(F, q, h):
    """Van Loan's series to first order in F (the corrected discretisation)."""
    Q = np.diag(q)
    return Q * h + (F @ Q + Q @ F.T) * h * h / 2 + F @ Q @ F.T * h ** 3 / 3


def test_horizontal_filter_agrees_with_filterpy_to_1e9(merlin):
    """filterpy's ExtendedKalmanFilter driven with the same f, F, H, Q, R: from the
    posterior after the first sample (which initialises the velocity from bottom
    track), no gates, water track updating every state."""
    t, psi, z, zok, tau = _synthetic()
    cfg = EstimatorConfig()
    m = horizontal_model(merlin, "corrected")
    o = _opts(HORIZONTAL, cfg, gate2=np.full(2, np.inf), wt_current_only=False, r_window=np.zeros(2), kinematic=False)
    out, _ = horizontal_filter(t, psi, z, zok, tau, m, o, True)

    from scipy.stats import multivariate_normal

    nll = 0.0
    ekf = ExtendedKalmanFilter(dim_x=8, dim_z=4)
    ekf.x, ekf.P = out.x[0].copy(), out.Pf[0].copy()
    ref = np.empty_like(out.x)
    ref[0] = ekf.x
    Hfull = np.zeros((4, 8))
    for k in range(1, len(t)):
        h = t[k] - t[k - 1]
        dpsi = np.angle(np.exp(1j * (psi[k] - psi[k - 1])))
        psi_mid, r = psi[k - 1] + 0.5 * dpsi, dpsi / h  # one sub-step (h <= h_max): the heading at its middle
        F = np.zeros((8, 8))
        jac_horizontal(ekf.x, psi_mid, r, m, F)
        xd = np.zeros(8)
        f_horizontal(ekf.x, psi_mid, r, tau[k - 1, 0], tau[k - 1, 1], m, xd)
        ekf.F = np.eye(8) + h * F  # eq. 5.6
        ekf.Q = _taylor_Q(F, o.q, h)
        x_next = ekf.x + h * xd  # eq. 5.5
        ekf.predict_x = lambda u=0, x_next=x_next: setattr(ekf, "x", x_next)
        ekf.predict()
        H_horizontal(psi[k], Hfull)
        rows = zok[k]
        if rows.any():
            H = Hfull[rows].copy()
            ekf.update(z[k, rows], HJacobian=lambda _x, H=H: H, Hx=lambda x, H=H: H @ x, R=np.diag(o.r[rows]))
            nll -= multivariate_normal.logpdf(ekf.y, cov=ekf.S)
        ref[k] = ekf.x
    assert np.max(np.abs(out.x - ref) / (1 + np.abs(ref))) < 1e-9
    assert np.allclose(out.Pd[-1], np.diag(ekf.P), rtol=1e-9, atol=1e-12)
    assert np.nansum(out.ll[1:]) == pytest.approx(nll, rel=1e-9)  # the likelihood the tuner maximises


def test_kinematic_jacobian_matches_finite_differences():
    """The kinematic model (``f_coast``): random walk (tau = inf) and Gauss-Markov."""
    rng = np.random.default_rng(13)
    for tau_c in (np.inf, 60.0):
        for _ in range(100):
            x = rng.normal(0, [5, 0.8, 5, 0.8, 0.4, 0.4, 0, 0])
            psi, r = rng.uniform(0, 2 * np.pi), rng.normal(0, 0.1)
            F = np.zeros((8, 8))
            ekf.jac_coast(psi, r, tau_c, F)

            def f(xx):
                out = np.zeros(8)
                ekf.f_coast(xx, psi, r, tau_c, out)
                return out

            assert np.allclose(F, _fd(f, x), rtol=1e-6, atol=1e-7)


def test_inertial_jacobian_matches_finite_differences(merlin):
    """The inertial model (``f_inertial``): the kinematic one driven by the level
    acceleration, plus the accelerometers' bias carried as a force (b / M11, b / M22)."""
    rng = np.random.default_rng(14)
    m = horizontal_model(merlin, "corrected")
    for _ in range(100):
        x = rng.normal(0, [5, 0.8, 5, 0.8, 0.4, 0.4, 200, 200])
        psi, r = rng.uniform(0, 2 * np.pi), rng.normal(0, 0.1)
        a_u, a_v = rng.normal(0, 0.1, 2)
        F = np.zeros((8, 8))
        ekf.jac_inertial(psi, r, m, F)

        def f(xx):
            out = np.zeros(8)
            ekf.f_inertial(xx, psi, r, a_u, a_v, m, out)
            return out

        assert np.allclose(F, _fd(f, x), rtol=1e-6, atol=1e-7)
        out = f(x)
        assert out[1] == pytest.approx(a_u + r * x[3] + x[6] / m.m_u, rel=1e-12)  # u_dot = a_u + r v + b_X / M11
        assert out[3] == pytest.approx(a_v - r * x[1] + x[7] / m.m_v, rel=1e-12)


def _accelerating_log(seed, n=1800, psi0=0.5, beta=(0.02, -0.015), outage=(120.0, 135.0)):
    """A vehicle at 10 Hz on a constant heading that speeds up and slows down in surge
    (0.05 m/s^2 for 10 s at a time, one of them inside a 15 s bottom-track outage):
    bottom track with 3 mm/s of noise, the level acceleration as its accelerometers
    give it (a bias ``beta`` per axis and 5 mm/s^2 of noise). Returns t, psi, z, zok,
    the accelerometers' (n, 2), the true surge velocity and north position."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    a_true = np.zeros(n)
    for t0, sign in ((20.0, 1), (50.0, -1), (125.0, 1), (160.0, -1)):
        a_true[(t >= t0) & (t < t0 + 10.0)] = 0.05 * sign
    u = np.concatenate([[0.0], np.cumsum(a_true[:-1] * 0.1)])  # sample k's acceleration acts until k + 1
    N = np.concatenate([[0.0], np.cumsum(u[:-1] * 0.1)]) * np.cos(psi0)
    z = np.zeros((n, 4))
    z[:, 0] = u + rng.normal(0, 0.003, n)
    z[:, 1] = rng.normal(0, 0.003, n)
    zok = np.zeros((n, 4), bool)
    zok[:, :2] = ~((t >= outage[0]) & (t < outage[1]))[:, None]
    acc = np.column_stack([a_true + beta[0], np.full(n, beta[1])]) + rng.normal(0, 0.005, (n, 2))
    return t, np.full(n, psi0), z, zok, acc, u, N


def test_the_inertial_model_learns_the_accelerometers_bias_and_carries_an_acceleration_through_an_outage(merlin):
    """With bottom track the inertial filter learns the accelerometers' bias (the
    bias state is -M11 beta within 3 sigma and 2 mm/s^2); through a 15 s outage in
    which the vehicle speeds up by 0.5 m/s it follows the speed (error under 1 cm/s
    at the end; the kinematic model's random walk misses most of it), and its
    sigma covers the error it makes."""
    beta = (0.02, -0.015)
    t, psi, z, zok, acc, u, N = _accelerating_log(31, beta=beta)
    m = horizontal_model(merlin, "corrected")
    cfg = EstimatorConfig()
    hp = cfg.horizontal
    o = step_options(HORIZONTAL, hp, cfg, False, None, 0.1, float("nan"), 0.1, (m.m_u, m.m_v))
    assert o.inertial and not o.kinematic
    out, _ = horizontal_filter(t, psi, z, zok, acc, m, o, False)
    k = int(np.searchsorted(t, 119.9))  # just before the outage
    for i, b in ((6, beta[0] * m.m_u), (7, beta[1] * m.m_v)):
        assert abs(out.x[k, i] + b) < 3 * np.sqrt(out.Pd[k, i]) and abs(out.x[k, i] + b) < 0.002 * m.m_u
    e = int(np.flatnonzero(~zok[:, 0])[-1])  # the outage's last sample
    assert u[e] - u[k] == pytest.approx(0.5, abs=0.01)  # 10 s at 0.05 m/s^2 inside the outage
    assert abs(out.x[e, 1] - u[e]) < 0.01
    assert abs(out.x[e, 0] - N[e]) < 3 * np.sqrt(out.Pd[e, 0])
    ko = step_options(HORIZONTAL, hp, cfg, False, None, 0.1, float("nan"), np.inf)
    assert ko.kinematic and not ko.inertial  # no accelerations: the kinematic model
    assert step_options(HORIZONTAL, hp, cfg, False, None, 0.1, float("nan"), 1.0).kinematic  # nor at 1 Hz
    kin, _ = horizontal_filter(t, psi, z, zok, np.zeros_like(acc), m, ko, False)
    assert abs(kin.x[e, 1] - u[e]) > 0.2


def test_a_missing_accelerometer_sample_steps_as_the_kinematic_model(merlin):
    """An interval whose acceleration is not measured (NaN: a wild or frozen reading)
    is the kinematic random walk's step: the velocity held, its variance grown by
    kinematic_q_v (not inertial_q_v), the bias held."""
    m = horizontal_model(merlin, "corrected")
    cfg = EstimatorConfig()
    o = step_options(HORIZONTAL, cfg.horizontal, cfg, False, None, 0.1, float("nan"), 0.1, (m.m_u, m.m_v))
    o = o._replace(coast_after_s=np.inf)
    assert o.inertial
    t = np.array([0.0, 0.1])
    z = np.zeros((2, 4))
    z[0, :2] = [0.2, 0.0]
    zok = np.zeros((2, 4), bool)
    zok[0, :2] = True
    acc = np.array([[np.nan, 0.0], [0.0, 0.0]])
    out, _ = horizontal_filter(t, np.zeros(2), z, zok, acc, m, o, True)
    assert out.x[1, 1] == pytest.approx(out.x[0, 1], abs=1e-15)
    assert out.Pd[1, 1] == pytest.approx(out.Pf[0][1, 1] + o.q_hole[1] * 0.1, rel=1e-9)
    assert o.q_hole[1] == cfg.horizontal.kinematic_q_v != o.q[1]


def test_the_kinematic_velocity_is_constant_in_the_level_frame_while_the_vehicle_turns():
    """u_dot = r v, v_dot = -r u: a vehicle spinning at 0.2 rad/s while it drifts
    north at 0.3 m/s keeps its velocity over ground (the body-frame velocity turns)."""
    x = np.array([0.0, 0.3, 0.0, 0.0, 0, 0, 0, 0])
    psi, r, h = 0.0, 0.2, 0.001
    for _ in range(5000):  # 5 s
        xd = np.zeros(8)
        ekf.f_coast(x, psi + 0.5 * r * h, r, np.inf, xd)
        x = x + h * xd
        psi += r * h
    vn, ve = np.cos(psi) * x[1] - np.sin(psi) * x[3], np.sin(psi) * x[1] + np.cos(psi) * x[3]
    assert vn == pytest.approx(0.3, abs=1e-3) and ve == pytest.approx(0.0, abs=1e-3)
    assert x[0] == pytest.approx(1.5, abs=2e-3) and x[2] == pytest.approx(0.0, abs=2e-3)


@pytest.mark.parametrize("wt_noise", [0.1, 0.01])
def test_the_water_tracks_noise_is_matched_from_its_innovations(merlin, wt_noise):
    """A water track of 0.1 m/s noise where R says 0.04: after ten minutes the matched
    R (``ekf._adapt_r``) is the noise's variance within 15 %; a water track quieter
    than the configured R leaves R at that floor; and the current's sigma is honest
    (its error within 3 sigma) although the first updates ran with the small R."""
    df, _, _ = _station_keeping_log(21, wt_noise)
    cfg = EstimatorConfig()
    fi = prepare(df, cfg, merlin)
    out, mem = run_filter(fi.horizontal)
    j = HORIZONTAL.meas_index("u_wt")
    r_cfg = fi.horizontal.opts.r[j]
    r_used = max(mem[0]["r_hat"][j], r_cfg)
    if wt_noise ** 2 > r_cfg:
        assert r_used == pytest.approx(wt_noise ** 2 + 0.01 ** 2 / 12, rel=0.15)
    else:
        assert r_used == r_cfg
    ic = HORIZONTAL.state_index("N_c")
    uc_true = 0.1 * np.cos(0.4) + 0.05 * np.sin(0.4)  # the log's body current (0.1, -0.05) on the chart
    for k in (50, 300, 3000, len(df) - 1):
        assert abs(out.x[k, ic] - uc_true) < 3 * np.sqrt(out.Pd[k, ic]) + 1e-3, k
        assert out.Pd[k, ic] <= fi.horizontal.opts.P0[ic] * (1 + 1e-9)  # never inflated beyond its prior


def test_the_first_updates_of_a_noisy_water_track_weigh_its_samples_alike(merlin):
    """A water track 4.5 times noisier than its configured R (0.18 m/s against 0.04),
    20 seeded station-keeping logs: after 1 and 2 s the current's error is within
    1.3 times that of the plain mean of the samples so far (what a constant seen
    through noise of unknown size is best estimated by). Each update uses the R
    matched with its own sample; with the configured R the first sample took
    nearly all the weight and the error was 1.6 times that mean's."""
    ic, je = HORIZONTAL.state_index("N_c"), HORIZONTAL.state_index("E_c")
    c, s = np.cos(0.4), np.sin(0.4)
    Nc, Ec = c * 0.1 + s * 0.05, s * 0.1 - c * 0.05  # the log's body current (0.1, -0.05) on the chart
    e2 = {10: [], 20: []}
    for seed in range(20):
        df, _, _ = _station_keeping_log(seed, 0.18, n=120)
        out, _ = run_filter(prepare(df, EstimatorConfig(), merlin).horizontal)
        for k in e2:
            e2[k].append((out.x[k, ic] - Nc) ** 2 + (out.x[k, je] - Ec) ** 2)
    for k, e in e2.items():
        mean_sigma = 0.18 * np.sqrt(2.0 / (k + 1))  # both axes, the mean of k + 1 samples
        assert np.sqrt(np.mean(e)) <= 1.3 * mean_sigma, (k, np.sqrt(np.mean(e)), mean_sigma)


def test_a_matched_group_is_not_gated_before_its_noise_is_known(merlin):
    """A noisy water track (0.18 m/s) whose first sample says there is no current
    (0.11 m/s off, an innovation smaller than the prior's sigma, so it says nothing
    of R): the first ``R_GATE_N`` updates are all taken (the gate has no noise figure
    yet: with the configured R most of the next were rejected), the current is
    within 3 sigma of the truth after 2 s, and a 2 m/s outlier later is rejected."""
    ig, wt = HORIZONTAL.state_index("E_c"), [g.name for g in HORIZONTAL.groups].index("water_track")
    df, _, _ = _station_keeping_log(4, 0.18, n=120)
    args = prepare(df, EstimatorConfig(), merlin).horizontal
    j = HORIZONTAL.meas_index("u_wt")
    args.z[0, j:j + 2] = args.z[0, :2]  # past the signal checks: the first sample says there is no current
    args.z[60, j] += 2.0
    out, _ = run_filter(args)
    assert (out.flag[:ekf.R_GATE_N, wt] == ACCEPTED).all()
    assert out.flag[60, wt] == REJECTED
    Ec = np.sin(0.4) * 0.1 - np.cos(0.4) * 0.05
    assert abs(out.x[20, ig] - Ec) < 3 * np.sqrt(out.Pd[20, ig])


@pytest.mark.parametrize("q_true", [1e-2, 1e-4])
def test_the_kinematic_velocity_density_is_matched_to_bottom_tracks_innovations(merlin, q_true):
    """A vehicle whose velocity over ground is a random walk of density q_true, bottom
    track at 1 Hz with 5 mm/s noise, no force and no accelerometers (the kinematic
    model), 20 minutes: where q_true is ten times the configured 1e-3 the matched
    density (``ekf._adapt_q``) is q_true within 25 % and bottom track's NIS per dof
    is near 1 (with the configured density it is 10); where q_true is below it
    the configured density is the floor the filter keeps."""
    rng = np.random.default_rng(8)
    n = 1200
    t = np.arange(n, dtype=float)
    u, v = (np.cumsum(rng.normal(0.0, np.sqrt(q_true), n)) for _ in range(2))
    df = pd.DataFrame({"t": t, "psi": np.full(n, 0.3), "u_bt": u + rng.normal(0, 0.005, n),
                       "v_bt": v + rng.normal(0, 0.005, n), "bottom_lock": np.ones(n), "depth": np.full(n, 20.0)})
    fi = prepare(df, EstimatorConfig(), merlin)
    assert fi.horizontal.opts.kinematic and fi.horizontal.opts.q_window == 30.0
    out, mem = run_filter(fi.horizontal)
    q_cfg = fi.horizontal.opts.q[HORIZONTAL.state_index("u_s")]
    q_used = ekf.q_velocity(options_record(fi.horizontal.opts)[0], mem[0])
    j = HORIZONTAL.meas_index("u_bt")
    nis = np.nanmean(out.innov[100:, j:j + 2] ** 2 / out.S[100:, j:j + 2])
    if q_true > q_cfg:
        assert q_used == pytest.approx(q_true, rel=0.25)
        assert 0.7 < nis < 1.4
    else:
        assert q_used == q_cfg
        assert nis < 1.0  # the floor is conservative here


def test_the_smoother_keeps_a_real_change_and_drops_an_outlier():
    """``hindsight``: a run of gated measurements that ended in a re-admission was
    real (kept for the RTS pass); an isolated rejection followed by an accepted
    measurement like the prediction was an outlier (dropped)."""
    from types import SimpleNamespace

    from dpreplay.estimators.ekf import READMITTED
    from dpreplay.estimators.stack import hindsight

    n = 10
    flag = np.full((n, 2), ACCEPTED, np.int8)
    flag[2, 0] = REJECTED  # an outlier: the next one is like the prediction
    flag[5:7, 0] = REJECTED  # a step: re-admitted at 7
    flag[7, 0] = READMITTED
    innov = np.zeros((n, 4))
    innov[2, :2] = 1.5
    innov[5:8, :2] = 0.5
    zok = np.ones((n, 4), bool)
    kept = hindsight(zok, SimpleNamespace(flag=flag, innov=innov), HORIZONTAL.group_rows())
    assert not kept[2, :2].any() and kept[5:8, :2].all() and kept[:, 2:].all()
    assert kept.sum() == zok.sum() - 2


def _hindsight_oracle(zok, flag, innov, groups):
    """``hindsight`` written plainly (numpy over the runs, as it was before it was compiled)."""
    from dpreplay.estimators.ekf import NONE, READMITTED

    zok = zok.copy()
    for g, (first, cnt) in enumerate(groups):
        fl, rows = flag[:, g], slice(first, first + cnt)
        seen = np.flatnonzero(fl != NONE)
        edges = np.diff(np.concatenate([[0], (fl[seen] == REJECTED).astype(np.int8), [0]]))
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            run, nxt = seen[a:b], (fl[seen[b]] if b < len(seen) else NONE)
            real = nxt == READMITTED
            if nxt == ACCEPTED:
                y = np.nan_to_num(innov[seen[b], rows])
                with np.errstate(invalid="ignore"), __import__("warnings").catch_warnings():
                    __import__("warnings").simplefilter("ignore")
                    mu = np.nanmean(innov[run, rows], axis=0)
                real = float(np.sum((y - mu) ** 2)) < float(np.sum(y ** 2))
            if not real:
                zok[run, rows] = False
    return zok


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(0, 2 ** 31 - 1), st.integers(2, 300))
def test_hindsight_compiled_equals_its_plain_numpy_oracle(seed, n):
    """The compiled ``hindsight`` against the plain numpy one, on seeded random
    gate outcomes of both groups (accepted, rejected, re-admitted, reset, skipped,
    unmeasured samples inside runs) and innovations with NaNs: the same
    measurements kept, every time."""
    from types import SimpleNamespace

    from dpreplay.estimators.stack import hindsight

    rng = np.random.default_rng(seed)
    flag = rng.choice(6, size=(n, 2), p=[0.25, 0.3, 0.3, 0.05, 0.05, 0.05]).astype(np.int8)
    innov = rng.normal(0.0, 1.0, (n, 4))
    innov[rng.uniform(size=(n, 4)) < 0.1] = np.nan
    zok = rng.uniform(size=(n, 4)) < 0.9
    groups = HORIZONTAL.group_rows()
    want = _hindsight_oracle(zok, flag, innov, groups)
    got = hindsight(zok, SimpleNamespace(flag=flag, innov=innov), groups)
    assert np.array_equal(got, want)


def test_linear_special_case_equals_a_linear_kalman_filter(merlin):
    """No damping, no frame rotation, constant heading: f is linear and the EKF is a Kalman filter."""
    t, psi, z, zok, tau = _synthetic(seed=8)
    psi = np.full_like(psi, 0.7)
    m = horizontal_model(merlin, "corrected")._replace(X_u=0.0, X_uu=0.0, X_uu_neg=0.0, Y_v=0.0, Y_vv=0.0,
                                                        Y_vv_neg=0.0, coupling=False)
    cfg = EstimatorConfig()
    o = _opts(HORIZONTAL, cfg, gate2=np.full(2, np.inf), wt_current_only=False, P0=np.ones(8))
    out, _ = horizontal_filter(t, psi, z, zok, tau, m, o, True)
    F = np.zeros((8, 8))
    jac_horizontal(np.zeros(8), 0.7, 0.0, m, F)
    h = 0.1
    Phi = np.eye(8) + h * F
    Qd = _taylor_Q(F, o.q, h)
    B = np.zeros((8, 2))
    B[1, 0] = B[3, 1] = h / m.m_in
    Hfull = np.zeros((4, 8))
    H_horizontal(0.7, Hfull)
    x, P = out.x[0].copy(), out.Pf[0].copy()
    for k in range(1, len(t)):
        x = Phi @ x + B @ tau[k - 1]
        P = Phi @ P @ Phi.T + Qd
        rows = zok[k]
        if rows.any():
            H, R = Hfull[rows], np.diag(o.r[rows])
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
            x = x + K @ (z[k, rows] - H @ x)
            P = (np.eye(8) - K @ H) @ P  # the short form: equal to Joseph's in exact arithmetic
        assert np.allclose(out.x[k], x, rtol=1e-8, atol=1e-9)


def _cv_setup(merlin):
    """The horizontal filter as a constant-velocity model: position N integrates a
    random-walk velocity u (heading 0, no damping, no bias, no current)."""
    m = horizontal_model(merlin, "corrected")._replace(X_u=0.0, X_uu=0.0, X_uu_neg=0.0, Y_v=0.0, Y_vv=0.0,
                                                        Y_vv_neg=0.0, coupling=False)
    cfg = EstimatorConfig()
    q = np.array([3e-4, 2e-3, 3e-4, 2e-3, 0, 0, 0, 0])
    P0 = np.array([0.5, 0.04, 0.5, 0.04, 0, 0, 0, 0])
    return m, cfg, q, P0


@pytest.mark.parametrize("h_max", [0.005, 0.2, 1.0, 7.0])
def test_covariance_after_a_gap_is_the_closed_form_whatever_the_sub_step(merlin, h_max):
    """A 7 s hole after one update: P_NN = P_NN+ + 2 T P_Nu+ + T^2 P_uu+ + q_u T^3 / 3 + q_N T,
    P_uu = P_uu+ + q_u T, whatever h_max (to 1e-9)."""
    m, cfg, q, P0 = _cv_setup(merlin)
    o = _opts(HORIZONTAL, cfg, q=q, P0=P0, h_max=h_max, reset_after_s=np.inf, coast_after_s=np.inf, hole_s=np.inf)
    t = np.array([0.0, 7.0])
    z = np.zeros((2, 4))
    z[0, :2] = [0.2, -0.1]
    zok = np.zeros((2, 4), bool)
    zok[0, :2] = True
    out, _ = horizontal_filter(t, np.zeros(2), z, zok, np.zeros((2, 2)), m, o, True)
    Pp = out.Pf[0]
    T = 7.0
    qN, qu = q[0], q[1]
    want_NN = Pp[0, 0] + 2 * T * Pp[0, 1] + T * T * Pp[1, 1] + qu * T ** 3 / 3 + qN * T
    assert out.Pd[1, 0] == pytest.approx(want_NN, rel=1e-9)
    assert out.Pd[1, 1] == pytest.approx(Pp[1, 1] + qu * T, rel=1e-9)
    assert out.x[1, 0] == pytest.approx(out.x[0, 0] + T * out.x[0, 1], rel=1e-12)


def test_process_noise_is_a_density_per_second(merlin):
    """A 2 s gap adds q_b * 2 s to the bias variance at 0.2 s sub-steps and at 10 Hz alike."""
    cfg = EstimatorConfig()
    m = horizontal_model(merlin, "corrected")
    o = _opts(HORIZONTAL, cfg, reset_after_s=np.inf)
    t10 = np.arange(21) * 0.1
    zok10 = np.zeros((21, 4), bool)
    zok10[0, :2] = True
    z10 = np.zeros((21, 4))
    a, _ = horizontal_filter(t10, np.zeros(21), z10, zok10, np.zeros((21, 2)), m, o, False)
    b, _ = horizontal_filter(np.array([0.0, 2.0]), np.zeros(2), z10[[0, 20]], zok10[[0, 20]], np.zeros((2, 2)), m, o, False)
    grow_a = a.Pd[20, 6] - a.Pd[0, 6]
    grow_b = b.Pd[1, 6] - b.Pd[0, 6]
    assert grow_a == pytest.approx(o.q[6] * 2.0, rel=1e-6) and grow_b == pytest.approx(grow_a, rel=1e-9)


@pytest.mark.parametrize("hole", [1.9, 2.1, 7.0])
def test_across_a_hole_the_kinetic_filter_propagates_as_the_kinematic_one(merlin, hole):
    """No line for longer than ``hole_s`` (2 s): the force across it is unknown, so
    the kinetic filter steps the interval as the kinematic model does (the
    velocity a random walk of ``kinematic_q_v``, no force, no damping), with its
    own densities on the other states: the closed form P_uu = P_uu+ + q_v T,
    P_NN = P_NN+ + 2 T P_Nu+ + T^2 P_uu+ + q_v T^3 / 3 + q_N T and the bias
    variance grown by q_b T; a shorter silence is the kinetic model's own step
    (the force at the first ping balanced by the bias: the velocity held either way)."""
    cfg = EstimatorConfig()
    m = horizontal_model(merlin, "corrected")
    o = _opts(HORIZONTAL, cfg, reset_after_s=np.inf, coast_after_s=np.inf)
    assert o.hole_s == cfg.horizontal.hole_s == 2.0 and not o.kinematic
    t = np.array([0.0, hole])
    z = np.zeros((2, 4))
    z[0, :2] = [0.3, -0.1]
    zok = np.zeros((2, 4), bool)
    zok[0, :2] = True
    tau = np.array([[400.0, -200.0], [0.0, 0.0]])
    out, _ = horizontal_filter(t, np.zeros(2), z, zok, tau, m, o, True)
    Pp = out.Pf[0]
    qv, qN, qb = cfg.horizontal.kinematic_q_v, o.q[0], o.q[6]
    kinetic = hole <= o.hole_s
    if kinetic:  # the kinetic step: the bias (still near its prior) drives the velocity's variance
        assert out.Pd[1, 1] > 10 * (Pp[1, 1] + qv * hole)
        return
    assert out.x[1, 1] == pytest.approx(out.x[0, 1], abs=1e-12)  # no force, no damping: the velocity held
    assert out.x[1, 0] == pytest.approx(out.x[0, 0] + hole * out.x[0, 1], rel=1e-12)
    assert out.Pd[1, 1] == pytest.approx(Pp[1, 1] + qv * hole, rel=1e-9)
    want_NN = Pp[0, 0] + 2 * hole * Pp[0, 1] + hole ** 2 * Pp[1, 1] + qv * hole ** 3 / 3 + qN * hole
    assert out.Pd[1, 0] == pytest.approx(want_NN, rel=1e-9)
    assert out.Pd[1, 6] == pytest.approx(Pp[6, 6] + qb * hole, rel=1e-9)


def test_heading_is_interpolated_through_the_sub_steps(merlin):
    """A 10 s hole while the heading turns 90 deg at constant surge: the position
    follows the arc (R (1 - cos, sin)), not the chord of a held heading."""
    m, cfg, q, P0 = _cv_setup(merlin)
    o = _opts(HORIZONTAL, cfg, q=q * 0, P0=P0, h_max=0.01, reset_after_s=np.inf, coast_after_s=np.inf, hole_s=np.inf)
    t = np.array([0.0, 10.0])
    psi = np.array([0.0, np.pi / 2])
    z = np.zeros((2, 4))
    z[0, :2] = [0.5, 0.0]
    zok = np.zeros((2, 4), bool)
    zok[0, :2] = True
    out, _ = horizontal_filter(t, psi, z, zok, np.zeros((2, 2)), m, o, False)
    Rr = 0.5 * 10 / (np.pi / 2)  # radius of the arc
    u0 = out.x[0, 1]
    assert out.x[1, 0] == pytest.approx(Rr * np.sin(np.pi / 2) * u0 / 0.5, abs=1e-3)
    assert out.x[1, 2] == pytest.approx(Rr * (1 - np.cos(np.pi / 2)) * u0 / 0.5, abs=1e-3)


def test_covariances_stay_symmetric_positive_definite_and_bounded_through_a_long_outage(merlin):
    """200 s without bottom track: P stays SPD, the position sigma grows like a random
    walk of the coasting velocity error (2 sigma^2 tau per second), not without bound."""
    t, psi, z, zok, tau = _synthetic(n=3000, seed=9)
    zok[:, :2] = zok[:, :2] & ~((t > 50) & (t < 250))[:, None]
    zok[:, 2:] = False
    cfg = EstimatorConfig()
    o = _opts(HORIZONTAL, cfg)
    out, _ = horizontal_filter(t, psi, z, zok, tau, horizontal_model(merlin, "corrected"), o, True)
    assert np.isfinite(out.x).all() and np.isfinite(out.Pf).all()
    for k in range(0, len(t), 50):
        P = out.Pf[k]  # (symmetric by construction: the kernels write both halves from one value)
        assert np.linalg.eigvalsh(P).min() > -1e-9 * max(1.0, np.abs(P).max())
    i_in, i_out = np.searchsorted(t, 60), np.searchsorted(t, 249)
    assert out.Pd[i_out, 0] > out.Pd[i_in, 0]
    # the bound: DR with the model for coast_after_s, then the Gauss-Markov random walk
    sig = cfg.horizontal.coast_sigma_v
    rw = 2 * sig ** 2 * cfg.horizontal.coast_tau_s * 200.0
    assert out.Pd[i_out, 0] < 2 * rw + 100.0
    assert np.sqrt(out.Pd[i_out, 1]) < 2 * sig  # the velocity sigma settles at the coasting sigma


def test_no_jump_when_bottom_track_returns_after_an_outage(merlin):
    """After 60 s of dead reckoning the returning bottom track disagrees with the
    estimate by 0.4 m/s: the outage has widened the velocity's variance, so the
    measurement passes its gate (no forced reset), the velocity takes it and the
    position moves by no more than the velocity allows over one step."""
    n = 1200
    t = np.arange(n) * 0.1
    u_true = np.where(t < 30, 0.2, 0.6)  # the vehicle speeds up while the DVL is out
    z = np.column_stack([u_true, np.zeros(n), np.zeros(n), np.zeros(n)])
    zok = np.zeros((n, 4), bool)
    zok[:, :2] = ((t < 30) | (t >= 90))[:, None]
    cfg = EstimatorConfig()
    out, mem = horizontal_filter(t, np.zeros(n), z, zok, np.zeros((n, 2)), horizontal_model(merlin, "corrected"),
                                 _opts(HORIZONTAL, cfg), False)
    k = np.searchsorted(t, 90.0)
    step = np.abs(np.diff(out.x[:, 0]))
    vel = np.abs(out.x[1:, 1])
    assert (step <= (vel + 0.5) * 0.1 + 1.0).all()
    assert step[k - 1] < 0.1  # the return moved the position by a few centimetres, not by 0.4 m/s x 60 s
    assert out.x[k, 1] == pytest.approx(0.6, abs=0.01)  # the velocity took the measurement
    assert out.flag[k, 0] == ACCEPTED and mem[0]["n_reset"][0] == 0 and mem[0]["n_rejected"][0] == 0


def test_a_long_hole_restarts_velocity_current_and_bias(merlin):
    cfg = EstimatorConfig()
    t = np.concatenate([np.arange(100) * 0.1, 3600.0 + np.arange(100) * 0.1])
    n = len(t)
    z = np.zeros((n, 4))
    z[:, 0] = 0.3
    zok = np.zeros((n, 4), bool)
    zok[:, :2] = True
    out, mem = horizontal_filter(t, np.zeros(n), z, zok, np.zeros((n, 2)), horizontal_model(merlin, "corrected"),
                                 _opts(HORIZONTAL, cfg), False)
    assert mem[0]["n_gaps"] == 1
    jump = out.x[100, 0] - out.x[99, 0]
    tau_c = cfg.horizontal.coast_tau_s
    assert jump == pytest.approx(0.3 * tau_c * (1 - np.exp(-(3600 - 9.9) / tau_c)), rel=0.05)  # the Gauss-Markov travel
    assert np.sqrt(out.Pd[100, 0]) < np.sqrt(2 * cfg.horizontal.coast_sigma_v ** 2 * tau_c * 3600) * 1.1
    assert np.isfinite(out.x).all()


def test_vertical_filter_tracks_a_constant_descent(merlin):
    n = 2000
    t = np.arange(n) * 0.1
    rng = np.random.default_rng(2)
    D = 5 + 0.25 * t
    z = np.column_stack([D + rng.normal(0, 0.01, n), 60 - D + rng.normal(0, 0.05, n)])
    zok = np.ones((n, 2), bool)
    zok[:, 1] = (60 - D) < 30
    cfg = EstimatorConfig()
    out, _ = vertical_filter(t, np.where(zok, z, 0), zok, np.zeros(n), vertical_model(merlin, "corrected"),
                             _opts(VERTICAL, cfg), False)
    assert out.x[-1, 1] == pytest.approx(0.25, abs=0.01)
    assert abs(out.x[-1, 0] - D[-1]) < 0.02 and abs(out.x[-1, 2] - (60 - D[-1])) < 0.1
    assert out.x[0, 0] == pytest.approx(z[0, 0], abs=1e-3)  # the first depth initialises the state


def test_the_printed_vertical_phi_cannot_estimate_the_bias(merlin):
    """A constant descent at 0.25 m/s with no tau_Z is held by a bias b_Z against the
    damping (Z_ww 0.25^2 = 158 N). With Phi(2,4) = h/m the filter finds it; with the
    0 that 6.1.3 prints there (phi_bias false) the bias gets no gain and stays at its
    start value, and the damping pulls the estimated depth rate short of the true one."""
    n = 3000
    t = np.arange(n) * 0.1
    rng = np.random.default_rng(5)
    D = 5 + 0.25 * t
    z = np.column_stack([D + rng.normal(0, 0.01, n), np.zeros(n)])
    zok = np.column_stack([np.ones(n, bool), np.zeros(n, bool)])
    cfg = EstimatorConfig()
    runs = {pb: vertical_filter(t, np.where(zok, z, 0), zok, np.zeros(n), vertical_model(merlin, "corrected", pb),
                                _opts(VERTICAL, cfg), False)[0] for pb in (True, False)}
    drag = merlin.D_q[2] * 0.25 ** 2
    assert runs[True].x[-1, 3] == pytest.approx(drag, rel=0.2)
    assert runs[False].x[:, 3].max() == runs[False].x[:, 3].min() == 0.0
    assert runs[True].x[-1, 1] == pytest.approx(0.25, abs=0.005)
    assert runs[False].x[-1, 1] < 0.24  # 0.22 here: the unmodelled drag is taken out of the rate


# ------------------------------------------------------------------ gates
def _station_keeping_log(seed, wt_noise, wt_bias=0.0, n=6000):
    """A vehicle wandering slowly about a point (10 Hz), heading constant; bottom
    track 5 mm/s noise; water track with its own noise and bias."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    u = 0.05 * np.sin(0.05 * t) + 0.02 * np.sin(0.013 * t + 1)
    v = 0.04 * np.cos(0.031 * t)
    psi = np.full(n, 0.4)
    c, s = np.cos(psi), np.sin(psi)
    N = np.concatenate([[0], np.cumsum((c * u - s * v)[:-1] * 0.1)])
    E = np.concatenate([[0], np.cumsum((s * u + c * v)[:-1] * 0.1)])
    uc, vc = 0.1, -0.05  # current in the body-seabed frame (constant heading)
    df = pd.DataFrame({"t": t, "psi": psi, "u_bt": u + rng.normal(0, 0.005, n), "v_bt": v + rng.normal(0, 0.005, n),
                       "u_wt": u - uc + wt_bias + rng.normal(0, wt_noise, n), "v_wt": v - vc + rng.normal(0, wt_noise, n),
                       "bottom_lock": np.ones(n, bool), "depth": 20 + rng.normal(0, 0.01, n)})
    return df, N, E


def _dead_reckoning(df):
    t = df.t.to_numpy()
    c, s = np.cos(df.psi.to_numpy()), np.sin(df.psi.to_numpy())
    u, v = df.u_bt.to_numpy(), df.v_bt.to_numpy()
    N = np.concatenate([[0], np.cumsum((c * u - s * v)[:-1] * np.diff(t))])
    E = np.concatenate([[0], np.cumsum((s * u + c * v)[:-1] * np.diff(t))])
    return N, E


@pytest.mark.parametrize("noise,bias", [(0.15, 0.0), (0.04, 0.3), (0.3, -0.2)])
def test_a_mis_specified_water_track_cannot_make_the_filter_worse_than_bottom_track(merlin, noise, bias):
    """Water track four to eight times noisier than R says, or biased: its R is
    matched to the innovations (``ekf._adapt_r``), the gate counts what it still
    rejects, and the position stays within dead reckoning's error."""
    df, N, E = _station_keeping_log(3, noise, bias)
    cfg = EstimatorConfig()
    fi = prepare(df, cfg, merlin)
    out, mem = run_filter(fi.horizontal)
    e_f = np.sqrt(np.mean((out.x[:, 0] - N) ** 2 + (out.x[:, 2] - E) ** 2))
    Nd, Ed = _dead_reckoning(df)
    e_dr = np.sqrt(np.mean((Nd - N) ** 2 + (Ed - E) ** 2))
    assert e_f <= 1.05 * e_dr + 1e-3, (e_f, e_dr)
    assert mem[0]["n_rejected"][1] == (out.flag[:, 1] == REJECTED).sum()
    wt = HORIZONTAL.meas_index("u_wt")
    assert mem[0]["r_hat"][wt] > 0.8 * noise ** 2  # the matched R holds the noise the log has


def test_a_bottom_track_outlier_is_rejected_and_a_real_step_readmitted(merlin):
    df, N, E = _station_keeping_log(4, 0.04, n=3000)
    df.loc[1000, "u_bt"] += 1.5  # one outlier
    df.loc[2000:, "u_bt"] += 0.5  # a real change (a tether takes the vehicle away)
    from dataclasses import replace

    from dpreplay.estimators.checks import CheckParams

    cfg = replace(EstimatorConfig(), checks=CheckParams(wild_k=1e12))  # the gate alone, no wild-point check
    fi = prepare(df.drop(columns=["u_wt", "v_wt"]), cfg, merlin)
    out, mem = run_filter(fi.horizontal)
    assert out.flag[1000, 0] == REJECTED and out.flag[1001, 0] == ACCEPTED
    assert abs(out.x[1000, 1] - df.u_bt[999]) < 0.05  # the outlier did not move the velocity
    assert out.x[-1, 1] == pytest.approx(df.u_bt.iloc[-100:].mean(), abs=0.02)  # the step was taken in
    # the position caught up with the velocity the rejected measurements had
    k = 2000 + int(np.argmax(out.flag[2000:, 0] != REJECTED))
    assert k > 2000 and out.x[k, 0] - out.x[1999, 0] == pytest.approx((k - 1999) * 0.1 * df.u_bt[2000:k].mean() * np.cos(0.4), rel=0.2)



@pytest.mark.parametrize("with_wt", [False, True])
def test_a_rejection_run_that_proves_real_is_stepped_again_as_if_accepted(merlin, with_wt):
    """A tether pull (bottom track steps by 0.5 m/s, beyond the 10-sigma gate) is
    rejected, then re-admitted: the run is stepped again from the state before it
    with the gate open, so from the re-admission on the filter is, to the last bit,
    the filter that never gated bottom track (``ekf.horizontal_step``); the rows of
    the run stay as given and the counters say what happened."""
    from dataclasses import replace

    from dpreplay.estimators.checks import CheckParams
    from dpreplay.estimators.ekf import EV_RESTEP, READMITTED

    df, N, E = _station_keeping_log(5, 0.04, n=2500)
    df.loc[2000:, "u_bt"] += 0.5
    df.loc[2001, ["u_bt", "v_bt"]] = np.nan  # a missing ping inside the run is stepped again too
    if not with_wt:
        df = df.drop(columns=["u_wt", "v_wt"])
    cfg = replace(EstimatorConfig(), checks=CheckParams(wild_k=1e12))
    out, mem = run_filter(prepare(df, cfg, merlin).horizontal)
    h = cfg.horizontal
    open_cfg = replace(cfg, horizontal=replace(h, gate_sigma={**h.gate_sigma, "bottom_track": 0.0}))
    ref, _ = run_filter(prepare(df, open_cfg, merlin).horizontal)
    fl = out.flag[:, 0]
    k = 2000 + int(np.argmax((fl[2000:] != REJECTED) & (fl[2000:] != 0)))
    assert fl[2000] == REJECTED and fl[2001] == 0 and k >= 2002 and fl[k] == READMITTED and out.event[k] & EV_RESTEP
    assert (ref.flag[:, 0] != REJECTED).all()
    assert not np.array_equal(out.x[k - 1], ref.x[k - 1])  # the run's rows as the gated filter gave them
    np.testing.assert_array_equal(out.x[k:], ref.x[k:])
    np.testing.assert_array_equal(out.Pd[k:], ref.Pd[k:])
    assert mem[0]["n_rejected"][0] == (fl == REJECTED).sum() > 0
    assert mem[0]["n_readmitted"][0] == (fl == READMITTED).sum() == 1
    assert mem[0]["n_accepted"][0] == np.isin(fl, (ACCEPTED, READMITTED, 4)).sum()  # 4: the first ping, a reset



def test_a_bottom_track_jump_the_water_track_of_the_same_ping_shows_is_taken_at_once(merlin):
    """Bottom track 0.5 m/s off the prediction is beyond its gate; when the water
    track of the same ping shows the same change (water track + current within its
    gate of bottom track) it is a real change, taken at once (``ekf._water_track_agrees``);
    the same jump in bottom track alone is an outlier, rejected."""
    from dataclasses import replace

    from dpreplay.estimators.checks import CheckParams

    cfg = replace(EstimatorConfig(), checks=CheckParams(wild_k=1e12))
    for both in (True, False):
        df, N, E = _station_keeping_log(6, 0.04, n=2500)
        df.loc[2000, "u_bt"] += 0.5
        if both:
            df.loc[2000, "u_wt"] += 0.5
        out, _ = run_filter(prepare(df, cfg, merlin).horizontal)
        assert out.flag[2000, 0] == (ACCEPTED if both else REJECTED), both
        assert (out.flag[1000:2000, 0] == ACCEPTED).all()  # before it, every ping accepted as usual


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
    # re-approval clears the loss memory: after the stutter and a full uptime, one dropout is a dropout
    ([(6.0, True)] + [(0.3, False), (1.0, True)] * 5 + [(6.0, True), (0.3, False), (1.0, True)],
     [LOCKED] + [DEAD_RECKONING, LOCKED] * 4 + [UNSUITABLE, ACQUIRING, LOCKED, DEAD_RECKONING, LOCKED]),
]


def _pattern(pattern, dt=0.1):
    lock, ends = [], []
    for secs, lk in pattern:
        lock += [lk] * int(round(secs / dt))
        ends.append(len(lock) - 1)
    return np.arange(len(lock)) * dt, np.array(lock), ends


def _logic(t, lock):
    lp = EstimatorConfig().lock
    return dvl_logic(t, lock, lp.uptime_s, lp.max_dropout_s, lp.stutter_window_s, lp.stutter_max_drops)


@pytest.mark.parametrize("pattern,expected", LOCK_TABLE)
def test_dvl_logic_follows_the_transition_table(pattern, expected):
    t, lock, ends = _pattern(pattern)
    s, _ = _logic(t, lock)
    assert [int(s[i]) for i in ends] == expected


def test_dvl_logic_counts_seconds_not_samples():
    """A loss at t = 10.0 and the next locked sample at 14.0: 4 s > max_dropout_s,
    so UNSUITABLE (at 13.0) then ACQUIRING, not back to LOCKED."""
    t = np.concatenate([np.arange(0, 10, 0.5), [10.0, 14.0, 14.5]])
    lock = np.concatenate([np.ones(20, bool), [False, True, True]])
    s, tu = _logic(t, lock)
    assert int(s[19]) == LOCKED and int(s[20]) == DEAD_RECKONING and int(s[21]) == ACQUIRING
    tr = transitions(t, s, tu)
    assert ("dead_reckoning", "unsuitable") in [(a, b) for _, a, b in tr]
    assert [x for x in tr if x[2] == "unsuitable"][0][0] == pytest.approx(13.0)


def test_a_hole_in_the_log_is_a_loss():
    """Lock on both sides of a 10 s hole: not LOCKED through it."""
    t = np.concatenate([np.arange(0, 20, 0.1), 30 + np.arange(0, 10, 0.1)])
    s, tu = _logic(t, np.ones(len(t), bool))
    k = np.searchsorted(t, 30.0)
    assert int(s[k - 1]) == LOCKED and int(s[k]) == ACQUIRING and int(s[k + 60]) == LOCKED
    assert tu[k] == pytest.approx(t[k - 1] + 3.0)


@pytest.mark.parametrize("rate", [0.5, 1.0, 2.0, 10.0])
def test_dvl_logic_gives_the_same_state_sequence_at_any_rate(rate):
    """One lock history sampled at 0.5, 1, 2 and 10 Hz: the same states in the same
    order, each entered within one sample interval of the 10 Hz time."""
    def lock_at(tt):
        return ~(((tt >= 20) & (tt < 21)) | ((tt >= 40) & (tt < 50)))

    def sequence(dt):
        t = np.arange(0, 70, dt)
        s, tu = _logic(t, lock_at(t))
        return [(b, a) for a, _, b in transitions(t, s, tu)]

    ref, got = sequence(0.1), sequence(1.0 / rate)
    assert [s for s, _ in got] == [s for s, _ in ref]
    for (_, a), (_, b) in zip(got, ref):
        assert abs(a - b) <= 1.0 / rate + 1e-9


@pytest.mark.parametrize("rate", [0.5, 1.0, 2.0, 10.0])
def test_the_filter_integrates_the_same_track_at_any_rate(merlin, rate):
    """A vehicle circling at 0.3 m/s for 120 s, bottom track at 0.5..10 Hz: the
    estimated track ends within 2 % of the travel of the 10 Hz one."""
    def run(dt):
        t = np.arange(0, 120 + 1e-9, dt)
        psi = np.mod(0.01 * t, 2 * np.pi)
        df = pd.DataFrame({"t": t, "psi": psi, "u_bt": np.full(len(t), 0.3), "v_bt": np.zeros(len(t)),
                           "bottom_lock": np.ones(len(t), bool)})
        out, _ = run_filter(prepare(df, EstimatorConfig(), merlin).horizontal)
        return out.x[-1, [0, 2]]
    ref, got = run(0.1), run(1.0 / rate)
    assert np.hypot(*(got - ref)) < 0.02 * 0.3 * 120


# ------------------------------------------------------------------ checks
def test_wild_points_frozen_and_unstable_are_found():
    rng = np.random.default_rng(1)
    n = 3000
    t = np.arange(n) * 0.1
    x = 0.2 * np.sin(0.01 * t) + rng.normal(0, 0.005, n)
    x[[400, 1234, 2001]] += [3.0, -2.0, 5.0]
    assert set(np.flatnonzero(wild_points(t, x, 1.0, 5, 8.0, 0.15))) == {400, 1234, 2001}
    # the same samples 4 s apart: no window holds five of them, nothing is judged wild
    assert not wild_points(t * 40, x, 1.0, 5, 8.0, 0.15).any()
    y = rng.normal(0, 0.01, n)
    y[1000:1200] = y[1000]
    fz = frozen(t, y, 10.0)  # frozen from the moment the run has lasted 10 s
    assert fz[1100:1200].all() and not fz[:1100].any() and fz.sum() == 100
    valid = np.ones(n, bool)
    valid[2000:2100:7] = False  # toggling every 0.7 s
    us = unstable(t, valid, 10.0, 6)
    assert us[2000:2090].all() and not us[:1900].any()


def test_a_still_vehicle_is_not_a_frozen_sensor():
    """A gripped vehicle prints one 0.01 deg heading for minutes while its
    accelerometers change every sample: alive, not frozen. When the whole unit
    repeats itself, it is frozen."""
    rng = np.random.default_rng(3)
    n = 3000
    t = np.arange(n) * 0.1
    df = pd.DataFrame({"t": t, "psi": np.full(n, np.radians(123.45)), "acc_x": rng.normal(0, 0.01, n).round(5)})
    assert not frozen(t, df.psi.to_numpy(), 10.0, unit_alive(df, "psi")).any()
    df.loc[1000:1300, "acc_x"] = df.acc_x[1000]  # the unit hangs for 30 s
    fz = frozen(t, df.psi.to_numpy(), 10.0, unit_alive(df, "psi"))
    assert fz[1100:1301].all() and fz.sum() == 201


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.floats(-5.0, 45.0), st.booleans())
def test_the_checks_on_a_prefix_give_the_wholes_verdicts_a_look_ahead_before_its_end(seed, cut_after_s, causal):
    """What live knows at time T (the checks on the samples up to T) is what replay
    of the whole log says for every sample up to T - look_ahead_s: wild points
    (the noise level changing, so the MAD matters), a frozen heading cut while it
    is frozen, stuttering, on jittered stamps with repeats. Causal checks: for every
    sample up to T, values and codes."""
    from dpreplay.estimators.checks import CheckParams, look_ahead_s

    rng = np.random.default_rng(seed)
    n = 1800
    t = np.cumsum(rng.choice([0.0, 0.1, 0.1, 0.1, 0.13, 0.07], n))
    psi = np.mod(1.0 + np.cumsum(rng.normal(0, 2e-3, n)), 2 * np.pi).round(4)
    sigma = np.where((t // 20) % 2 == 0, 0.01, 0.1)  # the depth noise changes every 20 s
    depth = 20 + rng.normal(0, 1, n) * sigma
    wild = rng.choice(n, 40, replace=False)
    depth[wild] += rng.choice([-1, 1], 40) * rng.uniform(0.3, 1.5, 40)
    a = int(rng.integers(100, 1300))
    psi[a:a + int(rng.integers(50, 400))] = psi[a]  # a frozen heading (its unit stopped too: no accelerometers)
    b = int(rng.integers(100, 1500))
    depth[b:b + 120:9] = np.nan  # a stutter: valid/invalid toggling for 12 s
    df = pd.DataFrame({"t": t, "psi": psi, "depth": depth})
    params = CheckParams(causal=causal)
    whole, codes, _ = check_signals(df, ["psi", "depth"], params)
    k = int(np.searchsorted(t, t[a] + cut_after_s, side="right"))
    part, part_codes, _ = check_signals(df.iloc[:k], ["psi", "depth"], params)
    final = t[:k] < t[k - 1] - look_ahead_s(params) - 0.05 if not causal else np.ones(k, bool)
    for c in ("psi", "depth"):
        assert np.array_equal(part[c].to_numpy()[final], whole[c].to_numpy()[:k][final], equal_nan=True), c
        if causal:
            assert np.array_equal(part_codes[c].to_numpy(), codes[c].to_numpy()[:k]), c
    assert 0 < codes["depth"].to_numpy()[wild].astype(bool).sum()  # some wild depths are found


def test_check_signals_removes_wild_points_and_reports_them():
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
    """6.1.2 and 6.1.4 discrete, per 0.1 s cycle with Gamma = h E: the density is h Q."""
    h = AS_FLOWN.horizontal
    assert [h.r[k] for k in ("u_bt", "v_bt")] == [0.01, 0.01]
    assert [h.q[k] / 0.1 for k in HORIZONTAL.state_names] == pytest.approx([0.001, 1e-6, 0.001, 1e-6, 0, 0, 100, 100])
    v = AS_FLOWN.vertical
    assert [v.r[k] for k in ("depth", "altitude")] == [0.01, 1.5]
    assert [v.q[k] / 0.1 for k in VERTICAL.state_names] == pytest.approx([0.001, 1e-6, 0.001, 1.5])
    assert not h.use_tau and not h.use_water_track and h.discretization == "euler"


def test_as_flown_at_10_hz_adds_h_squared_q_per_step_as_table_5(merlin):
    cfg = AS_FLOWN
    o = _opts(HORIZONTAL, cfg)
    t = np.arange(11) * 0.1
    zok = np.zeros((11, 4), bool)
    zok[0, :2] = True
    out, _ = horizontal_filter(t, np.zeros(11), np.zeros((11, 4)), zok, np.zeros((11, 2)),
                               horizontal_model(merlin, "as-flown"), o, False)
    assert out.Pd[10, 6] - out.Pd[0, 6] == pytest.approx(10 * 0.1 ** 2 * 100.0, rel=1e-9)


def test_state_names_come_from_the_declaration():
    assert HORIZONTAL.columns()[:2] == ("N_hat", "u_s_hat")
    assert [g.name for g in HORIZONTAL.groups] == ["bottom_track", "water_track"]
    assert STATE_NAMES[UNSUITABLE] == "unsuitable"
    assert isinstance(horizontal_model(replay_settings()[1], "corrected"), HModel)


def test_rts_smoother_equals_filterpys_on_a_linear_model():
    """The smoother kernel against filterpy's rts_smoother (an independent
    implementation) on a seeded constant-velocity model: same means, same standard
    deviations; a smoother that returned the filtered estimates would fail."""
    from filterpy.kalman import KalmanFilter, rts_smoother

    from dpreplay.estimators.kalman import rts_smooth

    rng = np.random.default_rng(5)
    h, n = 0.1, 400
    F = np.array([[1.0, h], [0.0, 1.0]])
    Q = np.array([[h ** 3 / 3, h ** 2 / 2], [h ** 2 / 2, h]]) * 0.01
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F, kf.Q, kf.H, kf.R = F, Q, np.array([[1.0, 0.0]]), np.array([[0.04]])
    kf.x, kf.P = np.zeros(2), np.eye(2)
    truth = np.cumsum(0.1 * np.sin(np.arange(n) * h) * h)
    z = (truth + rng.normal(0.0, 0.2, n)).reshape(-1, 1)
    xf, Pf, xp, Pp = kf.batch_filter(z)
    xs_ref, Ps_ref, _, _ = rts_smoother(xf, Pf, np.array([F] * n), np.array([Q] * n))
    xs, sd = rts_smooth(xf, Pf, xp, Pp, np.array([F] * n))
    assert np.allclose(xs, xs_ref, rtol=0, atol=1e-9)
    assert np.allclose(sd, np.sqrt(np.diagonal(Ps_ref, axis1=1, axis2=2)), rtol=0, atol=1e-9)
    assert np.abs(xs - xf).max() > 0.05  # it did smooth


def test_the_smoother_gain_is_the_pseudo_inverse_gain_and_refuses_what_it_cannot_factor():
    """``smoother_gain`` (a Cholesky solve on the states with positive prior variance)
    equals C = Pf Phi^T pinv(Pp) on seeded priors, positive definite and with states
    of zero variance (their rows and columns zero, as the as-flown current's); a prior
    whose positive-variance block is singular is refused (rts_pass then takes pinv)."""
    from dpreplay.estimators.kalman import smoother_gain

    rng = np.random.default_rng(11)
    d = 8
    C, G, L, idx = np.empty((d, d)), np.empty((d, d)), np.empty((d, d)), np.empty(d, np.int64)
    for case in range(40):
        M = rng.normal(size=(d, d))
        Pf = M @ M.T * 10.0 ** rng.uniform(-3, 3)
        Phi = np.eye(d) + 0.1 * rng.normal(size=(d, d))
        Pp = Phi @ Pf @ Phi.T + np.diag(rng.uniform(1e-6, 1e-2, d))
        zero = rng.uniform(size=d) < (0.0 if case < 10 else 0.3)
        Pf[zero, :] = Pf[:, zero] = 0.0
        Pp[zero, :] = Pp[:, zero] = 0.0
        assert smoother_gain(Pf, Phi, Pp, C, G, L, idx)
        ref = Pf @ Phi.T @ np.linalg.pinv(Pp)
        assert np.allclose(C, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max()), case
    v = rng.normal(size=d)
    singular = np.outer(v, v)  # rank one, every diagonal positive
    assert not smoother_gain(np.eye(d), np.eye(d), singular, C, G, L, idx)


def test_the_smoother_in_stretches_is_the_whole_log_smoother_bit_for_bit(tmp_path_factory, merlin):
    """``smoothed_states`` keeps x, P and Phi of one stretch at a time (its memory is
    bounded by the stretch, not the log) and re-steps each stretch from a checkpoint:
    on a simulated tour with a 40 s bottom-track outage and a 90 s hole
    in the log (a gap restart: Phi keeps only the kept states), every stretch length gives the smoothed states and
    standard deviations of one stored pass over the whole log held in memory
    (``rts_smooth``), bit for bit, for both filters."""
    from conftest import simulated

    from dpreplay.estimators.kalman import rts_smooth
    from dpreplay.estimators.stack import smoothed_states, smoother_args
    from dpreplay.replay import estimator_inputs

    run, _, _ = simulated(tmp_path_factory, "tour", seed=3, duration=300.0)
    df = estimator_inputs(run)
    t = df["t"].to_numpy()
    df = df[(t < 150.0) | (t > 240.0)].reset_index(drop=True)  # a hole
    out = (df["t"] > 60.0) & (df["t"] < 100.0)
    df.loc[out, "bottom_lock"] = 0.0  # an outage
    fi = prepare(df, EstimatorConfig(), merlin)
    events = 0
    for args in (fi.horizontal, fi.vertical):
        sargs = smoother_args(args, run_filter(args)[0])
        whole, _ = run_filter(sargs, store=True)
        events |= int(np.bitwise_or.reduce(whole.event))
        xs_ref, sd_ref = rts_smooth(whole.x, whole.Pf, whole.xp, whole.Pp, whole.Phi)
        assert np.abs(xs_ref - whole.x).max() > 1e-3  # it smooths
        for stretch in (1, 2, 7, 500, len(df) - 1, len(df), 10 * len(df)):
            xs, sd = smoothed_states(sargs, stretch)
            assert xs.tobytes() == xs_ref.tobytes() and sd.tobytes() == sd_ref.tobytes(), (args.decl, stretch)
    assert events & ekf.EV_GAP


def test_the_compiled_kernels_equal_their_python_source(tmp_path):
    """A subset of the kernels with numba switched off (NUMBA_DISABLE_JIT=1: the same
    functions run as plain Python) gives what the compiled kernels give: the signal
    checks' running median, the controller with the allocation and thruster map over
    300 cycles, the plant (RK4) under a pilot, the reference model and the whatif
    disturbance. (The filters keep their state in numba records, which plain numpy
    reads differently: they are checked against filterpy instead.)"""
    import subprocess
    import sys

    script = r"""
import sys
import numpy as np
import pandas as pd
from dpreplay.config import control_settings, replay_settings
from dpreplay.control.reference import velocity_reference_step
from dpreplay.control.stack import run_control
from dpreplay.estimators.checks import medians_at, running_median
from dpreplay.estimators.params import horizontal_model, vertical_model
from dpreplay.model.dynamics import pack
from dpreplay.sim.disturbance import plant_disturbance
from dpreplay.sim.scenarios import SCENARIOS, run_scenario
rng = np.random.default_rng(4)
est, model = replay_settings()
n = 300
t = np.arange(n) * 0.1
out = {"median": running_median(t, rng.normal(0, 1, n), 0.5, 0.5, 5),
       "mad": running_median(t, np.abs(rng.normal(0, 1, n)), 5.0, 0.5, 5),
       "mad_at": medians_at(t, np.abs(rng.normal(0, 1, n)), np.arange(0, n, 7), 5.0, 0.5, 5)}
walk = lambda s: np.cumsum(rng.normal(0, s, n))
estimates = pd.DataFrame({"t": t, "N_hat": walk(0.01), "u_s_hat": walk(0.002), "E_hat": walk(0.01), "v_s_hat": walk(0.002),
                          "N_c_hat": 0.1 + walk(1e-4), "E_c_hat": walk(1e-4), "b_X_hat": walk(1.0), "b_Y_hat": walk(1.0),
                          "D_hat": 20 + walk(0.005), "D_dot_hat": walk(0.001), "A_hat": 2 + walk(0.005), "b_Z_hat": walk(1.0)})
inputs = pd.DataFrame({"t": t, "psi": 0.5 + walk(0.001), "phi": walk(1e-4), "theta": walk(1e-4), "r": walk(1e-4),
                       "u_s_d": np.where(t > 10, 0.3, 0.0), "mode": np.where(t > 5, 4, 3).astype(float)})
ctl, _ = run_control(inputs, estimates, np.full(n, 2), control_settings(), model)
out.update({f"control.{c}": ctl[c].to_numpy(float) for c in ctl.columns})
res = run_scenario(SCENARIOS["tour"], model, seed=1, duration_s=8.0)
out.update({f"plant.{c}": res.truth[c].to_numpy(float) for c in ("N", "E", "D", "psi", "u", "v", "w", "r")})
nu, a, ref = 0.0, 0.0, []
for k in range(n):
    nu, a = velocity_reference_step(nu, a, 0.5, 0.1, 1.0, 0.9, 0.1)
    ref.append((nu, a))
out["ref"] = np.array(ref).ravel()
XH = estimates[["N_hat", "u_s_hat", "E_hat", "v_s_hat", "N_c_hat", "E_c_hat", "b_X_hat", "b_Y_hat"]].to_numpy()
XV = estimates[["D_hat", "D_dot_hat", "A_hat", "b_Z_hat"]].to_numpy()
pqr = rng.normal(0, 0.01, (n, 3))
out["ext"] = plant_disturbance(XH, XV, inputs.phi.to_numpy(), inputs.theta.to_numpy(), inputs.psi.to_numpy(), pqr,
                               rng.normal(0, 0.01, (n, 3)), rng.normal(0, 50, (n, 6)), horizontal_model(model, "corrected"),
                               vertical_model(model, "corrected"), pack(model))
from dpreplay.model.thrusters import freq_from_thrust
_, rex = replay_settings(sets=['vehicle.name="rexrov2"'])
out["map_table"] = freq_from_thrust(np.linspace(-1600.0, 1600.0, 41), rex.thrusters)
out["map_sine"] = freq_from_thrust(np.linspace(-2000.0, 2000.0, 41), model.thrusters)
np.savez(sys.argv[1], **out)
"""
    res = {}
    for jit in ("0", "1"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": jit}
        p = subprocess.run([sys.executable, "-c", script, str(tmp_path / f"o{jit}.npz")], env=env, capture_output=True,
                           text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        res[jit] = np.load(tmp_path / f"o{jit}.npz")
    assert set(res["0"].files) == set(res["1"].files) and len(res["0"].files) > 40
    for k in res["0"].files:
        a, b = res["0"][k].astype(float), res["1"][k].astype(float)
        assert np.array_equal(np.isnan(a), np.isnan(b)), k
        ok = ~np.isnan(a)
        assert np.allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9), (k, np.abs(a[ok] - b[ok]).max())


def _stepped(inputs, stepper, cuts, settle_s):
    """The stepper's rows when the log arrives up to each cut (the settled part stepped), then to its end
    (the last pass, as ``live``'s)."""
    t = inputs["t"].to_numpy(float)
    got = []
    for c in list(cuts) + [None]:
        k = len(t) if c is None else int(np.searchsorted(t, c, side="right"))
        r = stepper.advance(inputs.iloc[:k], t[k - 1] if c is None else t[k - 1] - settle_s, whole=c is None)
        if r is not None:
            got.append(r)
    return [pd.concat([g[j] for g in got], ignore_index=True) for j in range(3)]


def _troubled(inputs: pd.DataFrame, unit: bool) -> pd.DataFrame:
    """The tour's inputs with an AHRS that hangs for 30 s, six wild depths, a noisy
    stretch of depth (its MAD, not the floor, makes a point wild) and a stamp from a
    clock that went back 30 s; without the AHRS's other outputs unless ``unit``."""
    inputs = inputs.copy()
    idx = inputs.index
    for c in ("psi", "phi", "theta", "acc_x", "acc_y", "acc_z", "p", "q", "r"):
        if c in inputs:
            inputs.loc[idx[1500:1801], c] = inputs[c].iloc[1500]
    inputs.loc[idx[np.random.default_rng(5).choice(len(inputs), 6, replace=False)], "depth"] += 4.0
    noisy = (inputs["t"] > 250) & (inputs["t"] < 330)
    inputs.loc[noisy, "depth"] += np.random.default_rng(7).normal(0, 0.08, int(noisy.sum()))
    inputs.loc[idx[2500], "t"] -= 30.0
    if not unit:
        inputs = inputs.drop(columns=[c for c in ("phi", "theta", "acc_x", "acc_y", "acc_z", "p", "q", "r")
                                      if c in inputs])
    return inputs


@pytest.mark.parametrize("unit", [True, False])
def test_the_stepper_a_stretch_at_a_time_gives_run_stacks_rows_bit_for_bit(tmp_path_factory, unit):
    """The filters stepped a stretch at a time from their carried memory (live), the
    checks judged over windows that reach back as far as they look, with the log
    cut anywhere, give the rows of one run over the whole log, to the last bit: on
    the tour with its DVL outage, force from the PLC trace, and a frozen heading
    (with its unit, or alone: judged on the minute before its run) and wild depths
    put into it, and a stamp that goes back 30 s."""
    from conftest import simulated

    from dpreplay.estimators.checks import CheckParams, look_ahead_s
    from dpreplay.estimators.stack import run_stack
    from dpreplay.estimators.window import StackStepper
    from dpreplay.replay import estimator_inputs, resolution_of

    run, _, _ = simulated(tmp_path_factory, "tour", seed=2)
    inputs = estimator_inputs(run)
    inputs = inputs[inputs["t"] < 400].copy()
    inputs.loc[inputs.index[[2800, 2950, 3100]], "depth"] += 1.0
    inputs = _troubled(inputs, unit)
    n = len(inputs)
    est, model = replay_settings()
    ref = run_stack(inputs, est, model, False, resolution_of(run))
    assert set(ref.findings["kind"]) >= {"frozen", "wild_point"}
    cuts = np.sort(np.random.default_rng(6).uniform(0, inputs["t"].iloc[-1], 25))
    stepper = StackStepper(est, model, resolution_of(run), (True, True))
    live = _stepped(inputs, stepper, cuts, look_ahead_s(CheckParams()) + 0.05)
    for got, want in zip(live, (ref.estimates, ref.innovations, ref.dvl_lock)):
        assert list(got.columns) == list(want.columns) and len(got) == len(want) == n
        for c in want.columns:
            assert np.array_equal(got[c].to_numpy(float), want[c].to_numpy(float), equal_nan=True), c
    recent = ref.checks.iloc[n - len(stepper.recent):].reset_index(drop=True)  # the status line's verdicts
    assert len(stepper.recent) >= 590 and stepper.recent.equals(recent)
    assert stepper.diverged is None


@pytest.mark.parametrize("unit,pieces,causal", [(True, (1, 40), False), (False, (1, 600), False),
                                                (True, (200, 1000), False), (True, (1, 40), True),
                                                (False, (1, 3), True)])
def test_the_log_fed_in_pieces_gives_run_stacks_rows_bit_for_bit_in_bounded_memory(tmp_path_factory, unit, pieces,
                                                                                   causal):
    """``WindowStepper``: the log fed in pieces of random sizes (one row at a time
    too) gives ``run_stack``'s per-sample tables to the last bit (estimates,
    innovations, DVL states, check codes), on the tour with its DVL outage, force
    from the PLC trace, a 30 s frozen AHRS (with its unit, or alone), wild and noisy
    depths, a stamp that goes back 30 s and a 90 s hole; and it never holds more
    rows than the checks' reach and one piece (``checks.reach``: ~100 s back).
    With causal checks (``check_window``: only the new rows judged, from the
    levels carried) the same, every row is stepped in the piece it came in, and
    the window held is half as long (no check looks ahead)."""
    from conftest import simulated

    from dpreplay.estimators.checks import MAD_WINDOWS, CheckParams
    from dpreplay.estimators.stack import force_seen, run_stack
    from dpreplay.estimators.window import WindowStepper
    from dpreplay.replay import estimator_inputs, resolution_of

    run, _, _ = simulated(tmp_path_factory, "tour", seed=2)
    inputs = estimator_inputs(run)
    t = inputs["t"].to_numpy()
    inputs = _troubled(inputs[(t < 500) & ((t < 420) | (t > 510))].reset_index(drop=True), unit)
    n = len(inputs)
    est, model = replay_settings((), ("estimators.checks.causal=true",) if causal else ())
    ref = run_stack(inputs, est, model, False, resolution_of(run))
    assert set(ref.findings["kind"]) >= {"frozen", "wild_point"}
    ws = WindowStepper(est, model, resolution_of(run), None, force_seen(inputs), True)
    rng = np.random.default_rng(pieces[1])
    got, i = [], 0
    while i < n:
        j = min(n, i + int(rng.integers(pieces[0], pieces[1] + 1)))
        out = ws.feed(inputs.iloc[i:j], final=j == n)
        got += [out] if out is not None else []
        if causal and ws._first is not None:  # set up: nothing waits
            assert ws.k == j
        i = j
    for k, want in enumerate((ref.estimates, ref.innovations, ref.dvl_lock, ref.checks)):
        have = pd.concat([g[k] for g in got], ignore_index=True)
        assert list(have.columns) == list(want.columns) and len(have) == n
        for c in want.columns:
            assert have[c].to_numpy().tobytes() == want[c].to_numpy().tobytes(), (k, c)
    back = (1.0 if causal else 2.0) * (MAD_WINDOWS + 1) * CheckParams().wild_window_s  # causal: no look-ahead
    reach_rows = int(back * 10 + 1.0 * 10) + 60 * 10 * (not unit)
    assert ws.held_rows <= reach_rows + 2 * pieces[1] < n, ws.held_rows


def test_the_stepper_says_where_the_history_under_it_changed(tmp_path_factory):
    """A pass names the first sample whose input is not what it was when the
    stepper was given it (here: a depth changed 10 s before the settled end), with
    its time and input; later passes keep that first change."""
    from conftest import simulated

    from dpreplay.estimators.window import StackStepper

    run, _, _ = simulated(tmp_path_factory, "tour", seed=2)
    from dpreplay.replay import estimator_inputs

    inputs = estimator_inputs(run).iloc[:1200].copy()
    est, model = replay_settings()
    stepper = StackStepper(est, model, None, (True, True))
    stepper.advance(inputs.iloc[:1000], inputs["t"].iloc[900])
    assert stepper.diverged is None
    stepper.advance(inputs.iloc[:1100], inputs["t"].iloc[1000])
    assert stepper.diverged is None
    inputs.loc[inputs.index[800], "depth"] += 0.01
    inputs.loc[inputs.index[900], "psi"] += 0.01
    stepper.advance(inputs, inputs["t"].iloc[1100])
    assert stepper.diverged == (float(inputs["t"].iloc[800]), "depth")
    stepper.advance(inputs, inputs["t"].iloc[1150], whole=True)
    assert stepper.diverged == (float(inputs["t"].iloc[800]), "depth")


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.integers(2, 400))
def test_the_median_at_a_few_samples_is_the_running_medians_to_the_bit(seed, n):
    """``medians_at`` (a partition per window) gives ``running_median``'s values
    (a sorted window slid along), bit for bit, on what the checks give it (the
    absolute deviations, so no -0.0, whose place among equal zeros neither fixes):
    odd and even counts, NaN and repeated values, jittered stamps with repeats,
    windows that look ahead or not."""
    from dpreplay.estimators.checks import medians_at, running_median

    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.choice([0.0, 0.1, 0.1, 0.13], n))
    x = np.abs(rng.normal(0, 1, n).round(int(rng.integers(0, 4))))
    x[rng.random(n) < 0.1] = np.nan
    idx = np.flatnonzero(rng.random(n) < 0.3)
    for back, ahead, mn in ((5.0, 0.5, 5), (50.0, 0.0, 1), (0.3, 0.3, 2)):
        want = running_median(t, x, back, ahead, mn)[idx]
        assert medians_at(t, x, idx, back, ahead, mn).tobytes() == want.tobytes()


def test_a_stream_of_one_row_pieces_is_kept_in_few_pieces():
    """``window.merged``: the stepper's copy of the rows given, one row a pass,
    stays O(log n) pieces (a binary counter's carries) and joins to the rows."""
    from dpreplay.estimators.window import merged

    pieces, rows = [], []
    for k in range(1000):
        x = np.array([float(k)] * (1 + k % 3))
        rows.append(x)
        pieces = merged(pieces + [x])
        assert len(pieces) <= 2 * int(np.log2(k + 1)) + 2
    assert np.concatenate(pieces).tobytes() == np.concatenate(rows).tobytes()


def test_causal_checks_follow_a_trend_and_a_step_costs_one_sample():
    """The causal level (trailing_level) is a line's own value on a ramp (a trailing
    median lags it by half a window: on the tour log that removed 543 samples of a
    turn); a spike is wild both ways; a step is a step to the centred median and
    costs its first sample to the causal check, no more."""
    from dpreplay.estimators.checks import trailing_level, wild_points

    rng = np.random.default_rng(11)
    t = np.arange(300) * 0.1
    ramp = 2.0 + 0.5 * t
    assert trailing_level(t, ramp, 1.0, 5)[10:] == pytest.approx(ramp[10:], abs=1e-12)
    noisy = ramp + rng.normal(0, 0.01, len(t))
    assert not wild_points(t, noisy, 1.0, 5, 8.0, 0.05, causal=True).any()  # a ramp is no wild point
    centred = wild_points(t, noisy, 1.0, 5, 8.0, 0.05)  # nor to the centred median, but in the last half window,
    assert not centred[:-5].any() and centred[-5:].any()  # where its median is one-sided and lags the ramp
    spiky = noisy.copy()
    spiky[150] += 1.0
    assert np.flatnonzero(wild_points(t, spiky, 1.0, 5, 8.0, 0.05, causal=True)).tolist() == [150]
    assert wild_points(t, spiky, 1.0, 5, 8.0, 0.05)[150]
    step = np.where(t < 15.0, 0.4, 0.0) + rng.normal(0, 0.005, len(t))
    assert not wild_points(t, step, 1.0, 5, 8.0, 0.15).any()
    assert np.flatnonzero(wild_points(t, step, 1.0, 5, 8.0, 0.15, causal=True)).tolist() == [150]
