"""Test plans: the ch. 8 programme (or a user's plan file) as data, and as the
document a team takes to sea (HTML or Markdown)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources

from dpreplay.errors import ConfigError
from dpreplay.metrics import METRICS
from dpreplay.report.html import esc, md_code, md_text, page, trace_table
from dpreplay.verdict import LEVELS


@dataclass(frozen=True)
class Criterion:
    metric: str
    limit: object
    warn: object = None
    comparator: str = "<="
    window_s: float | None = None
    description: str = ""


@dataclass(frozen=True)
class Test:
    id: str
    name: str
    purpose: str = ""
    setup: str = ""
    procedure: tuple = ()
    log: tuple = ()
    criteria: tuple = ()
    scenario: str | None = None


@dataclass(frozen=True)
class Plan:
    title: str
    tests: tuple
    site: str = ""
    notes: str = ""
    source: str = field(default="", compare=False)

    def find(self, key: str | None) -> Test | None:
        """The test a Run is, by id, scenario or thesis name."""
        if not key:
            return None
        k = str(key).strip().lower()
        for t in self.tests:
            if k in (t.id.lower(), t.name.lower(), (t.scenario or "").lower()):
                return t
        return None


_TEST_KEYS = {"id", "name", "purpose", "setup", "procedure", "log", "criteria", "scenario"}
_CRIT_KEYS = {"metric", "limit", "warn", "comparator", "window_s", "description"}


def plan_from_dict(d: dict, where: str) -> Plan:
    for k in d:
        if k not in ("plan", "test"):
            raise ConfigError("unknown key (allowed: plan, test)", where, k)
    head = d.get("plan", {})
    tests = []
    for i, t in enumerate(d.get("test", [])):
        bad = set(t) - _TEST_KEYS
        if bad:
            raise ConfigError(f"unknown key (allowed: {', '.join(sorted(_TEST_KEYS))})", where, f"test[{i}].{sorted(bad)[0]}")
        if "id" not in t or "name" not in t:
            raise ConfigError("every test needs an id and a name", where, f"test[{i}]")
        crits = []
        for j, c in enumerate(t.get("criteria", [])):
            bad = set(c) - _CRIT_KEYS
            if bad or "metric" not in c or "limit" not in c:
                raise ConfigError("a criterion needs metric and limit (and may have warn, comparator, window_s, "
                                  "description)", where, f"test[{i}].criteria[{j}]")
            if c["metric"] not in METRICS:
                raise ConfigError(f"unknown metric {c['metric']!r} (known: {', '.join(sorted(METRICS))})", where,
                                  f"test[{i}].criteria[{j}].metric")
            if c.get("comparator", "<=") not in ("<=", ">="):
                raise ConfigError("comparator must be <= or >=", where, f"test[{i}].criteria[{j}].comparator")
            if isinstance(c["limit"], str) and c["limit"] not in LEVELS:
                raise ConfigError(f"a level limit must be one of {', '.join(LEVELS)}", where, f"test[{i}].criteria[{j}].limit")
            crits.append(Criterion(c["metric"], c["limit"], c.get("warn"), c.get("comparator", "<="), c.get("window_s"),
                                   c.get("description", "")))
        tests.append(Test(t["id"], t["name"], t.get("purpose", ""), t.get("setup", ""), tuple(t.get("procedure", [])),
                          tuple(t.get("log", [])), tuple(crits), t.get("scenario")))
    return Plan(head.get("title", "test plan"), tuple(tests), head.get("site", ""), head.get("notes", ""), where)


def default_plan() -> Plan:
    text = resources.files("dpreplay.data").joinpath("plans", "ch8.toml").read_text()
    return plan_from_dict(tomllib.loads(text), "<built-in ch. 8 plan>")


def _crit_text(c: Criterion) -> str:
    w = f" (warn {c.comparator} {c.warn})" if c.warn is not None else ""
    win = f", over the last {c.window_s:g} s" if c.window_s else ""
    return f"{c.metric} {c.comparator} {c.limit}{w}{win}" + (f": {c.description}" if c.description else "")


def plan_html(plan: Plan, trace=()) -> str:
    """``trace``: the traceability rows (``provenance``) printed first."""
    body = [trace_table(trace) if trace else "", f"<p>{esc(plan.site)}</p>" if plan.site else "", f"<p>{esc(plan.notes)}</p>" if plan.notes else ""]
    body.append("<h2>Order of tests</h2><ol>" + "".join(f"<li>{esc(t.name)} (<code>{esc(t.id)}</code>)</li>" for t in plan.tests) + "</ol>")
    for n, t in enumerate(plan.tests, 1):
        body.append(f"<h2>{n}. {esc(t.name)} <small>(<code>{esc(t.id)}</code>)</small></h2>")
        body.append(f"<p><b>Purpose.</b> {esc(t.purpose)}</p><p><b>Set-up.</b> {esc(t.setup)}</p>")
        body.append("<p><b>Procedure</b></p><ul>" + "".join(f"<li>&#9744; {esc(s)}</li>" for s in t.procedure) + "</ul>")
        body.append("<p><b>Log</b> (dpreplay signal names): " + ", ".join(f"<code>{esc(s)}</code>" for s in t.log) + "</p>")
        body.append("<p><b>Acceptance</b></p><ul>" + "".join(f"<li>{esc(_crit_text(c))}</li>" for c in t.criteria) + "</ul>")
        if t.scenario:
            body.append(f"<p>Rehearse ashore: <code>dpreplay simulate {esc(t.scenario)} -o {esc(t.id)}.log --run {esc(t.id)}.mcap</code></p>")
        body.append("<p><b>Notes, time, run file:</b></p><div class=\"note\"></div>")
    return page(plan.title, [b for b in body if b])


def plan_markdown(plan: Plan, trace=()) -> str:
    t_, c_ = md_text, md_code
    out = [f"# {t_(plan.title)}", ""]
    if trace:
        out += [f"- {t_(k)}: {t_(v)}" for k, v in trace] + [""]
    if plan.site:
        out += [t_(plan.site), ""]
    if plan.notes:
        out += [t_(plan.notes), ""]
    for n, t in enumerate(plan.tests, 1):
        out += [f"## {n}. {t_(t.name)} ({c_(t.id)})", "", f"**Purpose.** {t_(t.purpose)}", "",
                f"**Set-up.** {t_(t.setup)}", "", "**Procedure**", ""]
        out += [f"- [ ] {t_(s)}" for s in t.procedure]
        out += ["", "**Log:** " + ", ".join(c_(s) for s in t.log), "", "**Acceptance**", ""]
        out += [f"- {t_(_crit_text(c))}" for c in t.criteria]
        out += ["", "**Notes, time, run file:**", "", "_" * 40, ""]
    return "\n".join(out) + "\n"
