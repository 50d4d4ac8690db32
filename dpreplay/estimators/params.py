"""Estimator configuration: typed, frozen, one default per variant, keyed by the
names of the filter declarations (``declare.py``).

Noise is a spectral density: ``q`` per second (m^2/s for a position, (m/s)^2/s
for a velocity, N^2/s for a force), so the covariance a gap adds does not depend
on the sample rate or the sub-step (DESIGN.md, "Time, not samples").

``as-flown`` holds the sea-trial weights of thesis 6.1.2 and 6.1.4 (discrete,
per 0.1 s PLC cycle with Gamma = h E, Table 5: the density is h Q) with the
current measurement and the control input switched off (ch. 9), Euler's
discretisation, and none of dpreplay's safeguards (gates, resets, coasting, matched R),
which the PLC did not have; ``corrected`` holds dpreplay's defaults
(docs/thesis-deviations.md, docs/estimators.md)."""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np

from dpreplay.estimators.checks import CheckParams
from dpreplay.estimators.declare import HORIZONTAL, VERTICAL
from dpreplay.model.params import VehicleModel

VARIANTS = ("corrected", "as-flown")
DISCRETIZATIONS = ("taylor", "euler")
PLC_CYCLE_S = 0.1  # thesis ch. 4: 10 Hz string, one estimator step per PLC cycle


def _named(decl, kind, values) -> dict:
    names = decl.state_names if kind in ("q", "P0") else decl.meas_names
    return dict(zip(names, (float(v) for v in values)))


def _per_group(decl, attr) -> dict:
    return {g.name: float(getattr(g, attr)) for g in decl.groups}


@dataclass(frozen=True)
class HorizontalParams:
    # spectral densities per state (Gamma = E: the noise added over h seconds is Q h)
    q: dict = field(default_factory=lambda: _named(HORIZONTAL, "q", (1e-5, 2.5e-4, 1e-5, 2.5e-4, 1e-5, 1e-5, 1e3, 1e3)))
    # variances per measurement: bottom track from RDI's single-ping precision of the
    # WHN 1200 (0.3 cm/s, app. F.2) and the string's 1 cm/s print step (0.29 cm/s);
    # water track from the error velocity of real reference-layer data (docs/estimators.md);
    # the print step of the source (1 cm/s in the $IKM1 string) is added by ``stack.prepare``
    r: dict = field(default_factory=lambda: _named(HORIZONTAL, "r", (1e-5, 1e-5, 1.6e-3, 1.6e-3)))
    P0: dict = field(default_factory=lambda: _named(HORIZONTAL, "P0", (0.0, 0.01, 0.0, 0.01, 0.04, 0.04, 1e6, 1e6)))
    gate_sigma: dict = field(default_factory=lambda: _per_group(HORIZONTAL, "gate_sigma"))
    readmit_s: dict = field(default_factory=lambda: _per_group(HORIZONTAL, "readmit_s"))
    r_window: dict = field(default_factory=lambda: _per_group(HORIZONTAL, "r_window"))
    use_tau: bool = True  # take tau_X, tau_Y from the Run when it has them
    q_bias_no_tau: float = 1e6  # N^2/s on b_X, b_Y when the Run has no tau: the bias is then the whole thrust
    use_water_track: bool = True
    # true: while bottom track is valid, water track updates only the current (a consider update); false
    # (default): the plain Kalman update, water track informing the velocity as well, with its matched R
    water_track_current_only: bool = False
    # bottom track back after a longer outage: soft reset, no gate (< 0: lock.max_dropout_s; default never:
    # the outage has grown the velocity's variance, so the gate already widens; docs/estimators.md)
    reset_after_s: float = np.inf
    # neither bottom nor water track this long: the velocity becomes a Gauss-Markov process (without tau
    # in the Run the kinetic model cannot carry the velocity: coasting starts after reset_after_s)
    coast_after_s: float = 30.0
    coast_tau_s: float = 60.0  # its correlation time
    # m/s, its standard deviation: the dive's RMS speed over ground so far (``ekf.speed_envelope``); this
    # value before any velocity is known, and never below coast_sigma_min
    coast_sigma_v: float = 0.3
    coast_sigma_min: float = 0.02
    # s: a silence in the log this long (no line at all) leaves the force that acted across it unknown:
    # the kinetic model gives way to the kinematic random walk (kinematic_q_v) across it, the bias held
    hole_s: float = 2.0
    discretization: str = "taylor"
    # the process model: "kinetic" (6.3 with the force input and the bias states), "inertial" (6.1 with the
    # velocity over ground driven by the accelerometers' acceleration in the level frame, their bias as the
    # bias states), "kinematic" (6.1 with the velocity over ground a random walk in the level frame, no
    # bias); after a long outage the coasting Gauss-Markov process above. "auto": kinetic when the Run has
    # tau and the DVL pings at least every KINETIC_MAX_PING_S, else inertial when the log's accelerometers
    # are sampled at least every INERTIAL_MAX_SAMPLE_S, else kinematic
    model: str = "auto"
    kinematic_q_v: float = 1e-3  # (m/s)^2/s: the random walk's density, 3 cm/s in a second
    # bottom-track updates over which the kinematic density is matched to the innovations (``ekf._adapt_q``;
    # kinematic_q_v the floor): a moored instrument and an AUV at 2 m/s change velocity at rates 100 times apart.
    # 0: kinematic_q_v as configured
    kinematic_q_window: float = 30.0
    # (m/s)^2/s: the inertial model's velocity noise, what a held accelerometer sample misses of the interval
    # (0.01 m/s^2 of noise at 10 Hz is 1e-5; a tenth of a degree of attitude error moves the rest into the bias)
    inertial_q_v: float = 3e-5
    # the accelerometers' bias: its start standard deviation (m/s^2; 0.1 deg of pitch error leaks 0.017 m/s^2
    # of gravity, the TOGSNAV's attitude figure of app. F) and its random walk ((m/s^2)^2/s), in the bias
    # states as the force the accelerometers miss, M11 or M22 times it
    inertial_bias_sigma: float = 0.05
    inertial_q_bias: float = 1e-8
    # the inertial velocity noise: "instrument" (default) takes the log's own accelerometer noise where it gives
    # more than inertial_q_v (``inertial_q_v``); "config": inertial_q_v as configured (set by a config that
    # gives inertial_q_v, as a fitted fragment does)
    acc_noise: str = "instrument"
    # the current's density in the kinematic model, where nothing but water track moves it: a tidal
    # current changes by about 0.06 m/s in an hour (the kinetic model's 1e-5 lets its damping pull it)
    kinematic_q_current: float = 1e-6
    # bottom track's R: "instrument" (default) takes the log's own figure where it has one (its error
    # velocity, else the published single-ping figure of its frequency: ``instrument.bt_noise``) in place
    # of r.u_bt and r.v_bt; "config": r as configured (set by a config that gives r.u_bt or r.v_bt)
    bt_noise: str = "instrument"


@dataclass(frozen=True)
class VerticalParams:
    q: dict = field(default_factory=lambda: _named(VERTICAL, "q", (1e-5, 2.5e-4, 1e-4, 1e3)))
    # depth: the 0.01 % of 300 bar sensor (app. F.1) near the surface, 1 cm; altitude: 2 cm for the mean
    # of four beams (no RDI figure; the tuner fits it); + the source's print step (prepare)
    r: dict = field(default_factory=lambda: _named(VERTICAL, "r", (1e-4, 4e-4)))
    P0: dict = field(default_factory=lambda: _named(VERTICAL, "P0", (0.01, 0.01, 100.0, 1e6)))
    gate_sigma: dict = field(default_factory=lambda: _per_group(VERTICAL, "gate_sigma"))
    readmit_s: dict = field(default_factory=lambda: _per_group(VERTICAL, "readmit_s"))
    r_window: dict = field(default_factory=lambda: _per_group(VERTICAL, "r_window"))
    use_tau: bool = True
    q_bias_no_tau: float = 1e6  # N^2/s on b_Z when the Run has no tau_Z
    discretization: str = "taylor"
    # Phi(2,4) = h / m: the bias drives the depth rate; false flies the printed 6.1.3 matrix, whose 0 there
    # leaves b_Z unobservable (it keeps its start value)
    phi_bias: bool = True


@dataclass(frozen=True)
class LockParams:
    uptime_s: float = 5.0
    max_dropout_s: float = 3.0
    stutter_window_s: float = 30.0
    stutter_max_drops: int = 4


def relative_lock(lp: LockParams, ping_s: float) -> LockParams:
    """The lock limits never shorter than a few of the instrument's own ping
    intervals: a dropout or a reset is judged in pings missed, not seconds alone
    (a DVL at 4 s a ping cannot be silent for less than 4 s)."""
    if not (ping_s > 0 and np.isfinite(ping_s)):
        return lp
    return LockParams(uptime_s=max(lp.uptime_s, PINGS_UPTIME * ping_s),
                      max_dropout_s=max(lp.max_dropout_s, PINGS_DROPOUT * ping_s),
                      stutter_window_s=max(lp.stutter_window_s, PINGS_STUTTER * ping_s),
                      stutter_max_drops=lp.stutter_max_drops)


PINGS_UPTIME, PINGS_DROPOUT, PINGS_STUTTER = 3, 3, 10  # a lock, a dropout, a stutter window: in pings at least
READMIT_PINGS = 1.5  # a gated group is re-admitted at the second rejected ping at the earliest


@dataclass(frozen=True)
class EstimatorConfig:
    variant: str = "corrected"
    horizontal: HorizontalParams = field(default_factory=HorizontalParams)
    vertical: VerticalParams = field(default_factory=VerticalParams)
    lock: LockParams = field(default_factory=LockParams)
    checks: CheckParams = field(default_factory=CheckParams)
    h_max: float = 0.2  # longest Euler step; longer sample gaps are split into sub-steps
    gap_s: float = 60.0  # a hole in the log longer than this restarts velocity, current and bias


def _discrete_to_density(q, h=PLC_CYCLE_S):
    """Table 5's discrete Q with Gamma = h E adds h^2 Q per step of h: density h Q."""
    return tuple(h * v for v in q)


_OFF = {"gate": 0.0}
AS_FLOWN = EstimatorConfig(
    variant="as-flown",
    # 6.1.2: Q printed 6x6 for 8 states: the pattern of 6.1.4 (position, velocity,
    # position, velocity, bias, bias) puts it on N, u_s, E, v_s, b_X, b_Y; the
    # current (measured as zero in the trials) gets no process noise.
    horizontal=HorizontalParams(
        q=_named(HORIZONTAL, "q", _discrete_to_density((0.001, 1e-6, 0.001, 1e-6, 0.0, 0.0, 100.0, 100.0))),
        r=_named(HORIZONTAL, "r", (0.01, 0.01, 0.0, 0.0)),
        P0=_named(HORIZONTAL, "P0", (0.0, 0.01, 0.0, 0.01, 0.0, 0.0, 1e6, 1e6)),
        gate_sigma={g.name: 0.0 for g in HORIZONTAL.groups}, r_window={g.name: 0.0 for g in HORIZONTAL.groups},
        use_tau=False, use_water_track=False,
        water_track_current_only=False, reset_after_s=np.inf, coast_after_s=np.inf, discretization="euler",
        q_bias_no_tau=0.0, model="kinetic", bt_noise="config", hole_s=np.inf),
    vertical=VerticalParams(q=_named(VERTICAL, "q", _discrete_to_density((0.001, 1e-6, 0.001, 1.5))),
                            r=_named(VERTICAL, "r", (0.01, 1.5)), P0=_named(VERTICAL, "P0", (0.01, 0.01, 100.0, 1e6)),
                            gate_sigma={g.name: 0.0 for g in VERTICAL.groups},
                            r_window={g.name: 0.0 for g in VERTICAL.groups}, use_tau=False, discretization="euler",
                            q_bias_no_tau=0.0),
    gap_s=np.inf,
)


def default_config(variant: str) -> EstimatorConfig:
    return AS_FLOWN if variant == "as-flown" else EstimatorConfig()


# ------------------------------------------------------- kernel containers

#: the horizontal model of 6.1.1 for the compiled kernels (``ekf.f_horizontal``)
#: (masses in kg, damping coefficients in N s/m and N s^2/m^2; ``relative``: damping on the velocity
#: relative to the current (3.12), ``coupling``: the r terms of 6.3)
HModel = namedtuple("HModel", ["m_u", "m_v", "m_in", "X_u", "X_uu", "X_uu_neg", "Y_v", "Y_vv", "Y_vv_neg",
                               "relative", "coupling"])
#: the vertical model of 6.1.3
VModel = namedtuple("VModel", ["m_w", "m_in", "Z_w", "Z_ww", "Z_ww_neg", "phi_bias"])
#: what a filter step needs besides the model (one per filter, built by ``step_options``)
StepOptions = namedtuple("StepOptions", [
    "q", "r", "P0", "gate2", "readmit_s", "r_window", "groups", "resets", "h_max", "gap_s", "taylor",
    "reset_after_s", "coast_after_s", "coast_tau_s", "coast_sigma_v", "coast_sigma_min", "kinematic", "inertial",
    "wt_current_only",
    "vel_group", "cur_group", "decorrelate", "releases", "kept", "q_hole", "hole_s", "q_window"])


def horizontal_model(model: VehicleModel, variant: str) -> HModel:
    """The horizontal model of 6.1.1 for ``variant``: the corrected one (M from the
    vehicle file, damping on the velocity relative to the current, the r coupling
    of 6.3), or as flown (M = 1.1 m, input tau / m, symmetric X|u|u, no coupling)."""
    if variant == "as-flown":
        return HModel(m_u=1.1 * model.m, m_v=1.1 * model.m, m_in=model.m, X_u=0.0, X_uu=model.D_q[0],
                      X_uu_neg=model.D_q[0], Y_v=0.0, Y_vv=model.D_q[1], Y_vv_neg=model.D_q[1], relative=False,
                      coupling=False)
    return HModel(m_u=model.M[0, 0], m_v=model.M[1, 1], m_in=model.M[0, 0], X_u=model.D_l[0], X_uu=model.D_q[0],
                  X_uu_neg=model.D_q_neg[0], Y_v=model.D_l[1], Y_vv=model.D_q[1], Y_vv_neg=model.D_q_neg[1],
                  relative=True, coupling=True)


def vertical_model(model: VehicleModel, variant: str, phi_bias: bool = True) -> VModel:
    """The vertical model of 6.1.3; ``phi_bias`` False: Phi(2,4) = 0 as 6.1.3 prints it
    (``VerticalParams.phi_bias``)."""
    if variant == "as-flown":  # 6.1.3
        return VModel(m_w=1.1 * model.m, m_in=model.m, Z_w=0.0, Z_ww=model.D_q[2], Z_ww_neg=model.D_q[2],
                      phi_bias=bool(phi_bias))
    return VModel(m_w=model.M[2, 2], m_in=model.M[2, 2], Z_w=model.D_l[2], Z_ww=model.D_q[2], Z_ww_neg=model.D_q_neg[2],
                  phi_bias=bool(phi_bias))


def _f(x) -> float:
    return float(x) if x is not None else np.inf


MODELS = ("auto", "kinetic", "inertial", "kinematic")
BT_NOISE = ACC_NOISE = ("instrument", "config")
#: the slowest DVL the kinetic model of 6.3 predicts across: between slower pings a force the PLC did not
#: command (a tether pull) integrates into a velocity error the plain kinematic model does not make
#: (docs/estimators.md, "The process model follows what the log carries")
KINETIC_MAX_PING_S = 0.5
#: the slowest accelerometer the inertial model integrates: one sample held for longer is not the mean
#: acceleration of its interval (a 1 Hz log of a vehicle holding station: docs/estimators.md)
INERTIAL_MAX_SAMPLE_S = 0.25


def process_model(p, has_tau: bool, ping_s: float = 0.0, acc_s: float = np.inf) -> str:
    """The horizontal process model that runs: ``p.model``, or for "auto" the kinetic
    model of 6.3 when the filter gets its force input and the DVL's ping interval
    (0 or NaN: unknown, as in simulation) is at most ``KINETIC_MAX_PING_S`` (its bias
    is the unmodelled force ``whatif`` and the disturbance recovery read), else the
    inertial one when the log's accelerometers are sampled at least every
    ``INERTIAL_MAX_SAMPLE_S`` (``acc_s``: their interval; inf: none), else the
    kinematic one. "inertial" without accelerations is the kinematic model (nothing
    drives it)."""
    model = getattr(p, "model", "kinetic")
    if model == "auto":
        model = ("kinetic" if has_tau and not ping_s > KINETIC_MAX_PING_S
                 else "inertial" if acc_s <= INERTIAL_MAX_SAMPLE_S else "kinematic")
    if model == "inertial" and not np.isfinite(acc_s):
        return "kinematic"
    return model


def inertial_q_v(p, acc_s: float, acc_sigma: float) -> float:
    """The inertial model's velocity density: ``p.inertial_q_v``, or with ``acc_noise``
    "instrument" the white noise the log's accelerometers show integrated over their
    held sample (sigma^2 h per second) where that is larger (a vibrating mount, a
    noisier unit)."""
    own = acc_sigma * acc_sigma * acc_s if np.isfinite(acc_sigma) and np.isfinite(acc_s) else 0.0
    if getattr(p, "acc_noise", "instrument") != "instrument":
        return float(p.inertial_q_v)
    return max(float(p.inertial_q_v), own)


def step_options(decl, p, cfg: EstimatorConfig, has_tau: bool = True, resolution: dict | None = None,
                 ping_s: float = 0.0, bt_sigma: float = float("nan"), acc_s: float = np.inf,
                 masses: tuple = (1.0, 1.0), acc_sigma: float = float("nan")) -> StepOptions:
    """The packed options of one filter from its params (names -> arrays by the
    declaration). ``has_tau``: the Run gives the filter its force input;
    ``resolution``: the print step of each measurement in its source, whose
    quantisation noise (step^2 / 12) is added to R; ``ping_s``: the DVL's ping
    interval, below a few of which no reset or re-admission limit falls (``relative_lock``);
    ``bt_sigma``: the log's own bottom-track noise (``instrument.bt_noise``; NaN: none), which
    replaces the configured R where ``p.bt_noise`` is "instrument"; ``acc_s``: the log's
    accelerometer sample interval (inf: none; ``process_model``); ``masses``: (M11, M22),
    which turn the accelerometers' bias into the bias states' force; ``acc_sigma``: their
    white noise per sample found in the log (NaN: none), whose density over the held
    sample (sigma^2 acc_s) is the inertial velocity noise where it exceeds ``inertial_q_v``."""
    horizontal = decl is HORIZONTAL
    reset_after = getattr(p, "reset_after_s", np.inf)
    if horizontal and reset_after < 0:
        reset_after = relative_lock(cfg.lock, ping_s).max_dropout_s
    q, P0 = dict(p.q), dict(p.P0)
    coast_after = _f(getattr(p, "coast_after_s", np.inf))
    tau_c = getattr(p, "coast_tau_s", 60.0)
    sig = getattr(p, "coast_sigma_v", 0.0)
    pm = process_model(p, has_tau, ping_s, acc_s) if horizontal else "kinetic"
    kinematic, inertial = pm == "kinematic", pm == "inertial"
    releases = decl.release_mask()
    if inertial:  # 6.1 driven by the accelerometers: their bias in the bias states, a force (M times it)
        for s, mass in zip(("b_X", "b_Y"), masses):
            q[s] = float(p.inertial_q_bias) * mass * mass
            P0[s] = (float(p.inertial_bias_sigma) * mass) ** 2
            releases[:, decl.state_index(s)] = False  # a bottom-track reset says nothing of the accelerometers
        q["u_s"] = q["v_s"] = inertial_q_v(p, acc_s, acc_sigma)
        q["N_c"] = q["E_c"] = float(p.kinematic_q_current)
        coast_after = min(coast_after, reset_after)
    elif kinematic:  # 6.1 with a random-walk velocity: no force, no bias
        for s in decl.state_names:
            if s.startswith("b_"):
                q[s], P0[s] = 0.0, 0.0
        q["u_s"] = q["v_s"] = float(p.kinematic_q_v)
        q["N_c"] = q["E_c"] = float(p.kinematic_q_current)
        coast_after = min(coast_after, reset_after)  # no model carries the velocity through an outage
    elif not has_tau:
        for s in decl.state_names:
            if s.startswith("b_"):
                q[s] = max(q[s], p.q_bias_no_tau)
        coast_after = min(coast_after, reset_after)
    q_hole, hole_s = dict(q), np.inf
    if horizontal and not kinematic:  # across a hole in the log neither the force nor the accelerations are known
        q_hole["u_s"] = q_hole["v_s"] = float(p.kinematic_q_v)
        hole_s = _f(getattr(p, "hole_s", np.inf))
    r = dict(p.r)
    if getattr(p, "bt_noise", "config") == "instrument" and np.isfinite(bt_sigma):
        r["u_bt"] = r["v_bt"] = float(bt_sigma) ** 2
    for k, step in (resolution or {}).items():
        if k in r and step and np.isfinite(step):
            r[k] = r[k] + step * step / 12.0
    names = [g.name for g in decl.groups]
    return StepOptions(
        q=decl.pack(q, "q"), r=decl.pack(r, "r"), P0=decl.pack(P0, "P0"),
        gate2=decl.gate_thresholds(p.gate_sigma),
        readmit_s=np.array([max(_f(p.readmit_s[g]), READMIT_PINGS * ping_s if ping_s > 0 else 0.0) for g in names]),
        r_window=np.array([_f(getattr(p, "r_window", {}).get(g, 0.0)) for g in names]),
        groups=decl.group_rows(), resets=decl.reset_mask(),
        h_max=float(cfg.h_max), gap_s=_f(cfg.gap_s), taylor=p.discretization == "taylor",
        reset_after_s=_f(reset_after), coast_after_s=coast_after,
        coast_tau_s=float(tau_c), coast_sigma_v=float(sig), coast_sigma_min=float(getattr(p, "coast_sigma_min", 0.0)),
        kinematic=kinematic, inertial=inertial,
        wt_current_only=bool(getattr(p, "water_track_current_only", False)),
        vel_group=names.index("bottom_track") if "bottom_track" in names else -1,
        cur_group=names.index("water_track") if "water_track" in names else -1,
        decorrelate=decl.decorrelate_mask(), releases=releases, kept=decl.kept_mask(),
        q_hole=decl.pack(q_hole, "q"), hole_s=hole_s,
        q_window=float(getattr(p, "kinematic_q_window", 0.0)) if kinematic else 0.0,
    )
