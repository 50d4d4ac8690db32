"""The controller and allocation run over a replayed log (pure: arrays in, tables out)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dpreplay.control.allocation import alloc_setup, saturated
from dpreplay.control.controller import controller_inputs_log, initial_memory, run_controller
from dpreplay.control.params import MODES, ControlConfig, mode_code, pack_control
from dpreplay.estimators.lock import DEAD_RECKONING, LOCKED
from dpreplay.model.dynamics import pack
from dpreplay.model.params import VehicleModel
from dpreplay.model.thrusters import signal_names, thruster_names

PILOT = ("u_s_d", "v_s_d", "D_dot_d", "phi_d", "theta_d", "psi_dot_d")
DOF = ("X", "Y", "Z", "K", "M", "N")


def held_signal(df: pd.DataFrame, c: str, fill: float) -> np.ndarray:
    """A signal with its gaps held from the last valid sample (the first valid one
    before it), never filled with a number that was not measured; ``fill`` only
    where the Run has no valid sample at all."""
    if c not in df.columns:
        return np.full(len(df), fill)
    v = pd.Series(df[c].to_numpy(float)).ffill().bfill().to_numpy()
    return np.where(np.isfinite(v), v, fill)


def _angle(df: pd.DataFrame, c: str) -> np.ndarray:
    """An angle held through gaps on its unwrapped track (so a held 359 deg stays 359 deg)."""
    if c not in df.columns:
        return np.zeros(len(df))
    v = df[c].to_numpy(float)
    ok = np.isfinite(v)
    if not ok.any():
        return np.zeros(len(df))
    out = v.copy()
    out[ok] = np.unwrap(v[ok])
    return np.mod(held_signal(pd.DataFrame({c: out}), c, 0.0), 2 * np.pi) if c == "psi" else held_signal(pd.DataFrame({c: out}), c, 0.0)


def _rate(df: pd.DataFrame, c: str, angle: str) -> np.ndarray:
    """A body rate as measured, or, where the Run has no gyro, the backward difference
    of its attitude angle (small-angle T_Theta, eq. 3.4): never 0 for want of a value."""
    if c in df.columns and np.isfinite(df[c].to_numpy(float)).any():
        return held_signal(df, c, 0.0)
    a = np.unwrap(_angle(df, angle))
    t = df["t"].to_numpy(float)
    out = np.zeros(len(t))
    if len(t) > 1:
        dt = np.diff(t)
        out[1:] = np.where(dt > 0, np.diff(a) / np.where(dt > 0, dt, 1.0), 0.0)
    return out


def pilot_and_mode(inputs: pd.DataFrame, default_mode: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """(n, 6) pilot inputs (``PILOT``, gaps held, 0 where never given), the requested
    mode per sample (the Run's, held; ``default_mode`` where it has none) and
    whether the Run had a mode channel."""
    raw = np.column_stack([held_signal(inputs, c, 0.0) for c in PILOT])
    has_mode = "mode" in inputs.columns and np.isfinite(inputs["mode"].to_numpy(float)).any()
    mode_req = (held_signal(inputs, "mode", mode_code(default_mode)).astype(np.int64) if has_mode
                else np.full(len(inputs), mode_code(default_mode), np.int64))
    return raw, np.clip(mode_req, 0, len(MODES) - 1), has_mode


def has_dp_information(inputs: pd.DataFrame) -> bool:
    """The Run says what the pilot did: a mode channel or pilot inputs (a PLC trace)."""
    return any(c in inputs.columns and np.isfinite(inputs[c].to_numpy(float)).any() for c in ("mode",) + PILOT)


def run_control(inputs: pd.DataFrame, estimates: pd.DataFrame, dvl_state: np.ndarray, cfg: ControlConfig,
                model: VehicleModel) -> tuple[pd.DataFrame, dict]:
    """What the DP PLC would have commanded, sample by sample. Pilot inputs and the
    requested mode come from the Run where it has them; otherwise the controller
    holds station where the log starts (mode ``cfg.mode``)."""
    t = inputs["t"].to_numpy(float)
    n = len(t)
    XH = estimates[["N_hat", "u_s_hat", "E_hat", "v_s_hat", "N_c_hat", "E_c_hat", "b_X_hat", "b_Y_hat"]].to_numpy(float)
    XV = estimates[["D_hat", "D_dot_hat", "A_hat", "b_Z_hat"]].to_numpy(float)
    if not cfg.use_current:
        XH = XH.copy()
        XH[:, 4:6] = 0.0
    psi = _angle(inputs, "psi")
    pqr = np.column_stack([_rate(inputs, c, a) for c, a in (("p", "phi"), ("q", "theta"), ("r", "psi"))])
    eta, eta_dot, nu, nu_c = controller_inputs_log(XH, XV, _angle(inputs, "phi"), _angle(inputs, "theta"), psi, pqr)
    raw, mode_req, has_mode = pilot_and_mode(inputs, cfg.mode)
    suitable = (dvl_state == LOCKED) | (dvl_state == DEAD_RECKONING)
    al = alloc_setup(model, cfg)
    TAU, U, FREQ, ACH, SCALE, DIAG = run_controller(
        t, eta, eta_dot, nu, nu_c, suitable, raw, mode_req, pack_control(cfg), pack(model), *al, initial_memory(cfg))
    sat = saturated(U, al.tau_max)
    tp = model.thrusters
    out = {"t": t, **{f"tau_{d}": TAU[:, i] for i, d in enumerate(DOF)}}
    out.update(dict(zip(signal_names(tp, "thrust"), U.T)))
    out.update(dict(zip(signal_names(tp, "freq"), FREQ.T)))
    out.update({f"res_{d}": TAU[:, i] - ACH[:, i] for i, d in enumerate(DOF)})
    out.update(dict(zip(signal_names(tp, "sat"), sat.T)))
    out["alloc_scale"] = SCALE
    out["mode"] = DIAG[:, 0].astype(np.int64)
    out["mode_requested"] = mode_req
    for i, nm in enumerate(("N_d", "E_d", "D_d", "phi_d_lp", "theta_d_lp", "psi_d")):
        out[nm] = DIAG[:, 1 + i]
    df = pd.DataFrame(out, copy=False)
    mode_s = {MODES[m]: float(np.mean(DIAG[:, 0] == m)) for m in range(len(MODES))}
    stats = {"pilot_from_run": [c for c in PILOT if c in inputs.columns], "mode_from_run": bool(has_mode),
             "counterfactual": not has_dp_information(inputs),
             "requested_mode": cfg.mode if not has_mode else "from the Run",
             "saturated_share": float(np.mean(sat.any(axis=1))) if n else 0.0, "tau_max": float(tp.tau_max),
             "thrusters": thruster_names(tp), "thruster_limits": al.tau_max.tolist(),
             "residual_rms": {d: float(np.sqrt(np.mean((TAU[:, i] - ACH[:, i]) ** 2))) if n else 0.0 for i, d in enumerate(DOF)},
             "mode_share": mode_s}
    return df, stats


def mode_events(t: np.ndarray, mode: np.ndarray) -> list[tuple[float, str, str, str]]:
    idx = np.flatnonzero(np.diff(mode)) + 1
    ev = [(float(t[0]), "control", "mode", f"start in {MODES[int(mode[0])]}")] if len(mode) else []
    return ev + [(float(t[i]), "control", "mode", f"{MODES[int(mode[i - 1])]} -> {MODES[int(mode[i])]}") for i in idx]
