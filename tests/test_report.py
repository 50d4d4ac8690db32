"""Reports: metrics against hand-computed values, pass/fail on simulated trials,
a golden JSON summary, HTML figures and escaping, Rerun read-back."""

import dataclasses
import json
import os

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from dpreplay.cli import main
from conftest import REAL_DVL
from dpreplay import metrics as M
from dpreplay.verdict import level
from dpreplay.report.plan import default_plan, plan_html, plan_markdown
from dpreplay.report.results import evaluate_run, results_html, summary
from dpreplay.run import empty_run

GOLDEN = os.path.join(os.path.dirname(__file__), "golden", "report-summary.json")


def test_footprint_and_friends_by_hand():
    # radii 0, 1, 2, ..., 10 m: median 5, 95th percentile 9.5, max 10
    r = np.arange(11.0)
    fp = M.footprint(r * np.cos(r), r * np.sin(r))
    assert fp == pytest.approx({"r50": 5.0, "r95": 9.5, "max": 10.0})
    t = np.arange(10.0)
    mask = np.array([1, 1, 1, 0, 0, 1, 1, 1, 1, 0], bool)
    assert M.longest_run(t, mask) == 4.0 and M.longest_run(t, ~mask) == 2.0
    w = M.last_window(t, mask, 2.5)
    assert list(np.flatnonzero(w)) == [6, 7, 8]
    assert M.wrap_deg(np.array([190.0, -190.0, 360.0])) == pytest.approx([-170.0, 170.0, 0.0])
    N = np.array([0.0, 0.3, 0.4, 0.0])
    E = np.array([0.0, 0.4, 0.3, 0.0])
    assert M.drift(np.array([0.0, 20.0, 40.0, 60.0]), N, E) == {"max": 0.5, "rate_per_min": 0.0}
    assert M.return_to_start(np.arange(30.0), np.r_[np.zeros(15), np.ones(15)], np.zeros(30), avg_s=5.0) == 1.0
    # pushed 2 m north, comes back and overshoots 0.3 m south
    assert M.overshoot(np.array([0.0, 1.0, 2.0, 1.0, 0.0, -0.3, 0.0]), np.zeros(7)) == pytest.approx(0.3)


@pytest.mark.parametrize("value,limit,warn,cmp,expected", [
    (0.1, 0.2, 0.4, "<=", "pass"), (0.3, 0.2, 0.4, "<=", "warn"), (0.5, 0.2, 0.4, "<=", "fail"),
    (0.99, 0.95, 0.8, ">=", "pass"), (0.9, 0.95, 0.8, ">=", "warn"), (0.5, 0.95, 0.8, ">=", "fail"),
    ("pass", "pass", "warn", "<=", "pass"), ("warn", "pass", "warn", "<=", "warn"), ("fail", "pass", "warn", "<=", "fail"),
    (float("nan"), 0.2, None, "<=", "n/a"), (0.3, 0.2, None, "<=", "fail"),
])
def test_levels(value, limit, warn, cmp, expected):
    assert level(value, limit, warn, cmp) == expected


def constructed_run(name="constructed"):
    """60 s at 10 Hz: DP from t = 10 s; the vehicle sits 0.1 m north and 0.1 m
    east of its setpoint for 30 s, then 0.3 m north; heading 1 deg off; depth 5 cm
    deep; bottom lock lost from 20 to 25 s."""
    n = 600
    t = np.arange(n) / 10.0
    lock = ~((t >= 20) & (t < 25))
    nav = pd.DataFrame({"t": t, "psi": np.radians(np.full(n, 31.0)), "phi": np.zeros(n), "theta": np.zeros(n),
                        "bottom_lock": lock, "depth": np.full(n, 20.05)})
    dN = np.where(t < 40, 0.1, 0.3)
    est = pd.DataFrame({"t": t, "N_hat": 5 + dN, "E_hat": np.full(n, -2 + 0.1), "D_hat": np.full(n, 20.05)})
    for c in ("N_hat", "E_hat", "D_hat", "u_s_hat", "A_hat", "v_s_hat"):
        est[f"{c}_std"] = 0.01
    est["u_s_hat"] = est["v_s_hat"] = 0.0
    est["A_hat"] = 2.0
    mode = np.where(t >= 10, 4, 3)
    ctl = pd.DataFrame({"t": t, "mode": mode, "N_d": np.full(n, 5.0), "E_d": np.full(n, -2.0), "D_d": np.full(n, 20.0),
                        "psi_d": np.radians(np.full(n, 30.0)), "phi_d_lp": np.zeros(n), "theta_d_lp": np.zeros(n),
                        "res_X": np.full(n, 3.0), "res_Y": np.full(n, 4.0), "alloc_scale": np.ones(n)})
    for i in range(1, 9):
        ctl[f"thrust_{i}"] = 0.0
        ctl[f"sat_{i}"] = (i == 5) & (t >= 50)
    for c in ("tau_X", "tau_Y", "tau_Z", "tau_N"):
        ctl[c] = 0.0
    state = np.where(lock, 2, 3)
    lockdf = pd.DataFrame({"t": t, "dvl_state": state})
    r = empty_run({"simulation": {"scenario": "station_keeping_seabed"}, "replay": {"diagnostics": {"overall": "warn"}}})
    r = r.with_stream("togsnav", nav).with_stream("estimates", est).with_stream("control", ctl).with_stream("dvl_lock", lockdf)
    return r


def test_run_metrics_on_a_constructed_run_by_hand():
    m = M.run_metrics(constructed_run(), {"heading_error_max_deg": 90.0})
    h1, h3 = np.hypot(0.1, 0.1), np.hypot(0.3, 0.1)
    assert m["sk_max_m"] == pytest.approx(h3)
    assert m["sk_r50_m"] == pytest.approx(h1)  # 300 of the 500 DP samples at 0.141 m
    assert m["sk_sphere_max_m"] == pytest.approx(np.sqrt(0.3 ** 2 + 0.1 ** 2 + 0.05 ** 2))
    assert m["heading_error_max_deg"] == pytest.approx(1.0)
    assert m["depth_error_max_m"] == pytest.approx(0.05)
    assert m["mode_share_dp"] == pytest.approx(500 / 600)
    assert m["dvl_availability"] == pytest.approx(550 / 600) and m["dvl_longest_outage_s"] == pytest.approx(5.0)
    assert m["saturation_share"] == pytest.approx(100 / 600)
    assert m["allocation_residual_rms_N"] == pytest.approx(5.0)
    assert m["final_error_m"] == pytest.approx(h3)
    assert m["estimator_level"] == "warn"


def test_golden_json_summary():
    s = summary([constructed_run()], ["constructed.mcap"], default_plan())
    text = json.dumps(s, indent=2, sort_keys=True) + "\n"
    with open(GOLDEN) as fh:  # regenerate deliberately, never from the test
        assert json.loads(fh.read()) == json.loads(text)
    assert s["runs"][0]["test"] == "station_keeping_seabed" and s["runs"][0]["verdict"] == "fail"  # saturation 17 %


def test_html_has_every_figure_and_escapes_what_comes_from_logs():
    from dpreplay.config import replay_settings
    from dpreplay.control.capability import capability

    r = constructed_run()
    r = r.with_meta(rig={"test": "<script>alert(1)</script>"})
    name = "<img src=x onerror=alert(2)>.mcap"
    plan = default_plan()
    s = summary([r], [name], plan)
    html = results_html([r], [name], plan, s, {"all": capability(replay_settings()[1], 36)})
    assert "<script>alert" not in html and "<img src=x" not in html
    assert "&lt;img src=x onerror=alert(2)&gt;.mcap" in html
    # NE plot, estimates, timelines, forces (no innovations stream here) and the capability plot
    assert html.count("data:image/png;base64,") == 5
    assert "http://" not in html and "https://" not in html  # readable offline


def test_plan_documents_list_every_test_with_checklists():
    plan = default_plan()
    h, md = plan_html(plan), plan_markdown(plan)
    for t in plan.tests:
        assert t.name in h and f"`{t.id}`" in md
    assert md.count("- [ ]") == sum(len(t.procedure) for t in plan.tests)
    assert h.count('class="note"') == len(plan.tests)


@pytest.fixture(scope="module")
def trial_runs(tmp_path_factory):
    """A simulated station-keeping trial, replayed; and the same with a bad setting."""
    from dpreplay.config import control_settings, replay_settings
    from dpreplay.io.mcapio import load_run
    from dpreplay.replay import replay
    from dpreplay.sim.io import write_simulation
    from dpreplay.sim.trials import TRIALS

    d = tmp_path_factory.mktemp("trial")
    out = {}
    for label, sets in (("good", ()), ("bad", ("control.lambda_eta=[0.05,0.05,0.05,1,1,0.6]",))):
        p = write_simulation(TRIALS["station_keeping_seabed"], str(d / f"{label}.log"), seed=4, duration_s=180.0, rate_hz=10.0,
                             latitude_deg=58.5, spec_name="ikm1", sets=sets, run_out=str(d / f"{label}.mcap"))
        cfg, model = replay_settings()
        run = replay(load_run(p["run"], raw=False), cfg, model, control=control_settings(sets=sets))
        out[label] = run
    return out


def test_simulated_station_keeping_passes_and_a_bad_setting_fails(trial_runs):
    plan = default_plan()
    good = evaluate_run(trial_runs["good"], plan, "good")
    bad = evaluate_run(trial_runs["bad"], plan, "bad")
    assert good["test"] == "station_keeping_seabed" and good["verdict"] == "pass", good["criteria"]
    assert bad["verdict"] == "fail"
    assert {c["metric"]: c["level"] for c in bad["criteria"]}["sk_sphere_max_m"] == "fail"


def test_rerun_recording_reads_back_with_the_expected_entities(trial_runs, tmp_path):
    import rerun.chunk as rc

    from dpreplay.export.rerun import write_rrd

    p = str(tmp_path / "sk.rrd")
    write_rrd(trial_runs["good"], p)
    ents = set(rc.RrdReader(p).store().schema().entity_paths())
    for e in ("/world/vehicle", "/world/track", "/world/setpoint", "/world/seabed", "/timeseries/position/N_hat",
              "/timeseries/position/N_hat_plus_2sigma", "/timeseries/velocity/raw_u_bt", "/timeseries/state/dvl_state",
              "/timeseries/control/tau_X"):
        assert e in ents, e


def test_quaternion_matches_the_rotation_matrix():
    from dpreplay.model.kinematics import quaternion_xyzw
    from dpreplay.model.kinematics import R_b_n

    rng = np.random.default_rng(9)
    for _ in range(20):
        a = rng.uniform(-0.5, 0.5, 3) * [1, 1, 12]
        x, y, z, w = quaternion_xyzw(*[np.array([v]) for v in a])[0]
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        assert np.allclose(R, R_b_n(*a))


def test_cli_report_plan_results_and_export(trial_runs, tmp_path):
    from dpreplay.io.mcapio import save_run

    p = str(tmp_path / "good.mcap")
    save_run(trial_runs["good"], p)
    r = CliRunner()
    res = r.invoke(main, ["report", "plan", "-o", str(tmp_path / "plan.md")])
    assert res.exit_code == 0 and (tmp_path / "plan.md").read_text().startswith("# Merlin")
    res = r.invoke(main, ["report", "results", p, "-o", str(tmp_path / "r.html"), "--json", "-"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["overall"] == "pass"
    res = r.invoke(main, ["report", "results", p, "-o", str(tmp_path / "r.html"), "--test", "nonsense"])
    assert res.exit_code == 2 and "not in the plan" in res.output
    res = r.invoke(main, ["export", p, "--rerun", str(tmp_path / "x.rrd")])
    assert res.exit_code == 0 and (tmp_path / "x.rrd").stat().st_size > 10000
    from mcap.reader import make_reader

    with open(p, "rb") as fh:
        topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    assert "/vehicle/pose" in topics
    res = r.invoke(main, ["layout", p, "-o", str(tmp_path / "layout.json")])
    assert res.exit_code == 0, res.output
    layout = json.load(open(tmp_path / "layout.json"))
    assert len(layout["configById"]) == 10  # a replayed trial with its controller: every panel has something to draw
    assert_layout_refers_to(layout, p)


def assert_layout_refers_to(layout, path):
    """Every topic and field the layout names is in the Run file (its channels, and
    the fields of each stream's message layout), and every panel of the mosaic is configured."""
    from mcap.reader import make_reader

    from dpreplay.io.mcapio import summary

    with open(path, "rb") as fh:
        topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    fields = {f"/{n}": {f for f, _, _ in st["layout"]} for n, st in summary(path)["streams"].items()}
    named = []
    for v in layout["configById"].values():
        named += [p["value"] for p in v.get("paths", [])] + list(v.get("topics", {})) + (
            [v["topicPath"]] if "topicPath" in v else [])
    assert named
    for value in named:
        topic, _, field = value.partition(".")
        assert topic in topics, value
        assert not field or field in fields[topic], value

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


def test_the_layout_of_a_pd0_run_names_only_what_it_holds(tmp_path):
    """A DVL file alone, not replayed: the navigation plots on /pd0, no estimate,
    control, thruster or 3D panel (nothing to draw), and the mosaic closed over the gaps."""
    from dpreplay.export.layout import layout_for, template

    p = str(tmp_path / "rdi.mcap")
    assert CliRunner().invoke(main, ["ingest", os.path.join(REAL_DVL, "RDI_withBT.000"), "-o", p]).exit_code == 0
    res = CliRunner().invoke(main, ["layout", p, "-o", "-"])
    assert res.exit_code == 0, res.output
    layout = json.loads(res.stdout)
    assert sorted(layout["configById"]) == ["Plot!depth", "Plot!heading", "Plot!velocity"]
    assert [q["value"] for q in layout["configById"]["Plot!velocity"]["paths"]] == ["/pd0.u_bt", "/pd0.v_bt"]
    assert_layout_refers_to(layout, p)
    six = layout_for({"/control": {"t_ns", *(f"thrust_{i}" for i in (10, 2, 1))}}, None)  # thrusters in their order
    assert [q["value"] for q in six["configById"]["Plot!thrusters"]["paths"]] == [
        "/control.thrust_1", "/control.thrust_2", "/control.thrust_10"]
    assert len(template()["configById"]) == 10


def _chromium():
    import shutil

    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None and os.environ.get("CI"):
        pytest.fail("CI must have Debian's chromium (.ci/run installs it): the report's print test needs it")
    if path is None:
        pytest.skip("no chromium")
    return path


def test_results_report_prints_to_pdf_with_every_figure_whole(trial_runs, tmp_path):
    """What a client does with the report: print it from the browser. Headless
    Chromium's --print-to-pdf must carry every figure (one image each) on A4 pages
    (figures are never split: break-inside: avoid), with a table of contents and
    the plot conventions."""
    import re
    import subprocess

    plan = default_plan()
    runs = [trial_runs["good"], trial_runs["bad"]]
    s = summary(runs, ["good.mcap", "bad.mcap"], plan)
    html = results_html(runs, ["good.mcap", "bad.mcap"], plan, s)
    assert "<nav><b>Contents</b>" in html and "Plot conventions." in html and "break-inside:avoid" in html
    page = tmp_path / "report.html"
    page.write_text(html)
    pdf = tmp_path / "report.pdf"
    subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-pdf-header-footer",
                    f"--print-to-pdf={pdf}", page.as_uri()], check=True, capture_output=True, timeout=180)
    b = pdf.read_bytes()
    figures = html.count("<figure>")
    distinct = len(set(re.findall(r'src="data:image/png;base64,([^"]+)"', html)))  # a PDF holds an image once
    pages = len(re.findall(rb"/Type\s*/Page[^s]", b))
    assert figures == 10 and len(re.findall(rb"/Subtype\s*/Image", b)) == distinct >= figures - 2
    assert figures // 3 <= pages <= figures + 4, pages


def test_every_metric_has_a_unit_and_a_definition_and_plans_name_only_known_ones(trial_runs, tmp_path):
    from dpreplay.errors import ConfigError
    from dpreplay.report.plan import plan_from_dict

    m = M.run_metrics(trial_runs["good"])
    assert set(m) <= set(M.METRICS) and all(u and d for u, d in M.METRICS.values())
    assert all(c.metric in M.METRICS for t in default_plan().tests for c in t.criteria)
    with pytest.raises(ConfigError, match="unknown metric 'sk_r96_m'"):
        plan_from_dict({"test": [{"id": "a", "name": "b", "criteria": [{"metric": "sk_r96_m", "limit": 1}]}]}, "p.toml")


def test_a_run_without_dp_is_drawn_and_judged_as_what_it_is():
    """No control stream (a DVL file alone): no setpoint in the caption, no drift or
    return figure (unless its test asks for one), a note in the empty mode panel."""
    from dpreplay.report import figures as F

    r = constructed_run()
    bare = dataclasses.replace(r, streams={k: v for k, v in r.streams.items() if k != "control"})
    assert "setpoint" in F.ne_caption(r.streams["control"]) and "no setpoint" in F.ne_caption(None)
    m = M.run_metrics(bare)
    assert not set(M.STATION) & set(m) and set(M.STATION) <= set(M.run_metrics(r))
    assert "drift_rate_m_per_min" in M.run_metrics(bare, wanted=["drift_rate_m_per_min"])
    fig = F.timelines_plot(bare.streams["dvl_lock"], None)
    assert any("no control stream" in t.get_text() for t in fig.axes[1].texts)
    html = results_html([bare], ["bare.mcap"], default_plan(), summary([bare], ["bare.mcap"], default_plan()))
    assert "No force or thruster figure: the Run has no control stream" in html
    assert "No innovation figure" in html and "North-East track of the estimate (no setpoint" in html


def test_a_wide_sigma_band_does_not_flatten_the_estimate():
    """band_limits: the estimate's own range (0.5-99.5 % after start-up, 15 % pad)
    widened by the band's median half-width only when that is no wider than it."""
    from dpreplay.report.figures import band_limits

    x = np.linspace(0.0, 1.0, 1001)
    lim, peak = band_limits(x, np.full_like(x, 0.1))  # 2 sigma 0.2 m: inside the range, kept
    lo, hi = np.percentile(x[100:], [0.5, 99.5])
    pad = 0.15 * (hi - lo)
    assert lim == pytest.approx((lo - pad - 0.2, hi + pad + 0.2)) and peak == pytest.approx(0.2)
    lim, peak = band_limits(x, np.full_like(x, 115.0))  # 2 sigma 230 m after an outage: the frame stays on x
    assert lim == pytest.approx((lo - pad, hi + pad)) and peak == pytest.approx(230.0)
