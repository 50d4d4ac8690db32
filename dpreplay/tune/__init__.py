"""Fitting what the logs can tell: estimator noise, damping, thruster maps, controller gains."""

from dataclasses import dataclass, field

from dpreplay.text import figure as _fmt

#: closed-loop evaluations the controller search may use by default: enough for Nelder-Mead to converge
#: from the defaults (73 on the corrected model, 25 s on 2 cores; 40 stopped short)
MAX_EVALUATIONS = 200


@dataclass
class FitResult:
    """What every target returns: the config fragment, a summary for people and
    scripts, and whether the fit converged (a failed fit exits non-zero)."""

    target: str
    fragment: dict
    summary: dict
    converged: bool = True
    warnings: list = field(default_factory=list)
    figures: dict = field(default_factory=dict)  # name -> data for the fit report


def fragment_header(res, first: str) -> str:
    """The comment a fit's fragment starts with: ``first`` (what made it), then
    whether it converged and, if not, why."""
    if res.converged:
        return f"{first}\nconverged: true"
    why = res.summary.get("not_converged") or res.warnings or ["(no reason given)"]
    return (f"{first}\nconverged: false -- NOT A FIT TO USE AS IT IS; the best point found, kept for inspection:\n"
            + "\n".join(f"  {w}" for w in why))


def fit_lines(res) -> list[str]:
    """What a fit prints on the terminal, line by line (the CLI echoes them)."""
    out = []
    s = res.summary
    if res.target == "damping":
        for k, f in s["fits"].items():
            if isinstance(f, dict) and "d_q" in f:
                extra = f", R^2 {f['r2']:.4f}, RMSE {f['rmse_N']:.1f} N" if "r2" in f else ""
                out.append(f"  {k:24s} d = {f['d_q']:.1f} +- {f['d_q_std']:.1f}{extra}")
        for ax, g in s.get("thrust_gain", {}).items():
            if g.get("identifiable"):
                out.append(f"  {ax} thrust gain k = {g['k']:.3f} +- {g['k_std']:.3f} (1 = the thruster map is right)")
        if s.get("per_run"):
            out.append("  per Run (its own fit; damping scale = fitted quadratic damping per the vehicle file's; "
                       "z among the Runs, median and MAD):")
            for p in s["per_run"]:
                z = "n/a" if p["z"] is None else f"{p['z']:+.1f}"
                out.append(f"    Run {p['run'] + 1}: scale {_fmt(p['damping_scale'], '.3f')} +- "
                           f"{_fmt(p['damping_scale_std'], '.3f')}, robust z {z}"
                           + ("  DISAGREES" if p["disagrees"] else ""))
    elif res.target == "thruster":
        fit = s["fits"].get("positive") or s["fits"]["negative"]
        out.append(f"  fitted F = {fit['k']:.4f} (|f| - {fit['f0']:.2f})^2: RMSE {s['fitted_map']['rmse_N']:.1f} N, "
                   f"max {s['fitted_map']['max_abs_error_N']:.1f} N on {s['points']} points")
        out.append(f"  thesis sine map (3.29):  RMSE {s['sine_map']['rmse_N']:.1f} N, max {s['sine_map']['max_abs_error_N']:.1f} N")
    elif res.target == "ekf":
        for f in ("horizontal", "vertical"):
            for k, p in s[f]["params"].items():
                if p.get("bound_only"):
                    out.append(f"  {f:10s} {k:16s} {p['value']:.3g} (flat: the data say only that it is this small or smaller)")
                    continue
                sd = f"x/ {10 ** p['log10_std']:.2f}" if p["log10_std"] is not None and p["log10_std"] < 3 else "flat"
                out.append(f"  {f:10s} {k:16s} {p['value']:.3g} ({sd}){'' if p['identifiable'] else '  NOT IDENTIFIABLE'}")
        for k in s["nis_before"]:
            b, a = s["nis_before"][k], s["nis_after"].get(k, {})
            out.append(f"  NIS {k:12s} mean/dof {b['nis_mean'] / b['dof']:.2f} -> {a.get('nis_mean', float('nan')) / b['dof']:.2f}, "
                       f"outside 95%: {100 * b['nis_outside_share']:.1f}% -> {100 * a.get('nis_outside_share', float('nan')):.1f}%")
        if "holdout" in s:
            h = s["holdout"]
            out.append(f"  held-out Runs: NLL/update {h['nll_per_update_before']:.3f} -> {h['nll_per_update_after']:.3f}")
    elif res.target == "controller":
        b, a = s["before"], s["after"]
        out.append(f"  Lambda {s['lambda_before']} -> {s['lambda_after']}")
        if "source" in s:
            out.append(f"  flown on {s['source']}, {s['dives']} dive(s)")
        for k in ("position_rms_m", "heading_rms_deg", "disturbance_recovery_s", "effort", "saturation_share", "cost"):
            if k in b:
                out.append(f"  {k:24s} {b[k]:.4g} -> {a[k]:.4g}")
    for w in res.warnings:
        out.append(f"  warning: {w}")
    return out
