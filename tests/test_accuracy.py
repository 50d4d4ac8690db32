"""The estimator against the simplest baselines (issue 24), on simulated dives whose
sensors are noisier and drop out more than the filter assumes, without a PLC
trace (the kinematic model): plain dead reckoning from bottom track and a 6-state
linear KF written with filterpy (``benchmarks/accuracy.py``).

The bars themselves (every cell of the README's tables) are in
``test_accuracy_bars.py``."""

import functools
import os
import sys

import numpy as np
import pandas as pd
import pytest

from conftest import REAL_DVL

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
import accuracy as A  # noqa: E402

SEED = 3
_LOGS = {}
KINDS = ("station_keeping", "tour", "north_crossing", "forced_disturbance")


def log_of(kind):
    if kind not in _LOGS:
        _LOGS[kind] = A.simulate_log(kind, seed=SEED)
    return _LOGS[kind]


def test_the_model_follows_the_force_input_the_ping_and_the_accelerometers():
    """With the PLC trace's force the kinetic model runs, unless the DVL pings slower
    than ``KINETIC_MAX_PING_S`` (1 Hz, one ensemble per 5 s); then, and without the
    trace, the inertial one while the accelerometers are sampled at least every
    ``INERTIAL_MAX_SAMPLE_S`` (10 Hz, the slow DVL's log), else the kinematic one (1 Hz)."""
    for dog, model in (("10 Hz", "kinetic"), ("1 Hz", "kinematic"), ("DVL 1 per 5 s", "inertial")):
        assert A.cell(log_of("tour"), dog, SEED, True, full=False)["corrected"]["model"] == model, dog
    for dog, model in (("10 Hz", "inertial"), ("1 Hz", "kinematic")):
        assert A.cell(log_of("tour"), dog, SEED, False, full=False)["corrected"]["model"] == model, dog


ENSEMBLE = range(20, 24)  # seeds: the smoother and sigma are judged on an ensemble, not one realisation


@functools.lru_cache(maxsize=None)
def ensemble_scores(kind, dog):
    v = A.ensemble_scores(kind, dog, ENSEMBLE)
    return v["pf"], v["ps"], v["vf"], v["vs"], v["nees_above"]


SMOOTHED = [(k, d) for k in KINDS for d in ("10 Hz", "hole 20 s", "DVL 1 per 5 s")]


@pytest.mark.parametrize("kind,dog", SMOOTHED)
def test_the_smoother_is_no_worse_than_the_filter_on_an_ensemble(kind, dog):
    """The RTS pass runs on the measurements the filter judged real in hindsight,
    without gates or resets: over an ensemble its position error is the filter's
    or less (where the position is unobservable both end on the same error: 1 %),
    its velocity error less."""
    pf, ps, vf, vs, _ = ensemble_scores(kind, dog)
    assert ps <= 1.01 * pf, (ps, pf)
    assert vs <= vf, (vs, vf)



#: where sigma is not yet calibrated from below (no error beyond its 95 % bound): where the inertial model
#: carries the velocity (10 Hz accelerometers) through short dropouts the position error stays far inside it
CONSERVATIVE = {("north_crossing", "10 Hz"), ("north_crossing", "hole 20 s"), ("north_crossing", "DVL 1 per 5 s"),
                ("forced_disturbance", "10 Hz"), ("forced_disturbance", "hole 20 s")}
#: where sigma is overconfident: a turn inside a 20 s hole, across which the heading is interpolated; one ping
#: per 5 s, where each velocity rests on a single bottom track of 5 mm/s noise that the filter takes for the
#: WHN 1200's 3 mm/s (the TOGSNAV string carries no error velocity to tell it otherwise)
OVERCONFIDENT = {("tour", "hole 20 s"), ("station_keeping", "DVL 1 per 5 s"), ("forced_disturbance", "DVL 1 per 5 s")}


@pytest.mark.parametrize("kind,dog", SMOOTHED)
def test_sigma_is_never_overconfident_on_an_ensemble(kind, dog):
    """Over the ensemble at most 15 % of the position errors lie beyond sigma's 95 %
    bound (a calibrated sigma: 5 %)."""
    share = ensemble_scores(kind, dog)[4]
    if (kind, dog) in OVERCONFIDENT:
        if share > 0.15:
            pytest.xfail(f"{share:.3f} of errors beyond the 95 % bound: the heading across the hole is not known")
        pytest.fail(f"{kind} / {dog}: no longer overconfident ({share:.3f}): take it off OVERCONFIDENT")
    assert share <= 0.15, share


@pytest.mark.parametrize("kind,dog", SMOOTHED)
def test_sigma_is_not_meaningless_on_an_ensemble(kind, dog):
    """Over the ensemble at least 1 % of the position errors reach sigma's 95 % bound:
    a sigma that no error ever reaches says nothing."""
    share = ensemble_scores(kind, dog)[4]
    if (kind, dog) in CONSERVATIVE:
        if share < 0.01:
            pytest.xfail(f"sigma conservative: {share:.3f} of errors beyond the 95 % bound")
        pytest.fail(f"{kind} / {dog}: sigma calibrated now ({share:.3f}): take it off CONSERVATIVE")
    assert share >= 0.01, share


def test_what_the_log_carries_chooses_the_model_and_a_setting_overrides_it():
    from dataclasses import replace

    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.estimators.stack import prepare

    from dpreplay.estimators.stack import model_name

    lg = log_of("station_keeping")
    cfg = EstimatorConfig()
    model = A.vehicle()
    no_plc = A.degrade(lg, "no PLC trace")
    no_acc = A.Log(lg.name, no_plc.inputs.drop(columns=["acc_x", "acc_y", "acc_z"]), no_plc.truth, lg.resolution)
    ran = lambda df, c=cfg: model_name(prepare(df, c, model, lg.resolution).horizontal.opts)  # noqa: E731
    assert ran(lg.inputs) == "kinetic"  # the force input: 6.3
    assert ran(no_plc.inputs) == "inertial"  # no force, the accelerometers
    assert ran(no_acc.inputs) == "kinematic"  # neither
    for name in ("kinematic", "inertial", "kinetic"):
        assert ran(no_plc.inputs, replace(cfg, horizontal=replace(cfg.horizontal, model=name))) == name
    assert ran(no_acc.inputs, replace(cfg, horizontal=replace(cfg.horizontal, model="inertial"))) == "kinematic"
    # the kinematic model has no bias: the bias states stay zero with zero variance
    res = A.dpreplay_estimates(no_acc)
    assert (res.estimates[["b_X_hat", "b_Y_hat", "b_X_hat_std", "b_Y_hat_std"]].to_numpy() == 0).all()
    assert res.diagnostics["horizontal_model"] == "kinematic"
    # the inertial one carries the accelerometers' bias (the log's is drawn per dive, not told to the filter)
    res = A.dpreplay_estimates(no_plc)
    assert res.diagnostics["horizontal_model"] == "inertial"
    assert (res.estimates[["b_X_hat_std", "b_Y_hat_std"]].to_numpy()[-1] > 0).all()


def test_matching_bottom_tracks_r_keeps_the_covariance_a_covariance():
    """``r_window`` on bottom track (the log's 5 mm/s where R says 3): while the
    first window fills ``_adapt_r`` grows the velocity's covariance, and the update
    must then use H P and S of the grown P. With the stale ones the Joseph form lost
    positive definiteness on this log (station keeping, seed 0): 2974 updates
    skipped, an eigenvalue of -21.6 and the position 119 m off. Every P stays
    positive semi-definite, no update is skipped, the position stays within 1 m."""
    from dataclasses import replace

    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.estimators.stack import prepare, run_filter

    cfg = EstimatorConfig()
    hp = cfg.horizontal
    cfg = replace(cfg, horizontal=replace(hp, r_window={**hp.r_window, "bottom_track": 100.0}, model="kinematic"))
    lg = A.degrade(A._seed_log("station_keeping", 0), "10 Hz", 0, False)
    out, mem = run_filter(prepare(lg.inputs, cfg, A.vehicle(), lg.resolution).horizontal, store=True)
    assert mem[0]["n_skipped"] == 0
    assert np.linalg.eigvalsh(out.Pf).min() > -1e-9
    tr = lg.truth
    assert np.hypot(out.x[:, 0] - (tr["N"] - tr["N"][0]), out.x[:, 2] - (tr["E"] - tr["E"][0])).max() < 1.0


def test_after_a_hole_sigma_grows_as_the_velocity_error_integrates_not_to_kilometres():
    """A 20 s hole on a vehicle in station keeping: the position sigma after it is of
    the size of the error the hole can make (the Gauss-Markov velocity integrated),
    not tens of metres, and the error stays within 3 sigma."""
    lg = A.degrade(log_of("station_keeping"), "hole 20 s", SEED, plc=False)
    est = A.dpreplay_estimates(lg).estimates
    t = est["t"].to_numpy()
    k = int(np.argmax(np.diff(t) > 10)) + 1  # the first sample after the hole
    sig = float(np.hypot(est["N_hat_std"][k], est["E_hat_std"][k]))
    err = float(np.hypot(est["N_hat"][k] - lg.truth["N"][k], est["E_hat"][k] - lg.truth["E"][k]))
    assert 0.05 < sig < 10.0
    assert err < 3 * sig


def test_after_a_600_s_hole_sigma_is_the_dives_own_speed_integrated():
    """A 600 s hole in a station-keeping dive: across it the velocity is a
    Gauss-Markov process of the RMS speed the dive showed (``ekf.speed_envelope``),
    so sigma after it is metres, not the 80 m of a 0.3 m/s envelope, and the error
    is inside it."""
    from dpreplay.estimators.params import EstimatorConfig

    lg = A.degrade(A.simulate_log("station_keeping", seed=SEED, duration_s=1500.0), "hole 600 s", SEED, plc=False)
    res = A.dpreplay_estimates(lg)
    est = res.estimates
    t = est["t"].to_numpy()
    k = int(np.argmax(np.diff(t) > 300)) + 1
    assert res.diagnostics["gap_restarts"] == 1
    sig = float(np.hypot(est["N_hat_std"][k], est["E_hat_std"][k]))
    tr = lg.truth
    err = float(np.hypot(est["N_hat"][k] - (tr["N"][k] - tr["N"][0]), est["E_hat"][k] - (tr["E"][k] - tr["E"][0])))
    hp = EstimatorConfig().horizontal
    env = max(hp.coast_sigma_min, float(np.sqrt(np.mean(0.5 * (tr["u_s"][:k] ** 2 + tr["v_s"][:k] ** 2)))))
    expect = np.sqrt(2 * 2 * env ** 2 * hp.coast_tau_s * (t[k] - t[k - 1]))  # N and E
    assert sig == pytest.approx(expect, rel=0.35)
    assert 0.5 < sig < 20.0 and err < 2.5 * sig


def test_lock_limits_are_never_shorter_than_a_few_pings():
    from dpreplay.estimators.params import LockParams, relative_lock
    from dpreplay.estimators.ping import ping_interval

    t = np.arange(0, 200, 0.1)
    v = np.where(np.isclose(np.mod(t + 1e-6, 5.0), 0, atol=0.02), 0.1, np.nan)
    assert ping_interval(t, v[:, None]) == pytest.approx(5.0)
    # dropouts do not lengthen it; a string repeating the last ensemble is taken at its own rate (never longer)
    assert ping_interval(t, np.where(t % 17 < 3, np.nan, v)[:, None]) == pytest.approx(5.0)
    assert ping_interval(t, pd.Series(v).ffill().to_numpy()[:, None]) == pytest.approx(0.1)
    lp = relative_lock(LockParams(), 5.0)
    assert lp.max_dropout_s == 15.0 and lp.uptime_s == 15.0 and lp.stutter_window_s == 50.0
    assert relative_lock(LockParams(), 0.1) == LockParams()  # a fast DVL keeps the configured seconds


def test_a_hole_in_the_log_is_unsuitable_time():
    from dpreplay.estimators.diagnostics import lock_summary
    from dpreplay.estimators.lock import LOCKED

    t = np.concatenate([np.arange(0, 100, 0.1), np.arange(720, 800, 0.1)])
    d = lock_summary(t, np.full(len(t), LOCKED), 3.0)
    assert d["unsuitable_s"] == pytest.approx((720 - 99.9) - 3.0, abs=0.01)  # the hole beyond the dropout limit
    assert d["suitable_share"] == pytest.approx(1 - d["unsuitable_share"], abs=1e-9)


def test_a_conservative_filter_warns_an_overconfident_one_fails():
    """The mean NIS per dof 100 times too small (a moored instrument's quantised
    depth that never moves) is a warning; 100 times too large is a fail; the
    real files' verdicts differ accordingly (ND072023.PD0 only warns)."""
    from dpreplay.estimators.diagnostics import nis_summary

    rng = np.random.default_rng(7)
    chi = rng.chisquare(1, 500)
    assert nis_summary(chi * 0.01, 1)["nis_mean_level"] == "warn"
    assert nis_summary(chi * 100.0, 1)["nis_mean_level"] == "fail"
    assert nis_summary(chi, 1)["nis_mean_level"] == "pass"
    sys.path.insert(0, os.path.dirname(A.__file__))
    import real_files

    assert real_files.replay_file("ND072023.PD0")["verdict"] == "warn"


def test_a_frozen_heading_is_not_used_to_put_a_velocity_on_the_chart():
    """A heading hung at one value for a minute: once the checks call it frozen the
    bottom track is not integrated with it (the position only coasts), and the
    checks' verdict is what the filter saw."""
    from dpreplay.estimators.params import EstimatorConfig

    lg = A.degrade(log_of("tour"), "10 Hz", SEED, plc=False)
    df = lg.inputs.copy()
    hung = (df["t"] >= 150) & (df["t"] < 210)
    for c in ("psi", "phi", "theta", "p", "q", "r", "acc_x", "acc_y", "acc_z"):  # the AHRS hangs
        df.loc[hung, c] = df.loc[hung, c].iloc[0]
    res = A.dpreplay_estimates(A.Log(lg.name, df, lg.truth, lg.resolution), cfg=EstimatorConfig())
    frozen = res.checks["check_psi"].to_numpy() != 0
    assert frozen[hung.to_numpy()].mean() > 0.7
    gate = res.innovations["gate_bt"].to_numpy()
    assert (gate[frozen] == 0).all()  # no bottom-track update while the heading is frozen


def test_info_does_not_call_a_frozen_signal_valid():
    """The AHRS hangs for 60 s of a 300 s log: ``info``'s valid share of psi leaves
    out what the checks call frozen (50 s: the first 10 s of the run went to the
    filters before anyone could tell), and says how much that was."""
    from dpreplay.run import stream_stats

    df = log_of("tour").inputs.copy()
    df = df[df["t"] < 300].reset_index(drop=True)
    hung = (df["t"] >= 150) & (df["t"] < 210)
    for c in ("psi", "phi", "theta", "p", "q", "r", "acc_x", "acc_y", "acc_z"):
        if c in df.columns:
            df.loc[hung, c] = df.loc[hung, c].iloc[0]
    st = stream_stats(df)["signals"]["psi"]
    assert st["frozen_share"] == pytest.approx(50.0 / 300.0, abs=0.01)
    assert st["valid_share"] == pytest.approx(df["psi"].notna().mean() - st["frozen_share"], abs=1e-9)


def test_no_update_on_a_slow_real_dvl_skips_its_gate():
    """NE051400.PD0 pings every ~3.5 s: no bottom-track update is a forced soft reset
    (116 of 163 were before), and the lock is approved most of the time."""
    from dpreplay.estimators.ekf import RESET
    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.estimators.stack import run_stack
    from dpreplay.ingest import ingest_files
    from dpreplay.config import RigConfig
    from dpreplay.replay import estimator_inputs, resolution_of

    run = ingest_files([os.path.join(REAL_DVL, "NE051400.PD0")], RigConfig())
    res = run_stack(estimator_inputs(run), EstimatorConfig(), A.vehicle(), resolution=resolution_of(run))
    d = res.diagnostics
    assert d["dvl_ping_s"] == pytest.approx(3.5, abs=0.5)
    assert d["horizontal_model"] == "kinematic"
    assert (res.innovations["gate_bt"].to_numpy() == RESET).sum() == 1  # the first, which starts the velocity
    assert d["bottom_track"]["updates"] > 150


def test_replay_says_which_model_ran_and_the_ping_and_a_set_overrides_it(tmp_path):
    from click.testing import CliRunner

    from dpreplay.cli import main
    from dpreplay.io.mcapio import load_run

    run = tmp_path / "r.mcap"
    assert CliRunner().invoke(main, ["ingest", os.path.join(REAL_DVL, "RDI_withBT.000"), "-o", str(run)]).exit_code == 0
    info = CliRunner().invoke(main, ["info", str(run)])
    assert "DVL ping interval 1.50 s" in info.output
    r = CliRunner().invoke(main, ["replay", str(run), "-o", str(tmp_path / "a.mcap")])
    assert r.exit_code == 0 and "model        kinematic" in r.output and "DVL ping 1.50 s" in r.output
    assert load_run(str(tmp_path / "a.mcap")).meta["replay"]["horizontal_model"] == "kinematic"
    r = CliRunner().invoke(main, ["replay", str(run), "-o", str(tmp_path / "b.mcap"), "--set",
                                  'estimators.horizontal.model="kinetic"'])
    assert r.exit_code == 0 and "model        kinetic" in r.output
    r = CliRunner().invoke(main, ["replay", str(run), "-o", str(tmp_path / "c.mcap"), "--set",
                                  'estimators.horizontal.model="dynamic"'])
    assert r.exit_code == 2 and "estimators.horizontal.model" in r.output
