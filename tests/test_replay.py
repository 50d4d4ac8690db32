"""Replay on simulated logs with ground truth (the ch. 8 / 9.1 estimator tests)."""

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from conftest import simulated
from dpreplay.cli import main
from dpreplay.config import replay_settings
from dpreplay.estimators.params import AS_FLOWN, EstimatorConfig
from dpreplay.replay import replay


@pytest.fixture(scope="module")
def merlin():
    return replay_settings()[1]


def _joined(run, truth):
    e = run.streams["estimates"]
    return pd.merge_asof(e, truth, on="t")


def test_drift_test_with_fixed_position_stays_within_centimetres(tmp_path_factory, merlin):
    """9.1.1: gripped to an installation for 10 minutes."""
    run, truth, _ = simulated(tmp_path_factory, "drift", seed=3)
    nav = run.streams["togsnav"]
    # without a position reference the DVL noise integrates to a random walk:
    # sigma_N(T) = sigma_u sqrt(T h) per axis; 3 sigma of the 2-D error is the bound
    sigma_u = float(np.nanstd(nav.u_bt))
    T, h = float(nav.t.iloc[-1]), 0.1
    bound = 3 * np.sqrt(2) * sigma_u * np.sqrt(T * h)
    assert bound < 0.12
    for cfg in (EstimatorConfig(), AS_FLOWN):
        out = replay(run, cfg, merlin)
        m = _joined(out, truth)
        drift = np.hypot(m.N_hat - m.N, m.E_hat - m.E)
        assert drift.max() < bound, (cfg.variant, drift.max(), bound)
        assert drift.max() < 0.08  # "a few centimetres" over 10 minutes
        # the README's figures (seed 3), pinned: 3.9 cm corrected, 3.3 cm as flown
        assert drift.max() == pytest.approx({"corrected": 0.039, "as-flown": 0.033}[cfg.variant], rel=0.25)
        assert out.meta["replay"]["diagnostics"]["finite"]


def test_tour_returns_to_its_start_point(tmp_path_factory, merlin):
    """9.1.2: a 30 m x 15 m tour with a 20 s DVL outage, back to the start."""
    run, truth, _ = simulated(tmp_path_factory, "tour", seed=1)
    out = replay(run, EstimatorConfig(), merlin, smooth=True)
    m = _joined(out, truth)
    err = np.hypot(m.N_hat - m.N, m.E_hat - m.E).to_numpy()
    t = m.t.to_numpy()
    before, after = err[np.searchsorted(t, 199.0)], err[np.searchsorted(t, 221.0)]
    # the 20 s outage (200-220 s) at up to 0.5 m/s is carried by the model and the water track; when
    # bottom track returns it passes its gate and the position takes no jump: the error the outage
    # left stays, and nothing after it adds to it
    assert before < 0.05 and after < 0.30  # measured: 0.21 m (0.2 % of the 104 m of track)
    assert err[-1] < after + 0.05 and err.max() < 0.35
    assert err[-1] == pytest.approx(0.21, rel=0.25)  # the README's figure (seed 1), pinned
    assert np.sqrt(np.mean((m.u_s_hat - m.u_s) ** 2)) < 0.01
    # the smoother is at least as good as the filter over the run
    s = pd.merge_asof(out.streams["smoothed"], truth, on="t")
    rms = lambda a, b: float(np.sqrt(np.mean(a ** 2 + b ** 2)))  # noqa: E731
    assert rms(s.N_hat_smooth - s.N, s.E_hat_smooth - s.E) <= 1.05 * rms(m.N_hat - m.N, m.E_hat - m.E)
    # the outage shows in the DVL logic: dead reckoning, then unsuitable, then a new uptime
    ev = out.events[out.events.stream == "dvl_lock"]
    assert (ev.detail == "dead_reckoning -> unsuitable").any() and (ev.detail == "acquiring -> locked").any()
    assert out.streams["dvl_lock"]["dvl_state"].isin([0, 1, 2, 3, 4]).all()
    # the estimated current follows the simulated one (water track in the corrected variant)
    assert np.sqrt(np.mean((m.N_c_hat - m.N_c) ** 2 + (m.E_c_hat - m.E_c) ** 2)) < 0.03


def test_the_as_flown_filter_uses_no_tau_and_no_current(tmp_path_factory, merlin):
    run, truth, _ = simulated(tmp_path_factory, "tour", seed=1)
    out = replay(run, AS_FLOWN, merlin)
    e = out.streams["estimates"]
    assert (e.N_c_hat == 0).all() and (e.E_c_hat == 0).all()
    m = _joined(out, truth)
    err = np.hypot(m.N_hat - m.N, m.E_hat - m.E).to_numpy()
    # the README's figures, pinned: 0.98 m at the end, 3.6 m at worst (its velocity weights make it lag)
    assert err[-1] == pytest.approx(0.98, rel=0.25) and err.max() == pytest.approx(3.6, rel=0.25)
    assert out.streams["innovations"]["nu_u_wt"].isna().all()


def test_descent_depth_estimator(tmp_path_factory, merlin):
    run, truth, _ = simulated(tmp_path_factory, "descent", seed=2)
    out = replay(run, EstimatorConfig(), merlin)
    m = _joined(out, truth)
    assert np.sqrt(np.mean((m.D_hat - m.D) ** 2)) < 0.02
    assert np.sqrt(np.mean((m.D_dot_hat - m.D_dot) ** 2)) < 0.03
    # the DVL finds the bottom at 30 m altitude (20 m depth over a 50 m seabed)
    lk = out.streams["dvl_lock"]
    first = lk.t[lk.dvl_state > 0].iloc[0]
    alt = np.interp(first, truth.t, truth.altitude)
    assert alt == pytest.approx(30.0, abs=0.2)


def test_replaying_a_replayed_run_replaces_and_does_not_stack(tmp_path_factory, merlin):
    run, _, _ = simulated(tmp_path_factory, "drift", seed=3)
    a = replay(run, EstimatorConfig(), merlin)
    b = replay(a, EstimatorConfig(), merlin)
    assert set(a.streams) == set(b.streams)
    assert len(a.events) == len(b.events)
    pd.testing.assert_frame_equal(a.streams["estimates"], b.streams["estimates"])


def test_simulation_is_reproducible(tmp_path):
    from dpreplay.sim.scenarios import SCENARIOS, run_scenario

    m = replay_settings()[1]
    a = run_scenario(SCENARIOS["tour"], m, seed=7, duration_s=60)
    b = run_scenario(SCENARIOS["tour"], m, seed=7, duration_s=60)
    c = run_scenario(SCENARIOS["tour"], m, seed=8, duration_s=60)
    assert a.lines == b.lines and a.lines != c.lines


def test_simulated_lines_carry_the_9_99_saturation_when_the_bottom_is_lost():
    from dpreplay.sim.scenarios import SCENARIOS, run_scenario

    res = run_scenario(SCENARIOS["tour"], replay_settings()[1], seed=1, duration_s=230)
    lost = ~res.truth["bottom_lock"].to_numpy()
    assert lost.any()
    i = int(np.flatnonzero(lost)[0])
    fields = res.lines[i].split(" ", 1)[1].split(",")
    assert fields[7:9] == ["-9.99", "-9.99"] and fields[9:13] == ["000.00"] * 4


def test_cli_simulate_then_replay(tmp_path):
    r = CliRunner()
    log = tmp_path / "d.log"
    res = r.invoke(main, ["simulate", "drift", "-o", str(log), "--run", str(tmp_path / "d.mcap"), "--duration", "60", "--json"])
    assert res.exit_code == 0, res.output
    assert set(json.loads(res.output)) == {"log", "truth", "plc", "rig", "run"}
    res = r.invoke(main, ["replay", str(tmp_path / "d.mcap"), "-o", str(tmp_path / "o.mcap"), "--smooth", "--json",
                          "--set", "estimators.lock.uptime_s=8"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["variant"] == "corrected" and d["diagnostics"]["bottom_track"]["updates"] > 500
    from dpreplay.io.mcapio import load_run

    out = load_run(str(tmp_path / "o.mcap"), raw=False)
    assert out.meta["replay"]["config"]["lock"]["uptime_s"] == 8.0
    assert {"estimates", "innovations", "dvl_lock", "checks", "smoothed"} <= set(out.streams)


@pytest.mark.parametrize("args,needle", [
    (["--set", "estimators.nonsense=1"], "estimators.nonsense"),
    (["--set", "estimators.horizontal.q=[1,2]"], "a table keyed by name"),
    (["--set", "estimators.horizontal.r={u_bt=-1}"], "estimators.horizontal.r.u_bt': must be a finite number >= 0"),
    (["--set", "estimators.horizontal.r={w_bt=1}"], "unknown name (known: u_bt, v_bt, u_wt, v_wt)"),
    (["--set", "vehicle.outfits=[\"wings\"]"], "unknown outfit"),
])
def test_cli_replay_bad_settings_exit_2(tmp_path_factory, args, needle):
    run, _, paths = simulated(tmp_path_factory, "drift", seed=3)
    res = CliRunner().invoke(main, ["replay", paths["run"], "-o", str(tmp_path_factory.mktemp("x") / "o.mcap")] + args)
    assert res.exit_code == 2 and needle in res.output


@pytest.mark.parametrize("name", ["adcp_auv_51.pd0", "ND072023.PD0", "RDI_withBT.000", "winriver02_transect.PD0"])
def test_replay_runs_on_every_real_rdi_file(name, merlin):
    """Other people's instruments (AUV, glider, boat, rocking platform): finite
    estimates, a DVL logic that saw their dropouts, diagnostics with levels."""
    import os

    from conftest import REAL_DVL
    from dpreplay.config import RigConfig
    from dpreplay.ingest import ingest_files

    run = ingest_files([os.path.join(REAL_DVL, name)], RigConfig())
    out = replay(run, EstimatorConfig(), merlin, smooth=True)
    d = out.meta["replay"]["diagnostics"]
    from dpreplay.estimators.diagnostics import MIN_UPDATES

    assert d["finite"] and d["overall"] != "n/a"
    for k in ("bottom_track", "water_track", "depth", "altitude"):  # every sensor with statistics has its levels
        if (d.get(k) or {}).get("updates", 0) >= MIN_UPDATES:
            assert d[k]["nis_outside_level"] != "n/a" and d[k]["nis_mean_level"] != "n/a", k
    e = out.streams["estimates"]
    assert len(e) == len(run.streams[run.primary]) and np.isfinite(e.drop(columns="t").to_numpy()).all()
    lock = run.streams[run.primary]["bottom_lock"].astype(bool).to_numpy()
    assert (out.streams["dvl_lock"]["dvl_state"].to_numpy()[lock] > 0).all()  # lock is never "no lock"
