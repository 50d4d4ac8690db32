"""Estimates that hold on real third-party DVL logs (datasets/real-dvl, SOURCES.md):
integrate bottom track with the logged heading and compare; no position jumps;
position sigma that stays meaningful; no traceback, no NaN."""

import os

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import REAL_DVL
from dpreplay.cli import main
from dpreplay.config import load_rig, replay_settings
from dpreplay.ingest import ingest_files
from dpreplay.replay import replay

REAL = sorted(f for f in os.listdir(REAL_DVL) if not f.endswith(".md"))


@pytest.fixture(scope="module")
def replayed():
    cfg, model = replay_settings()
    out = {}
    for f in REAL:
        run = ingest_files([os.path.join(REAL_DVL, f)], load_rig(None))
        out[f] = replay(run, cfg, model)
    return out


def lock_segments(t, lock, min_samples=5):
    d = np.diff(np.concatenate([[0], lock.astype(np.int8), [0]]))
    return [(a, b - 1) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)) if b - a >= min_samples]


def integrated_bottom_track(t, psi, u, v, a, b):
    """N, E travelled from sample a to b: trapezoid of R_z(psi) [u, v] (eq. 3.9)."""
    s = slice(a, b + 1)
    c, sn = np.cos(psi[s]), np.sin(psi[s])
    Nd, Ed = c * u[s] - sn * v[s], sn * u[s] + c * v[s]
    dt = np.diff(t[s])
    return float(np.sum(0.5 * (Nd[1:] + Nd[:-1]) * dt)), float(np.sum(0.5 * (Ed[1:] + Ed[:-1]) * dt))


@pytest.mark.parametrize("name", REAL)
def test_position_follows_bottom_track_in_every_locked_segment(replayed, name):
    """During each segment with continuous lock the change in N_hat, E_hat is
    within 5 % (+2 m) of the bottom-track velocity integrated with the logged heading."""
    out = replayed[name]
    e, nav = out.streams["estimates"], out.streams[out.primary]
    t = e.t.to_numpy()
    N, E = e.N_hat.to_numpy(), e.E_hat.to_numpy()
    lock = nav.bottom_lock.to_numpy(bool)
    for a, b in lock_segments(t, lock):
        dN, dE = integrated_bottom_track(t, nav.psi.to_numpy(), nav.u_bt.to_numpy(), nav.v_bt.to_numpy(), a, b)
        err = np.hypot(N[b] - N[a] - dN, E[b] - E[a] - dE)
        assert err <= 0.05 * np.hypot(dN, dE) + 2.0, (name, t[a], t[b], dN, dE, N[b] - N[a], E[b] - E[a])


@pytest.mark.parametrize("name", REAL)
def test_no_position_jumps_and_finite_bounded_estimates(replayed, name):
    """No step where the position moves more than (|v_hat| + 0.5 m/s) dt + 1 m, plus
    half the position's own sigma (a velocity known only from a noisy water track,
    corrected, moves the position it has integrated: a correction inside the
    filter's own uncertainty, not a jump); the position sigma grows like a random
    walk of the coasting velocity, never to km."""
    out = replayed[name]
    e = out.streams["estimates"]
    t = e.t.to_numpy()
    N, E = e.N_hat.to_numpy(), e.E_hat.to_numpy()
    assert np.isfinite(N).all() and np.isfinite(E).all() and np.isfinite(e.D_hat).all()
    if len(t) > 1:
        step = np.hypot(np.diff(N), np.diff(E))
        v = np.hypot(e.u_s_hat.to_numpy(), e.v_s_hat.to_numpy())[1:]
        sig = np.hypot(e.N_hat_std.to_numpy(), e.E_hat_std.to_numpy())
        allowed = (v + 0.5) * np.diff(t) + 1.0 + 0.5 * np.maximum(sig[1:], sig[:-1])
        assert (step <= allowed).all(), (name, t[1:][step > allowed], step[step > allowed])
    cfg = replay_settings()[0].horizontal
    span = t[-1] - t[0] if len(t) > 1 else 0.0
    # the coasting sigma is the dive's RMS speed over ground (ekf.speed_envelope), 0.3 m/s before any
    sig = max(cfg.coast_sigma_v, float(np.sqrt(np.nanmean(0.5 * (e.u_s_hat ** 2 + e.v_s_hat ** 2)))))
    bound = np.sqrt(2 * sig ** 2 * cfg.coast_tau_s * span) + 50.0
    assert np.nanmax(e.N_hat_std) < bound, (name, np.nanmax(e.N_hat_std), bound)


def test_a_still_instrument_stays_near_its_bottom_track_track(replayed):
    """RDI_withBT.000 sits still (bottom track integrates to about (-0.1, -1.5) m);
    after the 470 s without lock the estimate neither jumps nor wanders off."""
    e = replayed["RDI_withBT.000"].streams["estimates"]
    assert np.hypot(e.N_hat.iloc[-1], e.E_hat.iloc[-1]) < 10.0


def test_the_auv_dive_follows_its_bottom_track(replayed):
    out = replayed["adcp_auv_51.pd0"]
    e, nav = out.streams["estimates"], out.streams["pd0"]
    dN, dE = integrated_bottom_track(e.t.to_numpy(), nav.psi.to_numpy(), nav.u_bt.to_numpy(), nav.v_bt.to_numpy(),
                                     0, len(e) - 1)
    assert np.hypot(e.N_hat.iloc[-1] - dN, e.E_hat.iloc[-1] - dE) < 0.02 * np.hypot(dN, dE)


def test_the_auvs_velocity_density_is_its_own_and_its_bottom_track_nis_honest(replayed):
    """The AUV at 2 m/s changes velocity between pings faster than the configured
    kinematic density (1e-3): matched to its bottom track (``ekf._adapt_q``) the
    density is about ten times that, bottom track's NIS per dof comes from 8.4 to
    within the warn band (below 3), and the estimate ends within 0.1 m of the
    bottom-track track over 112 m (it was 1.91 m off)."""
    out = replayed["adcp_auv_51.pd0"]
    d = out.meta["replay"]["diagnostics"]
    q = d["velocity_density"]
    assert q["configured"] == 1e-3 and 5e-3 < q["matched"] < 3e-2 and q["updates"] >= 40
    assert d["bottom_track"]["nis_mean_per_dof"] < 3.0
    e, nav = out.streams["estimates"], out.streams["pd0"]
    dN, dE = integrated_bottom_track(e.t.to_numpy(), nav.psi.to_numpy(), nav.u_bt.to_numpy(), nav.v_bt.to_numpy(),
                                     0, len(e) - 1)
    assert np.hypot(e.N_hat.iloc[-1] - dN, e.E_hat.iloc[-1] - dE) < 0.1


def test_without_dp_information_the_controller_does_not_run_by_default(tmp_path):
    """A river boat's PD0 file: no PLC trace, no mode: replay runs the estimators only;
    --control hold runs the controller and the Run says it is a counterfactual."""
    src = os.path.join(REAL_DVL, "winriver02_transect.PD0")
    r = CliRunner().invoke(main, ["ingest", src, "-o", str(tmp_path / "w.mcap")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["replay", str(tmp_path / "w.mcap"), "-o", str(tmp_path / "wr.mcap"), "--json"])
    assert r.exit_code == 0, r.output
    from dpreplay.io.mcapio import load_run

    run = load_run(str(tmp_path / "wr.mcap"))
    assert "control" not in run.streams and "control" not in run.meta["replay"]
    r = CliRunner().invoke(main, ["replay", str(tmp_path / "w.mcap"), "-o", str(tmp_path / "wh.mcap"), "--control", "hold"])
    assert r.exit_code == 0, r.output
    run = load_run(str(tmp_path / "wh.mcap"))
    assert "control" in run.streams and run.meta["replay"]["control"]["counterfactual"] is True


def test_info_says_which_coordinate_system_each_source_was_in(tmp_path):
    src = os.path.join(REAL_DVL, "RDI_test01.000")
    CliRunner().invoke(main, ["ingest", src, "-o", str(tmp_path / "b.mcap")])
    r = CliRunner().invoke(main, ["info", str(tmp_path / "b.mcap")])
    assert r.exit_code == 0 and "22 ensembles in beam coordinates" in r.output and "3-beam solutions" in r.output


@pytest.mark.parametrize("name", ["ADCP_data_Corrupted.000", "LB180210_3_corrupted.PD0"])
def test_one_or_two_ensembles_get_no_pass(replayed, name):
    """A damaged file with one or two good ensembles has nothing to judge a filter by."""
    assert replayed[name].meta["replay"]["diagnostics"]["overall"] == "n/a"


@pytest.mark.parametrize("name", ["RDI_test01.000", "ADCP_data_Corrupted.000"])
def test_info_from_the_recorded_figures_equals_info_from_the_decoded_streams(tmp_path, name):
    """info reads each stream's figures from the Run file's metadata: the same JSON as
    summarising the decoded Run, and no stream is decoded for it."""
    import json

    from dpreplay.ingest import summarize
    from dpreplay.io import mcapio

    path = str(tmp_path / "r.mcap")
    assert CliRunner().invoke(main, ["ingest", os.path.join(REAL_DVL, name), "-o", path]).exit_code == 0
    assert CliRunner().invoke(main, ["replay", path, "-o", str(tmp_path / "rr.mcap")]).exit_code == 0
    for p in (path, str(tmp_path / "rr.mcap")):
        full = json.loads(json.dumps(summarize(mcapio.load_run(p, raw=False))))
        stats = mcapio.recorded_stats(p)  # the streams' figures from the metadata, no stream decoded
        assert stats is not None
        assert json.loads(json.dumps(summarize(mcapio.load_run(p, raw=False, streams=[]), stats))) == full
        r = CliRunner().invoke(main, ["info", p, "--json"])
        assert r.exit_code == 0 and json.loads(r.output) == full
