"""tune: thesis tables reproduced, noise and damping recovered from simulated logs."""

import json
import os
import tomllib
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from conftest import DATA, simulated
from dpreplay.cli import main
from dpreplay.config import replay_settings
from dpreplay.control.params import ControlConfig
from dpreplay.tune.damping import fit_tow_tank
from dpreplay.tune.run import tune
from dpreplay.tune.thruster import fit_pull_test

TOW = f"{DATA}/thesis/tow-tank-drag.csv"
PULL = f"{DATA}/thesis/pull-test-single-thruster.csv"


@pytest.fixture(scope="module")
def merlin():
    return replay_settings()


def test_tow_tank_fit_reproduces_table_10_coefficients():
    r = fit_tow_tank(pd.read_csv(TOW, comment="#"))
    f = r.summary["fits"]
    # app. C, C.1-C.3: 1321 |u|u, 1221 |u|u, 2525 |v|v (printed as integers)
    assert round(f["drag_surge_pos_N"]["d_q"]) == 1321
    assert round(f["drag_surge_neg_N"]["d_q"]) == 1221
    assert round(f["drag_sway_pos_N"]["d_q"]) == 2525
    assert all(v["r2"] > 0.998 for v in f.values())


def test_pull_test_fit_beats_the_sine_map_and_feeds_the_allocation(tmp_path, merlin):
    d = pd.read_csv(PULL, comment="#")
    r = fit_pull_test(d.frequency_Hz.to_numpy(), d.thrust_N.to_numpy())
    assert r.converged
    assert r.summary["fitted_map"]["rmse_N"] < 0.6 * r.summary["sine_map"]["rmse_N"]
    th = r.fragment["vehicle"]["thrusters"]
    assert np.all(np.diff(th["table_freq"]) > 0)  # monotone
    from dpreplay.config import to_toml
    from dpreplay.model.thrusters import freq_from_thrust

    p = tmp_path / "thr.toml"
    p.write_text(to_toml(r.fragment))
    _, model = replay_settings([str(p)])
    assert model.thrusters.map == "table"
    f = freq_from_thrust(np.array([500.0, -500.0]), model.thrusters)
    k, f0 = r.summary["fits"]["positive"]["k"], r.summary["fits"]["positive"]["f0"]
    assert f[0] == pytest.approx(f0 + np.sqrt(500 / k), rel=1e-3) and f[1] == -f[0]


def test_the_raw_pull_test_of_app_c_is_the_map():
    """App. C's 12 points: RMSE 43 N against the sine map's 182 N; the Table-3 fit scores
    101 N there (Table 3's frequencies are shifted in four rows, docs/thesis-deviations.md)."""
    from dpreplay.tune.run import thruster_table
    from dpreplay.tune.thruster import square_map

    f, F = thruster_table(pd.read_csv(os.path.join(DATA, "thesis", "pull-test-appc.csv"), comment="#"))
    r = fit_pull_test(f, F)
    assert r.converged and r.summary["points"] == 12
    assert r.summary["fitted_map"]["rmse_N"] == pytest.approx(43.1, abs=0.5)
    assert r.summary["sine_map"]["rmse_N"] == pytest.approx(181.7, abs=0.5)
    assert any("indistinguishable from none" in w for w in r.warnings)  # f0 0.70 +- 1.86 Hz
    t3 = pd.read_csv(PULL, comment="#")
    p = fit_pull_test(t3.frequency_Hz.to_numpy(), t3.thrust_N.to_numpy()).summary["fits"]["positive"]
    assert np.sqrt(np.mean((square_map(f, p["k"], p["f0"]) - F) ** 2)) == pytest.approx(101.5, abs=0.5)


def test_ekf_fit_recovers_the_simulated_sensor_noise(tmp_path_factory, merlin):
    """The tour log was simulated with known sensor noise: the likelihood fit finds
    R within 12 % and the filter becomes consistent (NIS mean / dof near 1)."""
    cfg, model = merlin
    run, truth, _ = simulated(tmp_path_factory, "tour", seed=1)
    r = tune("ekf", [run], [], cfg, ControlConfig(), model)
    assert r.converged
    from dpreplay.sim.sensors import SensorModel

    sm = SensorModel()
    q = 0.01 ** 2 / 12  # the string's 0.01 m/s (and 1 cm range) quantisation
    true = {"r_bottom_track": (sm.bt_mm_s / 1000) ** 2 + q, "r_water_track": (sm.wt_mm_s / 1000) ** 2 + q,
            "r_altitude": (sm.range_cm / 100) ** 2 / 4 + q / 4}
    par = {**r.summary["horizontal"]["params"], **r.summary["vertical"]["params"]}
    # the fit gives the sensor's part; the string's quantisation is added as known (stack.prepare)
    for k, v in true.items():  # the README's figures (0.90, 0.98, 1.01), pinned: within 12 %
        got = par[k]["value"] + (q if k != "r_altitude" else q / 4)
        assert 1 / 1.12 < got / v < 1.12, (k, got, v)
    for k, a in r.summary["nis_after"].items():
        assert 0.8 < a["nis_mean"] / a["dof"] < 1.25, k
    assert r.summary["nis_after"]["bottom_track"]["nis_mean"] / 2 == pytest.approx(1.0, abs=0.05)
    assert any("q_position" in w and "not identifiable" in w for w in r.warnings)


def test_ekf_tuned_filter_is_as_good_as_the_true_noise_and_better_than_as_flown(tmp_path_factory, merlin):
    from dpreplay.estimators.params import AS_FLOWN
    from dpreplay.replay import replay

    cfg, model = merlin
    run, truth, _ = simulated(tmp_path_factory, "tour", seed=1)
    r = tune("ekf", [run], [], cfg, ControlConfig(), model)
    h = r.fragment["estimators"]["horizontal"]
    # the fitted bottom-track R is the one a replay with the fragment uses, not the log's own figure
    assert r.summary["horizontal"]["params"]["r_bottom_track"]["identifiable"] and h["bt_noise"] == "config"
    tuned = replace(cfg, horizontal=replace(cfg.horizontal, q=h["q"], r=h["r"]))
    from dpreplay.sim.sensors import SensorModel

    sm = SensorModel()
    # the sensor's part of R (the string's quantisation is added by prepare)
    r_true = dict(zip(("u_bt", "v_bt", "u_wt", "v_wt"), ((sm.bt_mm_s / 1000) ** 2,) * 2 + ((sm.wt_mm_s / 1000) ** 2,) * 2))
    true_noise = replace(cfg, horizontal=replace(cfg.horizontal, r=r_true))
    q_flown = dict(AS_FLOWN.horizontal.q, N_c=1e-5, E_c=1e-5)  # the thesis' weights, the current allowed to move
    as_flown_weights = replace(cfg, horizontal=replace(cfg.horizontal, q=q_flown,
                                                       r=dict(u_bt=0.01, v_bt=0.01, u_wt=4e-4, v_wt=4e-4)))

    def vel_rmse(c):
        e = pd.merge_asof(replay(run, c, model).streams["estimates"], truth, on="t")
        return float(np.sqrt(np.mean((e.u_s_hat - e.u_s) ** 2 + (e.v_s_hat - e.v_s) ** 2)))

    t, ref, flown = vel_rmse(tuned), vel_rmse(true_noise), vel_rmse(as_flown_weights)
    assert t <= 1.10 * ref  # stated margin: 10 % of the filter with the true R
    assert t < 0.5 * flown  # the as-flown weights are wrong for this DVL


def test_ekf_fit_with_truth_and_a_holdout(tmp_path_factory, merlin):
    cfg, model = merlin
    run, truth, _ = simulated(tmp_path_factory, "tour", seed=1)
    drift, _, _ = simulated(tmp_path_factory, "drift", seed=3)
    r = tune("ekf", [run], [], cfg, ControlConfig(), model, truths=[truth])
    s = r.summary
    assert s["rmse_after"]["velocity_m_s"] <= s["rmse_before"]["velocity_m_s"] + 1e-12
    assert np.isfinite(s["nees_before"]) and np.isfinite(s["nees_after"])
    # least estimation error is not a consistent filter: its depth NIS collapses, and the fit says so
    assert not r.converged and any(w.startswith("depth: mean NIS per degree of freedom") for w in s["not_converged"])
    # cross-validation: fitted on the tour, scored on the drift test
    s = tune("ekf", [run], [], cfg, ControlConfig(), model, holdout=[drift]).summary
    assert s["holdout"]["nll_per_update_after"] < s["holdout"]["nll_per_update_before"]


def _log_only(tmp_path_factory, scenario, seed, duration):
    """The simulated TOGSNAV log alone (no PLC trace, as a DVL/INS log arrives)."""
    from dpreplay.config import load_rig
    from dpreplay.ingest import ingest_files

    _, _, paths = simulated(tmp_path_factory, scenario, seed=seed, duration=duration)
    return ingest_files([paths["log"]], load_rig(None))


@pytest.mark.parametrize("process", ["inertial", "kinematic"])
def test_ekf_fit_converges_without_a_plc_trace_and_improves_a_held_out_log(tmp_path_factory, merlin, process):
    """Two logs without the PLC trace: the likelihood fit converges, writes the
    model's own densities (the inertial model's velocity, current and accelerometer
    bias; the kinematic model's velocity and current, not the bias it does not
    have), leaves the filter consistent, and scores better on a third log it did
    not see (a drift test of another seed: the drift log pulls the kinematic
    velocity density down to 4e-5 (m/s)^2/s, which a held-out tour's manoeuvres
    exceed; fitted on two tours the density is 8e-5 and a third tour improves, but
    the vertical filter's q_depth stays unidentified there). The logs have
    accelerations: the inertial model runs by itself, the kinematic one when set."""
    cfg, model = merlin
    cfg = replace(cfg, horizontal=replace(cfg.horizontal, model="auto" if process == "inertial" else process))
    runs = [_log_only(tmp_path_factory, "tour", 2, 240.0), _log_only(tmp_path_factory, "drift", 4, 240.0)]
    held = _log_only(tmp_path_factory, "drift", 6, 240.0)
    r = tune("ekf", runs, [], cfg, ControlConfig(), model, holdout=[held])
    assert r.converged, r.warnings
    h = r.fragment["estimators"]["horizontal"]
    assert "kinematic_q_current" in h and "q_bias_no_tau" not in h
    if process == "kinematic":
        assert "kinematic_q_v" in h and "inertial_q_v" not in h
        assert "q_bias" not in r.summary["horizontal"]["params"]
        assert h["kinematic_q_v"] != cfg.horizontal.kinematic_q_v  # fitted, not the default passed through
        assert h["kinematic_q_window"] == 0.0  # the fitted density runs, not one matched over it
    else:
        assert "inertial_q_v" in h and "inertial_q_bias" in h and "kinematic_q_v" not in h
        assert h["inertial_q_v"] != cfg.horizontal.inertial_q_v
        assert h["acc_noise"] == "config"  # the fitted density runs, not the log's accelerometer figure over it
    for g in ("bottom_track", "water_track"):
        a = r.summary["nis_after"][g]
        assert 0.8 < a["nis_mean"] / a["dof"] < 1.25, g
    s = r.summary["holdout"]
    assert s["nll_per_update_after"] < s["nll_per_update_before"]


def test_ekf_fit_is_deterministic_whatever_the_thread_count(tmp_path_factory, merlin):
    cfg, model = merlin
    run, truth, _ = simulated(tmp_path_factory, "tour", seed=1, duration=180)  # long enough to turn, short to fit
    out = []
    for threads in (1, 2):
        out.append(tune("ekf", [run], [], cfg, ControlConfig(), model, truths=[truth], threads=threads).fragment)
    assert out[0] == out[1]


def test_damping_recovered_from_a_simulated_identification_log(tmp_path, merlin):
    """A plant with 20 % more surge+ and 10 % more sway damping than the model,
    flown through speed steps without unmodelled forces: the log fit finds it
    within 5 %. (With the default 20 N slowly varying disturbance the 30 s steps
    carry 10-20 % errors: identification runs need longer steps.)"""
    from dpreplay.io.mcapio import load_run
    from dpreplay.sim.io import save_result
    from dpreplay.sim.trials import PLC_SIGNALS, TRIALS, run_trial

    cfg, model = merlin
    plant = replace(model, D_q=model.D_q * np.array([1.2, 1.1, 1, 1, 1, 1]), D_q_neg=model.D_q_neg * np.array([1.0, 1.1, 1, 1, 1, 1]))
    tr = replace(TRIALS["speed_steps"], disturbance=(0.0, 0.0, 20.0))
    res = run_trial(tr, model, seed=2, plant=plant)
    paths = save_result(res, tr, str(tmp_path / "ss.log"), rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1",
                        signals=PLC_SIGNALS, run_out=str(tmp_path / "ss.mcap"))
    r = tune("damping", [load_run(paths["run"])], [], cfg, ControlConfig(), model)
    d = r.fragment["vehicle"]["damping"]
    assert d["quadratic"][0] == pytest.approx(1.2 * 1321, rel=0.05)
    assert d["quadratic_negative"][0] == pytest.approx(1221, rel=0.05)
    assert d["quadratic"][1] == pytest.approx(1.1 * 2525, rel=0.05)
    assert d["quadratic_negative"][1] == pytest.approx(1.1 * 2525, rel=0.05)


def test_damping_recovered_from_a_simulated_tour_of_another_plant(tmp_path, merlin):
    """A tour (turns, speed changes, a current) flown by a plant with 15 % more surge
    and 20 % more sway damping than the model: the log fit, with the rigid-body
    Coriolis force of the turns taken out of the accelerations, finds both axes
    within 5 % (without it sway came out 13 % high on this seed, 53 % low on the
    next). On seed 2 the reverse directions are excited only below 0.16 m/s through
    the water, where the estimated current's error dominates u_r^2: sway is still
    29 % low there (issue 24)."""
    from dpreplay.io.mcapio import load_run
    from dpreplay.sim.io import write_simulation
    from dpreplay.sim.scenarios import SCENARIOS

    cfg, model = merlin
    scale = np.array([1.15, 1.2, 1, 1, 1, 1])
    plant = replace(model, D_q=model.D_q * scale, D_q_neg=model.D_q_neg * scale)
    paths = write_simulation(SCENARIOS["tour"], str(tmp_path / "tour.log"), seed=1, duration_s=None, rate_hz=10.0,
                             latitude_deg=58.5, spec_name="ikm1", run_out=str(tmp_path / "tour.mcap"), plant=plant)
    r = tune("damping", [load_run(paths["run"])], [], cfg, ControlConfig(), model)
    d = r.fragment["vehicle"]["damping"]
    assert d["quadratic"][0] == pytest.approx(plant.D_q[0], rel=0.05)
    assert d["quadratic"][1] == pytest.approx(plant.D_q[1], rel=0.05)


def test_damping_from_a_log_that_does_not_excite_says_so(tmp_path_factory, merlin):
    cfg, model = merlin
    run, _, _ = simulated(tmp_path_factory, "drift", seed=3)
    r = tune("damping", [run], [], cfg, ControlConfig(), model)
    assert not r.converged and any("does not excite" in w for w in r.warnings)


def test_controller_tuning_improves_the_cost_deterministically(merlin):
    from dpreplay.tune.controller import fit_controller

    cfg, model = merlin
    from dpreplay.tune.controller import evaluate

    a = fit_controller(ControlConfig(), model, seed=0, maxfev=8)
    b = fit_controller(ControlConfig(), model, seed=0, maxfev=8)
    assert a.fragment == b.fragment
    # eight evaluations are not a converged search: the fit says so (it once wrote converged: True)
    assert not a.converged and "Maximum number of function evaluations" in a.warnings[0]
    # the cost reported for the new gains is what an independent closed-loop evaluation of them gives
    la = a.summary["lambda_after"]
    base = ControlConfig()
    tuned = replace(base, lambda_eta=(la["position"],) * 3 + base.lambda_eta[3:5] + (la["heading"],),
                    lambda_nu=(la["velocity"],) * 3 + base.lambda_nu[3:5] + (la["velocity"],))
    assert tuned.lambda_eta != base.lambda_eta  # the search moved
    assert evaluate(tuned, model, 0, None)["cost"] == pytest.approx(a.summary["after"]["cost"], rel=1e-9)
    # and improved: the tuned gains cost less than the defaults, both evaluated independently
    assert evaluate(tuned, model, 0, None)["cost"] < evaluate(base, model, 0, None)["cost"]
    assert evaluate(base, model, 0, None)["cost"] == pytest.approx(a.summary["before"]["cost"], rel=1e-9)


def test_cli_tune_writes_a_fragment_that_replay_takes(tmp_path, tmp_path_factory):
    r = CliRunner()
    frag = tmp_path / "d.toml"
    res = r.invoke(main, ["tune", TOW, "--target", "damping", "-o", str(frag), "--report", str(tmp_path / "d.html"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["converged"] and round(out["summary"]["fits"]["drag_surge_neg_N"]["d_q"]) == 1221
    d = tomllib.loads(frag.read_text())
    assert set(d) == {"vehicle"} and set(d["vehicle"]) == {"damping"}  # a fragment changes only what it names
    html = (tmp_path / "d.html").read_text()
    assert html.count("data:image/png;base64,") == 3
    run, _, paths = simulated(tmp_path_factory, "drift", seed=3)
    res = r.invoke(main, ["replay", paths["run"], "-o", str(tmp_path / "o.mcap"), "--config", str(frag), "--no-control"])
    assert res.exit_code == 0, res.output
    res = r.invoke(main, ["tune", paths["run"], "--target", "damping", "-o", str(tmp_path / "x.toml")])
    assert res.exit_code == 1 and "did not converge" in res.output
    res = r.invoke(main, ["tune", TOW, "--target", "thruster", "-o", str(tmp_path / "t.toml")])  # a drag table is no pull test
    assert res.exit_code == 2 and "pull-test table" in res.output


def test_thruster_map_recovered_from_a_simulated_pull_test():
    """A 'true' thruster F = 0.31 (|f| - 2.5)^2 measured at 12 frequencies with
    15 N load-cell noise: k within 5 %; f0 within two of the fit's own standard
    deviations (0.56 Hz here: 12 points at 15 N cannot pin the offset closer), and
    that standard deviation is what the scatter of refits with new noise shows."""
    rng = np.random.default_rng(5)
    f = np.linspace(10, 83, 12)
    F = 0.31 * (f - 2.5) ** 2 + rng.normal(0, 15, len(f))
    r = fit_pull_test(f, F)
    fit = r.summary["fits"]["positive"]
    assert fit["k"] == pytest.approx(0.31, rel=0.05) and abs(fit["f0"] - 2.5) < 2 * fit["f0_std"] < 1.5
    refits = [fit_pull_test(f, 0.31 * (f - 2.5) ** 2 + rng.normal(0, 15, len(f))).summary["fits"]["positive"]["f0"]
              for _ in range(40)]
    assert np.std(refits) == pytest.approx(fit["f0_std"], rel=0.35)


def test_damping_and_thrust_gain_recovered_together_from_a_simulated_log(tmp_path, merlin):
    """The thrusters give 85 % of what the map promises and the surge damping is 20 %
    higher: from the speed steps of a log both come out within 5 %, and the
    fragment rescales the thruster map (k significantly below 1)."""
    from dpreplay.io.mcapio import load_run
    from dpreplay.sim.io import save_result
    from dpreplay.sim.trials import PLC_SIGNALS, TRIALS, run_trial

    cfg, model = merlin
    plant = replace(model, D_q=model.D_q * np.array([1.2, 1.0, 1, 1, 1, 1]))
    tr = replace(TRIALS["speed_steps"], disturbance=(0.0, 0.0, 20.0))
    res = run_trial(tr, model, seed=2, plant=plant, thrust_gain=np.full(8, 0.85))
    paths = save_result(res, tr, str(tmp_path / "g.log"), rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1",
                        signals=PLC_SIGNALS, run_out=str(tmp_path / "g.mcap"))
    r = tune("damping", [load_run(paths["run"])], [], cfg, ControlConfig(), model)
    g = r.summary["thrust_gain"]
    assert g["surge"]["k"] == pytest.approx(0.85, rel=0.05) and g["sway"]["k"] == pytest.approx(0.85, rel=0.05)
    d = r.fragment["vehicle"]["damping"]
    assert d["quadratic"][0] == pytest.approx(1.2 * 1321, rel=0.05) and d["quadratic"][1] == pytest.approx(2525, rel=0.05)
    th = r.fragment["vehicle"]["thrusters"]
    assert th["map"] == "table" and th["thrust_gain_fitted"] == pytest.approx(0.85, rel=0.05)


def test_a_tour_does_not_identify_the_thrust_gain_and_says_so(tmp_path_factory, merlin):
    """A tour at one speed each way once gave a sway thrust gain of 0.516 +- 0.009 (the
    plant has 1.0): with a direction unexcited, k is not fitted and the fit says which
    samples it used."""
    cfg, model = merlin
    run, _, _ = simulated(tmp_path_factory, "tour", seed=1)
    r = tune("damping", [run], [], cfg, ControlConfig(), model)
    g = r.summary["thrust_gain"]
    assert not g["surge"]["identifiable"] and not g["sway"]["identifiable"] and g["sway"]["k"] == 1.0
    assert "thrusters" not in r.fragment["vehicle"]  # the map is not rescaled
    assert any(w.startswith("sway thrust gain: not identifiable") for w in r.warnings)
    used = r.summary["fits"]["surge quadratic"]
    assert used["samples"] > 100 and used["speed_m_s"][1] > 0.3


def test_a_joint_damping_fit_lists_each_run_and_the_one_that_disagrees(tmp_path, merlin):
    """Six identification dives (seeded), the sixth with 60 % more damping (a fouled
    or differently outfitted vehicle): the joint fit's per-Run table flags that one
    and none of the others."""
    from dpreplay.io.mcapio import load_run
    from dpreplay.sim.io import PlantDrift, write_simulation
    from dpreplay.sim.trials import TRIALS

    runs = []
    for i in range(6):
        plant = PlantDrift(damping=0.6 if i == 5 else 0.0).plant(replay_settings()[1], 1.0)
        p = write_simulation(TRIALS["speed_steps"], str(tmp_path / f"s{i}.log"), seed=200 + i, duration_s=None,
                             rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1", run_out=str(tmp_path / f"s{i}.mcap"),
                             plant=plant)
        runs.append(load_run(p["run"]))
    cfg, model = replay_settings()
    res = tune("damping", runs, [], cfg, ControlConfig(), model)
    per = res.summary["per_run"]
    assert [p["disagrees"] for p in per] == [False] * 5 + [True]
    assert per[5]["damping_scale"] > 1.3 * np.median([p["damping_scale"] for p in per[:5]])
    assert res.summary["damping_scale"] is not None
    # the same joint fit through the CLI, the per-Run work on a LocalCluster of two workers that read the files
    paths = [str(tmp_path / f"s{i}.mcap") for i in range(6)]
    r = CliRunner().invoke(main, ["tune", *paths, "--target", "damping", "-o", str(tmp_path / "dask.toml"), "--json",
                                  "--scheduler", "local", "--workers", "2"])
    assert r.exit_code in (0, 1), r.output
    dask = json.loads(r.output[:r.output.rindex("}") + 1])
    assert dask["fragment"] == json.loads(json.dumps(res.fragment))
    from dpreplay.text import dumps

    assert dask["summary"]["per_run"] == json.loads(dumps(res.summary["per_run"]))
    r = CliRunner().invoke(main, ["tune", paths[0], "--target", "ekf", "-o", str(tmp_path / "e.toml"), "--scheduler", "local"])
    assert r.exit_code == 2 and "joint damping fit" in r.output


def test_the_staged_ekf_search_reaches_the_single_searchs_optimum(tmp_path_factory, merlin):
    """On a log long enough for the excerpt stage (25 min at 10 Hz), the staged
    search ends where one unscaled search on the whole log ends (the former method):
    the same NLL within the stopping rule's 0.01 per step times a few steps, and the
    identifiable values within a tenth of a decade. A noise the data only bound
    (q_velocity: any value below ~1e-9 fits, the configured 2.5e-4 is thousands
    worse) is written as fitted and called bounded; one the data cannot see at all
    (q_position: the position is never measured) keeps its configured value."""
    import dpreplay.tune.ekf as ekf
    from dpreplay.replay import estimator_inputs, resolution_of
    from dpreplay.tune.ekf import fit_ekf

    cfg, model = merlin
    run, _, _ = simulated(tmp_path_factory, "tour", seed=2, duration=1500)
    df = estimator_inputs(run)
    assert len(df) >= ekf.COARSE_MIN
    staged = fit_ekf([df], cfg, model, resolutions=[resolution_of(run)])
    single = fit_ekf([df], cfg, model, resolutions=[resolution_of(run)], staged=False)
    for which in ("horizontal", "vertical"):
        a, b = staged.summary[which], single.summary[which]
        assert abs(a["objective"] - b["objective"]) < 0.5, which
        for name, p in a["params"].items():
            if p["identifiable"] and b["params"][name]["identifiable"]:
                assert p["log10"] == pytest.approx(b["params"][name]["log10"], abs=0.1), (which, name)
    h = staged.summary["horizontal"]["params"]
    assert h["q_position"]["configured_worse_by"] == 0.0 and not h["q_position"]["bound_only"]
    assert h["q_position"]["value"] == pytest.approx(cfg.horizontal.q["N"])
    assert h["q_velocity"]["bound_only"] and h["q_velocity"]["configured_worse_by"] > 100
    assert h["q_velocity"]["value"] < 1e-3 * cfg.horizontal.q["u_s"]
    assert any("q_velocity: only bounded" in w for w in staged.warnings)
