"""The fit report of ``dpreplay tune --report``: what was fitted, how well, and
the figures that show it."""

from __future__ import annotations

import numpy as np

from dpreplay.report.figures import plt
from dpreplay.report.html import esc, fig_tag, flat, page, table, trace_table
from dpreplay.tune.thruster import sine_thrust, square_map


def _damping_figs(summary) -> list[str]:
    out = []
    for name, f in summary.get("fits", {}).items():
        if not isinstance(f, dict) or "u" not in f:
            continue
        u, F, res = np.array(f["u"]), np.array(f["F"]), np.array(f["residual_N"])
        fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.2))
        uu = np.linspace(0, u.max() * 1.05, 100)
        a.plot(u, F, "o", label="tow tank")
        lin = f" + {f['d_l']:.1f} N s/m u" if f.get("d_l") else ""
        a.plot(uu, f["d_q"] * uu ** 2 + f.get("d_l", 0.0) * uu, "-",
               label=f"fit {f['d_q']:.1f} N s²/m² |u|u{lin}")
        a.set_xlabel("speed [m/s]")
        a.set_ylabel("drag [N]")
        a.legend()
        b.axhline(0, color="k", lw=0.5)
        b.plot(u, res, "o")
        b.set_xlabel("speed [m/s]")
        b.set_ylabel("residual [N]")
        fig.tight_layout()
        out.append(fig_tag(fig, f"{name}: fit and residuals (R^2 {f['r2']:.4f}, RMSE {f['rmse_N']:.1f} N)"))
    return out


def _thruster_figs(summary) -> list[str]:
    if "f" not in summary:
        return []

    f, F = np.array(summary["f"]), np.array(summary["F"])
    fit = summary["fits"].get("positive") or summary["fits"]["negative"]
    ff = np.linspace(0, max(np.abs(f).max(), 83), 200)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(np.abs(f), np.abs(F), "o", label="pull test")
    ax.plot(ff, square_map(ff, fit["k"], fit["f0"]), label=f"fit k(|f|-f0)^2, RMSE {summary['fitted_map']['rmse_N']:.0f} N")
    ax.plot(ff, sine_thrust(ff), "--", label=f"thesis sine (3.29), RMSE {summary['sine_map']['rmse_N']:.0f} N")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("thrust [N]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return [fig_tag(fig, "thrust against frequency: the fitted map and the thesis' sine map on the same points")]


def _ekf_figs(summary) -> list[str]:
    b, a = summary.get("nis_before", {}), summary.get("nis_after", {})
    names = [k for k in b if k in a]
    if not names:
        return []
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    x = np.arange(len(names))
    ax.bar(x - 0.2, [b[k]["nis_mean"] / b[k]["dof"] for k in names], 0.4, label="before")
    ax.bar(x + 0.2, [a[k]["nis_mean"] / a[k]["dof"] for k in names], 0.4, label="after")
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xticks(x, names)
    ax.set_ylabel("mean NIS / dof (1 = consistent)")
    ax.legend()
    fig.tight_layout()
    return [fig_tag(fig, "normalised innovation squared per measurement, before and after the fit")]


def _controller_figs(summary) -> list[str]:
    b, a = summary["before"]["disturbance_response"], summary["after"]["disturbance_response"]
    if not b:
        return []
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for lab, d in (("before", b), ("after", a)):
        ax.plot(d["t"], np.hypot(d["north_error_m"], d["east_error_m"]), label=lab)
    ax.axhline(0.2, color="k", ls="--", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("horizontal error [m]")
    ax.legend()
    fig.tight_layout()
    return [fig_tag(fig, "forced-disturbance response (tether pull 60-90 s) before and after tuning; 0.2 m dashed")]


FIGS = {"damping": _damping_figs, "thruster": _thruster_figs, "ekf": _ekf_figs, "controller": _controller_figs}


def fit_report(result, inputs: list[str], trace=()) -> str:
    """``trace``: the traceability rows (``provenance``) printed first."""
    body = [trace_table(trace)] if trace else []
    body += [f"<p>Target <code>{esc(result.target)}</code>, inputs: {esc(', '.join(inputs))}. "
            f"Converged: <b>{esc(result.converged)}</b>.</p>"]
    if result.warnings:
        body.append("<h2>Warnings</h2><ul>" + "".join(f"<li>{esc(w)}</li>" for w in result.warnings) + "</ul>")
    body.append("<h2>Figures</h2>")
    body += FIGS[result.target](result.summary)
    body.append("<h2>Summary</h2>")
    body.append(table(flat({k: v for k, v in result.summary.items() if k not in ("f", "F", "predicted_N")}), ["figure", "value"]))
    return page(f"dpreplay tune --target {result.target}", body)
