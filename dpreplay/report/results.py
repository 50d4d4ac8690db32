"""Results reports: per Run, the metrics of its test against the plan's limits,
the generic station-keeping and estimator metrics, the figures, an overall
verdict; as one self-contained HTML file and a JSON summary."""

from __future__ import annotations

import numpy as np

from dpreplay.config import run_settings
from dpreplay.control.capability import capability
from dpreplay.metrics import METRICS, run_metrics
from dpreplay.provenance import generated, of_run, applied as applied_
from dpreplay.replay import recorded_settings, replay
from dpreplay.report import figures as F
from dpreplay.report.html import esc, fig_tag, page, table, trace_table
from dpreplay.verdict import level, worst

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
    m = run_metrics(run, windows, [c.metric for c in (test.criteria if test else ())])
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


def _unit(metric) -> str:
    return METRICS.get(metric, ("", ""))[0]


def _what(metric) -> str:
    return METRICS.get(metric, ("", ""))[1]


def _run_section(run, ev, compare=None, truth=None, anchor: str = "") -> list[str]:
    est, ctl = run.streams.get("estimates"), run.streams.get("control")
    nav = run.streams.get(run.primary)
    out = [f"<h2 id=\"{esc(anchor)}\">{esc(ev['file'])}: {esc(ev['test_name'] or 'no test in the plan')} "
           f"<span class=\"{esc(ev['verdict'])}\">[{esc(ev['verdict'])}]</span></h2>"]
    out.append(trace_table(ev["trace"].items() if "trace" in ev else of_run(run)))
    if not ev["test"]:
        out.append("<p>No test of the plan is given for this Run (<code>--test</code>, or <code>test</code> in the "
                   "rig file): no verdict; the generic metrics and figures below describe it.</p>")
    if run.meta.get("replay", {}).get("control", {}).get("counterfactual"):
        out.append("<p class=\"warn\"><b>Counterfactual control.</b> The log has no DP information (no PLC "
                   "trace with the mode or pilot inputs): the forces and thruster commands shown are what the DP "
                   "controller would have commanded holding station where the log starts, not what the vehicle did. "
                   "No station-keeping figure is computed from them.</p>")
    if ev["criteria"]:
        out.append(table([(c["metric"], "n/a" if c["value"] is None else c["value"], _unit(c["metric"]),
                           f"{c['comparator']} {c['limit']}", "-" if c["warn"] is None else f"{c['comparator']} {c['warn']}",
                           c["level"], c["description"] or _what(c["metric"])) for c in ev["criteria"]],
                         ["criterion", "value", "unit", "pass", "warn", "level", "definition"], level_col=5))
    gen = [(k, "n/a" if ev["metrics"][k] is None else ev["metrics"][k], _unit(k), _what(k)) for k in GENERIC
           if k in ev["metrics"]]
    if gen:
        out.append("<p><b>Generic metrics</b> (no limit: they describe the Run)</p>"
                   + table(gen, ["metric", "value", "unit", "definition"]))
    if est is None:
        out.append("<p class=\"note-line\">No figure: the Run has no estimates (nothing the estimators could run "
                   "on; <code>dpreplay info</code> says what it holds).</p>")
        return out
    out.append(fig_tag(F.ne_plot(est, ctl, truth), F.ne_caption(ctl)))
    out.append(fig_tag(F.estimates_plot(est, nav), "estimates with +-2 sigma bands and raw measurements"))
    if "innovations" not in run.streams:
        out.append("<p class=\"note-line\">No innovation figure: the Run has no innovations stream.</p>")
    else:
        out.append(fig_tag(F.innovations_plot(run.streams["innovations"]), "innovations with +-2 sqrt(S) and NIS with its chi-square bounds"))
    if "dvl_lock" in run.streams:
        out.append(fig_tag(F.timelines_plot(run.streams["dvl_lock"], ctl), "DVL logic and control mode"))
    if ctl is None:
        out.append("<p class=\"note-line\">No force or thruster figure: the Run has no control stream (it carries no "
                   "DP information: a PLC trace with the mode or the pilot inputs, or a rig with <code>dp_vehicle = "
                   "true</code>); <code>replay --control hold</code> draws a counterfactual.</p>")
    if ctl is not None:
        logged = run.streams.get("plc")
        about = run.meta.get("replay", {}).get("control", {})
        lim = max(about.get("thruster_limits") or [about.get("tau_max") or 0.0]) or None
        out.append(fig_tag(F.forces_plot(ctl, logged, lim), "generalized force and moment (offline and, dotted, as the PLC "
                           "logged them) and thruster commands with their limits"))
    if compare is not None:
        out.append(fig_tag(F.compare_plot(est, compare.streams["estimates"]), "the same log replayed with the compared parameter set"))
    return out


CONVENTIONS = ("<p class=\"conventions\"><b>Plot conventions.</b> Time t in seconds from the Run's start; "
               "positions North, East, Down in metres in the Run's local frame (North up, East right in track "
               "plots); angles in degrees in tables, radians where a column name says so; shaded bands are +-2 "
               "standard deviations of the estimate; dotted lines are what the PLC logged; red lines are limits; "
               "innovation axes are scaled to the data after the filter's start-up (the first 10 %), so a start-up "
               "transient may leave the frame. A verdict is the worst level of the test's criteria; a criterion "
               "that cannot be computed makes it at least warn; n/a: no test, or nothing to judge.</p>")


def results_html(runs, names, plan, summ: dict, capability=None, compares=None, truths=None) -> str:
    body = [trace_table(summ["trace"].items() if "trace" in summ else generated(f"; plan {plan.title}"))]
    body += [f"<p>Plan: {esc(plan.title)}. Overall verdict: <span class=\"{esc(summ['overall'])}\"><b>{esc(summ['overall'])}</b></span></p>"]
    body.append(table([(r["file"], r["test"] or "-", r["verdict"]) for r in summ["runs"]], ["run", "test", "verdict"], level_col=2))
    anchors = [f"run-{i + 1}" for i in range(len(runs))]
    toc = [f"<li><a href=\"#{a}\">{esc(r['file'])}: {esc(r['test_name'] or 'no test')} [{esc(r['verdict'])}]</a></li>"
           for a, r in zip(anchors, summ["runs"])]
    if capability is not None:
        toc.append("<li><a href=\"#capability\">DP capability</a></li>")
    body.append("<nav><b>Contents</b><ol>" + "".join(toc) + "</ol></nav>")
    body.append(CONVENTIONS)
    for i, (run, ev) in enumerate(zip(runs, summ["runs"])):
        body += _run_section(run, ev, (compares or [None] * len(runs))[i], (truths or [None] * len(runs))[i], anchors[i])
    if capability is not None:
        body.append("<h2 id=\"capability\">DP capability</h2>" + fig_tag(F.capability_polar(capability),
                    "largest current the thrusters can hold against (app. E); " + F.CAPABILITY_ANGLES))
    return page(f"dpreplay results: {plan.title}", body)


class ResultsJob:
    """The results report as stages, each (label, step) so a progress bar can show
    them: every Run obtained (``sources``: Runs, or callables that load one) and
    replayed with ``settings`` (cfg, model, ctrl) if it was not; every Run replayed
    again with ``compare`` ((label, cfg, model, ctrl, applied)) when given; the verdicts
    against the plan; the DP capability; the figures and the page. ``run()`` does
    them all; afterwards ``summary`` and ``html`` hold the answer."""

    def __init__(self, sources: list, names: list, plan, test_id, settings: tuple, compare: tuple | None = None,
                 truths: list | None = None, applied: dict | None = None):
        cfg, model, ctrl = settings
        self.runs, self.compares, self.summary, self.html = [], [], None, None

        def get(src):
            r = src() if callable(src) else src
            rec = recorded_settings(r)
            if "estimates" in r.streams:
                self.runs.append(r)
            elif rec:  # a simulation replayed with what it flew (its vehicle, gains), not the defaults
                c, m, k = run_settings(rec)
                self.runs.append(replay(r, c, m, control=k, applied=applied_(recorded=rec)))
            else:
                self.runs.append(replay(r, cfg, model, control=ctrl, applied=applied))

        def again(i):
            self.compares.append(replay(self.runs[i], compare[1], compare[2], control=compare[3], applied=compare[4]))

        def judge():  # the verdicts, and the traceability rows the page and its JSON share
            self.summary = summary(self.runs, names, plan, test_id)
            self.summary["trace"] = dict(generated(f"; plan {plan.title}"))
            for r, ev in zip(self.runs, self.summary["runs"]):
                ev["trace"] = dict(of_run(r))

        def page_():
            cap = {"all thrusters": capability(model, 180)}
            self.html = results_html(self.runs, names, plan, self.summary, cap, self.compares or None, truths)
        self.stages = [(f"loading and replaying {n}", lambda s=s: get(s)) for n, s in zip(names, sources)]
        if compare:
            self.stages += [(f"replaying {n} with {compare[0]}", lambda i=i: again(i)) for i, n in enumerate(names)]
        self.stages += [("judging against the plan", judge), ("DP capability and figures", page_)]

    def run(self) -> tuple[dict, str]:
        for _, step in self.stages:
            step()
        return self.summary, self.html
