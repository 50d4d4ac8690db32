"""Estimator configuration: typed, frozen, one default per variant.

``as-flown`` holds the sea-trial weights of thesis 6.1.2 and 6.1.4 with the
current measurement and the control input switched off (ch. 9); ``corrected``
holds dpreplay's defaults for the corrected model (docs/thesis-deviations.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dpreplay.estimators.checks import CheckParams
from dpreplay.estimators.ekf import HPRM, VPRM
from dpreplay.model.params import VehicleModel

VARIANTS = ("corrected", "as-flown")


@dataclass(frozen=True)
class HorizontalParams:
    q: tuple = (1e-4, 2.5e-3, 1e-4, 2.5e-3, 1e-4, 1e-4, 1e4, 1e4)  # diag Q, Gamma = h E (Table 5)
    r: tuple = (1e-4, 1e-4, 4e-4, 4e-4)  # bottom track u, v; water track u, v
    P0: tuple = (0.0, 0.01, 0.0, 0.01, 0.04, 0.04, 1e6, 1e6)
    use_tau: bool = True  # take tau_X, tau_Y from the Run when it has them
    use_water_track: bool = True


@dataclass(frozen=True)
class VerticalParams:
    q: tuple = (1e-4, 2.5e-3, 1e-3, 1e4)
    r: tuple = (1e-4, 0.01)  # depth, altitude
    P0: tuple = (0.01, 0.01, 100.0, 1e6)
    use_tau: bool = True


@dataclass(frozen=True)
class LockParams:
    uptime_s: float = 5.0
    max_dropout_s: float = 3.0
    stutter_window_s: float = 30.0
    stutter_max_drops: int = 4


@dataclass(frozen=True)
class EstimatorConfig:
    variant: str = "corrected"
    horizontal: HorizontalParams = field(default_factory=HorizontalParams)
    vertical: VerticalParams = field(default_factory=VerticalParams)
    lock: LockParams = field(default_factory=LockParams)
    checks: CheckParams = field(default_factory=CheckParams)
    h_max: float = 0.2  # longest Euler step; longer sample gaps are split into sub-steps


AS_FLOWN = EstimatorConfig(
    variant="as-flown",
    # 6.1.2: Q printed 6x6 for 8 states: the pattern of 6.1.4 (position, velocity,
    # position, velocity, bias, bias) puts it on N, u_s, E, v_s, b_X, b_Y; the
    # current (measured as zero in the trials) gets no process noise.
    horizontal=HorizontalParams(q=(0.001, 1e-6, 0.001, 1e-6, 0.0, 0.0, 100.0, 100.0), r=(0.01, 0.01, 0.0, 0.0),
                                P0=(0.0, 0.01, 0.0, 0.01, 0.0, 0.0, 1e6, 1e6), use_tau=False, use_water_track=False),
    vertical=VerticalParams(q=(0.001, 1e-6, 0.001, 1.5), r=(0.01, 1.5), P0=(0.01, 0.01, 100.0, 1e6), use_tau=False),
)


def default_config(variant: str) -> EstimatorConfig:
    return AS_FLOWN if variant == "as-flown" else EstimatorConfig()


def horizontal_prm(model: VehicleModel, variant: str) -> np.ndarray:
    """The packed parameters of ``ekf.f_horizontal`` (layout ``HPRM``)."""
    if variant == "as-flown":  # 6.1.1: M = 1.1 m, input tau / m, symmetric X|u|u, no r coupling
        d = dict(m_u=1.1 * model.m, m_v=1.1 * model.m, m_in=model.m, X_u=0.0, X_uu=model.D_q[0], X_uu_neg=model.D_q[0],
                 Y_v=0.0, Y_vv=model.D_q[1], Y_vv_neg=model.D_q[1], relative=0.0, coupling=0.0)
    else:
        d = dict(m_u=model.M[0, 0], m_v=model.M[1, 1], m_in=model.M[0, 0], X_u=model.D_l[0], X_uu=model.D_q[0],
                 X_uu_neg=model.D_q_neg[0], Y_v=model.D_l[1], Y_vv=model.D_q[1], Y_vv_neg=model.D_q_neg[1],
                 relative=1.0, coupling=1.0)
    return np.array([d[k] for k in HPRM], float)


def vertical_prm(model: VehicleModel, variant: str) -> np.ndarray:
    if variant == "as-flown":  # 6.1.3
        d = dict(m_w=1.1 * model.m, m_in=model.m, Z_w=0.0, Z_ww=model.D_q[2], Z_ww_neg=model.D_q[2])
    else:
        d = dict(m_w=model.M[2, 2], m_in=model.M[2, 2], Z_w=model.D_l[2], Z_ww=model.D_q[2], Z_ww_neg=model.D_q_neg[2])
    return np.array([d[k] for k in VPRM], float)
