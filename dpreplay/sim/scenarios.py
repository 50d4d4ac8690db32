"""Scenarios for the estimator tests of thesis ch. 8.1.3, seeded and reproducible.

A scenario is a reference path (waypoints with times) for the pilot, the
intervals in which the vehicle is held (gripped to an installation), the
seabed depth, the current, and the DVL's outages."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from dpreplay.model.dynamics import pack
from dpreplay.model.params import VehicleModel
from dpreplay.parsers.spec import builtin_spec
from dpreplay.sim.plant import gauss_markov_current, pilot_gains, simulate
from dpreplay.sim.sensors import SensorModel, dropout_mask, native_fields, render_lines

SIM_DT = 0.02  # s, plant step (50 Hz, the TOGS processor rate)
T0_UNIX = 1371024000.0  # 2013-06-12 08:00 UTC, the sea-trial weeks


@dataclass(frozen=True)
class Scenario:
    name: str
    test: str  # the ch. 8.1.3 test it stands for
    description: str
    duration_s: float
    waypoints: tuple  # (t, N, E, D, psi_deg): the pilot's path, linear between points
    seabed_depth: float
    held: tuple = ()  # (t0, t1) intervals gripped to an installation
    outages: tuple = ()  # (t0, t1) long DVL outages
    current_speed: float = 0.15
    current_dir_deg: float = 60.0
    sensors: SensorModel = field(default_factory=SensorModel)


def _square_tour() -> tuple:
    """20-50 m tour (ch. 8.1.3): 30 m north, 15 m east, back, at about 0.35 m/s."""
    pts = [(0, 0, 0, 20, 0), (30, 0, 0, 20, 0), (120, 30, 0, 20, 0), (135, 30, 0, 20, 90), (180, 30, 15, 20, 90),
           (195, 30, 15, 20, 180), (285, 0, 15, 20, 180), (300, 0, 15, 20, 270), (345, 0, 0, 20, 270),
           (360, 0, 0, 20, 360), (480, 0, 0, 20, 360)]
    return tuple(pts)


SCENARIOS = {
    s.name: s
    for s in [
        Scenario("drift", "stationary estimator test", "gripped to an installation 2 m above the seabed for 10 min; "
                 "the estimated N, E should not drift", 600.0, ((0, 0, 0, 20, 30), (600, 0, 0, 20, 30)), 22.0,
                 held=((0.0, 600.0),)),
        Scenario("tour", "movement estimator test", "held 30 s, a 30 m x 15 m tour at 0.35 m/s with a 20 s DVL "
                 "outage, back to the start point and held again", 520.0, _square_tour(), 22.0,
                 held=((0.0, 30.0), (460.0, 520.0)), outages=((200.0, 220.0),)),
        Scenario("descent", "movement estimator test for depth", "descent from 5 m to 45 m over a 50 m seabed; the "
                 "DVL finds the bottom below 20 m depth", 300.0, ((0, 0, 0, 5, 0), (20, 0, 0, 5, 0), (220, 0, 0, 45, 0),
                                                                  (300, 0, 0, 45, 0)), 50.0),
    ]
}


def reference_path(sc: Scenario, t: np.ndarray) -> np.ndarray:
    w = np.array(sc.waypoints, float)
    out = np.column_stack([np.interp(t, w[:, 0], w[:, i]) for i in range(1, 5)])
    out[:, 3] = np.radians(out[:, 3])
    return out


def _held(sc: Scenario, t: np.ndarray) -> np.ndarray:
    m = np.zeros(len(t), bool)
    for a, b in sc.held:
        m |= (t >= a) & (t < b)
    return m


@dataclass(frozen=True)
class SimResult:
    scenario: Scenario
    truth: pd.DataFrame  # at the log rate
    lines: list
    plc: pd.DataFrame  # PLC trace rows: sync and the generalized force the pilot used


def run_scenario(sc: Scenario, model: VehicleModel, seed: int = 0, rate_hz: float = 10.0, latitude_deg: float = 58.5,
                 duration_s: float | None = None, spec_name: str = "ikm1") -> SimResult:
    rng = np.random.default_rng(seed)
    dur = duration_s or sc.duration_s
    n = int(round(dur / SIM_DT))
    t = np.arange(n) * SIM_DT
    refs = reference_path(sc, t)
    cur = gauss_markov_current(rng, n, SIM_DT, sc.current_speed, sc.current_dir_deg)
    x0 = np.zeros(12)
    x0[0], x0[1], x0[2], x0[5] = refs[0, 0], refs[0, 1], refs[0, 2], refs[0, 3]
    g = pilot_gains(model)
    X, T, A = simulate(x0, SIM_DT, refs, _held(sc, t), cur, np.zeros((n, 6)), pack(model), np.array(g.kp),
                       np.array(g.kd), np.array(g.ki), np.array(g.tau_limit))
    step = int(round(1.0 / (rate_hz * SIM_DT)))
    k = np.arange(0, n, step)
    psi = X[k, 5]
    c, s = np.cos(psi), np.sin(psi)
    # ground velocity in NED (kinematics 3.5) projected on the body-seabed axes (3.9)
    N_dot = np.gradient(X[:, 0], SIM_DT)[k]
    E_dot = np.gradient(X[:, 1], SIM_DT)[k]
    cur_k = cur[k]
    truth = pd.DataFrame({
        "t": t[k], "N": X[k, 0], "E": X[k, 1], "D": X[k, 2], "phi": X[k, 3], "theta": X[k, 4],
        "psi": np.mod(psi, 2 * np.pi), "u": X[k, 6], "v": X[k, 7], "w": X[k, 8], "p": X[k, 9], "q": X[k, 10],
        "r": X[k, 11], "u_dot": A[k, 0], "v_dot": A[k, 1], "w_dot": A[k, 2],
        "u_s": c * N_dot + s * E_dot, "v_s": -s * N_dot + c * E_dot, "D_dot": np.gradient(X[:, 2], SIM_DT)[k],
        "N_c": cur_k[:, 0], "E_c": cur_k[:, 1],
        "u_c": c * cur_k[:, 0] + s * cur_k[:, 1], "v_c": -s * cur_k[:, 0] + c * cur_k[:, 1],
        "altitude": sc.seabed_depth - X[k, 2],
        "tau_X": T[k, 0], "tau_Y": T[k, 1], "tau_Z": T[k, 2], "tau_K": T[k, 3], "tau_M": T[k, 4], "tau_N": T[k, 5],
    })
    lost = dropout_mask(rng, truth["t"].to_numpy(), sc.sensors.dropout_per_s, sc.sensors.dropout_mean_s, sc.outages)
    fields = native_fields(truth, sc.sensors, rng, latitude_deg, lost)
    truth["bottom_lock"] = fields["bvx"] > -30000
    lines = render_lines(builtin_spec(spec_name), fields, T0_UNIX + truth["t"].to_numpy())
    plc = plc_trace({**{a: truth[a].to_numpy() for a in TAU_NAMES}, "psi": np.radians(fields["hea"])})
    return SimResult(sc, truth, lines, plc)


TAU_NAMES = ("tau_X", "tau_Y", "tau_Z", "tau_K", "tau_M", "tau_N")
_UNITS = {"tau_X": "N", "tau_Y": "N", "tau_Z": "N", "tau_K": "N m", "tau_M": "N m", "tau_N": "N m"}
_INT_SIGNALS = ("mode",)


def plc_columns(signals) -> dict:
    """signal -> data-trace address: D1000 is the sync value, then two words per value (6.4)."""
    return {sig: f"D{1002 + 2 * i}" for i, sig in enumerate(signals)}


def plc_trace(values: dict) -> pd.DataFrame:
    """The DP PLC's data trace: floats logged times 1000 as integers (6.4)."""
    n = len(next(iter(values.values())))
    out = {"D1000": np.arange(n) % 65536}
    for sig, col in plc_columns(values).items():
        v = np.asarray(values[sig], float)
        out[col] = np.round(v if sig in _INT_SIGNALS else v * 1000).astype(np.int64)
    return pd.DataFrame(out)


def rig_toml(sc, rate_hz: float, latitude_deg: float, spec_name: str = "ikm1", signals=TAU_NAMES + ("psi",)) -> str:
    """The rig file that ingests what the simulator wrote (log + PLC trace)."""
    cols = ['D1000 = { signal = "sync" }']
    for sig, col in plc_columns(signals).items():
        if sig == "psi":
            cols.append(f'{col} = {{ signal = "psi", scale = 0.001, align = true }}')
        elif sig in _INT_SIGNALS:
            cols.append(f'{col} = {{ signal = "{sig}" }}')
        else:
            unit = f', unit = "{_UNITS[sig]}"' if sig in _UNITS else ""
            cols.append(f'{col} = {{ signal = "{sig}", scale = 0.001{unit} }}')
    return "\n".join([
        f"# written by dpreplay simulate {sc.name}",
        "[rig]", f'name = "simulated {sc.name}"', f"latitude_deg = {latitude_deg}", f'test = "{sc.test}"', "",
        "[togsnav]", f'format = "{spec_name}"', f"rate_hz = {rate_hz}", "",
        "[plc]", f"cycle_s = {1.0 / rate_hz}", "sync_wrap = 65536", "[plc.columns]", *cols, "",
    ])
