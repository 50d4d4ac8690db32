"""The DP controller in closed loop against the sea-trial figures of ch. 9, and
its mode logic, anti-windup and capability against stated bounds."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dpreplay.cli import main
from dpreplay.config import replay_settings
from dpreplay.control.capability import capability
from dpreplay.control.controller import N_DIAG, controller_step, initial_memory
from dpreplay.control.params import AS_FLOWN, ControlConfig, pack_control
from dpreplay.model.dynamics import pack
from dpreplay.sim.trials import TRIALS, run_trial

_CACHE = {}


@pytest.fixture(scope="module")
def merlin():
    return replay_settings()[1]


def trial(name, merlin, seed=1, **kw):
    key = (name, seed, tuple(sorted(kw)))
    if key not in _CACHE:
        _CACHE[key] = run_trial(TRIALS[name], merlin, seed=seed, **kw).truth
    return _CACHE[key]


def _heading_err_deg(T):
    return np.degrees(np.angle(np.exp(1j * (T.psi - T.psi_d))))


def test_station_keeping_near_the_seabed_holds_a_0_2_m_sphere(merlin):
    """9.x: station keeping test I, the vehicle's origin within 0.2 m for minutes."""
    T = trial("station_keeping_seabed", merlin)
    dp = T["mode"] == 4
    assert dp.mean() > 0.95 and T.t[dp].iloc[-1] - T.t[dp].iloc[0] > 280  # minutes in DP
    err = np.sqrt((T.N - T.N_d) ** 2 + (T.E - T.E_d) ** 2 + (T.D - T.D_d) ** 2)[dp]
    assert err.max() < 0.2
    assert err.max() == pytest.approx(0.067, rel=0.25)  # the README's figure (seed 1), pinned
    # and the setpoint is where DP locked on, not somewhere else
    assert abs(T.N_d[dp].iloc[-1] - T.N[dp].iloc[0]) < 0.1 and abs(T.E_d[dp].iloc[-1] - T.E[dp].iloc[0]) < 0.1


def test_new_heading_controller_holds_half_a_degree_over_90_s_and_beats_the_old(merlin):
    new, old = trial("heading_new", merlin), trial("heading_old", merlin)
    last = new.t >= new.t.iloc[-1] - 90
    e_new = np.abs(_heading_err_deg(new)[last]).max()
    e_old = np.abs(_heading_err_deg(old)[last]).max()
    assert e_new < 0.5  # thesis ch. 9: +-0.5 deg
    assert e_old > 2 * e_new  # thesis: +-1.5 deg with the old system
    assert e_new == pytest.approx(0.31, rel=0.25) and e_old == pytest.approx(1.93, rel=0.25)  # README, pinned


def test_depth_held_within_0_15_m(merlin):
    T = trial("depth", merlin)
    last = T.t >= 30
    assert np.abs(T.D - T.D_d)[last].max() < 0.15
    assert np.abs(T.D - T.D_d)[last].max() == pytest.approx(0.0045, rel=0.25)  # README, pinned


def test_depth_rate_then_hold(merlin):
    T = trial("depth_rate", merlin)
    mid = (T.t > 35) & (T.t < 58)
    assert np.mean(T.D_dot[mid]) == pytest.approx(0.2, abs=0.02)
    end = T.t > 90
    assert np.abs(T.D - T.D_d)[end].max() < 0.15 and T.D.iloc[-1] > 27


def test_roll_and_pitch_follow_the_knobs(merlin):
    T = trial("roll_pitch", merlin)
    at_roll = (T.t > 45) & (T.t < 60)
    at_pitch = (T.t > 105) & (T.t < 120)
    assert np.degrees(T.phi[at_roll]).mean() == pytest.approx(5.0, abs=0.5)
    assert np.degrees(T.theta[at_pitch]).mean() == pytest.approx(5.0, abs=0.5)


def test_force_control_moves_without_a_dvl(merlin):
    T = trial("force_control", merlin)
    assert (T["mode"] == 3).all()
    surge = (T.t > 30) & (T.t < 50)
    assert np.mean(T.u[surge]) == pytest.approx(0.3, abs=0.08)  # feed-forward only: a model-quality figure


def test_return_after_a_large_forced_disturbance_without_overshoot(merlin):
    """Station keeping test IV: the tether drags the vehicle away, then slackens."""
    T = trial("forced_disturbance", merlin)
    pull = np.radians(200.0)
    d = np.array([np.cos(pull), np.sin(pull)])
    along = (T.N - T.N_d) * d[0] + (T.E - T.E_d) * d[1]
    during = (T.t >= 60) & (T.t < 95)
    after = T.t >= 95
    assert along[during].max() > 1.0  # dragged away by more than a metre
    assert -along[after].min() < 0.25  # stated margin: overshoot below 0.25 m on the far side
    final = np.hypot(T.N - T.N_d, T.E - T.E_d)[T.t > T.t.iloc[-1] - 20]
    assert final.max() < 0.15
    # README, pinned: dragged 5.8 m, overshoot 0.20 m, back within 0.033 m
    assert along[during].max() == pytest.approx(5.83, rel=0.25) and -along[after].min() == pytest.approx(0.20, rel=0.25)
    assert final.max() == pytest.approx(0.033, rel=0.25)


def test_wave_zone_and_varying_depth_stay_in_dp(merlin):
    for name in ("station_keeping_wave_zone", "station_keeping_varying_depth"):
        T = trial(name, merlin)
        assert (T["mode"][T.t > 10] == 4).mean() > 0.95
        assert np.hypot(T.N - T.N_d, T.E - T.E_d)[T.t > 10].max() < 1.0


def test_as_flown_roll_and_pitch_are_only_damped(merlin):
    """App. D: roll/pitch decoupled (antiwindup 0) while g(eta) is fed back: no
    righting moment is left, so the attitude wanders instead of returning."""
    from dpreplay.estimators.params import AS_FLOWN as EST_AS_FLOWN

    corr = trial("roll_pitch", merlin)
    flown = run_trial(TRIALS["roll_pitch"], merlin, seed=1, est=EST_AS_FLOWN, ctrl=AS_FLOWN).truth
    at = (flown.t > 45) & (flown.t < 60)
    assert abs(np.degrees(flown.phi[at]).mean() - 5.0) > 2.0  # the knob is not followed
    assert abs(np.degrees(corr.phi[at]).mean() - 5.0) < 0.5


# ------------------------------------------------------------ the controller step
def _step(cs, cp, p, eta, eta_dot, nu, mode, raw=np.zeros(6), dt=0.1, suitable=True):
    tau, dg = np.zeros(6), np.zeros(N_DIAG)
    controller_step(cs, cp, p, dt, eta, eta_dot, nu, np.zeros(6), suitable, raw, mode, tau, dg)
    return tau


finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.floats(-10, 10, **finite), min_size=2, max_size=2), st.floats(5, 50, **finite),
       st.lists(st.floats(-0.05, 0.05, **finite), min_size=2, max_size=2), st.floats(0, 2 * np.pi, **finite),
       st.lists(st.floats(-0.2, 0.2, **finite), min_size=6, max_size=6), st.integers(0, 4), st.integers(0, 4),
       st.floats(-3, 3, **finite))
def test_no_tau_step_larger_than_the_bound_at_a_mode_change(ne, D, rp, psi, vel, mode_a, mode_b, jump):
    """At a mode change setpoints lock where the vehicle is and integrals carry
    over, so tau can only step by the derivative/velocity terms: with |nu| <= 0.2,
    |Delta tau| <= 2100 N in X, Y, Z and 2400 N m in K, M, N (M (3 Lambda + 2 Lambda_v) 0.2
    plus the damping feedback switched on or off). A controller that does not lock
    (a position error of metres) breaks this bound."""
    merlin = replay_settings()[1]
    cp, p = pack_control(ControlConfig()), pack(merlin)
    cs = initial_memory(ControlConfig())
    eta = np.array([ne[0], ne[1], D, rp[0], rp[1], psi])
    eta_dot = np.array(vel)
    nu = np.array(vel)
    for _ in range(20):
        tau_a = _step(cs, cp, p, eta, eta_dot, nu, mode_a)
    eta2 = eta.copy()
    eta2[:2] += jump  # the vehicle has moved since; a correct lock starts from here
    for _ in range(5):
        tau_a = _step(cs, cp, p, eta2, eta_dot, nu, mode_a)
    tau_b = _step(cs, cp, p, eta2, eta_dot, nu, mode_b)
    d = np.abs(tau_b - tau_a)
    assert (d[:3] <= 2100).all() and (d[3:] <= 2400).all(), (mode_a, mode_b, d)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-20, 20, **finite), min_size=6, max_size=6), st.integers(3, 4))
def test_anti_windup_keeps_integrals_inside_their_limits(err, mode):
    merlin = replay_settings()[1]
    cfg = ControlConfig()
    cp, p = pack_control(cfg), pack(merlin)
    cs = initial_memory(ControlConfig())
    _step(cs, cp, p, np.array([0, 0, 20, 0, 0, 0.5]), np.zeros(6), np.zeros(6), mode)  # lock here
    eta = np.array([err[0], err[1], 20 + err[2], 0.01 * err[3], 0.01 * err[4], 0.5 + 0.1 * err[5]])
    for _ in range(600):  # a minute with a large, constant error
        _step(cs, cp, p, eta, np.zeros(6), np.zeros(6), mode)
    assert (np.abs(cs[0].I_eta) <= np.array(cfg.eta_antiwindup) + 1e-12).all()
    assert (np.abs(cs[0].I_nu) <= np.array(cfg.nu_antiwindup) + 1e-12).all()


def test_capability_closed_form(merlin):
    c = capability(merlin, 360)
    # pure surge: four horizontal thrusters at 45 deg give 4 * 1900 * sin(45) N
    assert c.v_max[0] == pytest.approx(np.sqrt(4 * 1900 * np.sin(np.radians(45)) / 1321), rel=1e-9)
    assert c.v_max[180] == pytest.approx(np.sqrt(4 * 1900 * np.sin(np.radians(45)) / 1221), rel=1e-9)
    assert c.v_max[90] == pytest.approx(np.sqrt(4 * 1900 * np.cos(np.radians(45)) / 2525), rel=1e-9)
    avail = np.ones(8, bool)
    avail[4] = False
    f = capability(merlin, 360, avail)
    assert (f.v_max <= c.v_max + 1e-12).all() and f.v_max.min() < c.v_max.min()


def test_cli_closed_loop_simulate_replay_and_capability(tmp_path):
    r = CliRunner()
    res = r.invoke(main, ["simulate", "station_keeping_seabed", "-o", str(tmp_path / "sk.log"), "--run",
                          str(tmp_path / "sk.mcap"), "--duration", "60"])
    assert res.exit_code == 0, res.output
    res = r.invoke(main, ["replay", str(tmp_path / "sk.mcap"), "-o", str(tmp_path / "o.mcap"), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["control"]["mode_from_run"] and d["control"]["mode_share"]["dp"] > 0.8
    from dpreplay.io.mcapio import load_run

    out = load_run(str(tmp_path / "o.mcap"), raw=False)
    c, plc = out.streams["control"], out.streams["plc"]
    # the offline controller reproduces what the (simulated) PLC commanded
    n = min(len(c), len(plc))
    for k in ("tau_X", "tau_Y"):  # the README's figure: the same controller offline and in the loop
        assert np.corrcoef(c[k][:n], plc[k][:n])[0, 1] > 0.999, k
    assert (out.events.kind == "mode").any()
    res = r.invoke(main, ["capability", "-o", str(tmp_path / "cap.png"), "--failed", "5", "--json", "--directions", "36"])
    assert res.exit_code == 0 and (tmp_path / "cap.png").stat().st_size > 1000
    assert set(json.loads(res.output)) == {"all thrusters", "thruster 5 failed"}
    res = r.invoke(main, ["replay", str(tmp_path / "sk.mcap"), "-o", str(tmp_path / "x.mcap"), "--set", "control.mode=\"hover\""])
    assert res.exit_code == 2 and "control.mode" in res.output


def test_replay_without_pilot_or_mode_holds_station_where_the_log_starts(tmp_path_factory, merlin):
    from conftest import simulated
    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.replay import replay

    run, truth, _ = simulated(tmp_path_factory, "drift", seed=3)
    assert "control" not in replay(run, EstimatorConfig(), merlin, control=ControlConfig()).streams  # no DP information
    out = replay(run, EstimatorConfig(), merlin, control=ControlConfig(), control_mode="hold")
    assert out.meta["replay"]["control"]["counterfactual"]
    c = out.streams["control"]
    dp = c["mode"] == 4
    assert dp.any() and (c.mode_requested == 4).all()
    e = out.streams["estimates"]
    first = np.flatnonzero(dp.to_numpy())[0]
    assert c.N_d[first] == pytest.approx(e.N_hat[first])
    # heading and depth were held from the first sample (auto attitude and depth while the DVL acquired)
    assert c["mode"][0] == 3 and (c.psi_d[: first + 1] == run.streams["togsnav"].psi[0]).all()


def test_replay_holds_setpoints_given_with_set(tmp_path_factory, merlin):
    from dataclasses import replace as rp

    from conftest import simulated
    from dpreplay.config import control_settings
    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.replay import replay

    run, _, _ = simulated(tmp_path_factory, "drift", seed=3)
    ctrl = control_settings(sets=["control.setpoint_N=2.0", "control.setpoint_psi_deg=90"])
    out = replay(run, EstimatorConfig(), merlin, control=ctrl, control_mode="hold")
    c = out.streams["control"]
    dp = (c["mode"] == 4).to_numpy()
    assert (c.N_d[dp] == 2.0).all() and (c.psi_d == np.radians(90)).all()
    # pushing towards 2 m north: the commanded force, rotated to NED (eq. 3.9), points north
    psi = run.streams["togsnav"].psi.to_numpy()
    F_N = np.cos(psi) * c.tau_X.to_numpy() - np.sin(psi) * c.tau_Y.to_numpy()
    assert (F_N[dp] > 0).mean() > 0.9
    # without setpoint_N (NaN), N is held where the estimate was when DP began
    out = replay(run, EstimatorConfig(), merlin, control=rp(ctrl, setpoint_N=float("nan")), control_mode="hold")
    c = out.streams["control"]
    dp = (c["mode"] == 4).to_numpy()
    first = int(np.argmax(dp))
    assert (c.N_d[dp] == out.streams["estimates"].N_hat.to_numpy()[first]).all()


REXROV = ['vehicle.name="rexrov2"']


def test_station_keeping_on_a_six_thruster_vehicle_from_its_file(tmp_path):
    """The second vehicle file (RexROV 2: six thrusters, 1540 N, another mass, damping
    and a table map) flies station keeping test I through the same controller,
    allocation and closed loop: the 0.2 m sphere holds; replayed from the files the
    simulator wrote, the offline controller gives six thruster columns named from
    the file and reproduces what the simulated PLC commanded."""
    est, rex = replay_settings(sets=REXROV)
    T = run_trial(TRIALS["station_keeping_seabed"], rex, seed=1, est=est).truth
    dp = T["mode"] == 4
    err = np.sqrt((T.N - T.N_d) ** 2 + (T.E - T.E_d) ** 2 + (T.D - T.D_d) ** 2)[dp]
    assert dp.mean() > 0.95 and err.max() < 0.2
    r = CliRunner()
    res = r.invoke(main, ["simulate", "station_keeping_seabed", "-o", str(tmp_path / "rex.log"), "--run",
                          str(tmp_path / "rex.mcap"), "--duration", "60", "--set", REXROV[0]])
    assert res.exit_code == 0, res.output
    res = r.invoke(main, ["replay", str(tmp_path / "rex.mcap"), "-o", str(tmp_path / "o.mcap"), "--json", "--set", REXROV[0]])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["control"]["thrusters"] == [str(i) for i in range(1, 7)] and d["control"]["thruster_limits"] == [1540.0] * 6
    from dpreplay.io.mcapio import load_run

    out = load_run(str(tmp_path / "o.mcap"), raw=False)
    c, plc = out.streams["control"], out.streams["plc"]
    assert [k for k in c.columns if k.startswith("thrust_")] == [f"thrust_{i}" for i in range(1, 7)]
    n = min(len(c), len(plc))
    for k in ("tau_X", "tau_Y", "thrust_5"):
        assert np.corrcoef(c[k][:n], plc[k][:n])[0, 1] > 0.999, k
    res = r.invoke(main, ["capability", "--set", REXROV[0], "--failed", "7"])
    assert res.exit_code == 2 and "the vehicle has thrusters 1 to 6" in res.output
    res = r.invoke(main, ["replay", str(tmp_path / "rex.mcap"), "-o", str(tmp_path / "x.mcap"), "--set", REXROV[0],
                          "--set", "control.weights=[1,1,1,1,1,1,1,1]"])
    assert res.exit_code == 2 and "control.weights" in res.output and "6 thrusters" in res.output
