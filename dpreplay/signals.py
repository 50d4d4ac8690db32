"""The one catalogue of signal names, units, frames and sensor groups.

Names follow the thesis notation (DESIGN.md, "Signal names"). Everything inside
dpreplay is SI; conversion happens only at the parser boundary. A value that is
not valid at an instant is NaN and its reason is kept as an ``Invalid`` code in
the Run's flag table.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


@dataclass(frozen=True)
class Signal:
    name: str
    unit: str
    frame: str
    group: str
    description: str
    dtype: str = "float64"


class Invalid(IntEnum):
    """Why a value is NaN (stored per signal in the Run's flag table)."""

    VALID = 0
    EMPTY_FIELD = 1  # the field was empty in the source line
    SATURATED = 2  # the printed value sat at the format's limit (e.g. ±9.99): no bottom lock
    ZERO_RANGE = 3  # beam range 0: the beam found no bottom
    NAN_IN_SOURCE = 4  # the source wrote "nan"
    BAD_VALUE = 5  # instrument bad-value marker (PD0 -32768, 0 range, all-ones pressure)
    NOT_MEASURED = 6  # the source does not carry this signal at this instant
    NO_BEAMS = 7  # derived value with no valid input (altitude without any valid beam)
    CLIPPED = 8  # a custom-string limit operator (M/m) clipped the value
    WILD_POINT = 9  # removed by a signal check
    FROZEN = 10  # removed by a signal check
    UNSTABLE = 11  # kept, but the signal stuttered (valid/invalid toggling) here
    NOT_FINITE = 12  # the source wrote an infinite value, or a number beyond float range (1e400)
    NO_BLOCK = 13  # the PD0 ensemble lacks the data type (leader) that carries this value
    NO_UPDATE = 14  # an innovation: the filter made no update from this measurement here (reset, skipped)
    ERROR_VELOCITY = 15  # PD0 screening: the error velocity is above [dvl.screening] max_error_velocity
    LOW_CORRELATION = 16  # PD0 screening: a beam's correlation below the threshold left no solution
    LOW_AMPLITUDE = 17  # PD0 screening: a beam's evaluation amplitude below the threshold left no solution
    LOW_PERCENT_GOOD = 18  # PD0 screening: a beam's percent good below the threshold left no solution
    THREE_BEAM_NOT_ALLOWED = 19  # PD0: one beam bad, and EX does not allow 3-beam solutions


def _s(name, unit, frame, group, description, dtype="float64"):
    return Signal(name, unit, frame, group, description, dtype)


CATALOGUE: dict[str, Signal] = {
    s.name: s
    for s in [
        _s("phi", "rad", "NED", "attitude", "roll angle (SNAME: starboard down positive)"),
        _s("theta", "rad", "NED", "attitude", "pitch angle (SNAME: bow up positive)"),
        _s("psi", "rad", "NED", "attitude", "heading from true north, in [0, 2*pi)"),
        _s("p", "rad/s", "body", "rates", "roll rate"),
        _s("q", "rad/s", "body", "rates", "pitch rate"),
        _s("r", "rad/s", "body", "rates", "yaw rate"),
        _s("acc_x", "m/s^2", "body", "specific_force", "specific force along x (at rest: +g sin(theta))"),
        _s("acc_y", "m/s^2", "body", "specific_force", "specific force along y"),
        _s("acc_z", "m/s^2", "body", "specific_force", "specific force along z (at rest about -g)"),
        _s("pressure", "dbar", "NED", "depth", "gauge pressure at the sensor"),
        _s("depth", "m", "NED", "depth", "depth from pressure (UNESCO 1983) or as logged"),
        _s("u_bt", "m/s", "body-seabed", "dvl_bt", "DVL bottom-track velocity, x"),
        _s("v_bt", "m/s", "body-seabed", "dvl_bt", "DVL bottom-track velocity, y"),
        _s("w_bt", "m/s", "body-seabed", "dvl_bt", "DVL bottom-track velocity, z (down)"),
        _s("e_bt", "m/s", "-", "dvl_bt", "DVL bottom-track error velocity"),
        _s("range_1", "m", "beam", "dvl_bt", "DVL beam 1 range to bottom"),
        _s("range_2", "m", "beam", "dvl_bt", "DVL beam 2 range to bottom"),
        _s("range_3", "m", "beam", "dvl_bt", "DVL beam 3 range to bottom"),
        _s("range_4", "m", "beam", "dvl_bt", "DVL beam 4 range to bottom"),
        _s("altitude", "m", "NED", "dvl_bt", "height above seabed: mean of the valid beam ranges"),
        _s("n_beams", "1", "-", "dvl_bt", "number of valid beam ranges", "int8"),
        _s("bottom_lock", "bool", "-", "dvl_bt", "DVL has bottom lock (valid velocity and beams)", "bool"),
        _s("u_wt", "m/s", "body-seabed", "dvl_wt", "DVL water-track (reference layer) velocity, x"),
        _s("v_wt", "m/s", "body-seabed", "dvl_wt", "DVL water-track velocity, y"),
        _s("w_wt", "m/s", "body-seabed", "dvl_wt", "DVL water-track velocity, z"),
        _s("e_wt", "m/s", "-", "dvl_wt", "DVL water-track error velocity"),
        _s("heading_rate", "rad/s", "NED", "rates", "change in heading per second (ihr)"),
        _s("pitch_rate", "rad/s", "NED", "rates", "change in pitch per second (ipr)"),
        _s("roll_rate", "rad/s", "NED", "rates", "change in roll per second (irr)"),
        _s("dvl_temperature", "degC", "-", "status", "DVL temperature"),
        _s("imu_temperature", "degC", "-", "status", "IMU temperature"),
        _s("status_flags", "1", "-", "status", "TOGSNAV error flags (erf)", "int64"),
        _s("imu_mode", "1", "-", "status", "TOGSNAV IMU mode (mod)", "int64"),
        _s("dvl_layer_status", "1", "-", "status", "DVL reference layer status (dvs)", "int64"),
        _s("frame_counter", "1", "-", "status", "IMU frame counter (frm)", "int64"),
        _s("epoch", "s", "-", "status", "TOGSNAV epoch (epo)", "int64"),
        _s("sound_speed", "m/s", "-", "status", "speed of sound used by the DVL"),
        _s("water_temperature", "degC", "-", "status", "water temperature at the transducer"),
        _s("salinity", "ppt", "-", "status", "salinity set in the DVL"),
        _s("bt_corr_1", "counts", "beam", "dvl_quality", "bottom-track correlation, beam 1"),
        _s("bt_corr_2", "counts", "beam", "dvl_quality", "bottom-track correlation, beam 2"),
        _s("bt_corr_3", "counts", "beam", "dvl_quality", "bottom-track correlation, beam 3"),
        _s("bt_corr_4", "counts", "beam", "dvl_quality", "bottom-track correlation, beam 4"),
        _s("bt_pg_1", "%", "beam", "dvl_quality", "bottom-track percent good, beam 1"),
        _s("bt_pg_2", "%", "beam", "dvl_quality", "bottom-track percent good, beam 2"),
        _s("bt_pg_3", "%", "beam", "dvl_quality", "bottom-track percent good, beam 3"),
        _s("bt_pg_4", "%", "beam", "dvl_quality", "bottom-track percent good, beam 4"),
        _s("ensemble", "1", "-", "status", "PD0 ensemble number", "int64"),
        # PLC-side signals (control issue fills them; PLC traces may carry them)
        *[_s(f"tau_{a}", "N" if a in "XYZ" else "N m", "body", "control", f"generalized force {a}") for a in "XYZKMN"],
        *[_s(f"thrust_{i}", "N", "thruster", "thrusters", f"thruster {i} force") for i in range(1, 9)],
        *[_s(f"freq_{i}", "Hz", "thruster", "thrusters", f"thruster {i} frequency") for i in range(1, 9)],
        _s("mode", "1", "-", "control", "DP control mode", "int64"),
        _s("sync", "1", "-", "plc", "PLC synchronisation value", "int64"),
        _s("u_s_d", "m/s", "body-seabed", "pilot", "pilot's desired surge velocity"),
        _s("v_s_d", "m/s", "body-seabed", "pilot", "pilot's desired sway velocity"),
        _s("D_dot_d", "m/s", "NED", "pilot", "pilot's desired depth rate"),
        _s("phi_d", "rad", "NED", "pilot", "pilot's desired roll"),
        _s("theta_d", "rad", "NED", "pilot", "pilot's desired pitch"),
        _s("psi_dot_d", "rad/s", "NED", "pilot", "pilot's desired heading rate"),
        # estimates (estimator issue)
        _s("N_hat", "m", "NED", "estimates", "estimated north position"),
        _s("E_hat", "m", "NED", "estimates", "estimated east position"),
        _s("u_s_hat", "m/s", "body-seabed", "estimates", "estimated surge velocity over ground"),
        _s("v_s_hat", "m/s", "body-seabed", "estimates", "estimated sway velocity over ground"),
        _s("N_c_hat", "m/s", "NED", "estimates", "estimated current, north"),
        _s("E_c_hat", "m/s", "NED", "estimates", "estimated current, east"),
        _s("b_X_hat", "N", "body-seabed", "estimates", "estimated bias force X"),
        _s("b_Y_hat", "N", "body-seabed", "estimates", "estimated bias force Y"),
        _s("D_hat", "m", "NED", "estimates", "estimated depth"),
        _s("D_dot_hat", "m/s", "NED", "estimates", "estimated depth rate"),
        _s("A_hat", "m", "NED", "estimates", "estimated altitude"),
        _s("b_Z_hat", "N", "NED", "estimates", "estimated bias force Z"),
        # the forcing a counterfactual dive is flown with (dpreplay whatif)
        *[_s(f"ext_{a}", "N" if a in "XYZ" else "N m", "body", "forcing", f"recovered external force {a}")
          for a in "XYZKMN"],
        _s("N_c", "m/s", "NED", "forcing", "recovered current, north"),
        _s("E_c", "m/s", "NED", "forcing", "recovered current, east"),
        # DVL logic (Figure 5.3)
        _s("dvl_state", "1", "-", "dvl_lock", "DVL logic state: 0 no lock, 1 acquiring, 2 locked, 3 dead reckoning, 4 unsuitable", "int64"),
        _s("dvl_suitable", "1", "-", "dvl_lock", "estimates approved by the DVL logic (locked or dead reckoning)", "bool"),
        _s("dead_reckoning", "1", "-", "dvl_lock", "bottom lock lost for a tolerated short time", "bool"),
    ]
}

_ESTIMATED = {"N_hat": "m", "E_hat": "m", "u_s_hat": "m/s", "v_s_hat": "m/s", "N_c_hat": "m/s", "E_c_hat": "m/s",
              "b_X_hat": "N", "b_Y_hat": "N", "D_hat": "m", "D_dot_hat": "m/s", "A_hat": "m", "b_Z_hat": "N"}
#: measurements the EKFs use, with their units (innovation names are nu_<name>)
MEASUREMENTS = {"u_bt": "m/s", "v_bt": "m/s", "u_wt": "m/s", "v_wt": "m/s", "depth": "m", "altitude": "m"}
#: measurement groups for the normalised innovation squared (chi-square dof = group size)
NIS_GROUPS = {"bt": ("u_bt", "v_bt"), "wt": ("u_wt", "v_wt"), "depth": ("depth",), "altitude": ("altitude",)}
for _n, _u in _ESTIMATED.items():
    CATALOGUE[f"{_n}_std"] = _s(f"{_n}_std", _u, "-", "covariance", f"standard deviation of {_n} (sqrt of P diagonal)")
    CATALOGUE[f"{_n}_smooth"] = _s(f"{_n}_smooth", _u, "-", "smoothed", f"RTS-smoothed {_n}")
    CATALOGUE[f"{_n}_smooth_std"] = _s(f"{_n}_smooth_std", _u, "-", "smoothed", f"standard deviation of the smoothed {_n}")
for _n, _u in MEASUREMENTS.items():
    CATALOGUE[f"nu_{_n}"] = _s(f"nu_{_n}", _u, "-", "innovations", f"innovation of {_n} (measured minus predicted)")
    CATALOGUE[f"S_{_n}"] = _s(f"S_{_n}", f"({_u})^2", "-", "innovations", f"innovation variance of {_n}")
for _n, _u, _d in (("N_d", "m", "north setpoint"), ("E_d", "m", "east setpoint"), ("D_d", "m", "depth setpoint"),
                   ("psi_d", "rad", "heading setpoint"), ("phi_d_lp", "rad", "roll setpoint (knob, low-passed)"),
                   ("theta_d_lp", "rad", "pitch setpoint (knob, low-passed)")):
    CATALOGUE[_n] = _s(_n, _u, "NED", "setpoints", _d)
for _i, _d in enumerate("XYZKMN"):
    CATALOGUE[f"res_{_d}"] = _s(f"res_{_d}", "N" if _i < 3 else "N m", "body", "allocation", f"allocation residual {_d} (commanded minus achievable)")
for _i in range(1, 9):
    CATALOGUE[f"sat_{_i}"] = _s(f"sat_{_i}", "1", "-", "allocation", f"thruster {_i} at its limit", "bool")
CATALOGUE["alloc_scale"] = _s("alloc_scale", "1", "-", "allocation", "infinity-norm scale factor of eq. 3.36 (1 = feasible)")
CATALOGUE["mode_requested"] = _s("mode_requested", "1", "-", "control", "mode the pilot asked for", "int64")
for _g in NIS_GROUPS:
    CATALOGUE[f"nis_{_g}"] = _s(f"nis_{_g}", "1", "-", "nis", f"normalised innovation squared, {_g}")

#: per-thruster signals: <kind><thruster name from the vehicle file>; the catalogue lists Merlin's 1-8
PER_THRUSTER = {"thrust_": ("N", "float64", "force"), "freq_": ("Hz", "float64", "frequency"),
                "sat_": ("1", "bool", "at its limit")}

GROUPS: tuple[str, ...] = tuple(dict.fromkeys(s.group for s in CATALOGUE.values()))


def signal(name: str) -> Signal:
    """The catalogue entry of ``name``; names outside it (raw columns) get a generic entry."""
    base = name.split("@", 1)[0]
    for kind, (unit, dtype, what) in PER_THRUSTER.items():  # any vehicle's thrusters, by the name in its file
        if base.startswith(kind) and base not in CATALOGUE and len(base) > len(kind):
            group = "allocation" if kind == "sat_" else "thrusters"
            return Signal(name, unit, "thruster" if kind != "sat_" else "-", group,
                          f"thruster {base[len(kind):]} {what}", dtype)
    if base.startswith("check_") and base not in CATALOGUE:
        return Signal(name, "1", "-", "checks", f"signal-check code of {base[6:]} (Invalid: 0 valid, 9 wild, 10 frozen, 11 unstable)", "int64")
    return CATALOGUE.get(base) or Signal(name, "", "-", "other", "uncatalogued signal")

