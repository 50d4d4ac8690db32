"""Controller configuration (thesis 5.6-5.7, 6.2, app. D): typed, frozen, packed
into one float vector for the compiled controller step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODES = ("manual", "auto_heading", "auto_depth", "auto_attitude_depth", "dp")
#: the mode codes in which the controller holds the heading / the depth / roll and pitch (5.6, Table 6)
HOLDS_HEADING = tuple(MODES.index(m) for m in ("auto_heading", "auto_attitude_depth", "dp"))
HOLDS_DEPTH = tuple(MODES.index(m) for m in ("auto_depth", "auto_attitude_depth", "dp"))
HOLDS_ATTITUDE = tuple(MODES.index(m) for m in ("auto_attitude_depth", "dp"))
DP = MODES.index("dp")
MANUAL, AUTO_HEADING, AUTO_DEPTH, AUTO_ATTITUDE_DEPTH, DP = range(5)


@dataclass(frozen=True)
class ControlConfig:
    variant: str = "corrected"
    mode: str = "dp"  # requested mode when the Run has no mode channel
    # position and attitude PID from Lambda (5.20): Kd = kd_mult Lambda, Kp = kp_mult Lambda^2, Ki = ki_mult Lambda^3
    lambda_eta: tuple = (0.3, 0.3, 0.3, 1.0, 1.0, 0.6)  # N, E, D, phi, theta, psi (rad/s)
    kp_mult: tuple = (3.0, 3.0, 3.0, 3.0, 3.0, 3.0)  # 5.7.2: triple pole at -Lambda
    ki_mult: tuple = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    kd_mult: tuple = (3.0, 3.0, 3.0, 3.0, 3.0, 3.0)
    # velocity PI (5.13): Kp = 2 Lambda, Ki = Lambda^2. The thesis gives none (6.2.1); the
    # default is 2.5x the open-loop surge bandwidth 2 X|u|u |u| / M11 = 0.4 rad/s at 0.5 m/s
    lambda_nu: tuple = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)  # u, v, w, p, q, r
    # anti-windup limits on P + I (commanded accelerations, 6.2.3; roll and pitch 0 = decoupled)
    eta_antiwindup: tuple = (0.25, 0.25, 0.20, 0.2, 0.2, 0.18)
    nu_antiwindup: tuple = (0.20, 0.20, 0.35, 0.2, 0.2, 0.4)
    # reference model 5.8 for surge, sway, heave rate, yaw rate (slower than the loop)
    ref_omega: tuple = (0.2, 0.2, 0.2, 0.2)
    ref_zeta: tuple = (1.0, 1.0, 1.0, 1.0)
    ref_acc_max: tuple = (0.1, 0.1, 0.1, 0.05)  # m/s^2, rad/s^2
    knob_T: float = 5.0  # s, roll/pitch knob low-pass
    # "active" (5.6.4): an axis is commanded while |nu_d| or |nu_d_dot| exceeds these
    active_v: tuple = (0.01, 0.01, 0.01, 0.005)
    active_a: tuple = (0.005, 0.005, 0.005, 0.002)
    reset_rate: float = 0.5  # app. D soft integral reset: I -= I * 0.5 * dt
    reset_zero: float = 0.01
    heading_wrap_as_flown: bool = False  # app. D's sign error
    use_current: bool = True  # feed back damping on relative velocity with the estimated current
    # fixed setpoints for a replay (NaN: lock where the vehicle is when the axis is first held)
    setpoint_N: float = float("nan")
    setpoint_E: float = float("nan")
    setpoint_D: float = float("nan")
    setpoint_psi_deg: float = float("nan")
    available: tuple = ()  # thruster availability mask, one per thruster of the vehicle (empty: all)
    weights: tuple = ()  # allocation weights, one per thruster (empty: all 1)


AS_FLOWN = ControlConfig(
    variant="as-flown",
    # app. D: Kp 3,3,3,1,1,3 Lambda^2; Ki 1,1,1,0,0,1 Lambda^3; Kd 3,3,3,8,7,5 Lambda
    kp_mult=(3.0, 3.0, 3.0, 1.0, 1.0, 3.0), ki_mult=(1.0, 1.0, 1.0, 0.0, 0.0, 1.0), kd_mult=(3.0, 3.0, 3.0, 8.0, 7.0, 5.0),
    # 6.2.3, five numbers printed for six axes: roll and pitch 0 ("decoupled")
    eta_antiwindup=(0.25, 0.25, 0.20, 0.0, 0.0, 0.18), nu_antiwindup=(0.20, 0.20, 0.35, 0.0, 0.0, 0.4),
    heading_wrap_as_flown=True, use_current=False,
)


def default_control(variant: str) -> ControlConfig:
    return AS_FLOWN if variant == "as-flown" else ControlConfig()


#: the controller's parameters as the one record the compiled step takes (``pack_control``): gains per
#: DOF [N, E, D, phi, theta, psi] or body axis, the reference models per channel [surge, sway, heave, yaw]
CONTROL_PARAMS = np.dtype([
    ("Kp_eta", "f8", (6,)), ("Ki_eta", "f8", (6,)), ("Kd_eta", "f8", (6,)), ("Kp_nu", "f8", (6,)), ("Ki_nu", "f8", (6,)),
    ("lim_eta", "f8", (6,)), ("lim_nu", "f8", (6,)), ("omega", "f8", (4,)), ("zeta", "f8", (4,)), ("acc", "f8", (4,)),
    ("v_thr", "f8", (4,)), ("a_thr", "f8", (4,)), ("knob_T", "f8"), ("reset_rate", "f8"), ("reset_zero", "f8"),
    ("wrap_as_flown", "?"), ("use_current", "?"), ("as_flown", "?")], align=True)


def gains(cfg: ControlConfig) -> dict:
    """Pole placement of 5.7.2 with the configured multipliers."""
    L, Lv = np.array(cfg.lambda_eta), np.array(cfg.lambda_nu)
    return {"Kp_eta": np.array(cfg.kp_mult) * L ** 2, "Ki_eta": np.array(cfg.ki_mult) * L ** 3,
            "Kd_eta": np.array(cfg.kd_mult) * L, "Kp_nu": 2 * Lv, "Ki_nu": Lv ** 2}


def pack_control(cfg: ControlConfig) -> np.ndarray:
    """``cfg`` as a 1-element ``CONTROL_PARAMS`` record array for the compiled step."""
    v = dict(gains(cfg))
    v.update(lim_eta=cfg.eta_antiwindup, lim_nu=cfg.nu_antiwindup, omega=cfg.ref_omega, zeta=cfg.ref_zeta,
             acc=cfg.ref_acc_max, v_thr=cfg.active_v, a_thr=cfg.active_a, knob_T=cfg.knob_T, reset_rate=cfg.reset_rate,
             reset_zero=cfg.reset_zero, wrap_as_flown=bool(cfg.heading_wrap_as_flown), use_current=bool(cfg.use_current),
             as_flown=cfg.variant == "as-flown")
    out = np.zeros(1, CONTROL_PARAMS).view(np.recarray)  # a recarray: plain numpy (no JIT) reads it by name too
    for name in CONTROL_PARAMS.names:
        out[name][0] = v[name]
    return out


def mode_code(name: str) -> int:
    return MODES.index(name)
