"""Results reports: per Run, the metrics of its test against the plan's limits,
the generic station-keeping and estimator metrics, the figures, an overall
verdict; as one self-contained HTML file and a JSON summary."""

from __future__ import annotations

import numpy as np

from dpreplay.report import figures as F
from dpreplay.report.html import esc, fig_tag, page, table
from dpreplay.report.metrics import level, run_metrics, worst

GENERIC = ("sk_r50_m", "sk_r95_m", "sk_max_m", "heading_error_rms_deg", "depth_error_rms_m", "drift_rate_m_per_min",
           "mode_share_dp", "mode_share_auto_attitude_depth", "dvl_availability", "dvl_longest_outage_s",
           "saturation_share", "allocation_residual_rms_N", "estimator_level")


def _round(v):
    if isinstance(v, float):
        return float(f"{v:.6g}") if np.isfinite(v) else None
    return v


def test_of(run, plan, override: str | None = None):
    """The plan test a Run is: the command line, else the Run's metadata."""
    for key in (override, run.meta.get("simulation", {}).get("scenario"), run.meta.get("rig", {}).get("test"),
                run.meta.get("simulation", {}).get("test"), run.meta.get("test")):
        t = plan.find(key)
        if t is not None:
            return t
    return None


def evaluate_run(run, plan, name: str, override: str | None = None) -> dict:
    test = test_of(run, plan, override)
    windows = {c.metric: c.window_s for c in (test.criteria if test else ()) if c.window_s}
    m = run_metrics(run, windows)
    crit = []
    for c in (test.criteria if test else ()):
        v = m.get(c.metric)
        crit.append({"metric": c.metric, "value": _round(v), "limit": c.limit, "warn": c.warn, "comparator": c.comparator,
                     "window_s": c.window_s, "level": level(v, c.limit, c.warn, c.comparator), "description": c.description})
    verdict = worst([c["level"] for c in crit]) if crit else "n/a"
    if crit and any(c["level"] == "n/a" for c in crit):
        verdict = worst([verdict, "warn"])  # a criterion that could not be computed is not a pass
    return {"file": name, "test": test.id if test else None, "test_name": test.name if test else None,
            "verdict": verdict, "criteria": crit, "metrics": {k: _round(v) for k, v in sorted(m.items())}}


def summary(runs: list, names: list, plan, override: str | None = None) -> dict:
    res = [evaluate_run(r, plan, n, override) for r, n in zip(runs, names)]
    return {"plan": plan.title, "overall": worst([r["verdict"] for r in res]), "runs": res}


def _run_section(run, ev, compare=None, truth=None) -> list[str]:
    est, ctl = run.streams.get("estimates"), run.streams.get("control")
    nav = run.streams.get(run.primary)
    out = [f"<h2>{esc(ev['file'])}: {esc(ev['test_name'] or 'no test in the plan')} "
           f"<span class=\"{esc(ev['verdict'])}\">[{esc(ev['verdict'])}]</span></h2>"]
    if run.meta.get("replay", {}).get("control", {}).get("counterfactual"):
        out.append("<p class=\"warn\"><b>Counterfactual control.</b> The log has no DP information (no PLC "
                   "trace with the mode or pilot inputs): the forces and thruster commands shown are what the DP "
                   "controller would have commanded holding station where the log starts, not what the vehicle did. "
                   "No station-keeping figure is computed from them.</p>")
    if ev["criteria"]:
        out.append(table([(c["metric"], c["value"], f"{c['comparator']} {c['limit']}", c["warn"], c["level"], c["description"])
                          for c in ev["criteria"]], ["criterion", "value", "limit", "warn", "level", "what"], level_col=4))
    gen = [(k, ev["metrics"][k]) for k in GENERIC if k in ev["metrics"]]
    if gen:
        out.append("<p><b>Generic metrics</b></p>" + table(gen, ["metric", "value"]))
    if est is None:
        return out
    out.append(fig_tag(F.ne_plot(est, ctl, truth), "North-East track, setpoint and the 0.2 m circle"))
    out.append(fig_tag(F.estimates_plot(est, nav), "estimates with +-2 sigma bands and raw measurements"))
    if "innovations" in run.streams:
        out.append(fig_tag(F.innovations_plot(run.streams["innovations"]), "innovations with +-2 sqrt(S) and NIS with its chi-square bounds"))
    if "dvl_lock" in run.streams:
        out.append(fig_tag(F.timelines_plot(run.streams["dvl_lock"], ctl), "DVL logic and control mode"))
    if ctl is not None:
        logged = run.streams.get("plc")
        out.append(fig_tag(F.forces_plot(ctl, logged), "generalized force (offline and, dotted, as the PLC logged it) and thruster commands with the 1900 N limit"))
    if compare is not None:
        out.append(fig_tag(F.compare_plot(est, compare.streams["estimates"]), "the same log replayed with the compared parameter set"))
    return out


def results_html(runs, names, plan, summ: dict, capability=None, compares=None, truths=None) -> str:
    body = [f"<p>Plan: {esc(plan.title)}. Overall verdict: <span class=\"{esc(summ['overall'])}\"><b>{esc(summ['overall'])}</b></span></p>"]
    body.append(table([(r["file"], r["test"] or "-", r["verdict"]) for r in summ["runs"]], ["run", "test", "verdict"], level_col=2))
    for i, (run, ev) in enumerate(zip(runs, summ["runs"])):
        body += _run_section(run, ev, (compares or [None] * len(runs))[i], (truths or [None] * len(runs))[i])
    if capability is not None:
        body.append("<h2>DP capability</h2>" + fig_tag(F.capability_polar(capability), "largest current the thrusters can hold against (app. E)"))
    return page(f"dpreplay results: {plan.title}", body)
