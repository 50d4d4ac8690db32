"""Figures. Each function takes results and returns a matplotlib Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def capability_polar(caps: dict, title: str = "DP capability"):
    """Polar plot of the largest current that can be held, one curve per case
    (name -> Capability); 0 deg = surge+, 90 deg = sway+ (clockwise, as a compass)."""
    fig = plt.figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    for name, c in caps.items():
        b = np.append(c.beta, c.beta[0])
        v = np.append(c.v_max, c.v_max[0])
        ax.plot(b, v, label=f"{name} (min {c.v_max.min():.2f} m/s)")
    ax.set_title(f"{title}\nlargest current held [m/s]", fontsize=10)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, -0.18), fontsize=8)
    fig.tight_layout()
    return fig


def save(fig, path: str) -> None:
    """Write a figure atomically (format from the extension)."""
    import os

    from dpreplay.io.files import atomic_output

    ext = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    with atomic_output(path) as fh:
        fig.savefig(fh, format=ext, dpi=110)
    plt.close(fig)


def _thin(n: int, most: int = 4000) -> slice:
    return slice(None, None, max(1, n // most))


def ne_plot(est, ctl, truth=None, radius: float = 0.2):
    """North-East track with the setpoint and the station-keeping circle."""
    fig, ax = plt.subplots(figsize=(5.2, 5.0))
    s = _thin(len(est))
    ax.plot(est.E_hat.to_numpy()[s], est.N_hat.to_numpy()[s], lw=1, label="estimate")
    if truth is not None:
        ax.plot(truth.E.to_numpy()[s], truth.N.to_numpy()[s], lw=0.8, ls=":", label="truth")
    if ctl is not None and (ctl["mode"] == 4).any():
        dp = ctl[ctl["mode"] == 4]
        n0, e0 = float(dp.N_d.iloc[-1]), float(dp.E_d.iloc[-1])
        ax.plot([e0], [n0], "k+", ms=12, label="setpoint")
        a = np.linspace(0, 2 * np.pi, 200)
        ax.plot(e0 + radius * np.sin(a), n0 + radius * np.cos(a), "k--", lw=0.8, label=f"{radius} m")
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def estimates_plot(est, nav):
    """Estimates with +-2 sigma bands next to the raw measurements."""
    fig, axs = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    s = _thin(len(est))
    t = est.t.to_numpy()[s]
    rows = (("N_hat", None, "N [m]"), ("E_hat", None, "E [m]"), ("u_s_hat", "u_bt", "u_s [m/s]"), ("D_hat", "depth", "D [m]"))
    for ax, (c, raw, lab) in zip(axs, rows):
        x, sd = est[c].to_numpy()[s], est[f"{c}_std"].to_numpy()[s]
        if raw and nav is not None and raw in nav:
            sn = _thin(len(nav))
            ax.plot(nav.t.to_numpy()[sn], nav[raw].to_numpy()[sn], ".", ms=1.5, color="0.6", label=f"raw {raw}")
        ax.plot(t, x, lw=1, label=c)
        ax.fill_between(t, x - 2 * sd, x + 2 * sd, alpha=0.25, label="+-2 sigma")
        ax.set_ylabel(lab)
        ax.legend(fontsize=7, loc="upper right")
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def innovations_plot(inn):
    from scipy.stats import chi2

    fig, axs = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    s = _thin(len(inn))
    t = inn.t.to_numpy()[s]
    for ax, c in zip(axs[:2], ("u_bt", "depth")):
        v, S = inn[f"nu_{c}"].to_numpy()[s], inn[f"S_{c}"].to_numpy()[s]
        ax.plot(t, v, ".", ms=1.5, label=f"innovation {c}")
        ax.plot(t, 2 * np.sqrt(S), "k-", lw=0.6, label="+-2 sqrt(S)")
        ax.plot(t, -2 * np.sqrt(S), "k-", lw=0.6)
        ax.legend(fontsize=7, loc="upper right")
    axs[2].semilogy(t, inn.nis_bt.to_numpy()[s], ".", ms=1.5, label="NIS bottom track (dof 2)")
    axs[2].axhline(chi2.ppf(0.95, 2), color="r", lw=0.8, label="chi-square 95 %")
    axs[2].axhline(chi2.ppf(0.025, 2), color="r", lw=0.8, ls=":")
    axs[2].legend(fontsize=7, loc="upper right")
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def timelines_plot(lock, ctl):
    from dpreplay.control.params import MODES
    from dpreplay.estimators.lock import STATE_NAMES

    fig, axs = plt.subplots(2, 1, figsize=(9, 3.6), sharex=True)
    axs[0].step(lock.t, lock.dvl_state, where="post")
    axs[0].set_yticks(range(len(STATE_NAMES)), STATE_NAMES, fontsize=7)
    axs[0].set_title("DVL logic", fontsize=9)
    if ctl is not None:
        axs[1].step(ctl.t, ctl["mode"], where="post")
    axs[1].set_yticks(range(len(MODES)), MODES, fontsize=7)
    axs[1].set_title("control mode", fontsize=9)
    axs[1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def forces_plot(ctl, logged=None, tau_max: float = 1900.0):
    """Generalized force (offline, and logged by the PLC where present) and thruster commands with limits."""
    fig, axs = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    s = _thin(len(ctl))
    t = ctl.t.to_numpy()[s]
    for c in ("tau_X", "tau_Y", "tau_Z", "tau_N"):
        axs[0].plot(t, ctl[c].to_numpy()[s], lw=0.8, label=f"{c} offline")
        if logged is not None and c in logged:
            sl = _thin(len(logged))
            axs[0].plot(logged.t.to_numpy()[sl], logged[c].to_numpy()[sl], lw=0.6, ls=":", label=f"{c} logged")
    axs[0].set_ylabel("tau [N, N m]")
    axs[0].legend(fontsize=6, ncol=4, loc="upper right")
    for i in range(1, 9):
        axs[1].plot(t, ctl[f"thrust_{i}"].to_numpy()[s], lw=0.7, label=f"{i}")
    for v in (tau_max, -tau_max):
        axs[1].axhline(v, color="r", lw=0.8)
    axs[1].set_ylabel("thrust [N]")
    axs[1].legend(fontsize=6, ncol=8, loc="upper right", title="thruster", title_fontsize=6)
    axs[1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def compare_plot(a_est, b_est, labels=("as configured", "compared")):
    fig, axs = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True)
    s = _thin(len(a_est))
    for ax, c in zip(axs, ("N_hat", "E_hat")):
        ax.plot(a_est.t.to_numpy()[s], a_est[c].to_numpy()[s], lw=1, label=labels[0])
        ax.plot(b_est.t.to_numpy()[s], b_est[c].to_numpy()[s], lw=1, ls="--", label=labels[1])
        ax.set_ylabel(c)
        ax.legend(fontsize=7)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig
