"""Bottom track's noise from the instrument that wrote the log (estimators/instrument.py):
the Workhorse Navigator table of the thesis (app. F.2), RDI's error-velocity scaling,
and what replay, the config and tune do with the figure."""

import os

import numpy as np
import pytest

from conftest import REAL_DVL
from dpreplay.config import ConfigError, estimator_config, load_rig, replay_settings
from dpreplay.estimators.diagnostics import gap_limits
from dpreplay.estimators.instrument import MIN_READINGS, bt_noise, error_velocity_sigma, published_bt_sigma
from dpreplay.estimators.ping import DVL_REPORT, PING_READINGS, first_readings
from dpreplay.ingest import ingest_files
from dpreplay.parsers.rdi_coords import beam_to_instrument
from dpreplay.replay import instrument_of, replay


@pytest.mark.parametrize("freq, speed, sigma", [
    (300, 1.0, 0.003), (300, 3.0, 0.006), (300, 5.0, 0.008),  # thesis app. F.2, WHN 300
    (600, 1.0, 0.003), (600, 3.0, 0.005), (600, 5.0, 0.006),  # WHN 600
    (1200, 1.0, 0.003), (1200, 3.0, 0.004), (1200, 5.0, 0.005),  # WHN 1200
])
def test_the_published_single_ping_figures_are_the_thesis_table(freq, speed, sigma):
    assert published_bt_sigma(freq, speed) == pytest.approx(sigma)


def test_the_published_figure_between_and_beyond_the_table_and_per_ensemble():
    assert published_bt_sigma(600, 2.0) == pytest.approx(0.004)  # halfway between 0.3 and 0.5 cm/s
    assert published_bt_sigma(300, 4.0) == pytest.approx(0.007)
    assert published_bt_sigma(1200, 0.1) == pytest.approx(0.003)  # below 1 m/s: the 1 m/s figure
    assert published_bt_sigma(300, 9.0) == pytest.approx(0.008)  # above 5 m/s: held
    assert published_bt_sigma(150, 3.0) == published_bt_sigma(300, 3.0)  # the nearest head, in octaves
    assert published_bt_sigma(2400, 3.0) == published_bt_sigma(1200, 3.0)
    assert published_bt_sigma(600, 3.0, pings=4) == pytest.approx(0.005 / 2)  # an ensemble of 4 pings
    assert np.isnan(published_bt_sigma(None, 1.0)) and np.isnan(published_bt_sigma(0, 1.0))


def test_rdi_scales_the_error_velocity_to_the_horizontal_noise():
    """The premise of the error-velocity figure: with independent beam errors, the
    parser's four-beam solution gives var(e) = var(X) = var(Y) (e = (a / sqrt 2)
    (b1 + b2 - b3 - b4), X = a (b1 - b2): both 2 a^2 sigma_b^2)."""
    rng = np.random.default_rng(11)
    b = 0.01 * rng.standard_normal((40000, 4))
    xyz, e, used = beam_to_instrument(b, 30.0, True)
    assert (used == 4).all()
    v = np.var(xyz[:, :2], axis=0)
    assert np.var(e) == pytest.approx(v[0], rel=0.03) and np.var(e) == pytest.approx(v[1], rel=0.03)
    sig, n = error_velocity_sigma(e)
    assert n == len(e) and sig == pytest.approx(np.sqrt(v.mean()), rel=0.03)


def test_the_error_velocity_figure_is_robust():
    rng = np.random.default_rng(5)
    e = 0.004 * rng.standard_normal(2000)
    e[::10] = 0.09  # one in ten wild
    sig, n = error_velocity_sigma(e)
    assert n == 2000 and 0.0038 < sig < 0.0048  # the MAD of a 10 % contaminated normal: about 1.1 sigma
    few = np.full(200, np.nan)
    few[:MIN_READINGS - 1] = 0.004
    assert np.isnan(error_velocity_sigma(few)[0])


def test_the_figure_is_judged_on_the_ping_intervals_first_readings():
    """The readings the ping interval is judged on, so a live stream knows both at
    once and replay of any longer log finds the same."""
    n = 100
    dvl = np.full((n, len(DVL_REPORT)), np.nan)
    dvl[::2, 0] = 1.0  # a reading every other sample
    first = first_readings(dvl)
    assert first.sum() == PING_READINGS + 1 and np.flatnonzero(first)[-1] == 2 * PING_READINGS


def test_the_published_figure_is_the_floor_and_the_fallback():
    u, v = np.full(60, 3.0), np.zeros(60)
    quiet = bt_noise(np.zeros(60), u, v, 300, 1)  # a quantised error velocity of 0 is not a noiseless DVL
    assert quiet.source == "error velocity" and quiet.sigma == pytest.approx(0.006) and quiet.why.endswith("which is used")
    no_e = bt_noise(np.full(60, np.nan), u, v, 1200, 4)
    assert no_e.source == "published" and no_e.sigma == pytest.approx(0.004 / 2) and "4 ping" in no_e.why
    none = bt_noise(np.full(60, np.nan), u, v)
    assert none.source == "" and np.isnan(none.sigma)


@pytest.fixture(scope="module")
def rdi_run():
    return ingest_files([os.path.join(REAL_DVL, "RDI_withBT.000")], load_rig(None))


def test_replay_takes_a_pd0_logs_own_figure_and_a_given_r_wins(rdi_run):
    assert instrument_of(rdi_run) == {"frequency_khz": 600, "bt_pings": 2}
    cfg, model = replay_settings()
    d = replay(rdi_run, cfg, model).meta["replay"]["diagnostics"]
    nz, step = d["bottom_track_noise"], 0.001  # PD0 bottom track in mm/s
    # its first readings come before the bottom: the published figure of a 600 kHz head, 2 pings per ensemble
    assert nz["used"] and nz["source"] == "published" and nz["sigma_mps"] == pytest.approx(0.003 / np.sqrt(2))
    assert d["bottom_track"]["r"]["u_bt"]["configured"] == pytest.approx(nz["sigma_mps"] ** 2 + step ** 2 / 12)
    cfg2, _ = replay_settings(sets=["estimators.horizontal.r.u_bt=2e-5", "estimators.horizontal.r.v_bt=2e-5"])
    assert cfg2.horizontal.bt_noise == "config"
    d2 = replay(rdi_run, cfg2, model).meta["replay"]["diagnostics"]
    assert not d2["bottom_track_noise"]["used"]
    assert d2["bottom_track"]["r"]["u_bt"]["configured"] == pytest.approx(2e-5 + step ** 2 / 12)


def test_a_river_boats_figure_is_its_error_velocity():
    run = ingest_files([os.path.join(REAL_DVL, "winriver02_transect.PD0")], load_rig(None))
    cfg, model = replay_settings()
    nz = replay(run, cfg, model).meta["replay"]["diagnostics"]["bottom_track_noise"]
    e = run.streams["pd0"]["e_bt"].to_numpy(float)
    dvl = run.streams["pd0"].reindex(columns=list(DVL_REPORT)).to_numpy(float)
    assert nz["source"] == "error velocity" and nz["readings"] >= MIN_READINGS
    assert nz["sigma_mps"] == pytest.approx(error_velocity_sigma(e[first_readings(dvl)])[0])
    assert nz["sigma_mps"] > 3 * published_bt_sigma(1200, 0.5)  # a boat on a river is far noisier than the data sheet


def test_a_config_that_gives_bottom_tracks_r_uses_it_unless_it_says_otherwise():
    assert estimator_config({}, "x").horizontal.bt_noise == "instrument"
    assert estimator_config({"estimators": {"horizontal": {"r": {"v_bt": 1e-5}}}}, "x").horizontal.bt_noise == "config"
    both = {"estimators": {"horizontal": {"r": {"u_bt": 1e-5}, "bt_noise": "instrument"}}}
    assert estimator_config(both, "x").horizontal.bt_noise == "instrument"
    assert estimator_config({"estimators": {"horizontal": {"r": {"u_wt": 1e-3}}}}, "x").horizontal.bt_noise == "instrument"
    with pytest.raises(ConfigError, match="bt_noise"):
        estimator_config({"estimators": {"horizontal": {"bt_noise": "datasheet"}}}, "x")
    assert estimator_config({}, "x", variant="as-flown").horizontal.bt_noise == "config"  # the PLC's R


def test_the_longest_gap_is_judged_in_the_instruments_pings():
    assert gap_limits() == (5.0, 30.0)
    assert gap_limits(10.68, 35.6) == (10.68, 35.6)  # NE051400.PD0: 3.56 s a ping
    assert gap_limits(3.0, 30.0) == (5.0, 30.0)  # never below the seconds
    run = ingest_files([os.path.join(REAL_DVL, "ADCP_CCE1T_20.000")], load_rig(None))  # one ensemble an hour
    cfg, model = replay_settings()
    d = replay(run, cfg, model).meta["replay"]["diagnostics"]
    assert d["dvl_ping_s"] == pytest.approx(3600.0)
    assert d["depth"]["longest_gap_s"] == pytest.approx(3600.0) and d["depth"]["longest_gap_level"] == "pass"
    # 20 hourly ensembles: no NIS figure can be judged, so the gap and gate figures alone make no pass
    assert d["depth"]["nis_mean_level"] == "n/a" and d["overall"] == "n/a"


def test_no_pass_without_a_judged_nis():
    from dpreplay.estimators.diagnostics import overall

    fig = {"updates": 30, "nis_outside_level": "n/a", "nis_mean_level": "n/a", "longest_gap_level": "pass",
           "gate_rejected_level": "pass", "whiteness": {}}
    assert overall({"depth": fig}) == "n/a"
    assert overall({"depth": dict(fig, longest_gap_level="warn")}) == "warn"  # a warning or a fail still says so
    assert overall({"depth": dict(fig, nis_mean_level="pass")}) == "pass"


def test_the_report_and_replay_say_which_noise_ran(rdi_run, tmp_path):
    from click.testing import CliRunner

    from dpreplay.cli import main
    from dpreplay.io.mcapio import save_run
    from dpreplay.provenance import of_run

    cfg, model = replay_settings()
    rows = dict(of_run(replay(rdi_run, cfg, model)))
    assert rows["bottom-track noise"].startswith("2.1 mm/s per axis, the log's own: published single-ping figure (600 kHz")
    save_run(rdi_run, str(tmp_path / "a.mcap"))
    r = CliRunner().invoke(main, ["replay", str(tmp_path / "a.mcap"), "-o", str(tmp_path / "b.mcap"),
                                  "--set", "estimators.horizontal.bt_noise=config"])
    assert r.exit_code == 0, r.output
    assert "bottom-track noise 3.2 mm/s per axis, configured (estimators.horizontal.bt_noise=config; the log's own " \
           "would be 2.1 mm/s" in r.output


def test_live_fills_what_its_first_pieces_did_not_say_of_the_instrument():
    """A PD0 stream whose first pieces carry no bottom-track block learns BP from a
    later one, as ingest of the whole capture finds it; what is known stays."""
    from dpreplay.live import _fill_instrument

    meta = {"resolution": {}, "instrument": {"frequency_khz": 600, "bt_pings": None}}
    _fill_instrument(meta, {"frequency_khz": 1200, "bt_pings": 2})
    assert meta["instrument"] == {"frequency_khz": 600, "bt_pings": 2}
    bare = {"resolution": {}}
    _fill_instrument(bare, None)
    assert bare == {"resolution": {}}
    _fill_instrument(bare, {"frequency_khz": 300, "bt_pings": None})
    assert bare["instrument"] == {"frequency_khz": 300}


def test_the_accelerometers_noise_is_found_under_the_vehicles_own_acceleration():
    """1.4826 MAD of successive differences over root 2: white noise of 0.02 m/s^2
    on a slowly varying acceleration (a 0.1 m/s^2 swell of 8 s) at 10 Hz is found
    within 5 %, NaN readings skipped; fewer than 10 differences give NaN."""
    from dpreplay.estimators.instrument import accelerometer_sigma

    rng = np.random.default_rng(41)
    t = np.arange(3000) * 0.1
    f = np.column_stack([0.1 * np.sin(2 * np.pi * t / 8.0), 0.05 * np.cos(2 * np.pi * t / 8.0)])
    f = f + rng.normal(0, [0.02, 0.01], f.shape)
    f[::7, 0] = np.nan
    assert accelerometer_sigma(f) == pytest.approx(0.02, rel=0.05)  # the larger axis
    assert np.isnan(accelerometer_sigma(f[:9]))


def test_the_inertial_density_is_the_logs_figure_where_larger_and_a_given_one_wins():
    from dataclasses import replace

    from dpreplay.estimators.params import HorizontalParams, inertial_q_v

    p = HorizontalParams()
    assert inertial_q_v(p, 0.1, 0.01) == p.inertial_q_v  # 1e-5 from the log: the configured 3e-5 floor
    assert inertial_q_v(p, 0.1, 0.05) == pytest.approx(0.05 ** 2 * 0.1)  # a noisier unit
    assert inertial_q_v(p, np.inf, np.nan) == p.inertial_q_v
    assert inertial_q_v(replace(p, acc_noise="config"), 0.1, 0.05) == p.inertial_q_v
    cfg, _ = replay_settings(sets=["estimators.horizontal.inertial_q_v=2e-5"])
    assert cfg.horizontal.acc_noise == "config" and cfg.horizontal.inertial_q_v == 2e-5
    cfg, _ = replay_settings(sets=["estimators.horizontal.kinematic_q_v=1e-2"])  # so does a kinematic density
    assert cfg.horizontal.kinematic_q_window == 0.0 and cfg.horizontal.kinematic_q_v == 1e-2
    cfg, _ = replay_settings(sets=["estimators.horizontal.kinematic_q_v=1e-2",
                                   "estimators.horizontal.kinematic_q_window=5"])
    assert cfg.horizontal.kinematic_q_window == 5.0
