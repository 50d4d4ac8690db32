"""The controller and allocation run over a replayed log (pure: arrays in, tables out)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dpreplay.control.allocation import pseudo_inverse
from dpreplay.control.controller import controller_inputs_log, initial_memory, run_controller
from dpreplay.control.params import MODES, ControlConfig, mode_code, pack_control
from dpreplay.estimators.lock import DEAD_RECKONING, LOCKED
from dpreplay.model.dynamics import pack
from dpreplay.model.params import VehicleModel
from dpreplay.model.thrusters import configuration_matrix

PILOT = ("u_s_d", "v_s_d", "D_dot_d", "phi_d", "theta_d", "psi_dot_d")
DOF = ("X", "Y", "Z", "K", "M", "N")


def _col(df: pd.DataFrame, c: str, fill: float) -> np.ndarray:
    if c not in df.columns:
        return np.full(len(df), fill)
    v = df[c].to_numpy(float)
    return np.where(np.isfinite(v), v, fill)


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
    pqr = np.column_stack([_col(inputs, c, 0.0) for c in ("p", "q", "r")])
    psi = _col(inputs, "psi", 0.0)
    eta, eta_dot, nu, nu_c = controller_inputs_log(XH, XV, _col(inputs, "phi", 0.0), _col(inputs, "theta", 0.0), psi, pqr)
    raw = np.column_stack([_col(inputs, c, 0.0) for c in PILOT])
    has_mode = "mode" in inputs.columns and np.isfinite(inputs["mode"].to_numpy(float)).any()
    mode_req = (_col(inputs, "mode", mode_code(cfg.mode)).astype(np.int64) if has_mode
                else np.full(n, mode_code(cfg.mode), np.int64))
    mode_req = np.clip(mode_req, 0, len(MODES) - 1)
    suitable = (dvl_state == LOCKED) | (dvl_state == DEAD_RECKONING)
    T = configuration_matrix(model.thrusters)
    Tp = pseudo_inverse(T, np.array(cfg.available), np.array(cfg.weights))
    tp = model.thrusters
    tab_F = np.array(tp.table_thrust if tp.map == "table" else (0.0, 1.0))
    tab_f = np.array(tp.table_freq if tp.map == "table" else (0.0, 1.0))
    TAU, U, FREQ, ACH, SCALE, DIAG = run_controller(
        t, eta, eta_dot, nu, nu_c, suitable, raw, mode_req, pack_control(cfg), pack(model), Tp, T, tp.tau_max,
        0 if tp.map == "sine" else 1, tp.map_a, tp.map_b, tab_F, tab_f, initial_memory(cfg))
    sat = np.abs(U) >= tp.tau_max * (1 - 1e-9)
    out = {"t": t, **{f"tau_{d}": TAU[:, i] for i, d in enumerate(DOF)}}
    out.update({f"thrust_{i + 1}": U[:, i] for i in range(U.shape[1])})
    out.update({f"freq_{i + 1}": FREQ[:, i] for i in range(U.shape[1])})
    out.update({f"res_{d}": TAU[:, i] - ACH[:, i] for i, d in enumerate(DOF)})
    out.update({f"sat_{i + 1}": sat[:, i] for i in range(U.shape[1])})
    out["alloc_scale"] = SCALE
    out["mode"] = DIAG[:, 0].astype(np.int64)
    out["mode_requested"] = mode_req
    for i, nm in enumerate(("N_d", "E_d", "D_d", "phi_d_lp", "theta_d_lp", "psi_d")):
        out[nm] = DIAG[:, 1 + i]
    df = pd.DataFrame(out)
    mode_s = {MODES[m]: float(np.mean(DIAG[:, 0] == m)) for m in range(len(MODES))}
    stats = {"pilot_from_run": [c for c in PILOT if c in inputs.columns], "mode_from_run": bool(has_mode),
             "requested_mode": cfg.mode if not has_mode else "from the Run",
             "saturated_share": float(np.mean(sat.any(axis=1))) if n else 0.0,
             "residual_rms": {d: float(np.sqrt(np.mean((TAU[:, i] - ACH[:, i]) ** 2))) if n else 0.0 for i, d in enumerate(DOF)},
             "mode_share": mode_s}
    return df, stats


def mode_events(t: np.ndarray, mode: np.ndarray) -> list[tuple[float, str, str, str]]:
    idx = np.flatnonzero(np.diff(mode)) + 1
    ev = [(float(t[0]), "control", "mode", f"start in {MODES[int(mode[0])]}")] if len(mode) else []
    return ev + [(float(t[i]), "control", "mode", f"{MODES[int(mode[i - 1])]} -> {MODES[int(mode[i])]}") for i in idx]
