"""The output layer of the commands: --json answers and the text views of the
library's summaries."""

from __future__ import annotations

import click

from dpreplay.estimators.diagnostics import LIMITS
from dpreplay.io.files import atomic_output
from dpreplay.report.pdf import browser, no_browser, write_pdf
from dpreplay.text import dumps, figure as _fmt
from dpreplay.tune import fit_lines


def emit_json(as_json: str | None, obj, **kw) -> bool:
    """Give the JSON answer where --json says; True when it replaced the text."""
    if as_json is None:
        return False
    text = dumps(obj, **kw)
    if as_json == "-":
        click.echo(text)
        return True

    with atomic_output(as_json) as fh:
        fh.write((text + "\n").encode())
    return False


def print_counts(s: dict) -> None:
    click.echo(f"lines: {s['lines_total']} read, {s['lines_accepted']} accepted, {s['lines_rejected']} rejected")
    for reason, n in s["rejected_by_reason"].items():
        click.echo(f"  {n:>8}  {reason}")
    for src in s.get("sources", []):
        if src.get("embedded_pd0"):
            e = src["embedded_pd0"]
            click.echo(f"{src['path']}: a TOGSNAV capture with {e['ensembles']} PD0 ensembles ({e['bytes']} bytes) "
                       "inside: their bytes are rejected as undecodable_bytes, the text around them is read as usual")
    ts = s.get("time_stamps") or {}
    if ts.get("rejected"):
        why = ", ".join(f"{n} {k}" for k, n in ts["rejected_by_detail"].items())
        click.echo(f"time stamps: {ts['rejected']} rejected (bad_timestamp: {why}); their lines are kept, timed from their neighbours")
    for c in ts.get("clock_steps", []):
        click.echo(f"clock step: {c['source']} line {c['line']}, the logger clock jumped {c['jump_s']:+.3f} s; "
                   "later samples continue one period on (a discontinuity, not a gap)")


def print_pd0(src: dict) -> None:
    """A PD0 source in ``info``: its frames (what the instrument had applied, what dpreplay applied),
    screening counts, sound speed, heading and constant attitude channels."""
    frames = src.get("frames")
    if frames:
        for name, f in frames.items():
            inst = "; ".join(f["instrument_applied"]) or "nothing (raw beam velocities)"
            click.echo(f"    {f['ensembles']} ensembles in {name} coordinates")
            click.echo(f"      the instrument had applied: {inst}")
            click.echo(f"      dpreplay applied: {'; '.join(f['dpreplay_applied'])}")
    else:  # a Run written before frames were recorded
        for cs, n in (src.get("coordinates") or {}).items():
            click.echo(f"    {n} ensembles in {cs} coordinates: {src['coordinate_handling'][cs]}")
    click.echo(f"    {src.get('three_beam_solutions', 0)} 3-beam solutions, {src.get('waves_packets', 0)} waves packets")
    sc = src.get("screening")
    if sc:
        th = sc["thresholds"]
        if not th.get("enabled"):
            click.echo("    screening: off ([dvl.screening] enabled = false)")
        else:
            lim = ", ".join(f"{k} {v:g}" for k, v in th.items() if k not in ("enabled", "instrument") and v is not None)
            own = ", ".join(f"{k} {v:g}" for k, v in (th.get("instrument") or {}).items() if v is not None)
            click.echo(f"    screening by dpreplay: {lim or 'none'}; the instrument's own (already applied): {own or 'not recorded'}")
        for kind in ("bottom_track", "water_track"):
            got = sc.get(kind) or {}
            click.echo(f"      {kind.replace('_', ' ')}: " + (", ".join(f"{n} {k}" for k, n in got.items()) or "none rejected"))
    ss = src.get("sound_speed")
    if ss and ss.get("instrument"):
        how = ss.get("corrected_by") or ss.get("not_corrected") or "no correction needed"
        fac = f", factor {ss['factor_min']:.4f}..{ss['factor_max']:.4f}" if ss.get("corrected_ensembles") else ""
        click.echo(f"    sound speed: the instrument's {ss['instrument']}; {ss['corrected_ensembles']} ensembles corrected "
                   f"({how}){fac}")
    hd = src.get("heading")
    if hd and (any(hd["heading_bias_eb_deg"]) or hd["declination_added_deg"]):
        click.echo(f"    heading: EB {hd['heading_bias_eb_deg']} deg already in the instrument's heading; "
                   f"{hd['declination_added_deg']:g} deg declination added by the rig")
    for name, c in (src.get("attitude_constant") or {}).items():
        click.echo(f"    {name} is constant at {c['value_deg']:g} deg over all {c['ensembles']} ensembles ({c['source']}): "
                   "no sensor is reporting it")
    for name, h in (src.get("attitude_held") or {}).items():
        click.echo(f"    {name} repeats one value in {h['ensembles']} ensembles (longest: {h['longest_ensembles']} from row "
                   f"{h['longest_first_row']}, at {h['value_deg']:g} deg; {h['source']}): hung, or pinned at its sensor's range")


def model_line(d: dict) -> str:
    """What ran: the horizontal process model and why, the DVL's ping interval and the lock limits."""
    m = d.get("horizontal_model", "kinetic")
    why = {"kinetic": "6.3 with the commanded force from the Run",
           "inertial": "no commanded force in the Run: velocity over ground driven by the accelerometers, their bias "
           "estimated",
           "kinematic": "no commanded force nor accelerometers fast enough in the Run: velocity over ground a "
           "random walk, no bias"}[m]
    ping = d.get("dvl_ping_s")
    lim = d.get("lock_limits_s") or {}
    tail = (f"; DVL ping {ping:.2f} s, lock after {lim.get('uptime_s', 0):g} s, dropout {lim.get('max_dropout_s', 0):g} s"
            if ping else "; no DVL ping found")
    acc = d.get("accelerometers") or {}
    if acc:
        noise = f"{acc['noise_m_s2']:.3f} m/s^2 of noise" if acc.get("noise_m_s2") is not None else "noise not found"
        tail += f"; accelerometers every {acc['interval_s']:.2f} s, {noise}, q_v {acc['q_v']:.1e} (m/s)^2/s"
    vd = d.get("velocity_density") or {}
    if vd:
        matched = (f"matched to bottom track {vd['matched']:.1e} over {vd['updates']} updates"
                   if vd.get("matched") is not None else "not matched")
        tail += f"; velocity density {vd['configured']:.1e} (m/s)^2/s configured, {matched}"
    return f"model        {m} ({why}; --set estimators.horizontal.model=kinetic|inertial|kinematic){tail}"


def print_diagnostics(d: dict) -> None:
    """Every figure with its level and the band that gives it (estimators/diagnostics.py, LIMITS)."""

    def row(what, value, lv, name, unit="", scale=1.0, limits=None):
        p, w = limits or LIMITS[name][:2]
        click.echo(f"    {what:22s} {value:>9s}  {lv:4s}  (pass <= {scale * p:g}{unit}, warn <= {scale * w:g}{unit})")

    for k in ("bottom_track", "water_track", "depth", "altitude"):
        m = d.get(k, {})
        if not m.get("updates"):
            click.echo(f"  {k:12s} no updates")
            continue
        click.echo(f"  {k:12s} {m['updates']} updates")
        row("NIS above chi2 95%", f"{_fmt(m['nis_outside_share'], '.1f', 100)}%", m["nis_outside_level"],
            "nis_outside_share", "%", 100)
        mo, mu = LIMITS["nis_mean_over"], LIMITS["nis_mean_under"]
        click.echo(f"    {'mean NIS / dof':22s} {_fmt(m.get('nis_mean_per_dof'), '.2f'):>9s}  "
                   f"{m.get('nis_mean_level', 'n/a'):4s}  (pass {1 / mu[0]:g}-{mo[0]:g}, warn {1 / mu[1]:g}-{mo[1]:g}; "
                   "below: warn, conservative)")
        row("longest gap", f"{_fmt(m['longest_gap_s'], '.1f')} s", m.get("longest_gap_level", "n/a"), "longest_gap_s", " s",
            limits=m.get("longest_gap_limits_s"))
        for n, w in m["whiteness"].items():
            row(f"whiteness {n}", f"{_fmt(w.get('whiteness_outside_share'), '.0f', 100)}%", w["whiteness_level"],
                "whiteness_outside_share", "% of lags", 100)
    dv = d.get("dvl", {})
    if dv:
        click.echo(f"  DVL logic    suitable {_fmt(dv['suitable_share'], '.1f', 100)}% of the time")
        row("dead reckoning", f"{_fmt(dv.get('dead_reckoning_share'), '.1f', 100)}%", dv["dead_reckoning_level"],
            "dead_reckoning_share", "%", 100)
        row("unsuitable", f"{_fmt(dv.get('unsuitable_share'), '.1f', 100)}%", dv["unsuitable_level"],
            "unsuitable_share", "%", 100)
    if d.get("checks"):
        click.echo("  checks       " + ", ".join(f"{k} {v} samples" for k, v in d["checks"].items()))
    if not any(d.get(k, {}).get("updates") for k in ("bottom_track", "water_track", "depth", "altitude")):
        click.echo("  nothing to estimate from: no bottom-track, water-track, depth or altitude sample was valid; "
                   "no verdict (see `dpreplay info` for what the Run holds)")
    click.echo(f"  overall      {d.get('overall', 'n/a')}")


def print_fit(res) -> None:
    for line in fit_lines(res):
        click.echo(line)


def printable(output: str) -> None:
    """Refuse a .pdf before any work when no browser can print it."""
    if output.lower().endswith(".pdf"):
        if browser() is None:
            raise click.UsageError(no_browser(output))


def write_document(output: str, html: str) -> None:
    """A report or plan as the extension says: .pdf printed by headless Chromium, else the text itself."""
    if output.lower().endswith(".pdf"):
        write_pdf(html, output)
        return
    with atomic_output(output) as fh:
        fh.write(html.encode())
