"""TOGSNAV sensor models: what the unit would print for a true motion.

Noise, quantisation to the string's decimals (done by rendering with the spec),
the -32768 mm/s DVL bad value that the format saturates to -9.99, zero beam
ranges without bottom, DVL altitude limits, short random dropouts and long
outages."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from dpreplay.parsers.spec import Spec
from dpreplay.seawater import gravity, pressure_from_depth

DVL_BAD = -32768.0  # mm/s, RDI bad-velocity marker


@dataclass(frozen=True)
class SensorModel:
    heading_deg: float = 0.02
    attitude_deg: float = 0.02
    pressure_dbar: float = 0.005
    bt_mm_s: float = 3.0  # RDI Workhorse 1200 kHz bottom-track precision, about 0.3 cm/s
    wt_mm_s: float = 40.0  # the error-velocity spread of real reference-layer data (docs/estimators.md)
    range_cm: float = 4.0  # per beam; the altitude is the mean of four
    acc_m_s2: float = 0.01
    # the accelerometers' bias: a constant per axis and dive (standard deviation, m/s^2) plus a random walk
    # (m/s^2 per root second); 0.1 deg of attitude error leaks 0.017 m/s^2 of gravity (app. F's AHRS figure)
    acc_bias_m_s2: float = 0.0
    acc_bias_walk: float = 0.0
    gyro_rad_s: float = 0.001
    imu_rate_hz: float = 50.0
    altitude_min: float = 0.5  # m, 1200 kHz Workhorse (thesis 4)
    altitude_max: float = 30.0
    dropout_per_s: float = 0.01  # rate of short random losses
    dropout_mean_s: float = 0.5


def dropout_mask(rng, t: np.ndarray, rate_per_s: float, mean_s: float, outages=()) -> np.ndarray:
    """True where the DVL has lost the bottom: random short losses (exponential
    durations) plus the scheduled long outages [(t0, t1), ...]."""
    lost = np.zeros(len(t), bool)
    if len(t) > 1 and rate_per_s > 0:
        span = t[-1] - t[0]
        n = rng.poisson(rate_per_s * span)
        starts = rng.uniform(t[0], t[-1], n)
        durs = rng.exponential(mean_s, n)
        for a, d in zip(starts, durs):
            lost |= (t >= a) & (t < a + max(d, 1e-3))
    for a, b in outages:
        lost |= (t >= a) & (t < b)
    return lost


def specific_force(truth: pd.DataFrame, g: float) -> np.ndarray:
    """f = a_b + omega x v - R^T [0, 0, g] in body axes (accelerometers at CO)."""
    phi, th = truth["phi"].to_numpy(), truth["theta"].to_numpy()
    a = truth[["u_dot", "v_dot", "w_dot"]].to_numpy()
    v = truth[["u", "v", "w"]].to_numpy()
    w = truth[["p", "q", "r"]].to_numpy()
    grav = np.column_stack([-np.sin(th), np.cos(th) * np.sin(phi), np.cos(th) * np.cos(phi)]) * g  # R^T [0,0,g]
    return a + np.cross(w, v) - grav


def accelerometer_bias(t: np.ndarray, sm: SensorModel, rng) -> np.ndarray:
    """(n, 3): the accelerometers' bias over the samples at t, a constant draw plus a
    random walk (``acc_bias_m_s2``, ``acc_bias_walk``); zeros, drawing nothing, when
    both are 0 (the other sensors' draws stay as they were)."""
    n = len(t)
    if not (sm.acc_bias_m_s2 > 0 or sm.acc_bias_walk > 0):
        return np.zeros((n, 3))
    b0 = rng.normal(0.0, sm.acc_bias_m_s2, 3)
    dt = np.diff(t, prepend=t[0] if n else 0.0)[:, None]
    walk = np.cumsum(rng.normal(0.0, 1.0, (n, 3)) * np.sqrt(dt) * sm.acc_bias_walk, axis=0)
    return b0 + walk


def native_fields(truth: pd.DataFrame, sm: SensorModel, rng, latitude_deg: float, lost: np.ndarray) -> dict:
    """Identifier code -> native-unit array (what the unit measures, before printing)."""
    n = len(truth)
    nz = lambda s: rng.normal(0.0, s, n)  # noqa: E731
    alt = truth["altitude"].to_numpy()
    no_bottom = lost | (alt < sm.altitude_min) | (alt > sm.altitude_max)
    f = specific_force(truth, gravity(latitude_deg))
    out = {
        "hea": np.mod(np.degrees(truth["psi"].to_numpy()) + nz(sm.heading_deg), 360.0),
        "pit": np.degrees(truth["theta"].to_numpy()) + nz(sm.attitude_deg),
        "rol": np.degrees(truth["phi"].to_numpy()) + nz(sm.attitude_deg),
        "erf": np.zeros(n),
        "mod": np.full(n, 2.0),
        "dep": pressure_from_depth(truth["D"].to_numpy(), latitude_deg) + nz(sm.pressure_dbar),
        "bvx": np.where(no_bottom, DVL_BAD, 1000 * truth["u_s"].to_numpy() + nz(sm.bt_mm_s)),
        "bvy": np.where(no_bottom, DVL_BAD, 1000 * truth["v_s"].to_numpy() + nz(sm.bt_mm_s)),
        # water track: the velocity through the water in the body-seabed frame, u_s - u_c (3.12, as the filter's H)
        "rvx": 1000 * (truth["u_s"].to_numpy() - truth["u_c"].to_numpy()) + nz(sm.wt_mm_s),
        "rvy": 1000 * (truth["v_s"].to_numpy() - truth["v_c"].to_numpy()) + nz(sm.wt_mm_s),
        "acx": f[:, 0] + nz(sm.acc_m_s2),
        "acy": f[:, 1] + nz(sm.acc_m_s2),
        "acz": f[:, 2] + nz(sm.acc_m_s2),
    }
    for i, c in enumerate("xyz"):
        rate = truth["pqr"[i]].to_numpy()
        out[f"gw{c}"] = (rate + nz(sm.gyro_rad_s)) / sm.imu_rate_hz  # rad/sample, app. F note 2
    for b in range(1, 5):
        out[f"br{b}"] = np.where(no_bottom, 0.0, np.maximum(100 * alt + nz(sm.range_cm), 1.0))
    bias = accelerometer_bias(truth["t"].to_numpy(float), sm, rng)  # drawn last: the others as without it
    for i, c in enumerate(("acx", "acy", "acz")):
        out[c] = out[c] + bias[:, i]
    return out


def render_lines(spec: Spec, fields: dict, t_unix: np.ndarray) -> list[str]:
    """One logged line per sample: '<unix seconds> <sentence>' as a logger writes it."""
    codes = [f.identifier.code for f in spec.fields if f.identifier is not None]
    cols = {c: fields[c] for c in codes if c in fields}
    lines = []
    for k in range(len(t_unix)):
        vals = {c: float(v[k]) for c, v in cols.items()}
        lines.append(f"{t_unix[k]:.3f} {spec.render(vals)}")
    return lines
