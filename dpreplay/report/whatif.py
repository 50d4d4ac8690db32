"""The ``whatif`` comparison report: the dive as flown, flown again with its own
settings (does the recovered forcing explain it?) and with the candidate, side by
side on the plan's criteria, with the spread over noise draws."""

from __future__ import annotations

import numpy as np

from dpreplay.control.params import DP
from dpreplay.metrics import METRICS
from dpreplay.report.figures import plt, _legend
from dpreplay.report.html import esc, fig_tag, page, table, trace_table

_UNITS_SHOWN = {"m": ("m", 1.0), "deg": ("deg", 1.0), "-": ("%", 100.0)}


def _cell(x, scale: float) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{scale * x:.3g}"


def _spread(s: dict, scale: float) -> str:
    if not s.get("draws"):
        return "n/a"
    if s["draws"] == 1:
        return _cell(s["median"], scale)
    return f"{_cell(s['median'], scale)} ({_cell(s['min'], scale)} to {_cell(s['max'], scale)})"


def _change(own, cand) -> str:
    if own is None or cand is None or not np.isfinite(own) or not np.isfinite(cand):
        return "n/a"
    if own == 0:
        return "same" if cand == 0 else "from 0"
    return f"{100 * (cand - own) / own:+.0f} %"


def criteria_rows(summary: dict) -> list:
    rows = []
    for k, v in summary["criteria"].items():
        unit, definition = METRICS.get(k, ("", k))
        shown, scale = _UNITS_SHOWN.get(unit, (unit, 1.0))
        rows.append((f"{k} [{shown}]", definition, _cell(v["flown"], scale), _spread(v["own"], scale),
                     _spread(v["candidate"], scale), _change(v["own"]["median"], v["candidate"]["median"])))
    return rows


def footprint_plot(cases: dict):
    """Horizontal error from the setpoint in DP, one cloud per case (name -> Run)."""
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    for name, run in cases.items():
        est, ctl = run.streams.get("estimates"), run.streams.get("control")
        if est is None or ctl is None:
            continue
        dp = ctl["mode"].to_numpy() == DP
        dN = (est.N_hat - ctl.N_d).to_numpy()[dp]
        dE = (est.E_hat - ctl.E_d).to_numpy()[dp]
        ax.plot(dE, dN, ".", ms=1.5, alpha=0.6, label=name)
    ax.plot([0], [0], "k+", ms=12)
    ax.set_xlabel("East error [m]")
    ax.set_ylabel("North error [m]")
    ax.set_aspect("equal", adjustable="datalim")
    _legend(ax, markerscale=6)
    fig.tight_layout()
    return fig


def errors_plot(cases: dict):
    """Horizontal distance from the setpoint and heading error over time, per case."""
    fig, axs = plt.subplots(2, 1, figsize=(9, 5.2), sharex=True)
    for name, run in cases.items():
        est, ctl, nav = run.streams.get("estimates"), run.streams.get("control"), run.streams.get(run.primary)
        if est is None or ctl is None:
            continue
        t = est.t.to_numpy()
        dp = ctl["mode"].to_numpy() == DP
        r = np.where(dp, np.hypot((est.N_hat - ctl.N_d).to_numpy(), (est.E_hat - ctl.E_d).to_numpy()), np.nan)
        axs[0].plot(t, r, lw=0.8, label=name)
        if nav is not None and len(nav) == len(ctl):
            he = np.degrees(np.angle(np.exp(1j * (nav.psi.to_numpy() - ctl.psi_d.to_numpy()))))
            axs[1].plot(t, np.where(dp, he, np.nan), lw=0.8, label=name)
    axs[0].set_ylabel("distance from\nsetpoint [m]")
    axs[1].set_ylabel("heading error [deg]")
    axs[1].set_xlabel("t [s]")
    for ax in axs:
        _legend(ax)
    fig.tight_layout()
    return fig


def forcing_plot(table):
    """The recovered forcing: external forces and moments (body) and the current."""
    fig, axs = plt.subplots(3, 1, figsize=(9, 6.4), sharex=True)
    t = table.t.to_numpy()
    for c in ("ext_X", "ext_Y", "ext_Z"):
        axs[0].plot(t, table[c].to_numpy(), lw=0.8, label=c.replace("ext_", "tau_ext,"))
    axs[0].set_ylabel("force [N]")
    for c in ("ext_K", "ext_M", "ext_N"):
        axs[1].plot(t, table[c].to_numpy(), lw=0.8, label=c.replace("ext_", "tau_ext,"))
    axs[1].set_ylabel("moment [N m]")
    for c in ("N_c", "E_c"):
        x, sd = table[c].to_numpy(), table[f"{c}_std"].to_numpy()
        axs[2].plot(t, x, lw=0.8, label=c)
        axs[2].fill_between(t, x - 2 * sd, x + 2 * sd, alpha=0.2)
    axs[2].set_ylabel("current [m/s]")
    axs[2].set_xlabel("t [s]")
    for ax in axs:
        _legend(ax)
    fig.tight_layout()
    return fig


def consistency_text(v: dict) -> str:
    """One consistency figure: a relative error in %, or a share's absolute difference."""
    if "difference" in v:
        return f"{v['difference']:.3f} apart (share)"
    return _cell(v["relative_error"], 100) + " %" if v["relative_error"] is not None else "n/a"


def whatif_html(summary: dict, dive, own, cand, forcing_table, title: str, trace=()) -> str:
    """The self-contained comparison page; ``trace``: the traceability rows
    (``provenance``) printed first."""
    con = summary["consistency"]
    changed = {**summary.get("changed", {}), **summary.get("changed_estimators", {}), **summary.get("changed_vehicle", {})}
    body = [trace_table(trace)] if trace else []
    body += [
        "<p>The dive flown again in closed-loop simulation: the plant driven by the disturbance the dive's estimators "
        "recovered (smoothed bias forces and current, the moments from the measured rates), with the pilot inputs "
        "and modes the dive had and sensor noise of the dive's own size. <b>Own settings</b> is the check that plant "
        "and forcing explain the dive; <b>candidate</b> is the what-if. Every figure of the two simulated columns is "
        f"the median over {summary['draws']} noise draw(s), with the range in brackets.</p>",
        "<h2>Does the plant explain the dive?</h2>",
        table([(k, consistency_text(v), v["level"]) for k, v in con.items() if isinstance(v, dict)],
              ["criterion", "own settings against the dive", "level"], level_col=2),
        f"<p>Overall: <span class=\"{esc(con['level'])}\">{esc(con['level'])}</span> (footprint, heading and depth: "
        "pass within 10 %, warn within 25 %; the shares of samples saturated and of the thrust limits used: pass "
        "within 0.05, warn within 0.15). A fail means the candidate's figures are not to be trusted either: the plant "
        "model (damping, thruster map) or the recovered disturbance is off; fit them with <code>dpreplay tune</code> "
        "and give the fragments with <code>--plant</code>.</p>",
        "<h2>Criteria</h2>",
        table(criteria_rows(summary), ["criterion", "definition", "as flown", "own settings", "candidate",
                                       "candidate vs own"]),
        "<h2>What the candidate changes</h2>",
        table([(k, str(a), str(b)) for k, (a, b) in changed.items()], ["setting", "dive", "candidate"])
        if changed else "<p>Nothing: the candidate is the dive's own settings.</p>",
        f"<p>Failed thrusters: {esc(', '.join(map(str, summary['failed'])) or 'none')}. Plant: "
        f"{esc(summary['plant']['vehicle'])} from {esc(summary['plant']['from'])}; the thrusters "
        f"{esc(summary['plant']['thrusters'])}.</p>",
        "<h2>Footprint and errors</h2>",
        fig_tag(footprint_plot({"as flown": dive, "own settings": own, "candidate": cand}),
                "Horizontal error from the setpoint in DP (estimates), draw 0 of each simulation."),
        fig_tag(errors_plot({"as flown": dive, "own settings": own, "candidate": cand}),
                "Distance from the setpoint and heading error in DP over time."),
        "<h2>The recovered forcing</h2>",
        fig_tag(forcing_plot(forcing_table), "External force and moment in body axes and the current (NED, "
                "+-2 sigma of the smoother) that drive every simulation."),
        "<h2>Sensor noise of the simulations</h2>",
        table([(k, f"{v['std']:.3g}", v["from"]) for k, v in summary["noise"].items()],
              ["measurement", "std (SI)", "from"]),
        f"<p>Seed {summary['seed']}; the same seed gives the same draws.</p>",
    ]
    return page(title, body)
