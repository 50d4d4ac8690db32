import json
import os

import pandas as pd
from click.testing import CliRunner

from conftest import DATA, FIG41, REAL_DVL
from dpreplay.cli import main


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_ingest_info_export(tmp_path):
    out = tmp_path / "dive.mcap"
    r = run("ingest", FIG41, os.path.join(REAL_DVL, "RDI_withBT.000"), "-o", out, "--rig", os.path.join(DATA, "thesis", "rig-sirevaag.toml"))
    assert r.exit_code == 0, r.output
    r = run("info", out, "--json")
    s = json.loads(r.output)
    assert s["lines_total"] == 13 + 1722
    assert s["lines_accepted"] == 5 + 1721
    assert s["lines_rejected"] == 9 == sum(s["rejected_by_reason"].values())
    assert s["rejected_by_reason"] == {"damaged_header": 8, "truncated_ensemble": 1}
    assert s["streams"]["pd0"]["bottom_lock"]["share"] > 0.4
    csv = tmp_path / "x.csv"
    assert run("export", out, "-o", csv, "--columns", "psi,depth,u_bt").exit_code == 0
    df = pd.read_csv(csv)
    assert list(df.columns) == ["t", "time", "psi", "depth", "u_bt"]
    pq = tmp_path / "x.parquet"
    assert run("export", out, "-o", pq).exit_code == 0
    assert "psi@pd0" in pd.read_parquet(pq).columns
    assert "stream togsnav" in run("info", out).output


def test_wrong_commands_exit_2(tmp_path):
    bad_rig = tmp_path / "rig.toml"
    bad_rig.write_text("[rig]\nlatitude_deg = 58.5\nlattitude = 3\n")
    r = CliRunner().invoke(main, ["ingest", FIG41, "-o", str(tmp_path / "a.mcap"), "--rig", str(bad_rig)])
    assert r.exit_code == 2 and "lattitude" in r.output and "rig.toml" in r.output
    r = CliRunner().invoke(main, ["ingest", "missing.log", "-o", "a.mcap"])
    assert r.exit_code == 2 and "missing.log" in r.output
    r = CliRunner().invoke(main, ["ingest", FIG41, "-o", "a.mcap", "--nope"])
    assert r.exit_code == 2
    r = CliRunner().invoke(main, ["export", str(FIG41), "-o", str(tmp_path / "a.txt")])
    assert r.exit_code == 2
    spec = tmp_path / "s.spec"
    spec.write_text("$X,%hea:f06.2%,%zzz%\n")
    r = CliRunner().invoke(main, ["ingest", FIG41, "-o", str(tmp_path / "a.mcap"), "--format-spec", str(spec)])
    assert r.exit_code == 2 and "zzz" in r.output and "s.spec" in r.output
    r = CliRunner().invoke(main, ["info", str(FIG41)])
    assert r.exit_code == 2 and "not" in r.output


def test_empty_and_garbage_files_give_a_summary(tmp_path):
    empty = tmp_path / "empty.log"
    empty.write_bytes(b"")
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 40)
    for f in (empty, junk):
        r = CliRunner().invoke(main, ["ingest", str(f), "-o", str(tmp_path / "o.mcap"), "--json"])
        assert r.exit_code == 1 and "no line of" in r.stderr, r.output  # unusable data, but a summary
        s = json.loads(r.stdout)
        assert s["lines_total"] == s["lines_accepted"] + s["lines_rejected"]
        assert s["lines_accepted"] == 0


def test_custom_spec_from_file(tmp_path):
    spec = tmp_path / "mini.spec"
    spec.write_text("# heading and depth only\n$HD,%hea:f06.2%,%dep:f08.3%\n")
    log = tmp_path / "hd.log"
    log.write_text("$HD,010.00,0010.000\n$HD,020.00,0011.000\n")
    out = tmp_path / "hd.mcap"
    assert run("ingest", log, "-o", out, "--format-spec", spec, "--latitude", "60").exit_code == 0
    s = json.loads(run("info", out, "--json").output)
    assert s["lines_accepted"] == 2


def test_python_dash_m_and_help():
    r = run("--help")
    assert "ingest" in r.output and "export" in r.output
    assert "logger timestamp" in run("ingest", "--help").output


def test_outputs_never_overwrite_an_input(tmp_path):
    """-o naming an input, directly, by another spelling or through a link: exit 2, input untouched."""
    out = tmp_path / "dive.mcap"
    assert run("ingest", FIG41, "-o", out).exit_code == 0
    before = out.read_bytes()
    link = tmp_path / "link.mcap"
    link.symlink_to(out)
    for args in (("replay", out, "-o", out), ("replay", out, "-o", link), ("replay", link, "-o", tmp_path / "." / "dive.mcap"),
                 ("upgrade", out, "-o", link)):
        r = run(*args)
        assert r.exit_code == 2 and "never overwrites an input" in r.output, (args, r.output)
    assert out.read_bytes() == before
    copy = tmp_path / "fig41.mcap"  # a capture misnamed .mcap: still never overwritten
    copy.write_bytes(open(FIG41, "rb").read())
    r = run("ingest", copy, "-o", copy)
    assert r.exit_code == 2 and "never overwrites an input" in r.output
    assert copy.read_bytes() == open(FIG41, "rb").read()


def test_interrupt_and_terminate_leave_no_partial_output(tmp_path):
    """Ctrl-C: exit 130; SIGTERM: exit 143; neither leaves a temporary or half-written file."""
    import signal
    import subprocess
    import sys

    from conftest import handlers_installed, wait_for

    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        d = tmp_path / str(int(sig))
        d.mkdir()
        p = subprocess.Popen([sys.executable, "-m", "dpreplay", "simulate", "tour", "-o", str(d / "t.log"), "--run",
                              str(d / "t.mcap"), "--duration", "20000", "--seed", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             # SIGINT default, not ignored as in a job that `cmd &` started
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        wait_for(lambda: handlers_installed(p.pid, signal.SIGINT, signal.SIGTERM) or p.poll() is not None,
                 "dpreplay to start its command")
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        assert p.returncode == code, err
        assert "no partial output" in err
        assert os.listdir(d) == [], os.listdir(d)


def test_everyday_mistakes_are_one_sentence_before_any_work(tmp_path):
    """Each was a traceback (or a misleading exit 0) once; each names the file and what to do."""
    rdi = os.path.join(REAL_DVL, "RDI_withBT.000")
    missing = tmp_path / "nonexistdir" / "x.mcap"
    for args in (["ingest", rdi, "-o", missing], ["export", rdi, "-o", tmp_path / "no" / "x.csv"],
                 ["report", "plan", "-o", tmp_path / "no" / "p.html"], ["capability", "-o", tmp_path / "no" / "c.png"]):
        r = CliRunner().invoke(main, [str(a) for a in args])
        assert r.exit_code == 2 and "does not exist (create it first)" in r.output, (args, r.output)
    r = CliRunner().invoke(main, ["capability", "-o", str(tmp_path / "cap.xyz")])
    assert r.exit_code == 2 and "cap.xyz: the polar plot is written as .png, .svg or .pdf" in r.output


def test_every_output_is_named_for_what_it_holds(tmp_path):
    """-o (and --record, --run, --rerun, --report, --json) with the wrong extension:
    the same rule and the same sentence in every command, exit 2, before any work."""
    rdi = os.path.join(REAL_DVL, "RDI_withBT.000")
    run_ = tmp_path / "r.mcap"
    assert run("ingest", rdi, "-o", run_).exit_code == 0
    cases = [(["ingest", rdi, "-o", tmp_path / "x.txt"], "a Run is written as .mcap"),
             (["replay", run_, "-o", tmp_path / "x.csv"], "a Run is written as .mcap"),
             (["upgrade", run_, "-o", tmp_path / "x.mcap.bak"], "a Run is written as .mcap"),
             (["whatif", run_, "-o", tmp_path / "w.html"], "a Run is written as .mcap"),
             (["whatif", run_, "-o", tmp_path / "w.mcap", "--report", tmp_path / "w.pdf"], "a report is written as .html"),
             (["export", run_, "-o", run_], "a table is written as .csv or .parquet"),
             (["export", run_, "--rerun", tmp_path / "x.mcap"], "a Rerun recording is written as .rrd"),
             (["simulate", "tour", "-o", tmp_path / "t.log", "--run", tmp_path / "t.rrd"], "a Run is written as .mcap"),
             (["simulate", "tour", "-o", tmp_path / "t.mcap"], "-o is the TOGSNAV text log"),
             (["tune", run_, "--target", "ekf", "-o", tmp_path / "e.json"], "a config fragment is written as .toml"),
             (["report", "plan", "-o", tmp_path / "p.txt"], "a plan is written as .html, .md or .pdf"),
             (["report", "results", run_, "-o", tmp_path / "r.md"], "a report is written as .html or .pdf"),
             (["report", "results", run_, "-o", tmp_path / "r.html", "--json", tmp_path / "s.txt"],
              "a JSON answer is written as .json"),
             (["live", "--follow", rdi, "--record", tmp_path / "l.pd0"], "a Run is written as .mcap")]
    for args, said in cases:
        r = CliRunner().invoke(main, [str(a) for a in args])
        assert r.exit_code == 2 and said in r.output and ("name it so" in r.output or "--run" in r.output), (args, r.output)
    assert sorted(os.listdir(tmp_path)) == ["r.mcap"]  # nothing written, nothing begun
    pull = os.path.join(DATA, "thesis", "pull-test-single-thruster.csv")
    r = CliRunner().invoke(main, ["tune", pull, "--target", "damping", "-o", str(tmp_path / "d.toml")])
    assert r.exit_code == 2 and "not a tow-tank table" in r.output and "--target thruster" in r.output
    plc = tmp_path / "dive.plc.csv"
    plc.write_text("D1000,D1002\n1,20\n2,21\n3,22\n")
    r = CliRunner().invoke(main, ["ingest", str(plc), "-o", str(tmp_path / "p.mcap")])
    assert r.exit_code == 2 and "a PLC data trace needs --rig with a [plc] table" in r.output
    assert not os.path.exists(tmp_path / "p.mcap")


def test_an_empty_navigation_stream_is_passed_over_for_one_with_samples(tmp_path):
    """A capture with no accepted TOGSNAV line beside a good PD0 file: replay runs on the PD0."""
    cap = tmp_path / "c.log"
    cap.write_text("$IKM1,garbage\n" * 5)
    out = tmp_path / "a.mcap"
    r = CliRunner().invoke(main, ["ingest", str(cap), os.path.join(REAL_DVL, "RDI_withBT.000"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["replay", str(out), "-o", str(tmp_path / "b.mcap"), "--json"])
    both = json.loads(r.output)["diagnostics"]["bottom_track"]["updates"]
    alone = tmp_path / "pd0.mcap"
    assert CliRunner().invoke(main, ["ingest", os.path.join(REAL_DVL, "RDI_withBT.000"), "-o", str(alone)]).exit_code == 0
    r = CliRunner().invoke(main, ["replay", str(alone), "-o", str(tmp_path / "c.mcap"), "--json"])
    assert both == json.loads(r.output)["diagnostics"]["bottom_track"]["updates"] > 500


def test_live_plc_without_a_rig_mapping_is_a_usage_error(tmp_path):
    """--plc needs the rig's [plc] mapping; said before anything is read (exit 2)."""
    r = CliRunner().invoke(main, ["live", "--tcp", "127.0.0.1:9", "--record", str(tmp_path / "x.mcap"), "--plc",
                                  str(tmp_path / "plc.csv")])
    assert r.exit_code == 2 and "--plc needs --rig with a [plc] mapping" in r.output


def test_simulate_list_json_is_json():
    r = run("simulate", "--list", "--json")
    assert r.exit_code == 0, r.output
    got = json.loads(r.output)
    assert {"tour", "drift", "station_keeping_seabed"} <= {s["name"] for s in got}
    assert all(s["description"] and s["test"] for s in got)


def test_info_names_a_derived_streams_clock(tmp_path):
    """A replayed Run's derived streams have no time source of their own: info says so, not "(None)"."""
    run("ingest", os.path.join(REAL_DVL, "NE051400.PD0"), "-o", str(tmp_path / "a.mcap"))
    r = run("replay", str(tmp_path / "a.mcap"), "-o", str(tmp_path / "b.mcap"))
    assert r.exit_code == 0, r.output
    out = run("info", str(tmp_path / "b.mcap")).output
    assert "(None)" not in out and "stream estimates:" in out and "(derived: the times of the stream" in out


def test_json_is_the_same_option_on_every_command(tmp_path):
    """--json alone: the answer on standard output instead of the text; --json
    FILE.json: the text as usual and the same answer in the file; another name is
    refused (exit 2) before any work."""
    import click

    from dpreplay import cli as C

    run_ = str(tmp_path / "a.mcap")
    assert run("ingest", os.path.join(REAL_DVL, "RDI_withBT.000"), "-o", run_).exit_code == 0
    alone = run("info", run_, "--json")
    answer = json.loads(alone.stdout)
    to_file = run("info", run_, "--json", tmp_path / "info.json")
    assert to_file.exit_code == 0 and "start" in to_file.stdout and not to_file.stdout.lstrip().startswith("{")
    assert json.loads((tmp_path / "info.json").read_text()) == answer
    bad = run("info", run_, "--json", tmp_path / "info.txt")
    assert bad.exit_code == 2 and "JSON answer is written as .json" in bad.output
    cap = run("capability", "-o", tmp_path / "cap.png", "--json", tmp_path / "cap.json", "--directions", "8")
    assert cap.exit_code == 0, cap.output
    assert json.loads((tmp_path / "cap.json").read_text()) and "m/s at" in cap.stdout  # the text and the file
    ctx = click.Context(C.main)
    top = [C.main.get_command(ctx, n) for n in C.main.list_commands(ctx)]
    commands = [c for c in top if not isinstance(c, click.Group)] + [
        s for g in top if isinstance(g, click.Group) for s in g.commands.values()]
    for c in commands:
        opts = [o for o in c.params if "--json" in getattr(o, "opts", ())]
        for o in opts:
            assert o.flag_value == "-" and not o.is_flag and o.metavar == "[FILE]", c.name
    assert sum(1 for c in commands if any("--json" in getattr(o, "opts", ()) for o in c.params)) == 10


def test_every_command_is_in_the_registry_with_its_own_first_line():
    """``dpreplay --help`` lists the commands from ``cli.COMMANDS`` without loading
    their modules: each entry is its command's own short help, and each module of
    dpreplay/commands/ is a command there."""
    import click

    import dpreplay.cli as C

    ctx = click.Context(C.main)
    for name, line in C.COMMANDS.items():
        cmd = C.main.get_command(ctx, name)
        assert cmd is not None and cmd.name == name.replace("_", "-")
        assert line == cmd.get_short_help_str(limit=200), name
    mods = {f[:-3] for f in os.listdir(os.path.join(os.path.dirname(C.__file__), "commands"))
            if f.endswith(".py") and not f.startswith("_")}
    assert mods == set(C.COMMANDS)
    out = CliRunner().invoke(main, ["--help"])
    assert out.exit_code == 0 and all(n in out.output for n in C.COMMANDS)
    assert CliRunner().invoke(main, ["no-such-command"]).exit_code == 2
