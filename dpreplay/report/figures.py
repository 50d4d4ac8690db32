"""Figures. Each function takes results and returns a matplotlib Figure."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from dpreplay.control.params import DP, MODES  # noqa: E402
from dpreplay.estimators.lock import STATE_NAMES  # noqa: E402
from dpreplay.io.files import atomic_output  # noqa: E402


CAPABILITY_ANGLES = ("angle: where the current comes from, relative to the vehicle, clockwise as a compass "
                     "(0 deg from ahead: the thrusters push forward; 90 deg from starboard)")


def capability_polar(caps: dict, title: str = "DP capability"):
    """Polar plot of the largest current that can be held, one curve per case
    (name -> Capability); 0 deg = surge+, 90 deg = sway+ (clockwise, as a compass):
    the direction of the thrust, so the current comes from there (``CAPABILITY_ANGLES``)."""
    fig = plt.figure(figsize=(5.5, 6.1))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    ax.set_thetagrids(range(0, 360, 45), ["0 ahead", "45", "90 stbd", "135", "180 astern", "225", "270 port", "315"])
    for name, c in caps.items():
        b = np.append(c.beta, c.beta[0])
        v = np.append(c.v_max, c.v_max[0])
        ax.plot(b, v, label=f"{name} (min {c.v_max.min():.2f} m/s)")
    ax.set_title(f"{title}\nlargest current held [m/s]", fontsize=10)
    for lab in ax.get_yticklabels():  # the radial labels stay legible where a curve crosses them
        lab.set_fontsize(8)
        lab.set_bbox(dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1))
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.19), fontsize=8)
    fig.text(0.5, 0.005, "current from: 0 deg ahead, 90 deg starboard (clockwise)", ha="center", va="bottom", fontsize=8)
    fig.tight_layout()
    return fig


def save(fig, path: str) -> None:
    """Write a figure atomically (format from the extension)."""
    ext = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    with atomic_output(path) as fh:
        fig.savefig(fh, format=ext, dpi=110)
    plt.close(fig)


def _legend(ax, **kw) -> None:
    """The legend outside the data, to the right of the axes."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0, **kw)


def _after_startup(v: np.ndarray, share: float = 0.1) -> tuple[float, float] | None:
    """Axis limits from the data after the start-up (the first ``share``), 0.5-99.5 percentiles, padded."""
    x = v[int(len(v) * share):]
    x = x[np.isfinite(x)]
    if len(x) < 10:
        return None
    lo, hi = np.percentile(x, [0.5, 99.5])
    pad = 0.15 * (hi - lo) or 1e-3
    return float(lo - pad), float(hi + pad)


def _thin(n: int, most: int = 4000) -> slice:
    return slice(None, None, max(1, n // most))


def setpoint(ctl) -> tuple[float, float] | None:
    """The last DP setpoint (N_d, E_d) of a control stream, None when it never flew DP."""
    if ctl is None or not (ctl["mode"] == DP).any():
        return None
    dp = ctl[ctl["mode"] == DP]
    return float(dp.N_d.iloc[-1]), float(dp.E_d.iloc[-1])


def ne_caption(ctl, radius: float = 0.2) -> str:
    if setpoint(ctl) is None:
        return ("North-East track of the estimate (no setpoint: the Run has no DP control stream, or it never "
                "flew DP)")
    return f"North-East track, the last DP setpoint and the {radius} m circle"


def ne_plot(est, ctl, truth=None, radius: float = 0.2):
    """North-East track with the setpoint and the station-keeping circle (where the Run flew DP)."""
    fig, ax = plt.subplots(figsize=(5.2, 5.0))
    s = _thin(len(est))
    ax.plot(est.E_hat.to_numpy()[s], est.N_hat.to_numpy()[s], lw=1, label="estimate")
    if truth is not None:
        ax.plot(truth.E.to_numpy()[s], truth.N.to_numpy()[s], lw=0.8, ls=":", label="truth")
    sp = setpoint(ctl)
    if sp is not None:
        n0, e0 = sp
        ax.plot([e0], [n0], "k+", ms=12, label="setpoint")
        a = np.linspace(0, 2 * np.pi, 200)
        ax.plot(e0 + radius * np.sin(a), n0 + radius * np.cos(a), "k--", lw=0.8, label=f"{radius} m")
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    _legend(ax)
    fig.tight_layout()
    return fig


def band_limits(x: np.ndarray, sd: np.ndarray) -> tuple[tuple[float, float] | None, float]:
    """Axis limits for an estimate and its +-2 sigma band: the estimate's range after
    the start-up, widened by the band's median half-width when that is no wider
    than the range (a band of hundreds of metres after an outage would flatten the
    estimate to a line); and the band's largest half-width, to name it when it
    leaves the frame."""
    lim = _after_startup(x)
    w = 2 * sd[np.isfinite(sd)]
    peak = float(w.max()) if len(w) else 0.0
    if lim is None:
        return None, peak
    lo, hi = lim
    med = float(np.median(w)) if len(w) else 0.0
    if med <= hi - lo:
        lo, hi = lo - med, hi + med
    return (lo, hi), peak


def estimates_plot(est, nav):
    """Estimates with +-2 sigma bands next to the raw measurements; the axes follow
    the estimate, and a band that leaves the frame says how far it reaches."""
    fig, axs = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    s = _thin(len(est))
    t = est.t.to_numpy()[s]
    rows = (("N_hat", None, "N [m]"), ("E_hat", None, "E [m]"), ("u_s_hat", "u_bt", "u_s [m/s]"), ("D_hat", "depth", "D [m]"))
    for ax, (c, raw, lab) in zip(axs, rows):
        x, sd = est[c].to_numpy()[s], est[f"{c}_std"].to_numpy()[s]
        if raw and nav is not None and raw in nav:
            sn = _thin(len(nav))
            ax.plot(nav.t.to_numpy()[sn], nav[raw].to_numpy()[sn], ".", ms=1.5, color="0.6", label=f"measured {raw}")
        ax.plot(t, x, lw=1, label="estimate")
        lim, peak = band_limits(x, sd)
        off = lim is not None and (np.nanmax(x + 2 * sd) > lim[1] or np.nanmin(x - 2 * sd) < lim[0])
        unit = lab[lab.index("[") + 1:-1]
        ax.fill_between(t, x - 2 * sd, x + 2 * sd, alpha=0.25,
                        label=f"+-2 sigma\n(reaches +-{peak:.3g} {unit},\noff the frame)" if off else "+-2 sigma")
        if lim is not None:
            ax.set_ylim(*lim)
        ax.set_ylabel(lab)
        _legend(ax)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def innovations_plot(inn):
    fig, axs = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    s = _thin(len(inn))
    t = inn.t.to_numpy()[s]
    for ax, c, unit in zip(axs[:2], ("u_bt", "depth"), ("m/s", "m")):
        v, S = inn[f"nu_{c}"].to_numpy()[s], inn[f"S_{c}"].to_numpy()[s]
        ax.plot(t, v, ".", ms=1.5, label=f"innovation {c}")
        ax.plot(t, 2 * np.sqrt(S), "k-", lw=0.6, label="+-2 sqrt(S)")
        ax.plot(t, -2 * np.sqrt(S), "k-", lw=0.6)
        lim, band = _after_startup(v), _after_startup(2 * np.sqrt(S))
        if lim is not None:  # symmetric, to the innovations and their 2-sigma band after the start-up
            ax.set_ylim(-max(abs(lim[0]), abs(lim[1]), band[1] if band else 0.0),
                        max(abs(lim[0]), abs(lim[1]), band[1] if band else 0.0))
        ax.set_ylabel(f"nu {c} [{unit}]")
        _legend(ax)
    nis = inn.nis_bt.to_numpy()[s]
    axs[2].semilogy(t, np.where(nis > 0, nis, np.nan), ".", ms=1.5, label="NIS bottom track (dof 2)")
    axs[2].axhline(chi2.ppf(0.95, 2), color="r", lw=0.8, label="chi-square 95 %")
    axs[2].axhline(chi2.ppf(0.025, 2), color="r", lw=0.8, ls=":", label="chi-square 2.5 %")
    axs[2].set_ylabel("NIS [-]")
    _legend(axs[2])
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def timelines_plot(lock, ctl):
    fig, axs = plt.subplots(2, 1, figsize=(9, 3.6), sharex=True)
    axs[0].step(lock.t, lock.dvl_state, where="post")
    axs[0].set_yticks(range(len(STATE_NAMES)), STATE_NAMES, fontsize=7)
    axs[0].set_title("DVL logic (state)", fontsize=9)
    if ctl is not None:
        axs[1].step(ctl.t, ctl["mode"], where="post")
    else:
        axs[1].text(0.5, 0.5, "no control stream: the Run has no DP information (a PLC trace with the mode);\n"
                    "replay --control hold gives a counterfactual", transform=axs[1].transAxes, ha="center",
                    va="center", fontsize=8, color="0.35")
    axs[1].set_yticks(range(len(MODES)), MODES, fontsize=7)
    axs[1].set_title("control mode (what the controller flew)", fontsize=9)
    axs[1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def forces_plot(ctl, logged=None, tau_max: float | None = None):
    """Generalized force and moment (offline, and logged by the PLC where present),
    each on its own scale, and the thruster commands with their limit (the
    largest, when the thrusters differ; none drawn when the Run does not say it)."""
    fig, axs = plt.subplots(3, 1, figsize=(9, 7.0), sharex=True)
    s = _thin(len(ctl))
    t = ctl.t.to_numpy()[s]
    for ax, cols, unit in ((axs[0], ("tau_X", "tau_Y", "tau_Z"), "force [N]"), (axs[1], ("tau_N",), "yaw moment [N m]")):
        for c in cols:
            line, = ax.plot(t, ctl[c].to_numpy()[s], lw=0.8, label=f"{c} offline")
            if logged is not None and c in logged:
                sl = _thin(len(logged))
                ax.plot(logged.t.to_numpy()[sl], logged[c].to_numpy()[sl], lw=0.6, ls=":", color=line.get_color(),
                        label=f"{c} logged")
        ax.set_ylabel(unit)
        _legend(ax)
    thr = [c for c in ctl.columns if c.startswith("thrust_")]  # one per thruster of the vehicle, in its order
    for c in thr:
        axs[2].plot(t, ctl[c].to_numpy()[s], lw=0.7, label=f"thruster {c[len('thrust_'):]}")
    th = np.concatenate([np.abs(ctl[c].to_numpy()) for c in thr] or [[0.0]])
    peak = float(np.nanmax(th)) if np.isfinite(th).any() else 0.0
    if tau_max is None:
        axs[2].set_ylim(-max(1.25 * peak, 1.0), max(1.25 * peak, 1.0))
    elif peak >= 0.5 * tau_max:  # near the limit: show it
        for v in (tau_max, -tau_max):
            axs[2].axhline(v, color="r", lw=0.8, label=f"limit +-{tau_max:g} N" if v > 0 else None)
        axs[2].set_ylim(-1.08 * tau_max, 1.08 * tau_max)
    else:  # the thrusts' own scale; the limit is named, off the scale
        hi = max(1.25 * peak, 1.0)
        axs[2].set_ylim(-hi, hi)
        axs[2].plot([], [], color="r", lw=0.8, label=f"limit +-{tau_max:g} N\n(off scale: peak {peak:.0f} N)")
    axs[2].set_ylabel("thrust [N]")
    _legend(axs[2], ncol=1)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def compare_plot(a_est, b_est, labels=("as configured", "compared")):
    fig, axs = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True)
    s = _thin(len(a_est))
    for ax, c, lab in zip(axs, ("N_hat", "E_hat"), ("N [m]", "E [m]")):
        ax.plot(a_est.t.to_numpy()[s], a_est[c].to_numpy()[s], lw=1, label=labels[0])
        ax.plot(b_est.t.to_numpy()[s], b_est[c].to_numpy()[s], lw=1, ls="--", label=labels[1])
        ax.set_ylabel(lab)
        _legend(ax)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig
