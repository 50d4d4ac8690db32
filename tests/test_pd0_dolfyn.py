"""The PD0 frames against an independent reader: dolfyn 1.3.0 (the ``test`` extra),
on every file of ``datasets/real-dvl`` it reads.

dolfyn 1.3.0 predates numpy 2 and scipy 1.14: it needs ``np.RankWarning``,
``np.NaN`` and ``scipy.integrate.cumtrapz``, which this module gives it back
(the renamed objects themselves) before importing it. Where dpreplay differs
from dolfyn on purpose (docs/formats.md, "PD0 frames"):

- dolfyn keeps RDI's bad-velocity marker as a value, -32.768 m/s, and rotates
  it with the rest (an earth file turned to instrument coordinates holds
  "22.1 m/s"); dpreplay makes it NaN with the reason BAD_VALUE. The comparisons
  below keep only ensembles whose components are all real.
- dolfyn takes the up/down bit of the first ensemble for the whole file;
  the instrument sets it per ensemble from its tilt sensor (ADCP_CCE1T_20: 6 of
  20 ensembles, when the mooring lay at 37 deg roll, 42 deg pitch), and dpreplay
  reads each ensemble's own. The comparisons keep the ensembles where both agree.
- dolfyn reads the beam angle from byte 58 of the fixed leader for firmware
  16.27 and later whatever it holds (a 0 there: a 0 deg beam angle); dpreplay
  takes the system configuration's bits where byte 58 is 0 or absent.
- dolfyn applies the gimbal-pitch correction whatever the EZ pitch source;
  dpreplay only where EZ says the internal tilt sensor gave the pitch, as the
  booklet says (both files compared here have it)."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from conftest import REAL_DVL, read
from dpreplay.parsers.pd0 import Ensemble, Pd0Options, Screening, parse_pd0, scan, decode_ensemble
from dpreplay.parsers.rdi_coords import (RDI_TO_BODY, apply, beam_to_instrument, dvl_ned, gimbal_pitch,
                                         instrument_to_ship, rot_zyx)

RAW = Pd0Options(screening=Screening(enabled=False))  # every solution the instrument made, as dolfyn keeps them
BAD = np.float32(-32.768)  # as dolfyn stores it
TOL = 1e-6  # m/s


@pytest.fixture(scope="module")
def dolfyn():
    import scipy.integrate

    if not hasattr(np, "RankWarning"):
        np.RankWarning = np.exceptions.RankWarning
    if not hasattr(np, "NaN"):
        np.NaN = np.nan
    if not hasattr(scipy.integrate, "cumtrapz"):
        scipy.integrate.cumtrapz = scipy.integrate.cumulative_trapezoid
    return pytest.importorskip("dolfyn", reason="dolfyn 1.3.0 is the independent PD0 reader (pip install -e .[test])")


def _read(dolfyn, name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return dolfyn.read(os.path.join(REAL_DVL, name))


def _rotated(dolfyn, ds, frame):
    d = ds.copy(deep=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dolfyn.rotate2(d, frame, inplace=True)
    return d


def _ours(name):
    r = parse_pd0(read(os.path.join(REAL_DVL, name)), opts=RAW)
    return r, r.table.set_index("ensemble")


def _attitude(ds):
    """dolfyn's heading, pitch and roll as radians, the pitch corrected as the booklet's eq. 18."""
    h, p, r = (np.deg2rad(ds[k].values.astype(float)) for k in ("heading", "pitch", "roll"))
    return r, gimbal_pitch(p, r), h


@pytest.mark.parametrize("name", ["RDI_withBT.000", "winriver02_transect.PD0"])
def test_bottom_track_equals_dolfyns_in_the_files_frame(dolfyn, name):
    """Body-seabed velocity from dolfyn's decoded bottom track (earth: minus (N, E, -U) turned by
    the heading; ship with tilts: minus (forward, starboard, -up)) equals dpreplay's to 1e-6 m/s."""
    ds = _read(dolfyn, name)
    r, t = _ours(name)
    v = ds["vel_bt"].values
    bad = v == BAD
    v = v.astype(float)
    n = ds["number"].values
    assert t.index.is_unique and len(np.unique(n)) == len(n)
    ok = ~bad[:3].any(axis=0) & np.isin(n, t.index)
    ok &= np.isfinite(t.reindex(n)["u_bt"].to_numpy())
    assert ok.sum() > 400
    mine = t.loc[n[ok]]
    psi = mine["psi"].to_numpy()
    assert psi == pytest.approx(np.deg2rad(ds["heading"].values[ok].astype(float)) % (2 * np.pi), abs=1e-6)
    if ds.attrs["coord_sys"] == "earth":
        ned = -np.column_stack([v[1, ok], v[0, ok], -v[2, ok]])
        u = np.cos(psi) * ned[:, 0] + np.sin(psi) * ned[:, 1]
        vv = -np.sin(psi) * ned[:, 0] + np.cos(psi) * ned[:, 1]
        w = ned[:, 2]
    else:
        assert ds.attrs["coord_sys"] == "ship" and ds.attrs["use_pitchroll"] == "yes"
        u, vv, w = -v[1, ok], -v[0, ok], v[2, ok]
    assert np.abs(mine["u_bt"].to_numpy() - u).max() < TOL
    assert np.abs(mine["v_bt"].to_numpy() - vv).max() < TOL
    assert np.abs(mine["w_bt"].to_numpy() - w).max() < TOL
    four = ~bad[3, ok]
    assert np.abs(mine["e_bt"].to_numpy()[four] - v[3, ok][four]).max() < TOL
    assert np.isnan(mine["e_bt"].to_numpy()[~four]).all()  # 3-beam solutions: no error velocity


def test_earth_bottom_track_through_beam_and_instrument_frames(dolfyn):
    """RDI_withBT (earth, tilts, internal tilt sensor): dolfyn turns the bottom track back to
    instrument and beam coordinates; dpreplay's beam matrix takes dolfyn's beams to dolfyn's
    instrument velocities, and its rotation (R_z R_y R_x with the gimbal pitch) those to dolfyn's
    earth velocities, each to 1e-6 m/s."""
    ds = _read(dolfyn, "RDI_withBT.000")
    ok = (ds["vel_bt"].values != BAD).all(axis=0)
    v = ds["vel_bt"].values.astype(float)
    assert ok.sum() > 400
    inst = _rotated(dolfyn, ds, "inst")["vel_bt"].values.astype(float)[:, ok]
    beam = _rotated(dolfyn, ds, "beam")["vel_bt"].values.astype(float)[:, ok]
    xyz, e, used = beam_to_instrument(beam.T, ds.attrs["beam_angle"], ds.attrs["beam_pattern"] == "convex")
    assert (used == 4).all()
    assert np.abs(xyz - inst[:3].T).max() < TOL and np.abs(e - inst[3]).max() < TOL
    phi, theta, psi = (a[ok] for a in _attitude(ds))
    ned = apply(rot_zyx(phi, theta, psi), inst[:3].T @ RDI_TO_BODY.T)
    assert np.abs(ned - np.column_stack([v[1, ok], v[0, ok], -v[2, ok]])).max() < TOL


def test_ship_bottom_track_to_earth_as_dolfyn(dolfyn):
    """winriver02 (ship, tilts used): the instrument levelled it, so only the heading turns it
    to earth (dolfyn: pitch = roll = 0 there); dpreplay's NED equals dolfyn's earth to 1e-6 m/s."""
    ds = _read(dolfyn, "winriver02_transect.PD0")
    ok = (ds["vel_bt"].values[:3] != BAD).all(axis=0)
    v = ds["vel_bt"].values.astype(float)
    earth = _rotated(dolfyn, ds, "earth")["vel_bt"].values.astype(float)[:, ok]
    phi, theta, psi = (a[ok] for a in _attitude(ds))
    ned = -dvl_ned("ship", v[:3, ok].T, rot_zyx(phi, theta, psi), psi, tilts_used=True)  # back to the bottom's
    assert np.abs(ned - np.column_stack([earth[1], earth[0], -earth[2]])).max() < TOL


@pytest.mark.parametrize("name", ["RDI_test01.000", "ADCP_CCE1T_20.000", "RDI_withBT.000"])
def test_profile_velocities_beam_to_earth_as_dolfyn(dolfyn, name):
    """Every profile cell with four good beams: dolfyn's beam velocities through dpreplay's beam
    matrix, the head turned over where it looks up, and R_z R_y R_x equal dolfyn's instrument
    and earth velocities to 1e-6 m/s (RDI_test01: beam coordinates, up-looking, EB 17 deg)."""
    ds = _read(dolfyn, name)
    beam = ds if ds.attrs["coord_sys"] == "beam" else _rotated(dolfyn, ds, "beam")
    inst = _rotated(dolfyn, beam, "inst")["vel"].values.astype(float)
    earth = _rotated(dolfyn, beam, "earth")["vel"].values.astype(float)
    b = beam["vel"].values
    good = np.isfinite(b).all(axis=0) & (b != BAD).all(axis=0)
    b = b.astype(float)  # (4, cells, time)
    up = ds.attrs["orientation"] == "up"
    data = read(os.path.join(REAL_DVL, name))
    per_ens = {d["variable"]["ensemble"]: d["fixed"]["up_looking"]
               for d in (decode_ensemble(rec.data) for rec in scan(data) if isinstance(rec, Ensemble)) if "variable" in d}
    same = np.array([per_ens.get(int(k), up) == up for k in ds["number"].values])
    phi, theta, psi = _attitude(ds)
    ncell, nt = b.shape[1], b.shape[2]
    keep = good & same[None, :]
    assert keep.sum() > 100
    cells = np.argwhere(keep)  # (cell, time) pairs
    bb = b[:, cells[:, 0], cells[:, 1]].T
    xyz, e, used = beam_to_instrument(bb, ds.attrs["beam_angle"], ds.attrs["beam_pattern"] == "convex")
    assert np.abs(xyz - inst[:3, cells[:, 0], cells[:, 1]].T).max() < TOL
    ship = instrument_to_ship(xyz, 0.0, np.full(len(xyz), up))
    ti = cells[:, 1]
    ned = apply(rot_zyx(phi[ti], theta[ti], psi[ti]), ship @ RDI_TO_BODY.T)
    want = earth[:, cells[:, 0], cells[:, 1]]
    assert np.abs(ned - np.column_stack([want[1], want[0], -want[2]])).max() < TOL
    assert ncell * nt > 0 and ds.attrs.get("heading_misalign_deg", 0.0) == 0.0
