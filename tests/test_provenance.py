"""Every report traces to its dive: the UTC span, the rig's site and operator,
each input file with its sha256, the dpreplay that ingested and replayed it, the
config files and --set values applied, and when and by what the report was
written. Figures checked against the files themselves (hashlib, the log's stamps)."""

from __future__ import annotations

import datetime as dt
import hashlib
import html
import json
import re

from click.testing import CliRunner

from dpreplay import __version__
from dpreplay.cli import main


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def traces(page: str) -> list[dict]:
    """Each traceability table of a page as {label: text}."""
    out = []
    for tab in re.findall(r'<table class="trace">(.*?)</table>', page, re.S):
        out.append({html.unescape(k): html.unescape(v) for k, v in re.findall(r"<tr><th>(.*?)</th><td>(.*?)</td></tr>", tab)})
    return out


def utc(stamp: float) -> str:
    return dt.datetime.fromtimestamp(round(stamp), dt.timezone.utc).isoformat()


def test_a_results_report_names_the_dive_its_files_and_every_setting(tmp_path):
    log = tmp_path / "sk.log"
    assert cli("simulate", "station_keeping_seabed", "-o", log, "--seed", 2, "--duration", 30).exit_code == 0
    rig = tmp_path / "sk.rig.toml"
    rig.write_text(rig.read_text() + '\n[dive]\nsite = "Sirevaag <dock 3>"\noperator = "IKM Subsea"\nremarks = "tether snagged at 12:04"\n')
    run, replayed = tmp_path / "sk.mcap", tmp_path / "r.mcap"
    assert cli("ingest", log, tmp_path / "sk.plc.csv", "--rig", rig, "-o", run).exit_code == 0
    frag = tmp_path / "frag.toml"
    frag.write_text("[estimators.lock]\nuptime_s = 5\n")
    r = cli("replay", run, "-o", replayed, "--config", frag, "--set", "estimators.horizontal.model=kinematic")
    assert r.exit_code == 0, r.output
    r = cli("report", "results", replayed, "-o", tmp_path / "rep.html", "--json", tmp_path / "rep.json")
    assert r.exit_code == 0, r.output
    page, dive = traces((tmp_path / "rep.html").read_text())
    summary = json.loads((tmp_path / "rep.json").read_text())
    assert summary["trace"] == page and summary["runs"][0]["trace"] == dive  # the page and its JSON say the same
    assert page["command"].startswith("not recorded (called from Python")  # CliRunner, not the dpreplay command
    stamps = [float(line.split()[0]) for line in log.read_text().splitlines()]
    assert dive["dive (UTC)"] == f"{utc(stamps[0])} to {utc(stamps[-1])}, {stamps[-1] - stamps[0]:.0f} s"
    assert dive["site, operator"] == "Sirevaag <dock 3>, IKM Subsea"  # escaped on the page, the text as given
    assert dive["remarks"] == "tether snagged at 12:04"
    assert dive["input s1"] == f"sk.log (togsnav, {log.stat().st_size} bytes, sha256 {sha(log)})"
    assert dive["input s2"].endswith(f"sha256 {sha(tmp_path / 'sk.plc.csv')})")
    assert dive["settings applied"] == f"frag.toml (sha256 {sha(frag)[:12]}); --set estimators.horizontal.model=kinematic"
    assert dive["replay"] == "corrected, kinematic model"
    assert dive["ingested by"].startswith(f"dpreplay {__version__} (source ")
    assert dive["replayed by"] == dive["ingested by"]
    written = page["report written"]
    when = dt.datetime.fromisoformat(written.split(" by ")[0])
    assert abs((dt.datetime.now(dt.timezone.utc) - when).total_seconds()) < 3600
    assert f"by dpreplay {__version__}" in written


def test_a_run_without_a_date_or_site_says_so(tmp_path):
    from dpreplay.provenance import of_run
    from dpreplay.run import empty_run

    rows = dict(of_run(empty_run({})))
    assert rows["dive (UTC)"].startswith("start unknown")
    assert rows["site, operator"].startswith("not given, not given")
    assert rows["ingested by"].startswith("not recorded")


def test_the_plan_the_fit_and_the_fleet_reports_carry_their_inputs(tmp_path):
    plan = tmp_path / "plan.md"
    assert cli("report", "plan", "-o", plan).exit_code == 0
    text = plan.read_text()
    assert "- report written: " in text and "- plan file: the built-in ch. 8 plan" in text
    csv = "datasets/thesis/pull-test-appc.csv"
    r = cli("tune", csv, "--target", "thruster", "-o", tmp_path / "t.toml", "--report", tmp_path / "t.html",
            "--set", "vehicle.thrusters.tau_max=1500")
    assert r.exit_code == 0, r.output
    (rows,) = traces((tmp_path / "t.html").read_text())
    assert rows["input"].endswith(f"sha256 {sha(csv)})")
    assert rows["settings applied"] == "--set vehicle.thrusters.tau_max=1500"


def test_a_rig_site_that_is_not_text_is_refused_with_its_key(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text("[dive]\nsite = 3\n")
    r = cli("ingest", "datasets/real-dvl/RDI_withBT.000", "--rig", rig, "-o", tmp_path / "a.mcap")
    assert r.exit_code == 2 and "dive.site" in r.output and "rig.toml" in r.output


def test_the_command_line_is_recorded_as_typed():
    from dpreplay.provenance import command_line

    assert command_line(["/usr/bin/dpreplay", "replay", "a b.mcap", "-o", "o.mcap"]) == "dpreplay replay 'a b.mcap' -o o.mcap"
    assert command_line(["/x/dpreplay/__main__.py", "info", "r.mcap"]) == "dpreplay info r.mcap"  # python -m dpreplay
    assert command_line(["/x/pytest/__main__.py", "-q"]).startswith("not recorded")


def test_a_simulation_s_settings_go_with_its_run_into_replay_and_whatif(tmp_path):
    """simulate --set vehicle.thrusters.tau_max=40: the settings file beside the log,
    named in the rig file, recorded in the Run; replay starts from them (the
    controller saturates as the PLC trace did), and whatif takes them as the dive's own."""
    from dpreplay.io.mcapio import load_run
    from dpreplay.whatif import dive_layers

    log, sim = tmp_path / "sk.log", tmp_path / "sk.mcap"
    r = cli("simulate", "station_keeping_seabed", "-o", log, "--run", sim, "--seed", 4, "--duration", 30,
            "--set", "vehicle.thrusters.tau_max=40")
    assert r.exit_code == 0, r.output
    assert "tau_max = 40" in (tmp_path / "sk.settings.toml").read_text()
    assert "sk.settings.toml" in (tmp_path / "sk.rig.toml").read_text()
    assert load_run(str(sim), raw=False).meta["simulation"]["settings"] == {"vehicle": {"thrusters": {"tau_max": 40}}}
    r = cli("replay", sim, "-o", tmp_path / "r.mcap", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["control"]["saturated_share"] > 0.9  # 40 N thrusters against the current, as flown
    out = load_run(str(tmp_path / "r.mcap"), raw=False)
    assert out.meta["replay"]["applied"]["recorded"] and dive_layers(out)["vehicle"]["thrusters"]["tau_max"] == 40
    r = cli("replay", sim, "-o", tmp_path / "r2.mcap", "--json", "--set", "vehicle.thrusters.tau_max=1500")
    assert json.loads(r.stdout)["control"]["saturated_share"] < 0.1  # --set on top of the recorded settings
