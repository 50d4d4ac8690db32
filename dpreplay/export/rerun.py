"""A Run as a Rerun recording: the vehicle as a 3D box with its pose, its track,
the setpoint, the seabed point under it, the DVL lock state, and every time
series (raw, estimated with +-2 sigma as series of their own, commanded) on one
timeline, with a blueprint that opens on a sensible layout.

World frame: NED as x = North, y = East, z = Down (the viewer is told z is down)."""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dpreplay.control.params import DP, MODES
from dpreplay.estimators.lock import STATE_NAMES
from dpreplay.model.kinematics import quaternion_xyzw

BOX_HALF = (1.3, 0.85, 0.8)  # m, roughly the frame of Merlin WR200 (Table 1: 2.6 x 1.7 x 1.6)


def _series(rec, rr, path, t, values):
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    if ok.any():
        rec.send_columns(path, indexes=[rr.TimeColumn("time", duration=t[ok])], columns=rr.Scalars.columns(scalars=v[ok]))


def _changes(rec, rr, path: str, t: np.ndarray, code: np.ndarray, names: tuple, last: dict | None = None) -> list[str]:
    """A text line at each change of a coded state, named from its table (the
    controller's modes, the DVL logic's states): 'dp', not 4."""
    code = np.asarray(code).astype(int)
    if not len(code):
        return []
    k = np.concatenate([[0], np.flatnonzero(np.diff(code)) + 1])
    if last is not None:  # a batch of a live stream: its first row is a change only if it differs from the last one
        if last.get(path) == code[0]:
            k = k[1:]
        last[path] = int(code[-1])
        if not len(k):
            return [path]
    text = [names[c] if 0 <= c < len(names) else str(c) for c in code[k]]
    rec.send_columns(path, indexes=[rr.TimeColumn("time", duration=t[k])], columns=rr.TextLog.columns(text=text))
    return [path]


def blueprint():
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="vehicle (NED)", origin="/world"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="position", origin="/timeseries/position"),
                rrb.TimeSeriesView(name="velocity", origin="/timeseries/velocity"),
                rrb.TimeSeriesView(name="depth and altitude", origin="/timeseries/depth"),
                rrb.TimeSeriesView(name="heading", origin="/timeseries/heading"),
                rrb.TimeSeriesView(name="control", origin="/timeseries/control"),
                rrb.TimeSeriesView(name="DVL and mode", origin="/timeseries/state"),
                rrb.TextLogView(name="mode and DVL state changes", origin="/events"),
            ),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


def write_rrd(run, path: str, application_id: str = "dpreplay") -> list[str]:
    """Write ``run`` (replayed or not) to ``path``; returns the entity paths written."""
    rec = rr.RecordingStream(application_id)
    rec.save(path, default_blueprint=blueprint())
    nav = run.streams.get(run.primary)
    written = log_tables(rec, nav, run.streams.get("estimates"), run.streams.get("control"), run.streams.get("dvl_lock"),
                         whole=True, pose=nav)
    rec.flush()
    rec.disconnect()
    return written


def log_tables(rec, nav=None, est=None, ctl=None, lock=None, whole: bool = True, last: dict | None = None,
               pose=None) -> list[str]:
    """Log the rows of a Run's tables (each with ``t``, s on the recording's time
    line) to the recording stream ``rec``: the vehicle's pose (attitude phi, theta,
    psi from ``pose`` where its rows match the estimates', else level), the series of the blueprint,
    mode and DVL-state changes as text. ``whole``: the tables are the whole dive
    (the static track and seabed are drawn); ``live`` logs each batch of new rows
    with ``whole=False`` and the same ``last`` dict (the last coded states, so a
    change across batches is logged once). Returns the entity paths written."""
    written = []
    if whole:
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        rec.log("/world/vehicle", rr.Boxes3D(half_sizes=[BOX_HALF], colors=[[230, 160, 30]]), static=True)
    if est is not None and len(est):
        te = est["t"].to_numpy(float)
        N, E, D = (est[c].to_numpy(float) for c in ("N_hat", "E_hat", "D_hat"))
        same = pose is not None and len(pose) == len(est)
        att = [np.nan_to_num(pose[c].to_numpy(float)) if same and c in pose else np.zeros(len(te))
               for c in ("phi", "theta", "psi")]
        rec.send_columns("/world/vehicle", indexes=[rr.TimeColumn("time", duration=te)],
                         columns=rr.Transform3D.columns(translation=np.column_stack([N, E, D]),
                                                        quaternion=quaternion_xyzw(*att)))
        written.append("/world/vehicle")
        if whole:
            step = max(1, len(te) // 2000)
            track = np.column_stack([N, E, D])[::step]
            rec.log("/world/track", rr.LineStrips3D([track[np.isfinite(track).all(axis=1)]], colors=[[40, 120, 220]]),
                    static=True)
            seabed = np.column_stack([N, E, D + est["A_hat"].to_numpy(float)])[::step]
            ok = np.isfinite(seabed).all(axis=1)
            rec.log("/world/seabed", rr.Points3D(seabed[ok], radii=0.05, colors=[[120, 90, 60]]), static=True)
            written += ["/world/track", "/world/seabed"]
        for c, grp in (("N_hat", "position"), ("E_hat", "position"), ("u_s_hat", "velocity"), ("v_s_hat", "velocity"),
                       ("D_hat", "depth"), ("A_hat", "depth")):
            x, sd = est[c].to_numpy(float), est[f"{c}_std"].to_numpy(float)
            _series(rec, rr, f"/timeseries/{grp}/{c}", te, x)
            _series(rec, rr, f"/timeseries/{grp}/{c}_plus_2sigma", te, x + 2 * sd)
            _series(rec, rr, f"/timeseries/{grp}/{c}_minus_2sigma", te, x - 2 * sd)
            written.append(f"/timeseries/{grp}/{c}")
    if nav is not None and len(nav):
        t = nav["t"].to_numpy(float)
        for c, grp in (("u_bt", "velocity"), ("v_bt", "velocity"), ("depth", "depth"), ("altitude", "depth")):
            if c in nav:
                _series(rec, rr, f"/timeseries/{grp}/raw_{c}", t, nav[c].to_numpy(float))
                written.append(f"/timeseries/{grp}/raw_{c}")
        if "psi" in nav:
            _series(rec, rr, "/timeseries/heading/psi_deg", t, np.degrees(nav["psi"].to_numpy(float)))
            written.append("/timeseries/heading/psi_deg")
    if ctl is not None and len(ctl):
        tc = ctl["t"].to_numpy(float)
        sp = np.column_stack([ctl[c].to_numpy(float) for c in ("N_d", "E_d", "D_d")])

        dp = ctl["mode"].to_numpy() == DP
        if dp.any():
            rec.send_columns("/world/setpoint", indexes=[rr.TimeColumn("time", duration=tc[dp])],
                             columns=rr.Points3D.columns(positions=sp[dp]))
            written.append("/world/setpoint")
        _series(rec, rr, "/timeseries/heading/psi_d_deg", tc, np.degrees(ctl["psi_d"].to_numpy(float)))
        for c in ("tau_X", "tau_Y", "tau_Z", "tau_N"):
            _series(rec, rr, f"/timeseries/control/{c}", tc, ctl[c].to_numpy(float))
        _series(rec, rr, "/timeseries/state/mode", tc, ctl["mode"].to_numpy(float))
        written.append("/timeseries/control/tau_X")

        written += _changes(rec, rr, "/events/mode", tc, ctl["mode"].to_numpy(), MODES, last)
    if lock is not None and len(lock):
        _series(rec, rr, "/timeseries/state/dvl_state", lock["t"].to_numpy(float), lock["dvl_state"].to_numpy(float))
        written.append("/timeseries/state/dvl_state")
        written += _changes(rec, rr, "/events/dvl_state", lock["t"].to_numpy(float), lock["dvl_state"].to_numpy(), STATE_NAMES,
                            last)
    return written
