"""Closed-loop scenarios for the controller tests of thesis ch. 8.1.3.

Each scenario flies the DP system of dpreplay (estimators + controller +
allocation) against the simulated plant: a requested mode, a pilot schedule
(stick, knobs), disturbances (current, waves, a tether pull), DVL outages."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from dpreplay.control.allocation import alloc_setup
from dpreplay.control.controller import initial_memory
from dpreplay.control.params import ControlConfig, default_control, mode_code, pack_control
from dpreplay.control.stack import PILOT
from dpreplay.estimators.declare import HORIZONTAL, VERTICAL
from dpreplay.estimators.ekf import options_record
from dpreplay.estimators.lock import lock_options
from dpreplay.estimators.params import EstimatorConfig, horizontal_model, step_options, vertical_model
from dpreplay.model.dynamics import pack
from dpreplay.model.params import VehicleModel, ThrusterParams
from dpreplay.model.thrusters import signal_names
from dpreplay.parsers.spec import builtin_spec
from dpreplay.parsers.togsnav import TogsnavOptions, resolution
from dpreplay.seawater import gravity, pressure_from_depth
from dpreplay.sim.closed_loop import (M_ALT, M_DEPTH, M_P, M_PHI, M_PSI, M_THETA, M_UBT, M_UWT, M_VBT, M_VWT, N_MEAS,
    EstimatorSetup, closed_loop)
from dpreplay.sim.plant import gauss_markov_current
from dpreplay.sim.scenarios import SIM_DT, T0_UNIX, TAU_NAMES, SimResult, plc_trace
from dpreplay.sim.sensors import DVL_BAD, SensorModel, accelerometer_bias, dropout_mask, render_lines, specific_force



def plc_signals(model: VehicleModel | None = None) -> tuple:
    """What a simulated PLC trace carries: tau, each thruster's force and frequency
    (the vehicle's thruster names), the mode, the pilot inputs and the heading."""
    tp = model.thrusters if model is not None else ThrusterParams()
    return TAU_NAMES + tuple(signal_names(tp, "thrust")) + tuple(signal_names(tp, "freq")) + ("mode",) + PILOT + ("psi",)


PLC_SIGNALS = plc_signals()  # Merlin's


@dataclass(frozen=True)
class Trial:
    name: str
    test: str
    description: str
    duration_s: float
    mode: str
    start: tuple = (0.0, 0.0, 20.0, 30.0)  # N, E, D, psi_deg
    seabed_depth: float = 22.0
    pilot: tuple = ()  # (t0, t1, channel in PILOT, value in SI)
    tether: tuple = ()  # (t0, t1, force N, direction deg in NED)
    waves: tuple = (0.0, 0.0, 0.0, 7.0)  # heave force N, roll and pitch moments N m, period s (at the surface)
    outages: tuple = ()
    current_speed: float = 0.15
    current_dir_deg: float = 60.0
    disturbance: tuple = (20.0, 15.0, 20.0)  # slowly varying tether/turbulence force: sigma X,Y (N), N (N m), time constant s
    control: dict = field(default_factory=dict)  # ControlConfig overrides (e.g. the old heading controller)
    sensors: SensorModel = field(default_factory=SensorModel)


TRIALS = {s.name: s for s in [
    Trial("heading_old", "old heading controller test", "constant heading with the old system: a P-D autopilot "
          "without model feedback or integral action", 120.0, "auto_heading",
          control={"lambda_eta": (0.3, 0.3, 0.3, 1.0, 1.0, 0.3), "ki_mult": (1, 1, 1, 1, 1, 0.0), "use_current": False}),
    Trial("heading_new", "new heading controller test", "constant heading with the new controller, the other "
          "DOF floating freely", 120.0, "auto_heading"),
    Trial("depth", "new depth controller test", "constant depth, other DOF free", 120.0, "auto_depth", seabed_depth=40.0),
    Trial("depth_rate", "depth rate controller test", "0.2 m/s down for 40 s, then hold", 120.0, "auto_depth",
          seabed_depth=40.0, pilot=((20.0, 60.0, "D_dot_d", 0.2),)),
    Trial("roll_pitch", "roll/pitch controller test", "roll 5 deg, then pitch 5 deg with the knobs", 150.0,
          "auto_attitude_depth", pilot=((10.0, 60.0, "phi_d", np.radians(5.0)), (70.0, 120.0, "theta_d", np.radians(5.0)))),
    Trial("force_control", "force control mode test", "heading and depth held, surge, sway and yaw-rate "
          "manoeuvres by force control (no DVL)", 160.0, "auto_attitude_depth", seabed_depth=60.0,
          pilot=((10.0, 50.0, "u_s_d", 0.3), (60.0, 90.0, "v_s_d", 0.2), (100.0, 130.0, "psi_dot_d", np.radians(3.0)))),
    Trial("station_keeping_seabed", "station keeping test I", "DP near the seabed (2 m altitude) in current",
          300.0, "dp"),
    Trial("station_keeping_wave_zone", "station keeping test II", "DP at 5 m depth with waves on heave, roll and "
          "pitch", 300.0, "dp", start=(0.0, 0.0, 5.0, 30.0), seabed_depth=25.0, waves=(1500.0, 300.0, 600.0, 7.0)),
    Trial("station_keeping_varying_depth", "station keeping test III", "DP in N and E while ascending 20 m "
          "and descending again", 300.0, "dp", start=(0.0, 0.0, 26.0, 30.0), seabed_depth=28.0,
          pilot=((20.0, 100.0, "D_dot_d", -0.25), (160.0, 240.0, "D_dot_d", 0.25))),
    Trial("speed_steps", "identification run (for tune --target damping)", "surge and sway speed steps in "
          "both directions under velocity control, for damping and thrust identification", 380.0, "dp",
          seabed_depth=24.0, pilot=((10, 40, "u_s_d", 0.2), (50, 80, "u_s_d", 0.4), (90, 120, "u_s_d", 0.6),
                                    (130, 160, "u_s_d", -0.3), (170, 200, "u_s_d", -0.5), (210, 240, "v_s_d", 0.2),
                                    (250, 280, "v_s_d", 0.4), (290, 320, "v_s_d", -0.3), (330, 360, "v_s_d", -0.45))),
    Trial("forced_disturbance", "station keeping test IV", "DP in free water; the tether pulls 1500 N for 30 s "
          "(the TMS reels in), then slackens", 240.0, "dp", seabed_depth=35.0, tether=((60.0, 90.0, 1500.0, 200.0),)),
]}


def _pilot_arrays(tr: Trial, t: np.ndarray) -> np.ndarray:
    raw = np.zeros((len(t), 6))
    for t0, t1, ch, v in tr.pilot:
        raw[(t >= t0) & (t < t1), PILOT.index(ch)] = v
    return raw


def _disturbance(tr: Trial, rng, n: int, dt: float) -> np.ndarray:
    """First-order Gauss-Markov forces in X, Y and N (tether drag, turbulence)."""
    sx, sn, tc = tr.disturbance
    a = np.exp(-dt / tc)
    w = rng.normal(0.0, 1.0, (n, 3)) * np.sqrt(1 - a * a) * np.array([sx, sx, sn])
    out = np.zeros((n, 6))
    state = np.zeros(3)
    for k in range(n):
        state = a * state + w[k]
        out[k, 0], out[k, 1], out[k, 5] = state
    return out


def _tether(tr: Trial, t: np.ndarray, psi0: float) -> np.ndarray:
    ext = np.zeros((len(t), 6))
    for t0, t1, F, d in tr.tether:
        on = (t >= t0) & (t < t1)
        a = np.radians(d) - psi0  # NED direction into body axes at the held heading
        ext[on, 0] += F * np.cos(a)
        ext[on, 1] += F * np.sin(a)
    return ext


def log_step(rate_hz: float) -> int | None:
    """Plant steps per log line at ``rate_hz`` (the log samples the plant's 50 Hz,
    ``SIM_DT``), or None for a rate that is not 50 Hz divided by a whole number."""
    k = 1.0 / (rate_hz * SIM_DT) if rate_hz > 0 else 0.0
    return int(round(k)) if k >= 1.0 - 1e-9 and abs(k - round(k)) < 1e-6 else None


def run_trial(tr: Trial, model: VehicleModel, seed: int = 0, rate_hz: float = 10.0, latitude_deg: float = 58.5,
              duration_s: float | None = None, spec_name: str = "ikm1", est: EstimatorConfig | None = None,
              ctrl: ControlConfig | None = None, thrust_gain=None, plant: VehicleModel | None = None) -> SimResult:
    rng = np.random.default_rng(seed)
    est = est or EstimatorConfig()
    ctrl = ctrl or replace(default_control("corrected"), **tr.control)
    dur = duration_s or tr.duration_s
    sub = log_step(rate_hz)
    if sub is None:
        raise ValueError(f"a log rate of {rate_hz:g} Hz: the plant steps at {1 / SIM_DT:g} Hz, so the rate must be "
                         f"that divided by a whole number (50, 25, 12.5, 10, 5, ... Hz)")
    n = int(round(dur * rate_hz))
    ns = n * sub
    ts = np.arange(ns) * SIM_DT
    t = np.arange(n) / rate_hz
    cur = gauss_markov_current(rng, ns, SIM_DT, tr.current_speed, tr.current_dir_deg)
    sm = tr.sensors
    sig = np.array([np.radians(sm.heading_deg), np.radians(sm.attitude_deg), np.radians(sm.attitude_deg),
                    sm.gyro_rad_s, sm.gyro_rad_s, sm.gyro_rad_s, sm.pressure_dbar, sm.bt_mm_s / 1000, sm.bt_mm_s / 1000,
                    sm.wt_mm_s / 1000, sm.wt_mm_s / 1000, sm.range_cm / 100 / 2])  # altitude: mean of four beams
    noise = rng.normal(0.0, 1.0, (n, N_MEAS)) * sig
    lost = dropout_mask(rng, t, sm.dropout_per_s, sm.dropout_mean_s, tr.outages)
    x0 = np.zeros(12)
    x0[0], x0[1], x0[2], x0[5] = tr.start[0], tr.start[1], tr.start[2], np.radians(tr.start[3])
    plant = plant or model
    period = tr.waves[3]
    om = 2 * np.pi / period
    wave = np.array([tr.waves[0], tr.waves[1], tr.waves[2], om, om * om / 9.81])
    gain = np.ones(len(model.thrusters.units)) if thrust_gain is None else np.asarray(thrust_gain, float)
    out = closed_loop(
        x0, sub, SIM_DT, cur, _tether(tr, ts, x0[5]) + _disturbance(tr, rng, ns, SIM_DT), wave, _pilot_arrays(tr, t), np.full(n, mode_code(tr.mode), np.int64),
        lost, noise, np.full(n, float(tr.seabed_depth)), np.array([sm.altitude_min, sm.altitude_max]), pack(plant), pack(model),
        pack_control(ctrl), initial_memory(ctrl), estimator_setup(est, model, spec_name),
        alloc_setup(model, ctrl), gain)
    return _result(tr, t, out.X, out.NUD, out.MEAS, out.LOCK, out.TAU, out.U, out.FREQ, out.DIAG, cur[::sub], rng,
                   latitude_deg, spec_name, _pilot_arrays(tr, t), model.thrusters)


def estimator_setup(est: EstimatorConfig, model: VehicleModel, spec_name: str = "ikm1",
                    res: dict | None = None) -> EstimatorSetup:
    """The estimators as the closed loop flies them: the commanded force is known to
    them, and R includes the print step of the string the sensors are quantised to
    (``res``, else that of the built-in spec ``spec_name``)."""
    hp, vp = est.horizontal, est.vertical
    res = resolution(builtin_spec(spec_name), TogsnavOptions()) if res is None else res

    return EstimatorSetup(horizontal_model(model, est.variant),
                          options_record(step_options(HORIZONTAL, hp, est, hp.use_tau, res)),
                          vertical_model(model, est.variant, vp.phi_bias), options_record(step_options(VERTICAL, vp, est, vp.use_tau, res)),
                          lock_options(est.lock), bool(hp.use_water_track), float(hp.use_tau), est.variant != "as-flown")


def loop_plc(tp, TAU, U, FREQ, DIAG, raw) -> dict:
    """What the PLC logs of a closed-loop run, by signal name: tau, each thruster's
    force and frequency, the mode flown and the pilot inputs (a simulated trial and a
    whatif draw alike)."""
    vals = {a: TAU[:, i] for i, a in enumerate(TAU_NAMES)}
    vals.update(dict(zip(signal_names(tp, "thrust"), U.T)))
    vals.update(dict(zip(signal_names(tp, "freq"), FREQ.T)))
    vals["mode"] = DIAG[:, 0]
    vals.update({p: raw[:, i] for i, p in enumerate(PILOT)})
    return vals


def _result(tr, t, X, NUD, MEAS, LOCK, TAU, U, FREQ, DIAG, cur, rng, latitude_deg, spec_name, raw, tp) -> SimResult:
    psi = X[:, 5]
    c, s = np.cos(psi), np.sin(psi)
    N_dot = np.gradient(X[:, 0], t)
    E_dot = np.gradient(X[:, 1], t)
    truth = pd.DataFrame({
        "t": t, "N": X[:, 0], "E": X[:, 1], "D": X[:, 2], "phi": X[:, 3], "theta": X[:, 4], "psi": np.mod(psi, 2 * np.pi),
        "u": X[:, 6], "v": X[:, 7], "w": X[:, 8], "p": X[:, 9], "q": X[:, 10], "r": X[:, 11],
        "u_dot": NUD[:, 0], "v_dot": NUD[:, 1], "w_dot": NUD[:, 2],
        "u_s": c * N_dot + s * E_dot, "v_s": -s * N_dot + c * E_dot, "D_dot": np.gradient(X[:, 2], t),
        "N_c": cur[:, 0], "E_c": cur[:, 1], "u_c": c * cur[:, 0] + s * cur[:, 1], "v_c": -s * cur[:, 0] + c * cur[:, 1],
        "altitude": tr.seabed_depth - X[:, 2], "bottom_lock": LOCK,
        **{a: TAU[:, i] for i, a in enumerate(TAU_NAMES)},
        "mode": DIAG[:, 0].astype(np.int64), "N_d": DIAG[:, 1], "E_d": DIAG[:, 2], "D_d": DIAG[:, 3],
        "phi_d": DIAG[:, 4], "theta_d": DIAG[:, 5], "psi_d": DIAG[:, 6],
    })

    f = specific_force(truth, gravity(latitude_deg)) + rng.normal(0.0, tr.sensors.acc_m_s2, (len(t), 3))
    f = f + accelerometer_bias(t, tr.sensors, rng)  # drawn last: the other sensors as without it
    lk = LOCK
    fields = {
        "hea": np.degrees(MEAS[:, M_PSI]), "pit": np.degrees(MEAS[:, M_THETA]), "rol": np.degrees(MEAS[:, M_PHI]),
        "erf": np.zeros(len(t)), "mod": np.full(len(t), 2.0), "dep": pressure_from_depth(MEAS[:, M_DEPTH], latitude_deg),
        "bvx": np.where(lk, 1000 * MEAS[:, M_UBT], DVL_BAD), "bvy": np.where(lk, 1000 * MEAS[:, M_VBT], DVL_BAD),
        "rvx": 1000 * MEAS[:, M_UWT], "rvy": 1000 * MEAS[:, M_VWT],
        "acx": f[:, 0], "acy": f[:, 1], "acz": f[:, 2],
        **{f"gw{a}": MEAS[:, M_P + i] / 50.0 for i, a in enumerate("xyz")},
        **{f"br{b}": np.where(lk, 100 * MEAS[:, M_ALT], 0.0) for b in range(1, 5)},
    }
    lines = render_lines(builtin_spec(spec_name), fields, T0_UNIX + t)
    vals = loop_plc(tp, TAU, U, FREQ, DIAG, raw)
    vals["psi"] = MEAS[:, M_PSI]
    return SimResult(tr, truth, lines, plc_trace(vals))
