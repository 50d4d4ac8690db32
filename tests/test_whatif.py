"""dpreplay whatif: a dive flown again with other settings, checked against the
truth of the counterfactual (the same scenario and disturbance seed simulated
with those settings), and the pieces it is made of against closed forms."""

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from dpreplay.cli import main
from dpreplay.config import control_settings, replay_settings
from dpreplay.io.mcapio import load_run, save_run
from dpreplay.replay import replay
from dpreplay.sim.disturbance import innovation_noise_std, moving_average, white_noise_std
from dpreplay.sim.io import trial_run
from dpreplay.sim.trials import TRIALS
from dpreplay.whatif import CRITERIA, criteria, cycle_grid, whatif

GAINS_B = [0.15, 0.15, 0.15, 1.0, 1.0, 0.3]  # softer position, depth and heading loops than the defaults
SEED = 3
_DIVES = {}


def dive(tmp, trial, ctrl=None, sets=(), seed=SEED):
    """A simulated dive (closed loop, ``ctrl``), ingested from its files and replayed with ``ctrl``."""
    key = (repr(trial), repr(ctrl), sets, seed)
    if key not in _DIVES:
        est, model = replay_settings(sets=sets)
        ctrl = ctrl or control_settings()
        tr = trial if not isinstance(trial, str) else TRIALS[trial]
        run = trial_run(tr, str(tmp), model, est, ctrl, seed, name=f"dive{len(_DIVES)}")
        _DIVES[key] = replay(run, est, model, control=ctrl)
    return _DIVES[key]


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("whatif")


@pytest.fixture(scope="module")
def sk():
    return replace(TRIALS["station_keeping_seabed"], duration_s=200.0)


def test_own_settings_reproduce_the_dive_within_10_percent(tmp, sk):
    """Self-consistency: the dive flown with gains A, whatif with gains A."""
    a = dive(tmp, sk)
    w = whatif(a, {"control": {"lambda_eta": list(control_settings().lambda_eta)}}, "gains A", draws=3, seed=1)
    c = w.summary["criteria"]
    for k in ("sk_r95_m", "heading_error_rms_deg"):
        assert c[k]["candidate"]["median"] == pytest.approx(c[k]["flown"], rel=0.10), k
        assert c[k]["own"]["median"] == c[k]["candidate"]["median"]  # gains A are the dive's own
    assert w.summary["consistency"]["level"] == "pass"
    assert w.summary["changed"] == {}


def test_other_gains_are_predicted_within_20_percent_with_the_ordering_of_every_criterion(tmp, sk):
    """Prediction: the A dive flown with gains B, against the B dive simulated with
    the same scenario and disturbance seed (the truth of the counterfactual)."""
    a = dive(tmp, sk)
    ctrl_b = replace(control_settings(), lambda_eta=tuple(GAINS_B))
    b_true = criteria(dive(tmp, sk, ctrl_b))
    a_true = criteria(a)
    w = whatif(a, {"control": {"lambda_eta": GAINS_B}}, "gains B", draws=3, seed=1)
    c = w.summary["criteria"]
    for k in ("sk_r95_m", "heading_error_rms_deg"):
        assert c[k]["candidate"]["median"] == pytest.approx(b_true[k], rel=0.20), k
    for k in CRITERIA:
        ta, tb = a_true[k], b_true[k]
        own, cand = c[k]["own"]["median"], c[k]["candidate"]["median"]
        if ta == tb:  # e.g. no saturation either way: the prediction must not invent a difference
            assert own == cand, k
        elif abs(tb - ta) > 0.05 * max(abs(ta), abs(tb)):  # a real difference: the prediction orders it alike
            assert np.sign(cand - own) == np.sign(tb - ta), (k, ta, tb, own, cand)
    assert w.summary["changed"] == {"control.lambda_eta": [[0.3, 0.3, 0.3, 1.0, 1.0, 0.6], GAINS_B]}


def test_a_failed_thruster_grows_saturation_and_footprint_as_its_simulation_shows(tmp, sk):
    """Small thrusters (400 N) in a 0.78 m/s current: intact they hold station
    unsaturated; without thruster 5 (horizontal) the others saturate most of the time."""
    hard = replace(sk, current_speed=0.78)
    sets = ("vehicle.thrusters.tau_max=400",)
    a = dive(tmp, hard, sets=sets)
    failed = replace(control_settings(), available=(True,) * 4 + (False,) + (True,) * 3)
    truth = criteria(dive(tmp, hard, failed, sets=sets))
    w = whatif(a, {}, "thruster 5 failed", vehicle={"vehicle": {"thrusters": {"tau_max": 400.0}}}, failed=(5,), draws=2,
               seed=1)
    c = w.summary["criteria"]
    assert c["saturation_share"]["own"]["median"] < 0.05 and truth["saturation_share"] > 0.5
    assert c["saturation_share"]["candidate"]["median"] == pytest.approx(truth["saturation_share"], abs=0.15)
    assert c["sk_r95_m"]["candidate"]["median"] > 5 * c["sk_r95_m"]["own"]["median"]
    assert c["sk_r95_m"]["candidate"]["median"] == pytest.approx(truth["sk_r95_m"], rel=0.25)
    assert w.summary["failed"] == [5]


def test_the_recovered_forcing_is_the_tether_pull_the_simulation_applied(tmp):
    """Station keeping test IV: 1500 N at 200 deg (NED) for 30 s, the vehicle at a
    30 deg heading; the recovered body force in the middle of the pull."""
    fd = dive(tmp, "forced_disturbance")
    w = whatif(fd, {}, "own", draws=1)
    f = w.forcing.table
    t0, t1, F, d = TRIALS["forced_disturbance"].tether[0]
    mid = (f.t > t0 + 10) & (f.t < t1 - 5)
    a = np.radians(d - TRIALS["forced_disturbance"].start[3])
    assert f.ext_X[mid].mean() == pytest.approx(F * np.cos(a), abs=0.1 * F)
    assert f.ext_Y[mid].mean() == pytest.approx(F * np.sin(a), abs=0.1 * F)
    calm = f.t < t0 - 5
    assert np.hypot(f.ext_X[calm], f.ext_Y[calm]).mean() < 0.05 * F


def test_noise_estimators_against_closed_forms():
    rng = np.random.default_rng(7)
    t = np.arange(5000) * 0.1
    smooth = 0.3 * np.sin(2 * np.pi * t / 60.0)
    x = smooth + rng.normal(0.0, 0.003, len(t))
    assert white_noise_std(x) == pytest.approx(0.003, rel=0.05)
    q = 0.01  # printed to 0.01: the quantisation's step^2 / 12 is taken out again
    assert white_noise_std(np.round(x / q) * q, q) == pytest.approx(0.003, rel=0.25)
    assert np.isnan(white_noise_std(x[:5]))
    # E[nu^2] = HPH' + sigma^2 and S = HPH' + r: sigma^2 = E[nu^2] - S + r
    nu = rng.normal(0.0, np.sqrt(2e-5 + 1e-5), 20000)
    assert innovation_noise_std(nu, np.full(len(nu), 2e-5 + 4e-5), 4e-5) == pytest.approx(np.sqrt(1e-5), rel=0.05)
    assert np.isnan(innovation_noise_std(nu[:3], np.ones(3), 1.0))
    assert np.allclose(moving_average(np.ones(11), 5), 1.0) and moving_average(np.arange(5.0), 3)[2] == 2.0


def test_cycle_grid_keeps_regular_times_and_evens_out_irregular_ones():
    t = np.arange(50) * 0.1
    g, h = cycle_grid(t)
    assert h == pytest.approx(0.1) and np.array_equal(g, t)
    ti = np.sort(np.concatenate([t, [1.05, 2.33]]))
    g, h = cycle_grid(ti)
    assert h == pytest.approx(0.1) and np.allclose(np.diff(g), 0.1) and g[-1] <= ti[-1] + 1e-9


def test_cli_whatif_writes_a_run_a_report_and_json(tmp, sk):
    a = dive(tmp, sk)
    path = tmp / "a.mcap"
    save_run(a, str(path))
    r = CliRunner().invoke(main, ["whatif", str(path), "--set", f"control.lambda_eta={GAINS_B}", "--draws", "2",
                                  "-o", str(tmp / "w.mcap"), "--report", str(tmp / "w.html"), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["consistency"]["level"] in ("pass", "warn") and d["criteria"]["sk_r95_m"]["candidate"]["draws"] == 2
    w = load_run(str(tmp / "w.mcap"))
    assert {"togsnav", "plc", "estimates", "control", "forcing"} <= set(w.streams)
    assert w.meta["whatif"]["case"] == "candidate"
    html = (tmp / "w.html").read_text()
    for s in ("Does the plant explain the dive?", "control.lambda_eta", "The recovered forcing", "sk_r95_m"):
        assert s in html
    # the counterfactual Run replays and reports like any dive
    assert CliRunner().invoke(main, ["replay", str(tmp / "w.mcap"), "-o", str(tmp / "w2.mcap")]).exit_code == 0


def test_cli_whatif_refuses_what_it_cannot_fly(tmp, sk):
    a = dive(tmp, sk)
    path = tmp / "a2.mcap"
    save_run(a, str(path))
    raw = tmp / "raw.mcap"
    save_run(load_run(str(path), streams=["togsnav", "plc"]).with_meta(replay={}), str(raw))
    cases = [
        (["whatif", str(raw), "-o", str(tmp / "x.mcap")], "has not been replayed with the controller"),
        (["whatif", str(path), "--failed", "9", "-o", str(tmp / "x.mcap")], "thrusters 1 to 8"),
        (["whatif", str(path), "--set", "control.lambda_eta=[1,2]", "-o", str(tmp / "x.mcap")], "control.lambda_eta"),
        (["whatif", str(path), "-o", str(path)], "never overwrites an input"),
    ]
    for args, why in cases:
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2 and why in r.output, (args, r.output)
    no_tau = tmp / "notau.mcap"
    nav_only = a.with_stream("plc", a.streams["plc"][["t", "mode"]])
    save_run(nav_only, str(no_tau))
    r = CliRunner().invoke(main, ["whatif", str(no_tau), "-o", str(tmp / "x.mcap")])
    assert r.exit_code == 2 and "no commanded force" in r.output
    plant = tmp / "plant.toml"
    plant.write_text("[control]\nlambda_eta = [0.3, 0.3, 0.3, 1, 1, 0.6]\n")
    r = CliRunner().invoke(main, ["whatif", str(path), "--plant", str(plant), "-o", str(tmp / "x.mcap")])
    assert r.exit_code == 2 and "vehicle fragments" in r.output


def test_tune_controller_on_a_dive_flies_its_own_disturbance_and_improves_it(tmp, sk):
    """tune --target controller RUN: gains fitted on the soft-gain dive's own forcing."""
    ctrl_b = replace(control_settings(), lambda_eta=tuple(GAINS_B))
    b = dive(tmp, sk, ctrl_b)
    path = tmp / "b.mcap"
    save_run(b, str(path))
    r = CliRunner().invoke(main, ["tune", str(path), "--target", "controller", "--set", f"control.lambda_eta={GAINS_B}",
                                  "--max-evaluations", "20", "-o", str(tmp / "ctl.toml"), "--json"])
    assert r.exit_code in (0, 1), r.output  # 1: the search stopped at its evaluation limit (said so)
    d = json.loads(r.output[:r.output.rindex("}") + 1])
    s = d["summary"]
    assert s["dives"] == 1 and "recovered disturbance" in s["source"]
    assert s["after"]["cost"] < 0.5 * s["before"]["cost"]
    assert s["after"]["position_rms_m"] < s["before"]["position_rms_m"]
    # and whatif with the fitted fragment on that dive agrees that it would have held station tighter
    w = CliRunner().invoke(main, ["whatif", str(path), "--config", str(tmp / "ctl.toml"), "-o", str(tmp / "wt.mcap"),
                                  "--json"])
    assert w.exit_code == 0, w.output
    c = json.loads(w.output)["criteria"]["sk_r95_m"]
    assert c["candidate"]["median"] < c["own"]["median"]


def test_consistency_judges_the_shares_by_their_difference():
    """A dive saturated 99.95 % of the time, flown again with thrusters that never
    saturate, is not explained by its own settings, whatever its footprint."""
    from dpreplay.whatif import consistency

    med = lambda v: {"median": v}  # noqa: E731
    flown = {"sk_r95_m": 0.1, "heading_error_rms_deg": 1.0, "saturation_share": 0.9995, "thrust_used_share": 0.97}
    own = {"sk_r95_m": med(0.105), "heading_error_rms_deg": med(1.02), "saturation_share": med(0.0),
           "thrust_used_share": med(0.2)}
    c = consistency(flown, own)
    assert c["sk_r95_m"]["level"] == "pass" and c["saturation_share"] == {"difference": 0.9995, "level": "fail"}
    assert c["level"] == "fail"
    flown["saturation_share"] = 0.0
    own.update(saturation_share=med(0.04), thrust_used_share=med(0.85))  # 0.04 and 0.12 apart: pass and warn
    c = consistency(flown, own)
    assert (c["saturation_share"]["level"], c["thrust_used_share"]["level"], c["level"]) == ("pass", "warn", "warn")
    assert "thrust_used_share" not in consistency({"sk_r95_m": 0.1}, {"sk_r95_m": med(0.1)})  # not given: not judged
