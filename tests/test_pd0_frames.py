"""PD0 coordinate frames as RDI's "ADCP Coordinate Transformation" booklet means
them, from hand-made ensembles: for every EX combination the instrument's side is
written by an independent forward model (scipy's rotations, the beam matrix
inverted by hand), and the parser must give back the vehicle's body-seabed
velocity. Also the mounting, the lever arm, screening and the sound speed."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dpreplay.parsers.pd0 import Pd0Options, Screening, parse_pd0
from dpreplay.parsers.rdi_coords import RDI_TO_BODY, euler_zyx, gimbal_pitch, rot_zyx
from dpreplay.seawater import sound_speed_medwin
from dpreplay.signals import Invalid
from test_pd0 import _beams_for, _bottom, _fixed, _variable, ensemble

V_N = np.array([0.8, -0.45, 0.15])  # the vehicle's velocity over the bottom, NED (m/s)
PHI, THETA, PSI = np.radians([-15.0, 10.0, 30.0])  # tilted enough that levelling twice would cost > 0.05 m/s
EA = 20.0
EZ_PITCH = 0x08


def _R_nb(phi, theta, psi) -> np.ndarray:
    return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()  # body -> NED, the oracle's own


def _expected(v_n=V_N, psi=PSI) -> np.ndarray:
    """(u_s, v_s, w): the NED velocity turned by the heading only (eq. 3.9)."""
    return Rotation.from_euler("Z", psi).as_matrix().T @ v_n


def _as_written(frame: str, tilts: bool, R_nb: np.ndarray, psi: float, v_n=V_N, ea=EA, up=False) -> np.ndarray:
    """What the instrument writes: the bottom's velocity relative to it, in ``frame``
    (4 components: the error velocity 0 where the frame carries one)."""
    bottom_n = -np.asarray(v_n)
    bottom_b = R_nb.T @ bottom_n  # in the DVL's (fwd, stbd, down)
    if frame == "earth":
        n = bottom_n if tilts else Rotation.from_euler("Z", psi).as_matrix() @ bottom_b  # heading only without tilts
        return np.array([n[1], n[0], -n[2], 0.0])  # E, N, U
    if frame == "ship" and tilts:
        lev = Rotation.from_euler("Z", psi).as_matrix().T @ bottom_n  # levelled, along the heading
        return np.array([lev[1], lev[0], -lev[2], 0.0])
    stbd, fwd, upv = bottom_b[1], bottom_b[0], -bottom_b[2]
    if frame == "ship":
        return np.array([stbd, fwd, upv, 0.0])
    a = np.radians(ea)  # ship = R(EA) instrument, inverted: X = stbd cos a - fwd sin a, Y = stbd sin a + fwd cos a
    X, Y, Z = stbd * np.cos(a) - fwd * np.sin(a), stbd * np.sin(a) + fwd * np.cos(a), upv
    if up:  # an up-looking head is turned over: X and Z change sign
        X, Z = -X, -Z
    if frame == "instrument":
        return np.array([X, Y, Z, 0.0])
    return _beams_for(X, Y, Z)


def _parse(frame, tilts, three, binmap, vel, heading, pitch, roll, ez=0, up=False, ea=EA, opts=None):
    ex = ({"beam": 0, "instrument": 1, "ship": 2, "earth": 3}[frame] << 3) | (4 if tilts else 0) | (2 if three else 0) | (1 if binmap else 0)
    e = ensemble([_fixed(ex=ex, ea=ea, ez=ez, up=up), _variable(heading=np.degrees(heading), pitch=np.degrees(pitch),
                                                               roll=np.degrees(roll)),
                  _bottom(vel_mm=np.round(np.asarray(vel) * 1000))])
    return parse_pd0(e, opts=opts)


def test_rdi_matrix_is_the_sname_zyx_rotation():
    """The booklet's M (eq. 17, rows as RDI prints them) equals R_z(H) R_y(P) R_x(R) with RDI's axes renamed."""
    h, p, r = 0.7, 0.2, -0.3
    ch, sh, cp, sp, cr, sr = np.cos(h), np.sin(h), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    M = np.array([[ch * cr + sh * sp * sr, sh * cp, ch * sr - sh * sp * cr],
                  [-sh * cr + ch * sp * sr, ch * cp, -sh * sr - ch * sp * cr],
                  [-cp * sr, sp, cp * cr]])
    assert np.allclose(RDI_TO_BODY @ M @ RDI_TO_BODY.T, rot_zyx(r, p, h), atol=1e-15)
    assert np.allclose(rot_zyx(r, p, h), _R_nb(r, p, h), atol=1e-15)
    assert np.allclose(euler_zyx(rot_zyx(r, p, h)), (r, p, h))


@pytest.mark.parametrize("frame,tilts,three,binmap", list(itertools.product(("beam", "instrument", "ship", "earth"),
                                                                            (False, True), (False, True), (False, True))))
def test_every_ex_combination_gives_the_vehicles_velocity(frame, tilts, three, binmap):
    """EX xxptb: the frame, whether the instrument used the tilts, 3-beam solutions, bin mapping
    (profile cells only: bottom track is the same either way)."""
    vel = _as_written(frame, tilts, _R_nb(PHI, THETA, PSI), PSI)
    r = _parse(frame, tilts, three, binmap, vel, PSI, THETA, PHI)
    t = r.table.iloc[0]
    got = np.array([t["u_bt"], t["v_bt"], t["w_bt"]])
    assert got == pytest.approx(_expected(), abs=3e-3)
    assert t["e_bt"] == pytest.approx(0.0, abs=2e-3)
    assert np.rad2deg([t["phi"], t["theta"], t["psi"]]) == pytest.approx(np.rad2deg([PHI, THETA, PSI]), abs=0.01)
    frames = r.stats["frames"]
    (name, note), = frames.items()
    levelled_by_instrument = frame in ("ship", "earth") and tilts
    assert any("levelled" in x for x in note["instrument_applied"]) == (levelled_by_instrument and frame == "ship")
    assert (not any("level" in x for x in note["dpreplay_applied"])) == levelled_by_instrument


@pytest.mark.parametrize("three", [False, True])
@pytest.mark.parametrize("missing", [0, 1, 2, 3])
def test_any_one_beam_may_be_missing_where_ex_allows_three_beam_solutions(three, missing):
    vel = _as_written("beam", False, _R_nb(PHI, THETA, PSI), PSI)
    vel = np.where(np.arange(4) == missing, -32.768, vel)
    r = _parse("beam", False, three, False, vel, PSI, THETA, PHI)
    t = r.table.iloc[0]
    if three:
        assert np.array([t["u_bt"], t["v_bt"], t["w_bt"]]) == pytest.approx(_expected(), abs=3e-3)
        assert np.isnan(t["e_bt"]) and r.stats["three_beam_solutions"] == 1
    else:
        assert np.isnan(t["u_bt"]) and r.flags["u_bt"].iloc[0] == Invalid.THREE_BEAM_NOT_ALLOWED
        assert not t["bottom_lock"]


def test_levelling_twice_would_show():
    """Guard of the test above: had the ship-with-tilts velocity been levelled again, it would miss by far more."""
    vel = _as_written("ship", True, _R_nb(PHI, THETA, PSI), PSI)
    wrong = _parse("ship", False, True, False, vel, PSI, THETA, PHI).table.iloc[0]
    assert abs(wrong["u_bt"] - _expected()[0]) + abs(wrong["v_bt"] - _expected()[1]) > 0.05


@pytest.mark.parametrize("frame", ["beam", "instrument"])
def test_up_looking_head_is_turned_over(frame):
    vel = _as_written(frame, False, _R_nb(PHI, THETA, PSI), PSI, up=True)
    t = _parse(frame, False, True, False, vel, PSI, THETA, PHI, up=True).table.iloc[0]
    assert np.array([t["u_bt"], t["v_bt"], t["w_bt"]]) == pytest.approx(_expected(), abs=3e-3)


@pytest.mark.parametrize("frame", ["beam", "instrument", "ship"])
def test_internal_tilt_sensor_pitch_is_corrected_with_the_roll(frame):
    """EZ pitch from the internal sensor: the ensemble holds Tilt1, and the Euler pitch is
    arctan(tan(Tilt1) cos(Tilt2)) (booklet eq. 18); from outside it is the pitch itself."""
    tilt1 = np.arctan(np.tan(THETA) / np.cos(PHI))
    assert gimbal_pitch(tilt1, PHI) == pytest.approx(THETA)
    vel = _as_written(frame, False, _R_nb(PHI, THETA, PSI), PSI)
    t = _parse(frame, False, True, False, vel, PSI, tilt1, PHI, ez=EZ_PITCH).table.iloc[0]
    assert t["theta"] == pytest.approx(THETA, abs=2e-4)
    assert np.array([t["u_bt"], t["v_bt"], t["w_bt"]]) == pytest.approx(_expected(), abs=3e-3)
    raw = _parse(frame, False, True, False, vel, PSI, tilt1, PHI, ez=0).table.iloc[0]  # taken as Euler: wrong here
    assert raw["theta"] == pytest.approx(tilt1, abs=2e-4)


def test_heading_bias_eb_is_in_the_heading_and_declination_is_added_on_top():
    """The WorkHorse manual: EB is "a new zero reference for heading output", so the
    variable leader's heading already holds it; a rig declination is added once."""
    vel = _as_written("earth", True, _R_nb(PHI, THETA, PSI), PSI)
    ex = (3 << 3) | 4
    e = ensemble([_fixed(ex=ex, eb=12.5), _variable(heading=np.degrees(PSI), pitch=np.degrees(THETA), roll=np.degrees(PHI)),
                  _bottom(vel_mm=np.round(vel * 1000))])
    r = parse_pd0(e)
    assert r.table["psi"].iloc[0] == pytest.approx(PSI, abs=2e-4)
    assert r.stats["heading"]["heading_bias_eb_deg"] == [12.5] and r.stats["heading"]["eb_already_in_heading"]
    r = parse_pd0(e, opts=Pd0Options(declination_deg=-3.0))
    assert np.rad2deg(r.table["psi"].iloc[0]) == pytest.approx(np.degrees(PSI) - 3.0, abs=0.01)


@pytest.mark.parametrize("frame", ["instrument", "ship", "earth"])
def test_mounting_misalignment(frame):
    """The DVL's ship frame sits at yaw 90, pitch 3, roll -2 deg in the vehicle (R_m); the
    ensemble's attitude is the DVL's, R_nd = R_nb R_m. The vehicle's velocity and Euler
    angles come back."""
    ym, pm, rm = 90.0, 3.0, -2.0
    R_m = Rotation.from_euler("ZYX", [ym, pm, rm], degrees=True).as_matrix()
    R_nd = _R_nb(PHI, THETA, PSI) @ R_m
    phi_d, theta_d, psi_d = Rotation.from_matrix(R_nd).as_euler("ZYX")[::-1]
    vel = _as_written(frame, frame == "earth", R_nd, psi_d)
    opts = Pd0Options(mounting_yaw_deg=ym, mounting_pitch_deg=pm, mounting_roll_deg=rm)
    t = _parse(frame, frame == "earth", True, False, vel, psi_d, theta_d, phi_d, opts=opts).table.iloc[0]
    assert np.array([t["u_bt"], t["v_bt"], t["w_bt"]]) == pytest.approx(_expected(), abs=3e-3)
    assert [t["phi"], t["theta"], t["psi"]] == pytest.approx([PHI, THETA, PSI], abs=3e-4)


def test_lever_arm_removes_the_velocity_a_turn_gives_the_dvl():
    """Turning on the spot at 6 deg/s with the DVL 1.2 m ahead of the origin: the DVL
    moves 0.126 m/s to starboard; with the lever arm the vehicle's velocity is 0."""
    r_dot = np.radians(6.0)
    ens = []
    for k in range(20):
        psi = np.radians(10.0) + r_dot * k  # one ensemble a second (_variable's clock)
        v_dvl_b = np.cross([0.0, 0.0, r_dot], [1.2, 0.0, 0.0])
        bottom = -v_dvl_b  # ship coordinates, no tilts: stbd, fwd, up of the bottom
        blk = _bottom(vel_mm=np.round(np.array([bottom[1], bottom[0], -bottom[2], 0.0]) * 1000))
        ens.append(ensemble([_fixed(ex=(2 << 3) | 2), _variable(heading=np.degrees(psi), ens=k + 1), blk]))
    data = b"".join(ens)
    assert parse_pd0(data).table["v_bt"].to_numpy() == pytest.approx(0.126, abs=1e-3)
    r = parse_pd0(data, opts=Pd0Options(lever_arm_m=(1.2, 0.0, 0.0)))
    assert r.table["v_bt"].to_numpy() == pytest.approx(0.0, abs=1.5e-3)
    assert r.table["u_bt"].to_numpy() == pytest.approx(0.0, abs=1.5e-3)


def test_error_velocity_screening_and_its_reason():
    vel = _as_written("instrument", False, _R_nb(PHI, THETA, PSI), PSI)
    good = _parse("instrument", False, True, False, vel, PSI, THETA, PHI)
    vel[3] = 0.25  # the beams disagree by 0.25 m/s
    bad = _parse("instrument", False, True, False, vel, PSI, THETA, PHI)
    assert np.isfinite(good.table["u_bt"].iloc[0])
    assert np.isnan(bad.table["u_bt"].iloc[0]) and bad.flags["u_bt"].iloc[0] == Invalid.ERROR_VELOCITY
    assert bad.stats["screening"]["bottom_track"] == {"error_velocity": 1} and not bad.table["bottom_lock"].iloc[0]
    loose = _parse("instrument", False, True, False, vel, PSI, THETA, PHI,
                   opts=Pd0Options(screening=Screening(max_error_velocity=0.3)))
    assert np.isfinite(loose.table["u_bt"].iloc[0])


@pytest.mark.parametrize("field,opt,code", [("corr", "min_correlation", Invalid.LOW_CORRELATION),
                                            ("amp", "min_amplitude", Invalid.LOW_AMPLITUDE),
                                            ("pg", "min_percent_good", Invalid.LOW_PERCENT_GOOD)])
def test_beam_screening_in_beam_and_earth_coordinates(field, opt, code):
    """A rig threshold fails beam 2: in beam coordinates the beam is dropped and a 3-beam
    solution formed (EX allows it) or none (EX does not); in earth coordinates a 4-beam
    solution built on it is rejected with the reason."""
    weak = {"corr": (250, 60, 250, 250), "amp": (80, 10, 80, 80), "pg": (100, 20, 100, 100)}[field]
    sc = Pd0Options(screening=Screening(**{opt: {"corr": 100, "amp": 25, "pg": 50}[field]}))
    beams = _as_written("beam", False, _R_nb(PHI, THETA, PSI), PSI, ea=0.0)

    def one(ex, vel):
        e = ensemble([_fixed(ex=ex), _variable(heading=np.degrees(PSI), pitch=np.degrees(THETA), roll=np.degrees(PHI)),
                      _bottom(vel_mm=np.round(vel * 1000), **{field: weak})])
        return parse_pd0(e, opts=sc)

    r = one(0b00010, beams)
    assert np.array([r.table[c].iloc[0] for c in ("u_bt", "v_bt", "w_bt")]) == pytest.approx(_expected(), abs=3e-3)
    assert r.stats["three_beam_solutions"] == 1
    r = one(0b00000, beams)
    assert r.flags["u_bt"].iloc[0] == code and r.stats["screening"]["bottom_track"] == {code.name.lower(): 1}
    r = one(0b11110, _as_written("earth", True, _R_nb(PHI, THETA, PSI), PSI))
    assert np.isnan(r.table["u_bt"].iloc[0]) and r.flags["u_bt"].iloc[0] == code


def test_sound_speed_scaling():
    """Velocities scale with c_true / c_used: from the rig's value always, from Medwin's
    formula where EZ says the sound speed was fixed and the temperature measured."""
    assert sound_speed_medwin(10.0, 35.0, 0.0) == pytest.approx(1489.99, abs=1e-9)  # Medwin's check value
    vel = _as_written("earth", True, _R_nb(PHI, THETA, PSI), PSI)
    e = ensemble([_fixed(ex=0b11111), _variable(heading=np.degrees(PSI), pitch=np.degrees(THETA), roll=np.degrees(PHI)),
                  _bottom(vel_mm=np.round(vel * 1000))])
    base = parse_pd0(e).table.iloc[0]
    assert base["u_bt"] == pytest.approx(_expected()[0], abs=2e-3)
    r = parse_pd0(e, opts=Pd0Options(sound_speed_mps=1470.0))  # _variable writes c = 1500
    assert r.table["u_bt"].iloc[0] == pytest.approx(base["u_bt"] * 1470.0 / 1500.0, abs=1e-12)
    assert r.stats["sound_speed"]["corrected_ensembles"] == 1
    ez_fixed_c_measured_t = 0x01  # EZ c = 0 (EC), t = 1
    e2 = ensemble([_fixed(ex=0b11111, ez=ez_fixed_c_measured_t),
                   _variable(heading=np.degrees(PSI), pitch=np.degrees(THETA), roll=np.degrees(PHI)),
                   _bottom(vel_mm=np.round(vel * 1000))])
    t = parse_pd0(e2)
    c = sound_speed_medwin(0.0, 0.0, 20.0)  # _variable writes T = 0, S = 0, ED = 20 m
    assert t.table["u_bt"].iloc[0] == pytest.approx(base["u_bt"] * c / 1500.0, abs=1e-12)
    assert parse_pd0(e2, opts=Pd0Options(sound_speed_correction=False)).table["u_bt"].iloc[0] == base["u_bt"]


def test_the_rigs_dvl_table_reaches_the_parser_and_info(tmp_path):
    """A rig with [dvl] mounting, lever arm, sound speed and screening: ingest uses it, the
    Run records it as plain data, and info says per source what was applied."""
    import json
    import os

    from click.testing import CliRunner

    from conftest import REAL_DVL
    from dpreplay.cli import main
    from dpreplay.config import load_rig
    from dpreplay.io.mcapio import load_run

    rig = tmp_path / "rig.toml"
    rig.write_text("[dvl]\nmounting_yaw_deg = 45.0\nlever_arm_m = [0.4, 0.0, 0.3]\nsound_speed_mps = 1470.0\n"
                   "[dvl.screening]\nmax_error_velocity = false\nmin_correlation = 140\n")
    opts = load_rig(str(rig)).dvl
    assert opts.screening.max_error_velocity is None and opts.screening.min_correlation == 140
    src = os.path.join(REAL_DVL, "adcp_auv_51.pd0")
    run = tmp_path / "auv.mcap"
    r = CliRunner().invoke(main, ["ingest", src, "-o", str(run), "--rig", str(rig)])
    assert r.exit_code == 0, r.output
    meta = load_run(str(run)).meta["rig"]["dvl"]
    assert meta["mounting_yaw_deg"] == 45.0 and meta["lever_arm_m"] == [0.4, 0.0, 0.3]
    assert meta["screening"]["min_correlation"] == 140
    info = json.loads(CliRunner().invoke(main, ["info", str(run), "--json"]).output)["sources"][0]
    (note,) = info["frames"].values()
    assert "mounting yaw 45 deg" in note["dpreplay_applied"] and any("lever arm" in x for x in note["dpreplay_applied"])
    assert info["sound_speed"]["corrected_by"].startswith("the rig's sound_speed_mps 1470")
    assert info["screening"]["bottom_track"] == {"low_correlation": 2}  # two ensembles hold a beam under 140 (133 the lowest)
    text = CliRunner().invoke(main, ["info", str(run)]).output
    assert "dpreplay applied: mounting yaw 45 deg" in text and "2 low_correlation" in text
