"""The two EKFs of thesis 6.1 (discrete form of Table 5, Joseph update) as
step functions on time stamps.

Horizontal, 6.1.1:  x = [N, u_s, E, v_s, N_c, E_c, b_X, b_Y]
    N_dot = c(psi) u_s - s(psi) v_s,   E_dot = s(psi) u_s + c(psi) v_s      (6.1)
    m_u u_s_dot = -d_X(u) + b_X + tau_X  (+ m_u r v_s, corrected)           (6.3)
    m_v v_s_dot = -d_Y(v) + b_Y + tau_Y  (- m_v r u_s, corrected)
    current and bias: random walks.
  as flown: d_X(u) = X|u|u |u_s| u_s - X|u|u |u_c| u_c (6.3 as printed), m = 1.1 m,
            input tau / m, bottom track only;
  corrected: d_X(u) = X_u u_r + X|u|u |u_r| u_r on u_r = u_s - u_c (3.12), M11/M22 of
            3.4, input tau / M11, rotation of the body-seabed frame (r), water track.
  Measurements: bottom track [u_s, v_s]; water track [u_s - u_c, v_s - v_c] with
  [u_c, v_c] = R_z(psi)^T [N_c, E_c].

Vertical, 6.1.3:  x = [D, D_dot, A, b_Z]
    D_dot' = (-d_Z(D_dot) + b_Z + tau_Z) / m_w,   A_dot = -D_dot (flat seabed)
  Measurements: depth D and altitude A.

One step (``horizontal_step``, ``vertical_step``) takes a sample at time t: it
propagates the state from the previous sample (sub-steps of at most h_max, the
heading interpolated through them, the force of the previous sample held), then
updates with the measurement groups of the declaration, each behind a
chi-square gate. The same steps run the log loops of ``replay``, the closed-loop
simulator and ``live``. What happens on real logs (docs/estimators.md):

- without the force input (``kinematic``) the velocity over ground is a random
  walk constant in the level frame (6.1 and the kinematics of 6.3), no bias;
  with the accelerometers instead (``inertial``) it is driven by their level-frame
  acceleration, their bias in the bias states (``f_inertial``);
- a hole longer than ``gap_s``: velocity, current and bias restart; the
  position is carried with a random-walk growth of its variance;
- no velocity over ground (neither bottom nor water track) for
  ``coast_after_s``: the velocity becomes a Gauss-Markov process (correlation
  time tau, standard deviation sigma: the RMS speed the dive has shown so far,
  never below ``coast_sigma_min``) and the position a random walk of density
  2 sigma^2 tau, cut loose from the rest;
- a group with ``r_window`` has its R matched to its innovations (``_adapt_r``);
- a group rejected by its gate for ``readmit_s`` without a break is re-admitted
  with a reset of its states (a real jump is not ignored forever); a run of
  rejected bottom track that proves real is stepped again from the state before
  it with the gate open (``horizontal_step``);
- optional, off by default (docs/estimators.md): a soft reset when bottom track
  returns after ``reset_after_s``; water track updating only the current while
  bottom track is valid (``wt_current_only``, a consider update)."""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from dpreplay._jit import njit
from dpreplay.estimators.declare import (HORIZONTAL, S_A, S_BX, S_BY, S_BZ, S_D, S_DD, S_E, S_EC, S_N, S_NC, S_U, S_V,
                                        VERTICAL, Z_ALT, Z_DEPTH, Z_UBT, Z_UWT, Z_VBT, Z_VWT)
from dpreplay.estimators.kalman import KERNEL, innovation_stats, joseph_update, propagate_P
from dpreplay.model.dynamics import damping_axis, damping_axis_slope
from dpreplay.model.kinematics import to_level, to_ned, wrap_pi

NX_H, NZ_H, NX_V, NZ_V = HORIZONTAL.nx, HORIZONTAL.nz, VERTICAL.nx, VERTICAL.nz
NG = 2  # measurement groups per filter
NZ_MAX = max(NZ_H, NZ_V)
NX_MAX = max(NX_H, NX_V)
#: samples a bottom-track rejection run may span and still be stepped again once it proves real
RESTEP_CAP = 64
R_PRIOR = 3  # the configured R's weight in the matched one, in updates
#: updates a matched R has taken before its group is gated: a gate needs a noise figure, and until then R
#: is the configured floor or a guess from a few innovations (a noisy first sample otherwise locks out the rest)
R_GATE_N = 10
Q_PRIOR = 3  # the configured velocity density's weight in the matched one, in bottom-track updates
LOG_2PI = np.log(2.0 * np.pi)

# per-group outcome of a step (the ``flag`` output)
NONE, ACCEPTED, REJECTED, READMITTED, RESET, SKIPPED = 0, 1, 2, 3, 4, 5
FLAG_NAMES = ("none", "accepted", "rejected", "readmitted", "reset", "skipped")
# what else happened in a step (the ``event`` bit mask)
EV_GAP, EV_COAST, EV_SOFT_RESET, EV_RESTEP = 1, 2, 4, 8
RESTEP = 6  # ``_update_group``: a re-admission that is stepped again from the run's start instead

#: a filter's memory between steps (one record)
MEMORY = np.dtype([
    ("started", "?"), ("t_prev", "f8"), ("psi_prev", "f8"), ("has_psi", "?"),
    ("t_vel", "f8"),  # last accepted velocity over ground (bottom track)
    ("t_bt_seen", "f8"),  # last valid bottom-track measurement, accepted or not
    ("seen", "u1", (NG,)), ("rej_since", "f8", (NG,)),
    ("n_accepted", "i8", (NG,)), ("n_rejected", "i8", (NG,)), ("n_readmitted", "i8", (NG,)), ("n_reset", "i8", (NG,)),
    ("n_skipped", "i8"), ("n_gaps", "i8"), ("coast_s", "f8"),
    ("v2_int", "f8"), ("v2_t", "f8"),  # the squared speed over ground (per axis) integrated over time, and that time
    ("rej_mean", "f8", (2,)), ("rej_n", "i8"),  # the mean rejected innovation of the present run
    ("r_hat", "f8", (NZ_MAX,)), ("r_n", "i8", (NZ_MAX,)), ("r_max", "f8", (NZ_MAX,)),  # matched R (``_adapt_r``)
    ("q_hat", "f8"), ("q_n", "i8"), ("t_q", "f8"),  # the kinematic velocity density, matched (``_adapt_q``)
    # a bottom-track rejection run: the state before it (x, P here, the memory in ``mem[1]``) and the
    # samples since, stepped again with the gate open once the run proves a real change (``horizontal_step``)
    ("ck_ok", "u1"), ("ck_x", "f8", (NX_MAX,)), ("ck_P", "f8", (NX_MAX, NX_MAX)), ("buf_n", "i8"),
    ("buf_t", "f8", (RESTEP_CAP,)), ("buf_psi", "f8", (RESTEP_CAP,)), ("buf_tau", "f8", (RESTEP_CAP, 2)),
    ("buf_z", "f8", (RESTEP_CAP, NZ_MAX)), ("buf_zok", "u1", (RESTEP_CAP, NZ_MAX)),
], align=True)

def _workspace_dtype(nx, nz):
    """Scratch arrays of one filter as one record: a kernel call passes one pointer
    (a named tuple of two dozen arrays costs ~0.3 us of copies per call)."""
    f, i = "f8", "i8"
    return np.dtype([("H", f, (nz, nx)), ("Hfull", f, (nz, nx)), ("y", f, (nz,)), ("rr", f, (nz,)), ("v", f, (nz,)),
                     ("S", f, (nz, nz)), ("L", f, (nx, nx)), ("K", f, (nx, nz)), ("A", f, (nx, nx)), ("tmp", f, (nx, nx)),
                     ("F", f, (nx, nx)), ("G", f, (nx, nx)), ("xd", f, (nx,)), ("Phit", f, (nx, nx)),
                     ("kmask", "u1", (nx,)), ("rows", i, (nz,)), ("M", f, (nz, nz)), ("b", f, (nz,)), ("qc", f, (nx,)),
                     ("hc", i, (nz, nx)), ("hn", i, (nz,)), ("C", f, (nx, nz)), ("fc", i, (nx, nx)), ("fn", i, (nx,)),
                     # ``horizontal_step``'s re-step of a rejection run: the sample, the prior, the counters
                     ("zz", f, (nz,)), ("zk", "u1", (nz,)), ("sxp", f, (nx,)), ("sPp", f, (nx, nx)), ("sPhi", f, (nx, nx)),
                     ("cnt0", i, (4 * NG + 2,)), ("cnt1", i, (4 * NG + 2,)), ("cnt2", i, (4 * NG + 2,))],
                    align=True)


def _row_dtype(nx, nz):
    """One sample's results (``store_row`` copies them into a ``FilterOutput``)."""
    f = "f8"
    return np.dtype([("x", f, (nx,)), ("Pd", f, (nx,)), ("innov", f, (nz,)), ("S", f, (nz,)), ("nis", f, (NG,)),
                     ("flag", "i1", (NG,)), ("ll", f), ("event", "i1"), ("xp", f, (nx,)), ("Pp", f, (nx, nx)),
                     ("Pf", f, (nx, nx)), ("Phi", f, (nx, nx))], align=True)


def _options_dtype(nx, nz):
    """``params.StepOptions`` as the record the kernels take (``options_record``)."""
    f, u = "f8", "u1"
    return np.dtype([("q", f, (nx,)), ("r", f, (nz,)), ("P0", f, (nx,)), ("gate2", f, (NG,)), ("readmit_s", f, (NG,)),
                     ("r_window", f, (NG,)), ("groups", "i8", (NG, 2)), ("resets", u, (NG, nx)), ("h_max", f), ("gap_s", f), ("taylor", "?"),
                     ("reset_after_s", f), ("coast_after_s", f), ("coast_tau_s", f), ("coast_sigma_v", f),
                     ("coast_sigma_min", f), ("kinematic", "?"), ("inertial", "?"), ("wt_current_only", "?"),
                     ("vel_group", "i8"), ("cur_group", "i8"),
                     ("decorrelate", u, (NG, nx)), ("releases", u, (NG, nx)), ("kept", u, (nx,)),
                     ("q_hole", f, (nx,)), ("hole_s", f), ("q_window", f)], align=True)


WS_H, WS_V = _workspace_dtype(NX_H, NZ_H), _workspace_dtype(NX_V, NZ_V)
ROW_H, ROW_V = _row_dtype(NX_H, NZ_H), _row_dtype(NX_V, NZ_V)
OPT_H, OPT_V = _options_dtype(NX_H, NZ_H), _options_dtype(NX_V, NZ_V)
#: per-sample results of a filter run (xp, Pp, Pf, Phi only when the smoother needs them)
FilterOutput = namedtuple("FilterOutput", ["x", "Pd", "innov", "S", "nis", "flag", "ll", "event",
                                           "xp", "Pp", "Pf", "Phi"])


def options_record(o) -> np.ndarray:
    """``params.StepOptions`` as a 1-element record array for the kernels."""
    rec = np.zeros(1, OPT_H if len(o.q) == NX_H else OPT_V)
    for name in rec.dtype.names:
        rec[name][0] = getattr(o, name)
    return rec


@njit(cache=True)
def new_memory():
    """A filter's memory: record 0 the live one, record 1 the copy taken before a
    bottom-track rejection run (``horizontal_step``)."""
    mem = np.zeros(2, MEMORY)
    r = mem[0]
    r.t_vel = -np.inf
    r.t_bt_seen = -np.inf
    r.t_q = -np.inf
    for g in range(NG):
        r.rej_since[g] = np.nan
    return mem


@njit(cache=True)
def new_state_h(P0):
    """x, P, workspace and result row of the horizontal filter at its start (``live``
    and the log loops begin here)."""
    ws = np.zeros(1, WS_H)
    ws[0].kmask[:] = 1  # every state is corrected unless a step says otherwise
    return np.zeros(NX_H), np.diag(P0.copy()), ws, np.zeros(1, ROW_H)


@njit(cache=True)
def new_state_v(P0):
    """As ``new_state_h``, for the vertical filter."""
    ws = np.zeros(1, WS_V)
    ws[0].kmask[:] = 1
    return np.zeros(NX_V), np.diag(P0.copy()), ws, np.zeros(1, ROW_V)


@njit(cache=True)
def outputs(n, nx, nz, store):
    """Result arrays for n samples (every row is written by ``store_row``)."""
    ns = n if store else 1
    return FilterOutput(np.empty((n, nx)), np.empty((n, nx)), np.empty((n, nz)), np.empty((n, nz)), np.empty((n, NG)),
                        np.empty((n, NG), np.int8), np.empty(n), np.empty(n, np.int8), np.zeros((ns, nx)),
                        np.zeros((ns, nx, nx)), np.zeros((ns, nx, nx)), np.zeros((ns, nx, nx)))


@njit(**KERNEL)
def store_row(row, out, k, store):
    """Row k of ``out`` from one step's results."""
    nx = row.x.shape[0]
    for i in range(nx):
        out.x[k, i] = row.x[i]
        out.Pd[k, i] = row.Pd[i]
    for i in range(row.innov.shape[0]):
        out.innov[k, i] = row.innov[i]
        out.S[k, i] = row.S[i]
    for g in range(NG):
        out.nis[k, g] = row.nis[g]
        out.flag[k, g] = row.flag[g]
    out.ll[k] = row.ll
    out.event[k] = row.event
    if store:
        for i in range(nx):
            out.xp[k, i] = row.xp[i]
            for j in range(nx):
                out.Pp[k, i, j] = row.Pp[i, j]
                out.Pf[k, i, j] = row.Pf[i, j]
                out.Phi[k, i, j] = row.Phi[i, j]


@njit(**KERNEL)
def _clear_row(row):
    for i in range(row.innov.shape[0]):
        row.innov[i] = np.nan
        row.S[i] = np.nan
    for g in range(NG):
        row.nis[g] = np.nan
        row.flag[g] = 0
    row.ll = np.nan
    row.event = 0


# ------------------------------------------------------------ measurements

@njit(**KERNEL)
def measurements_h(u_bt, v_bt, u_wt, v_wt, bottom, wt_on, psi_ok, z, zok):
    """The horizontal filter's measurements of one sample (Table 5), for replay and
    the closed loop alike: bottom track while the DVL has bottom and gives both
    components, water track where used and measured, neither without a valid
    heading (``psi_ok``: a velocity cannot be put on the chart, 6.1); a row not
    valid is 0."""
    z[Z_UBT], z[Z_VBT], z[Z_UWT], z[Z_VWT] = u_bt, v_bt, u_wt, v_wt
    zok[Z_UBT] = zok[Z_VBT] = psi_ok and bottom and u_bt == u_bt and v_bt == v_bt
    zok[Z_UWT] = psi_ok and wt_on and u_wt == u_wt
    zok[Z_VWT] = psi_ok and wt_on and v_wt == v_wt
    for j in range(z.shape[0]):
        if not zok[j]:
            z[j] = 0.0


@njit(**KERNEL)
def measurements_v(depth, altitude, z, zok):
    """The vertical filter's measurements of one sample: depth and altitude where
    measured (the closed loop gives NaN altitude without bottom); a row not valid is 0."""
    z[Z_DEPTH], z[Z_ALT] = depth, altitude
    for j in range(z.shape[0]):
        zok[j] = z[j] == z[j]
        if not zok[j]:
            z[j] = 0.0


@njit(cache=True)
def measurements_log(u_bt, v_bt, u_wt, v_wt, bottom, wt_on, psi_ok, depth, altitude):
    """``measurements_h`` and ``measurements_v`` over a log: (zh, zok_h, zv, zok_v)."""
    n = u_bt.shape[0]
    zh, zokh = np.zeros((n, NZ_H)), np.zeros((n, NZ_H), np.bool_)
    zv, zokv = np.zeros((n, NZ_V)), np.zeros((n, NZ_V), np.bool_)
    for k in range(n):
        measurements_h(u_bt[k], v_bt[k], u_wt[k], v_wt[k], bottom[k], wt_on, psi_ok[k], zh[k], zokh[k])
        measurements_v(depth[k], altitude[k], zv[k], zokv[k])
    return zh, zokh, zv, zokv


# ------------------------------------------------------------------ models

@njit(**KERNEL)
def damping_horizontal(x, c, s, m):
    """The surge and sway damping forces of 6.3 at heading (cos, sin) = (c, s): on the
    velocity relative to the current (3.12) in the corrected variant, as printed in
    6.3 (the damping of the velocity over ground minus that of the current) as flown."""
    uc, vc = to_level(c, s, x[S_NC], x[S_EC])
    if m.relative:  # corrected: damping on relative velocity (3.12)
        return (damping_axis(x[S_U] - uc, m.X_u, m.X_uu, m.X_uu_neg),
                damping_axis(x[S_V] - vc, m.Y_v, m.Y_vv, m.Y_vv_neg))
    return (damping_axis(x[S_U], m.X_u, m.X_uu, m.X_uu_neg) - damping_axis(uc, m.X_u, m.X_uu, m.X_uu_neg),  # 6.3
            damping_axis(x[S_V], m.Y_v, m.Y_vv, m.Y_vv_neg) - damping_axis(vc, m.Y_v, m.Y_vv, m.Y_vv_neg))


@njit(**KERNEL)
def f_horizontal(x, psi, r, tau_x, tau_y, m, out):
    """x_dot = f(x) + B u of 6.1.1 (the variant is in the model m, ``params.HModel``)."""
    c, s = np.cos(psi), np.sin(psi)
    u, v, bX, bY = x[S_U], x[S_V], x[S_BX], x[S_BY]
    dX, dY = damping_horizontal(x, c, s, m)
    out[S_N], out[S_E] = to_ned(c, s, u, v)  # 6.1
    rc = r if m.coupling else 0.0  # the r coupling of 6.3 (not in the as-flown model)
    out[S_U] = (-dX + bX) / m.m_u + tau_x / m.m_in + rc * v  # 6.3
    out[S_V] = (-dY + bY) / m.m_v + tau_y / m.m_in - rc * u
    for i in (S_NC, S_EC, S_BX, S_BY):  # current and bias: constant (6.3)
        out[i] = 0.0


@njit(**KERNEL)
def jac_horizontal(x, psi, r, m, F):
    """df/dx of ``f_horizontal`` (the continuous Jacobian; Phi = I + h F, eq. 5.6)."""
    c, s = np.cos(psi), np.sin(psi)
    u, v, Nc, Ec = x[S_U], x[S_V], x[S_NC], x[S_EC]
    uc, vc = to_level(c, s, Nc, Ec)
    for i in range(8):
        for j in range(8):
            F[i, j] = 0.0
    F[S_N, S_U], F[S_N, S_V] = c, -s
    F[S_E, S_U], F[S_E, S_V] = s, c
    if m.relative:
        gu = damping_axis_slope(u - uc, m.X_u, m.X_uu, m.X_uu_neg) / m.m_u
        gv = damping_axis_slope(v - vc, m.Y_v, m.Y_vv, m.Y_vv_neg) / m.m_v
        F[S_U, S_U] = -gu
        F[S_U, S_NC], F[S_U, S_EC] = gu * c, gu * s  # d u_r / d N_c = -c, d u_r / d E_c = -s
        F[S_V, S_V] = -gv
        F[S_V, S_NC], F[S_V, S_EC] = -gv * s, gv * c  # d v_r / d N_c = s, d v_r / d E_c = -c
    else:
        gu = damping_axis_slope(u, m.X_u, m.X_uu, m.X_uu_neg) / m.m_u
        gv = damping_axis_slope(v, m.Y_v, m.Y_vv, m.Y_vv_neg) / m.m_v
        guc = damping_axis_slope(uc, m.X_u, m.X_uu, m.X_uu_neg) / m.m_u
        gvc = damping_axis_slope(vc, m.Y_v, m.Y_vv, m.Y_vv_neg) / m.m_v
        F[S_U, S_U] = -gu
        F[S_U, S_NC], F[S_U, S_EC] = guc * c, guc * s
        F[S_V, S_V] = -gv
        F[S_V, S_NC], F[S_V, S_EC] = -gvc * s, gvc * c
    rc = r if m.coupling else 0.0
    F[S_U, S_V] = rc
    F[S_V, S_U] = -rc
    F[S_U, S_BX] = 1.0 / m.m_u
    F[S_V, S_BY] = 1.0 / m.m_v


@njit(**KERNEL)
def f_coast(x, psi, r, tau_c, out):
    """The kinematic model: 6.1 for the position; the velocity over ground constant
    in the level frame, seen from the turning body-seabed frame (u_dot = r v,
    v_dot = -r u, the kinematics of 6.3 without force), and decaying as a
    first-order Gauss-Markov process -u / tau (Fossen 2011, 8.2; tau = inf: the
    random walk of the kinematic model)."""
    c, s = np.cos(psi), np.sin(psi)
    for i in range(8):
        out[i] = 0.0
    out[S_N], out[S_E] = to_ned(c, s, x[S_U], x[S_V])
    out[S_U] = -x[S_U] / tau_c + r * x[S_V]
    out[S_V] = -x[S_V] / tau_c - r * x[S_U]


@njit(**KERNEL)
def jac_coast(psi, r, tau_c, F):
    c, s = np.cos(psi), np.sin(psi)
    for i in range(8):
        for j in range(8):
            F[i, j] = 0.0
    F[S_N, S_U], F[S_N, S_V] = c, -s
    F[S_E, S_U], F[S_E, S_V] = s, c
    F[S_U, S_U] = -1.0 / tau_c
    F[S_V, S_V] = -1.0 / tau_c
    F[S_U, S_V] = r
    F[S_V, S_U] = -r


@njit(**KERNEL)
def f_inertial(x, psi, r, a_u, a_v, m, out):
    """The inertial model: 6.1 for the position; the velocity over ground driven by
    the acceleration the accelerometers give in the level frame (a_u, a_v: the
    specific force rotated by roll and pitch; gravity has no level part), seen from
    the turning body-seabed frame as in ``f_coast``, plus what their bias misses,
    carried in the bias states as a force (b / M11, b / M22)."""
    f_coast(x, psi, r, np.inf, out)
    out[S_U] += a_u + x[S_BX] / m.m_u
    out[S_V] += a_v + x[S_BY] / m.m_v


@njit(**KERNEL)
def jac_inertial(psi, r, m, F):
    jac_coast(psi, r, np.inf, F)
    F[S_U, S_BX] = 1.0 / m.m_u
    F[S_V, S_BY] = 1.0 / m.m_v


@njit(**KERNEL)
def H_horizontal(psi, H):
    """Rows: bottom track u_s, v_s; water track u_s - u_c, v_s - v_c (linear in x)."""
    c, s = np.cos(psi), np.sin(psi)
    for i in range(4):
        for j in range(8):
            H[i, j] = 0.0
    H[0, 1] = 1.0
    H[1, 3] = 1.0
    H[2, 1], H[2, 4], H[2, 5] = 1.0, -c, -s
    H[3, 3], H[3, 4], H[3, 5] = 1.0, s, -c


@njit(**KERNEL)
def f_vertical(x, tau_z, m, out):
    out[S_D] = x[S_DD]
    out[S_DD] = (-damping_axis(x[S_DD], m.Z_w, m.Z_ww, m.Z_ww_neg) + x[S_BZ]) / m.m_w + tau_z / m.m_in  # 6.1.3
    out[S_A] = -x[S_DD]
    out[S_BZ] = 0.0


@njit(**KERNEL)
def jac_vertical(x, m, F):
    for i in range(4):
        for j in range(4):
            F[i, j] = 0.0
    F[S_D, S_DD] = 1.0
    F[S_DD, S_DD] = -damping_axis_slope(x[S_DD], m.Z_w, m.Z_ww, m.Z_ww_neg) / m.m_w
    F[S_DD, S_BZ] = 1.0 / m.m_w if m.phi_bias else 0.0  # 6.1.3 prints 0 here (phi_bias false)
    F[S_A, S_DD] = -1.0


@njit(**KERNEL)
def H_vertical(H):
    for i in range(2):
        for j in range(4):
            H[i, j] = 0.0
    H[0, 0] = 1.0
    H[1, 2] = 1.0


# ------------------------------------------------------ shared step pieces

@njit(**KERNEL)
def _euler_substep(x, P, F, hs, q, taylor, ws, store):
    """x += hs f (eq. 5.5, f in ws.xd), P through Phi = I + hs F (5.6)."""
    nx = x.shape[0]
    for i in range(nx):
        x[i] += hs * ws.xd[i]
    propagate_P(P, F, hs, q, taylor, ws.G, ws.fc, ws.fn)
    if store:
        for i in range(nx):  # Phit <- (I + hs F) Phit
            for j in range(nx):
                s = ws.Phit[i, j]
                for k in range(nx):
                    s += hs * F[i, k] * ws.Phit[k, j]
                ws.tmp[i, j] = s
        for i in range(nx):
            for j in range(nx):
                ws.Phit[i, j] = ws.tmp[i, j]


@njit(**KERNEL)
def _decorrelate(P, mask):
    """Cut the states of ``mask`` loose from the others (their own block is kept)."""
    n = P.shape[0]
    for i in range(n):
        if mask[i]:
            for j in range(n):
                if not mask[j]:
                    P[i, j] = 0.0
                    P[j, i] = 0.0


@njit(**KERNEL)
def _restart(x, P, o, h):
    """A hole of h seconds: states not kept restart at zero with P0; the kept ones
    keep their value, lose their correlations and grow by their density times h."""
    n = x.shape[0]
    for i in range(n):
        if not o.kept[i]:
            x[i] = 0.0
            for j in range(n):
                P[i, j] = 0.0
                P[j, i] = 0.0
            P[i, i] = o.P0[i]
    for i in range(n):
        if o.kept[i]:
            P[i, i] += o.q[i] * h


@njit(**KERNEL)
def _small_solve(M, b, m):
    """Solve the m x m system M a = b in place (partial pivoting); False if singular."""
    for c in range(m):
        p = c
        for r in range(c + 1, m):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if not abs(M[p, c]) > 1e-12:
            return False
        if p != c:
            for k in range(m):
                M[c, k], M[p, k] = M[p, k], M[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, m):
            f = M[r, c] / M[c, c]
            for k in range(c, m):
                M[r, k] -= f * M[c, k]
            b[r] -= f * b[c]
    for c in range(m - 1, -1, -1):
        s = b[c]
        for k in range(c + 1, m):
            s -= M[c, k] * b[k]
        b[c] = s / M[c, c]
    return True


@njit(**KERNEL)
def _reset_group(x, P, z, o, g, ws, m):
    """Re-initialise the states group g resets from its m valid rows (ws.rows, ws.H):
    the values that match the measurement, the variances P0, no correlations."""
    nx = x.shape[0]
    cnt = 0
    for i in range(nx):
        if o.resets[g, i]:
            cnt += 1
    if cnt == m:
        for a in range(m):  # H_S x_S = z - H_O x_O
            s = z[ws.rows[a]]
            col = 0
            for i in range(nx):
                if o.resets[g, i]:
                    ws.M[a, col] = ws.H[a, i]
                    col += 1
                else:
                    s -= ws.H[a, i] * x[i]
            ws.b[a] = s
        if _small_solve(ws.M, ws.b, m):
            col = 0
            for i in range(nx):
                if o.resets[g, i]:
                    x[i] = ws.b[col]
                    col += 1
    for i in range(nx):
        if o.resets[g, i] or o.releases[g, i]:
            for j in range(nx):
                P[i, j] = 0.0
                P[j, i] = 0.0
            P[i, i] = o.P0[i]
    _decorrelate(P, o.decorrelate[g])


@njit(**KERNEL)
def _write_innovation(row, g, ws, m, nis):
    for a in range(m):
        row.innov[ws.rows[a]] = ws.y[a]
        row.S[ws.rows[a]] = ws.S[a, a]
    row.nis[g] = nis


@njit(**KERNEL)
def r_used(o, rec, g, j):
    """R of measurement row j (group g): the matched value when matching is on and
    larger than the configured one (the configured R is the instrument's floor)."""
    if o.r_window[g] > 0.0 and rec.r_n[j] > 0 and rec.r_hat[j] > o.r[j]:
        return rec.r_hat[j]
    return o.r[j]


@njit(**KERNEL)
def q_velocity(o, rec):
    """The kinematic model's velocity density: the one matched to bottom track's
    innovations (``_adapt_q``) where matching is on and it is larger than the
    configured one (the configured density is the floor)."""
    qv = o.q[S_U]
    if o.q_window > 0.0 and rec.q_n > 0 and rec.q_hat > qv:
        return rec.q_hat
    return qv


@njit(**KERNEL)
def _adapt_q(o, rec, row, zok, t):
    """Innovation-based estimate of the kinematic model's velocity density (Mehra
    1970; Mohamed & Schwarz 1999, eq. 28, for one scalar density): after tau
    seconds of random walk since the last bottom track, E[nu^2] = S + (q - q_used)
    tau on each velocity row, so q_hat is the mean of q_used + (nu^2 - S) / tau over
    an exponential window of ``q_window`` accepted updates, the configured density
    counting as ``Q_PRIOR`` updates at the start. Not across coasting, whose
    Gauss-Markov velocity is another process."""
    tau = t - rec.t_q
    if not (o.q_window > 0.0 and tau > 0.0 and tau < o.coast_after_s):
        return
    s = 0.0
    k = 0
    for j in (Z_UBT, Z_VBT):
        if zok[j]:
            s += row.innov[j] * row.innov[j] - row.S[j]
            k += 1
    if k == 0:
        return
    qu = q_velocity(o, rec)
    if rec.q_n == 0:
        rec.q_hat = o.q[S_U]
    rec.q_n += 1
    w = 1.0 / min(float(rec.q_n + Q_PRIOR), o.q_window)
    rec.q_hat += w * (qu + s / (k * tau) - rec.q_hat)


@njit(**KERNEL)
def _r_known(o, rec, g):
    """Whether group g's R is known well enough to gate it: configured (no matching),
    or matched over ``R_GATE_N`` updates."""
    return not o.r_window[g] > 0.0 or rec.r_n[o.groups[g, 0]] >= R_GATE_N


@njit(**KERNEL)
def _adapt_r(o, rec, g, ws, m, P):
    """Innovation-based adaptive estimation of R (Mehra 1970; Mohamed & Schwarz 1999,
    eq. 25): R_hat = mean of nu^2 - H P- H^T over the window, the configured R
    counting as ``R_PRIOR`` updates at the start, then an exponential window.
    Only accepted predictions count (a gated or reset sample says nothing of the
    noise). While the first window fills, the states only this group observes
    (its reset states) took too much information from it whenever R_hat rises
    above the largest R used so far: their covariance grows by that ratio, never
    beyond its initial value (without this the configured R of the first
    updates bakes in a P far too small). This sample's update then uses the R
    matched with it (ws.rr): with the R it came with, the first updates of a noisy
    source take it for a precise one and the P they leave is the configured R's,
    which the growth (capped at P0) cannot undo. Returns whether P or R changed
    (the caller's H P, S and its Cholesky factor are then stale)."""
    if not o.r_window[g] > 0.0:
        return False
    f = 1.0
    for a in range(m):
        j = ws.rows[a]
        if rec.r_n[j] == 0:
            rec.r_hat[j] = o.r[j]
            rec.r_max[j] = o.r[j]
        e = ws.y[a] * ws.y[a] - (ws.S[a, a] - ws.rr[a])  # nu^2 - H P- H^T
        rec.r_n[j] += 1
        w = 1.0 / min(float(rec.r_n[j] + R_PRIOR), o.r_window[g])
        rec.r_hat[j] += w * (e - rec.r_hat[j])
        r = r_used(o, rec, g, j)
        if rec.r_n[j] <= o.r_window[g] and r > rec.r_max[j]:  # while the first window fills
            f = max(f, r / rec.r_max[j])
            rec.r_max[j] = r
    grown = False
    for a in range(m):
        r = r_used(o, rec, g, ws.rows[a])
        if r != ws.rr[a]:
            ws.rr[a] = r
            grown = True
    if f > 1.0:
        n = P.shape[0]
        for i in range(n):
            if o.resets[g, i] and P[i, i] > 0.0:
                fi = min(f, max(o.P0[i] / P[i, i], 1.0))
                if fi > 1.0:
                    grown = True
                sf = np.sqrt(fi)
                for k in range(n):
                    P[i, k] *= sf
                    P[k, i] *= sf
    return grown


@njit(**KERNEL)
def _update_group(x, P, z, zok, o, g, ws, rec, t, row, force, store, gate_open=False, restep_ok=False):
    """Gate and apply the measurement rows of group g. Returns (flag, log-likelihood
    term 0.5 (log det S + NIS + m log 2 pi); NaN when not a genuine prediction).
    ``gate_open``: no gate (a run stepped again); ``restep_ok``: a re-admission
    returns RESTEP and changes nothing (the caller steps the run again)."""
    nx = x.shape[0]
    first, cnt = o.groups[g, 0], o.groups[g, 1]
    m = 0
    for j in range(first, first + cnt):
        if zok[j]:
            ws.rows[m] = j
            s = 0.0
            c = 0
            for i in range(nx):
                hv = ws.Hfull[j, i]
                ws.H[m, i] = hv
                if hv != 0.0:
                    ws.hc[m, c] = i
                    c += 1
                    s += hv * x[i]
            ws.hn[m] = c
            ws.y[m] = z[j] - s
            ws.rr[m] = r_used(o, rec, g, j)
            m += 1
    if m == 0:
        return NONE, np.nan
    nis, logdet = innovation_stats(P, ws.y, ws.H, ws.rr, m, ws.S, ws.L, ws.v, ws.A, ws.hc, ws.hn)
    if nis < 0.0:  # S not positive definite: the update is skipped and counted
        rec.n_skipped += 1
        return SKIPPED, np.nan
    flag = ACCEPTED
    ll = 0.5 * (logdet + nis + m * LOG_2PI)
    if not force and not gate_open and _r_known(o, rec, g) and nis > o.gate2[g]:
        if rec.rej_since[g] != rec.rej_since[g]:
            rec.rej_since[g] = t
        if t - rec.rej_since[g] < o.readmit_s[g]:
            rec.n_rejected[g] += 1
            _write_innovation(row, g, ws, m, nis)  # a rejected measurement shows in the innovations
            return REJECTED, np.nan
        if restep_ok:
            return RESTEP, np.nan
        force = True
        flag = READMITTED
    if not force:  # a reset is no prediction: its innovation stays out of the statistics
        _write_innovation(row, g, ws, m, nis)
    if force:
        if flag == ACCEPTED:
            flag = RESET
        _reset_group(x, P, z, o, g, ws, m)
        if store:  # the smoother must not carry information across a reset
            for i in range(nx):
                if o.resets[g, i] or o.releases[g, i]:
                    for j in range(nx):
                        row.Phi[i, j] = 0.0
                        row.Pp[i, j] = 0.0
                        row.Pp[j, i] = 0.0
                    row.Pp[i, i] = o.P0[i]
        for a in range(m):
            s = 0.0
            for i in range(nx):
                s += ws.H[a, i] * x[i]
            ws.y[a] = z[ws.rows[a]] - s
        nis2, _ = innovation_stats(P, ws.y, ws.H, ws.rr, m, ws.S, ws.L, ws.v, ws.A, ws.hc, ws.hn)
        if nis2 < 0.0:
            rec.n_skipped += 1
            return SKIPPED, np.nan
        ll = np.nan
        if flag == READMITTED:
            rec.n_readmitted[g] += 1
        elif rec.seen[g]:  # a reset, not the first measurement ever
            rec.n_reset[g] += 1
    elif _adapt_r(o, rec, g, ws, m, P):  # the update must use the grown P and matched R: H P and S again
        if innovation_stats(P, ws.y, ws.H, ws.rr, m, ws.S, ws.L, ws.v, ws.A, ws.hc, ws.hn)[0] < 0.0:
            rec.n_skipped += 1
            return SKIPPED, np.nan
    rec.rej_since[g] = np.nan
    rec.seen[g] = 1
    rec.n_accepted[g] += 1
    joseph_update(x, P, ws.y, ws.H, ws.rr, m, ws.L, ws.K, ws.A, ws.tmp, ws.v, ws.kmask, ws.hc, ws.hn, ws.C)
    return flag, ll


@njit(**KERNEL)
def _begin(rec, x, P, t, row, store):
    """The first sample: no propagation. Returns False."""
    rec.started = True
    rec.t_prev = t
    if store:
        nx = x.shape[0]
        for i in range(nx):
            row.xp[i] = x[i]
            for j in range(nx):
                row.Pp[i, j] = P[i, j]
                row.Phi[i, j] = 1.0 if i == j else 0.0


@njit(**KERNEL)
def _store_prior(x, P, ws, row):
    nx = x.shape[0]
    for i in range(nx):
        row.xp[i] = x[i]
        for j in range(nx):
            row.Pp[i, j] = P[i, j]
            row.Phi[i, j] = ws.Phit[i, j]


@njit(**KERNEL)
def _finish(rec, x, P, t, row, store, ll_sum, any_ll):
    nx = x.shape[0]
    for i in range(nx):
        row.x[i] = x[i]
        row.Pd[i] = P[i, i]
    if store:
        for i in range(nx):
            for j in range(nx):
                row.Pf[i, j] = P[i, j]
    row.ll = ll_sum if any_ll else np.nan
    rec.t_prev = t


# ------------------------------------------------------------ horizontal

@njit(**KERNEL)
def _like_rejected(row, zok, rec):
    """The accepted measurement ending a rejection run is nearer the mean of the
    rejected ones than the prediction: the rejected ones were a real change."""
    y0 = row.innov[Z_UBT] if zok[Z_UBT] else 0.0
    y1 = row.innov[Z_VBT] if zok[Z_VBT] else 0.0
    a0, a1 = rec.rej_mean[0], rec.rej_mean[1]
    return (y0 - a0) ** 2 + (y1 - a1) ** 2 < y0 * y0 + y1 * y1


@njit(**KERNEL)
def _water_track_agrees(x, P, z, zok, psi, o, rec):
    """Water track of the same ping says what bottom track says (water track plus the
    estimated current, R^T [N_c, E_c], within water track's gate of bottom track):
    two layers of the ping see the same change, so a bottom track beyond its gate is
    a real one, not an outlier of the bottom detection (a tether pull between the
    pings of a slow DVL)."""
    bt, wt = o.vel_group, o.cur_group
    if wt < 0 or not (zok[Z_UBT] and zok[Z_VBT] and zok[Z_UWT] and zok[Z_VWT]):
        return False
    c, s = np.cos(psi), np.sin(psi)
    uc, vc = to_level(c, s, x[S_NC], x[S_EC])  # the current in the body-seabed frame
    du = z[Z_UBT] - (z[Z_UWT] + uc)
    dv = z[Z_VBT] - (z[Z_VWT] + vc)
    pn, pe, pne = P[S_NC, S_NC], P[S_EC, S_EC], P[S_NC, S_EC]
    var_u = r_used(o, rec, bt, Z_UBT) + r_used(o, rec, wt, Z_UWT) + c * c * pn + 2.0 * c * s * pne + s * s * pe
    var_v = r_used(o, rec, bt, Z_VBT) + r_used(o, rec, wt, Z_VWT) + s * s * pn - 2.0 * c * s * pne + c * c * pe
    return du * du / var_u + dv * dv / var_v <= o.gate2[wt]


@njit(**KERNEL)
def equilibrium_bias(x, psi, tau_x, tau_y, m):
    """The bias that makes 6.3 stationary at the present velocity (u_dot = v_dot = 0
    with r = 0): what a velocity reset leaves behind, so the model carries the
    measured velocity instead of a stale force."""
    dX, dY = damping_horizontal(x, np.cos(psi), np.sin(psi), m)
    x[S_BX] = dX - m.m_u * tau_x / m.m_in
    x[S_BY] = dY - m.m_v * tau_y / m.m_in


@njit(**KERNEL)
def _set_identity(A, kept):
    """A = I, or the identity on the ``kept`` states only (None: all)."""
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            A[i, j] = 1.0 if (i == j and (kept is None or kept[i])) else 0.0


@njit(**KERNEL)
def speed_envelope(rec, o):
    """sigma^2 of the coasting Gauss-Markov velocity, per axis: the mean squared
    speed over ground of the time the velocity was known (a vehicle that held
    station does not coast off at 0.3 m/s; an AUV at 1.5 m/s does not coast at
    0.3), ``coast_sigma_v``^2 before any, never below ``coast_sigma_min``^2."""
    s2 = rec.v2_int / rec.v2_t if rec.v2_t > 0.0 else o.coast_sigma_v * o.coast_sigma_v
    return max(s2, o.coast_sigma_min * o.coast_sigma_min)


@njit(**KERNEL)
def _coast_position_noise(P, sig2, tau, h):
    """The position variance h seconds of a Gauss-Markov velocity (variance sig2,
    correlation time tau) add: its integral, a random walk of density 2 sigma^2 tau."""
    P[S_N, S_N] += 2.0 * sig2 * tau * h
    P[S_E, S_E] += 2.0 * sig2 * tau * h


@njit(**KERNEL)
def horizontal_predict(x, P, psi0, dpsi, tau_x, tau_y, h, m, o, ws, store, coast, sig2, hole=False, qv=0.0):
    """Propagate 6.1.1 over h seconds in sub-steps of at most h_max (eq. 5.5-5.7),
    the heading linear from psi0 to psi0 + dpsi through them; coasting: the
    velocity Gauss-Markov of variance sig2, the position a decorrelated random walk;
    ``hole``: the log was silent (the force unknown), the kinematic random walk;
    ``qv``: the kinematic model's velocity density where it exceeds the configured
    one (``q_velocity``)."""
    nx = x.shape[0]
    if store:
        _set_identity(ws.Phit, None)
    nsub = max(1, int(np.ceil(h / o.h_max)))
    hs = h / nsub
    r = dpsi / h  # psi_dot over the interval (eq. 3.9): one heading rate for replay, simulation and live
    matched = o.kinematic and not hole and not coast and qv > o.q[S_U]  # the density matched to bottom track
    if matched:
        for i in range(nx):
            ws.qc[i] = o.q[i]
        ws.qc[S_U] = qv
        ws.qc[S_V] = qv
    for j in range(nsub):
        psi = psi0 + (j + 0.5) / nsub * dpsi
        if o.inertial and not (coast or hole) and tau_x == tau_x and tau_y == tau_y:  # the accelerometers drive it
            jac_inertial(psi, r, m, ws.F)
            f_inertial(x, psi, r, tau_x, tau_y, m, ws.xd)
            _euler_substep(x, P, ws.F, hs, o.q, o.taylor, ws, store)
        elif (o.kinematic or o.inertial or hole) and not coast:  # no input: 6.1 and a random-walk velocity
            jac_coast(psi, r, np.inf, ws.F)
            f_coast(x, psi, r, np.inf, ws.xd)
            if matched:
                _euler_substep(x, P, ws.F, hs, ws.qc, o.taylor, ws, store)
            else:
                _euler_substep(x, P, ws.F, hs, o.q_hole if hole or o.inertial else o.q, o.taylor, ws, store)
        elif coast:
            jac_coast(psi, r, o.coast_tau_s, ws.F)
            f_coast(x, psi, r, o.coast_tau_s, ws.xd)
            for i in range(nx):
                ws.qc[i] = o.q[i]
            ws.qc[S_U] += 2.0 * sig2 / o.coast_tau_s  # Gauss-Markov driving noise 2 sigma^2 / tau
            ws.qc[S_V] += 2.0 * sig2 / o.coast_tau_s
            _euler_substep(x, P, ws.F, hs, ws.qc, o.taylor, ws, store)
            _coast_position_noise(P, sig2, o.coast_tau_s, hs)
            _decorrelate(P, o.kept)
        else:
            jac_horizontal(x, psi, r, m, ws.F)
            f_horizontal(x, psi, r, tau_x, tau_y, m, ws.xd)
            _euler_substep(x, P, ws.F, hs, o.q, o.taylor, ws, store)


@njit(**KERNEL)
def _horizontal_core(mem, x, P, ws, m, o, t, psi, tau_x, tau_y, z, zok, row, store, gate_open, restep_ok):
    """One sample of ``horizontal_step``; ``gate_open``: bottom track passes no gate
    (a run stepped again). Returns 0, or 1 (a re-admission) / 2 (the sample ending a
    run looks like the rejected ones) when ``restep_ok`` and the run must be stepped
    again: what this attempt did is then discarded."""
    rec = mem[0]
    _clear_row(row)
    if psi == psi:
        rec.has_psi = True
    else:  # an unknown heading is held, never taken as 0
        psi = rec.psi_prev if rec.has_psi else 0.0
    ev = 0
    if not rec.started:
        rec.t_vel = t
        rec.psi_prev = psi
        _begin(rec, x, P, t, row, store)
    else:
        h = t - rec.t_prev
        if not h > 0.0:
            h = 0.0
        dpsi = wrap_pi(psi - rec.psi_prev)
        if h > o.gap_s:
            c, s = np.cos(rec.psi_prev), np.sin(rec.psi_prev)
            dist = o.coast_tau_s * (1.0 - np.exp(-h / o.coast_tau_s))  # a Gauss-Markov velocity's travel
            dN, dE = to_ned(c, s, x[S_U], x[S_V])
            x[S_N] += dN * dist
            x[S_E] += dE * dist
            _restart(x, P, o, h)
            sig2 = speed_envelope(rec, o)
            _coast_position_noise(P, sig2, o.coast_tau_s, h)
            _decorrelate(P, o.kept)
            rec.n_gaps += 1
            rec.t_q = -np.inf  # the next bottom track's innovation is a restart's, not the random walk's
            ev |= EV_GAP
            if store:
                _set_identity(ws.Phit, o.kept)  # across a gap only the kept states carry over
        elif h > 0.0:
            coast = rec.t_prev - rec.t_vel >= o.coast_after_s and rec.t_prev > rec.t_vel
            horizontal_predict(x, P, rec.psi_prev, dpsi, tau_x, tau_y, h, m, o, ws, store, coast,
                               speed_envelope(rec, o), h > o.hole_s, q_velocity(o, rec))
            if not coast:  # the velocity is known: the speed envelope
                rec.v2_int += 0.5 * (x[S_U] * x[S_U] + x[S_V] * x[S_V]) * h
                rec.v2_t += h
            if coast:
                ev |= EV_COAST
                rec.coast_s += h
        elif store:
            _set_identity(ws.Phit, None)
        if store:
            _store_prior(x, P, ws, row)
    H_horizontal(psi, ws.Hfull)
    bt, wt = o.vel_group, o.cur_group
    nx = x.shape[0]
    for i in range(nx):
        ws.kmask[i] = True
    bt_valid = False
    for j in range(o.groups[bt, 0], o.groups[bt, 0] + o.groups[bt, 1]):
        bt_valid = bt_valid or zok[j]
    force = bt_valid and ((not rec.seen[bt]) or t - rec.t_bt_seen > o.reset_after_s)
    soft = force and rec.seen[bt]
    gate_bt = gate_open or _water_track_agrees(x, P, z, zok, psi, o, rec)
    fb, ll1 = _update_group(x, P, z, zok, o, bt, ws, rec, t, row, force, store, gate_bt, restep_ok)
    if fb == RESTEP:
        return 1
    if bt_valid:
        rec.t_bt_seen = t
    if fb == ACCEPTED and not force:
        _adapt_q(o, rec, row, zok, t)
    if fb == ACCEPTED or fb == READMITTED or fb == RESET:
        rec.t_q = t
    code = 0
    if fb == REJECTED:
        du = row.innov[Z_UBT] if zok[Z_UBT] else 0.0
        dv = row.innov[Z_VBT] if zok[Z_VBT] else 0.0
        rec.rej_n += 1
        rec.rej_mean[0] += (du - rec.rej_mean[0]) / rec.rej_n
        rec.rej_mean[1] += (dv - rec.rej_mean[1]) / rec.rej_n
    elif rec.rej_n > 0 and fb == ACCEPTED and restep_ok and _like_rejected(row, zok, rec):
        code = 2  # the run of rejections was a real change: it is stepped again
    if fb != REJECTED and fb != NONE:  # a run goes on through samples without bottom track
        rec.rej_n = 0
        rec.rej_mean[0] = 0.0
        rec.rej_mean[1] = 0.0
    if fb == ACCEPTED or fb == READMITTED or fb == RESET:
        rec.t_vel = t
        if fb != ACCEPTED and not (o.kinematic or o.inertial):
            equilibrium_bias(x, psi, tau_x, tau_y, m)
        if soft:
            ev |= EV_SOFT_RESET
        if o.wt_current_only:  # bottom track is valid: water track may only move the current
            for i in range(nx):
                ws.kmask[i] = o.resets[wt, i]
    fw, ll2 = _update_group(x, P, z, zok, o, wt, ws, rec, t, row, False, store)
    if fw == ACCEPTED or fw == READMITTED:  # water track + current is a velocity over ground too: no coasting
        rec.t_vel = t
    row.flag[bt] = fb
    row.flag[wt] = fw
    row.event = ev
    ll = 0.0
    any_ll = False
    if ll1 == ll1:
        ll += ll1
        any_ll = True
    if ll2 == ll2:
        ll += ll2
        any_ll = True
    _finish(rec, x, P, t, row, store, ll, any_ll)
    rec.psi_prev = psi
    return code


N_COUNTS = 4 * NG + 2


@njit(**KERNEL)
def _counts(rec, out):
    """The memory's update counters as one vector (``horizontal_step`` keeps them as given)."""
    for g in range(NG):
        out[g] = rec.n_accepted[g]
        out[NG + g] = rec.n_rejected[g]
        out[2 * NG + g] = rec.n_readmitted[g]
        out[3 * NG + g] = rec.n_reset[g]
    out[4 * NG] = rec.n_skipped
    out[4 * NG + 1] = rec.n_gaps


@njit(**KERNEL)
def _set_counts(rec, c):
    for g in range(NG):
        rec.n_accepted[g] = c[g]
        rec.n_rejected[g] = c[NG + g]
        rec.n_readmitted[g] = c[2 * NG + g]
        rec.n_reset[g] = c[3 * NG + g]
    rec.n_skipped = c[4 * NG]
    rec.n_gaps = c[4 * NG + 1]


@njit(**KERNEL)
def _checkpoint(mem, x, P):
    """The state before a bottom-track rejection run may start: memory, x and P."""
    mem[1] = mem[0]
    ck = mem[1]
    nx = x.shape[0]
    for i in range(nx):
        ck.ck_x[i] = x[i]
        for j in range(nx):
            ck.ck_P[i, j] = P[i, j]
    ck.ck_ok = 1
    ck.buf_n = 0


@njit(**KERNEL)
def _buffer(mem, t, psi, tau_x, tau_y, z, zok):
    """A sample of an open rejection run, kept to be stepped again (a run longer
    than RESTEP_CAP samples is not: its re-admission is a plain reset)."""
    ck = mem[1]
    i = ck.buf_n
    if i >= RESTEP_CAP:
        ck.ck_ok = 0
        return
    ck.buf_t[i] = t
    ck.buf_psi[i] = psi
    ck.buf_tau[i, 0] = tau_x
    ck.buf_tau[i, 1] = tau_y
    for j in range(z.shape[0]):
        ck.buf_z[i, j] = z[j]
        ck.buf_zok[i, j] = zok[j]
    ck.buf_n = i + 1


@njit(**KERNEL)
def horizontal_step(mem, x, P, ws, m, o, t, psi, tau_x, tau_y, z, zok, row, store):
    """One sample of the horizontal filter at time t (see the module docstring).
    ``mem``: ``new_memory()``; x, P: the state, changed in place; tau_x, tau_y:
    the force that acted since the previous sample (the last command, held);
    ``row`` gets this sample's results (``store_row`` copies them out).

    A run of rejected bottom track that proves a real change (re-admitted, or
    ended by a measurement like the rejected ones) is stepped again from the state
    before it with the gate open: this sample's estimate is then what the filter
    would have made had it accepted them (the rows already given stay as given;
    the smoother joins them through this sample's prior as they had it)."""
    rec = mem[0]
    nz = z.shape[0]
    for j in range(nz):
        ws.zz[j] = z[j]
        ws.zk[j] = zok[j]
    bt = o.vel_group
    bt_valid = False
    for j in range(o.groups[bt, 0], o.groups[bt, 0] + o.groups[bt, 1]):
        bt_valid = bt_valid or ws.zk[j] != 0
    run_open = rec.rej_n > 0
    if bt_valid and not run_open:
        _checkpoint(mem, x, P)
    restep_ok = mem[1].ck_ok == 1 and (run_open or bt_valid)
    if restep_ok:
        _counts(rec, ws.cnt0)
    code = _horizontal_core(mem, x, P, ws, m, o, t, psi, tau_x, tau_y, ws.zz, ws.zk, row, store, False, restep_ok)
    if code == 0:
        if mem[0].rej_n > 0:
            _buffer(mem, t, psi, tau_x, tau_y, ws.zz, ws.zk)
        return
    nx = x.shape[0]
    if store:  # this sample's prior as the rows already given have it
        for i in range(nx):
            ws.sxp[i] = row.xp[i]
            for j in range(nx):
                ws.sPp[i, j] = row.Pp[i, j]
                ws.sPhi[i, j] = row.Phi[i, j]
    mem[0] = mem[1]
    ck = mem[1]
    for i in range(nx):
        x[i] = ck.ck_x[i]
        for j in range(nx):
            P[i, j] = ck.ck_P[i, j]
    for k in range(ck.buf_n):
        for j in range(nz):
            ws.zz[j] = ck.buf_z[k, j]
            ws.zk[j] = ck.buf_zok[k, j]
        _horizontal_core(mem, x, P, ws, m, o, ck.buf_t[k], ck.buf_psi[k], ck.buf_tau[k, 0], ck.buf_tau[k, 1],
                         ws.zz, ws.zk, row, store, True, False)
    rec = mem[0]
    _counts(rec, ws.cnt1)
    for j in range(nz):
        ws.zz[j] = z[j]
        ws.zk[j] = zok[j]
    _horizontal_core(mem, x, P, ws, m, o, t, psi, tau_x, tau_y, ws.zz, ws.zk, row, store, True, False)
    _counts(rec, ws.cnt2)
    for i in range(N_COUNTS):  # the counts as given, plus this sample's own
        ws.cnt0[i] += ws.cnt2[i] - ws.cnt1[i]
    ws.cnt0[2 * NG + bt] += 1  # the run was real: re-admitted (``stack.hindsight`` keeps it)
    row.flag[bt] = READMITTED
    _set_counts(rec, ws.cnt0)
    ck.ck_ok = 0
    row.event |= EV_RESTEP
    if store:
        for i in range(nx):
            row.xp[i] = ws.sxp[i]
            for j in range(nx):
                row.Pp[i, j] = ws.sPp[i, j]
                row.Phi[i, j] = ws.sPhi[i, j]


@njit(nogil=True, cache=True)
def horizontal_filter(t, psi, z, zok, tau, m, o, store):
    """Run 6.1.1 over a log: z (n, 4) measurements, zok which are valid, tau (n, 2)
    the generalized force in the body-seabed frame as logged at each sample (zeros
    when not used; sample k's force acts until sample k + 1). Returns
    (FilterOutput, memory)."""
    n = t.shape[0]
    out = outputs(n, NX_H, NZ_H, store)
    mem = new_memory()
    x, P, ws, row = new_state_h(o[0].P0)
    horizontal_run(mem, x, P, ws, row, m, o, t, psi, z, zok, tau, out, 0, n, store)
    return out, mem


@njit(nogil=True, **KERNEL)
def horizontal_run(mem, x, P, ws, row, m, o, t, psi, z, zok, tau, out, k0, k1, store):
    """Samples k0 .. k1 - 1 through ``horizontal_step`` into rows k0 .. k1 - 1 of
    ``out`` (resumable: ``live`` feeds it a few samples at a time with the same
    state, through the same compiled code). ``o``, ``ws``, ``row``: 1-element
    record arrays (``options_record``, ``new_state_h``)."""
    for k in range(k0, k1):
        j = k - 1 if k > 0 else k0
        horizontal_step(mem, x, P, ws[0], m, o[0], t[k], psi[k], tau[j, 0], tau[j, 1], z[k], zok[k], row[0], store)
        store_row(row[0], out, k, store)


# -------------------------------------------------------------- vertical

@njit(**KERNEL)
def vertical_predict(x, P, tau_z, h, m, o, ws, store):
    """Propagate 6.1.3 over h seconds."""
    if store:
        _set_identity(ws.Phit, None)
    nsub = max(1, int(np.ceil(h / o.h_max)))
    hs = h / nsub
    for _ in range(nsub):
        jac_vertical(x, m, ws.F)
        f_vertical(x, tau_z, m, ws.xd)
        _euler_substep(x, P, ws.F, hs, o.q, o.taylor, ws, store)


@njit(**KERNEL)
def vertical_step(mem, x, P, ws, m, o, t, tau_z, z, zok, row, store):
    """One sample of the vertical filter at time t (tau_z: the force since the previous sample)."""
    rec = mem[0]
    _clear_row(row)
    ev = 0
    if not rec.started:
        _begin(rec, x, P, t, row, store)
    else:
        h = t - rec.t_prev
        if not h > 0.0:
            h = 0.0
        if h > o.gap_s:
            _restart(x, P, o, h)
            rec.n_gaps += 1
            ev |= EV_GAP
            if store:
                _set_identity(ws.Phit, o.kept)  # across a gap only the kept states carry over
        elif h > 0.0:
            vertical_predict(x, P, tau_z, h, m, o, ws, store)
        elif store:
            _set_identity(ws.Phit, None)
        if store:
            _store_prior(x, P, ws, row)
    H_vertical(ws.Hfull)
    ll = 0.0
    any_ll = False
    for g in range(NG):
        f, lg = _update_group(x, P, z, zok, o, g, ws, rec, t, row, not rec.seen[g], store)
        row.flag[g] = f
        if lg == lg:
            ll += lg
            any_ll = True
    row.event = ev
    _finish(rec, x, P, t, row, store, ll, any_ll)


@njit(nogil=True, cache=True)
def vertical_filter(t, z, zok, tau_z, m, o, store):
    """Run 6.1.3 over a log. z: (n, 2) depth and altitude."""
    n = t.shape[0]
    out = outputs(n, NX_V, NZ_V, store)
    mem = new_memory()
    x, P, ws, row = new_state_v(o[0].P0)
    vertical_run(mem, x, P, ws, row, m, o, t, z, zok, tau_z, out, 0, n, store)
    return out, mem


@njit(nogil=True, **KERNEL)
def vertical_run(mem, x, P, ws, row, m, o, t, z, zok, tau_z, out, k0, k1, store):
    """Samples k0 .. k1 - 1 through ``vertical_step`` (resumable, as ``horizontal_run``)."""
    for k in range(k0, k1):
        j = k - 1 if k > 0 else k0
        vertical_step(mem, x, P, ws[0], m, o[0], t[k], tau_z[j], z[k], zok[k], row[0], store)
        store_row(row[0], out, k, store)
