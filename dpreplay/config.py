"""TOML configuration loaded into frozen, typed objects.

Unknown keys are rejected with a message naming the key and the file, and
every number is checked against its rule (``RULES``: finite, range, unit). A
rig file describes the site and the sources of a dive::

    [rig]
    name = "Merlin WR200 at Sirevaag"
    latitude_deg = 58.5

    [togsnav]
    format = "ikm1-fig41"      # built-in spec, or format_spec = "my.spec"
    rate_hz = 10.0
    depth_units = "dbar"       # firmware 1.1.5 prints decibar; "m" if yours prints metres
    gyro_units = "rad/sample"  # app. F Table 10; "rad/s" if the thesis text is right for yours
    plausible_from = "1990-01-01"  # logger stamps outside these dates are rejected (bad_timestamp)
    plausible_to = "2100-01-01"
    max_clock_jump_s = 86400.0  # a longer forward step of the logger clock is a discontinuity, not a gap

    [plc]                      # mapping of PLC data-trace columns, see parsers/plc.py
    cycle_s = 0.1
    [plc.columns]
    D1000 = { signal = "sync" }
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from fnmatch import fnmatchcase
from importlib import resources

import numpy as np
import pandas as pd

from dpreplay.bounds import Bound
from dpreplay.control.params import MODES, default_control
from dpreplay.errors import ConfigError
from dpreplay.estimators.params import ACC_NOISE, BT_NOISE, DISCRETIZATIONS, MODELS, VARIANTS, default_config
from dpreplay.io.files import not_a_file
from dpreplay.model.params import Thruster, Outfit, ThrusterParams, VehicleModel, units_from_arms, with_outfits
from dpreplay.parsers.pd0 import Pd0Options, Screening
from dpreplay.parsers.plc import ColumnMap, PlcMapping
from dpreplay.parsers.togsnav import TogsnavOptions
from dpreplay.signals import CATALOGUE


@dataclass(frozen=True)
class RigConfig:
    name: str = "unnamed rig"
    vehicle: str = "merlin-wr200"
    site: str | None = None  # [dive]: where the dive was (reports print it)
    operator: str | None = None  # [dive]: who flew it, or the contractor
    remarks: str | None = None  # [dive]: anything a reader of the report should know
    latitude_deg: float | None = None
    test: str | None = None  # which ch. 8 test the dive is (reports use it)
    format: str | None = None
    format_spec: str | None = None
    togsnav: TogsnavOptions = field(default_factory=TogsnavOptions)
    plc: PlcMapping | None = None
    dvl: Pd0Options = field(default_factory=Pd0Options)  # [dvl]: mounting, lever arm, screening, sound speed of a PD0 DVL
    dp_vehicle: bool = False  # [rig]: the vehicle flew DP (replay runs the controller without a PLC trace)
    source: str = "<defaults>"


def load_toml(path: str) -> dict:
    why = not_a_file(path)
    if why:
        raise ConfigError(why, path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError("file not found", path) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, not a TOML file", path) from None
    except OSError as e:
        raise ConfigError(f"cannot be read ({e.strerror})", path) from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"is not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset {e.start}); TOML files are UTF-8", path) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML ({e})", path) from None


# ---------------------------------------------------------------- value rules
# One rule per config key (fnmatch patterns on the dotted key). A number not
# matched here must be finite; infinity and NaN are accepted only where a rule
# says what they mean.

MIN_MASS_KG, MAX_MASS_KG = 0.5, 2e5  # a micro-ROV to a trenching ROV
MAX_LENGTH_M = 50.0  # a lever arm on a vehicle: positions of thrusters, CG, CB
FINITE = Bound()
POS = Bound(lo=0.0, lo_open=True)
NONNEG = Bound(lo=0.0)
RULES: dict[str, Bound] = {
    "estimators.h_max": Bound(lo=0.0, lo_open=True, hi=10.0, unit="s, the longest Euler step"),
    "estimators.gap_s": Bound(lo=0.0, lo_open=True, inf=True, unit="s; inf: never restart"),
    "estimators.*.q.*": Bound(lo=0.0, unit="spectral density per second"),
    "estimators.*.r.*": Bound(lo=0.0, unit="variance"),
    "estimators.*.P0.*": Bound(lo=0.0, unit="variance"),
    "estimators.*.gate_sigma.*": Bound(lo=0.0, unit="sigmas; 0: no gate"),
    "estimators.*.readmit_s.*": Bound(lo=0.0, lo_open=True, inf=True, unit="s; inf: never re-admit"),
    "estimators.*.r_window.*": Bound(lo=0.0, unit="accepted updates; 0: R as configured, never matched"),
    "estimators.*.q_bias_no_tau": Bound(lo=0.0, unit="N^2/s"),
    "estimators.horizontal.reset_after_s": Bound(inf=True, unit="s; < 0: lock.max_dropout_s; inf: never"),
    "estimators.horizontal.coast_after_s": Bound(lo=0.0, inf=True, unit="s; inf: never coast"),
    "estimators.horizontal.coast_tau_s": Bound(lo=0.0, lo_open=True, unit="s"),
    "estimators.horizontal.coast_sigma_v": Bound(lo=0.0, unit="m/s"),
    "estimators.horizontal.coast_sigma_min": Bound(lo=0.0, unit="m/s"),
    "estimators.horizontal.kinematic_q_current": Bound(lo=0.0, unit="(m/s)^2/s"),
    "estimators.horizontal.kinematic_q_v": Bound(lo=0.0, unit="(m/s)^2/s"),
    "estimators.horizontal.kinematic_q_window": Bound(lo=0.0, unit="bottom-track updates; 0: kinematic_q_v as "
                                                                  "configured, never matched"),
    "estimators.horizontal.inertial_q_v": Bound(lo=0.0, unit="(m/s)^2/s"),
    "estimators.horizontal.inertial_q_bias": Bound(lo=0.0, unit="(m/s^2)^2/s"),
    "estimators.horizontal.inertial_bias_sigma": Bound(lo=0.0, unit="m/s^2"),
    "estimators.horizontal.hole_s": Bound(lo=0.0, lo_open=True, inf=True,
                                          unit="s of silence in the log; inf: the kinetic model across every hole"),
    "estimators.lock.uptime_s": Bound(lo=0.0, unit="s"),
    "estimators.lock.max_dropout_s": Bound(lo=0.0, lo_open=True, unit="s"),
    "estimators.lock.stutter_window_s": Bound(lo=0.0, lo_open=True, unit="s"),
    "estimators.lock.stutter_max_drops": Bound(lo=0.0),
    "estimators.checks.wild_window_s": Bound(lo=0.0, lo_open=True, unit="s"),
    "estimators.checks.wild_min_samples": Bound(lo=1.0),
    "estimators.checks.wild_k": Bound(lo=0.0, lo_open=True, unit="robust sigmas"),
    "estimators.checks.wild_floor": Bound(lo=0.0),
    "estimators.checks.frozen_s": Bound(lo=0.0, lo_open=True, inf=True, unit="s; inf: no frozen test"),
    "estimators.checks.stutter_window_s": Bound(lo=0.0, lo_open=True, unit="s"),
    "estimators.checks.stutter_toggles": Bound(lo=1.0),
    "control.lambda_eta": Bound(lo=0.0, unit="rad/s"),
    "control.lambda_nu": Bound(lo=0.0, unit="rad/s"),
    "control.k?_mult": Bound(lo=0.0),
    "control.*_antiwindup": Bound(lo=0.0, unit="m/s^2, rad/s^2"),
    "control.ref_omega": Bound(lo=0.0, lo_open=True, unit="rad/s"),
    "control.ref_zeta": Bound(lo=0.0, lo_open=True),
    "control.ref_acc_max": Bound(lo=0.0, lo_open=True, unit="m/s^2, rad/s^2"),
    "control.knob_T": Bound(lo=0.0, lo_open=True, unit="s"),
    "control.active_?": Bound(lo=0.0),
    "control.reset_rate": Bound(lo=0.0, unit="1/s"),
    "control.reset_zero": Bound(lo=0.0),
    "control.setpoint_*": Bound(nan=True, unit="nan: hold where the vehicle is"),
    "control.weights": Bound(lo=0.0, lo_open=True, unit="allocation weight"),
    # what a vehicle can have, from a 0.5 kg micro-ROV to a 200 t trencher (the unit in the message)
    "thrusters.alpha_deg": Bound(lo=0.0, hi=90.0, unit="degrees"),
    "thrusters.l": Bound(lo=0.0, hi=MAX_LENGTH_M, unit="m, a thruster's arm"),
    "thrusters.tau_max": Bound(lo=0.0, lo_open=True, hi=1e6, unit="N"),
    "thrusters.units[[]*].tau_max": Bound(lo=0.0, hi=1e6, unit="N; 0: the vehicle's thrusters.tau_max"),
    "thrusters.units[[]*].position": Bound(lo=-MAX_LENGTH_M, hi=MAX_LENGTH_M, unit="m from CO"),
    "thrusters.map_a": Bound(lo=0.0, lo_open=True, unit="Hz"),
    "thrusters.map_b": Bound(lo=0.0, lo_open=True, unit="1/N"),
    "thrusters.table_*": Bound(lo=0.0),
    "thrusters.thrust_gain_fitted": Bound(lo=0.0, lo_open=True),
    "mass.m": Bound(lo=MIN_MASS_KG, hi=MAX_MASS_KG, unit="kg, a vehicle's mass"),
    "mass.M": Bound(lo=-MAX_MASS_KG * 10, hi=MAX_MASS_KG * 10, unit="kg, kg m^2"),
    "damping.*": Bound(lo=0.0, hi=1e8, unit="N s^2/m^2 or N s/m"),
    "restoring.g": Bound(lo=9.7, hi=9.9, unit="m/s^2, gravity at the Earth's surface"),
    "restoring.rho": Bound(lo=950.0, hi=1100.0, unit="kg/m^3, water from fresh to brine"),
    "restoring.V": Bound(lo=MIN_MASS_KG / 1100.0, hi=MAX_MASS_KG / 950.0, unit="m^3, the vehicle's displaced volume"),
    "restoring.weight_mass": Bound(lo=MIN_MASS_KG, hi=MAX_MASS_KG, unit="kg"),
    "restoring.r_?": Bound(lo=-MAX_LENGTH_M, hi=MAX_LENGTH_M, unit="m from CO"),
    "outfits.*.mass": Bound(lo=0.0, hi=MAX_MASS_KG, unit="kg"),
    "outfits.*.volume": Bound(lo=0.0, hi=MAX_MASS_KG / 950.0, unit="m^3"),
    "outfits.*.inertia": Bound(lo=0.0, hi=1e8, unit="kg m^2"),
    "outfits.*.r_?": Bound(lo=-MAX_LENGTH_M, hi=MAX_LENGTH_M, unit="m from CO"),
    "plc.cycle_s": Bound(lo=0.0, lo_open=True, hi=60.0, unit="s"),
    "plc.columns.*.scale": Bound(unit="multiplier from the PLC value to SI"),
    "plc.sync_wrap": Bound(lo=0.0),
    "togsnav.rate_hz": Bound(lo=0.0, lo_open=True, hi=10_000.0, unit="Hz"),
    "togsnav.imu_rate_hz": Bound(lo=0.0, lo_open=True, hi=10_000.0, unit="Hz"),
    "togsnav.max_clock_jump_s": Bound(lo=0.0, lo_open=True, inf=True, unit="s"),
    "dvl.mounting_*_deg": Bound(lo=-360.0, hi=360.0, unit="degrees"),
    "dvl.declination_deg": Bound(lo=-180.0, hi=180.0, unit="degrees east"),
    "dvl.lever_arm_m": Bound(lo=-MAX_LENGTH_M, hi=MAX_LENGTH_M, unit="m from the vehicle origin"),
    "dvl.sound_speed_mps": Bound(lo=1300.0, hi=1700.0, unit="m/s, water's speed of sound"),
    "dvl.min_beams": Bound(lo=0.0, hi=4.0, unit="beams"),
    "dvl.screening.max_error_velocity": Bound(lo=0.0, lo_open=True, hi=10.0, unit="m/s"),
    "dvl.screening.min_correlation": Bound(lo=0.0, hi=255.0, unit="counts"),
    "dvl.screening.min_amplitude": Bound(lo=0.0, hi=255.0, unit="counts"),
    "dvl.screening.min_percent_good": Bound(lo=0.0, hi=100.0, unit="%"),
}


def rule(key: str) -> Bound:
    return next((b for pat, b in RULES.items() if fnmatchcase(key, pat)), FINITE)


def number(value, where: str, key: str | None, integer: bool = False, rule_key: str | None = None) -> float:
    """A config number checked against its rule (that of ``rule_key``, default
    ``key``): one sentence naming file, key and range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"must be {'an integer' if integer else 'a number'}, not {value!r}", where, key)
    if integer and not isinstance(value, int):
        raise ConfigError(f"must be an integer, not {value!r}", where, key)
    b = rule(rule_key or key)
    x = float(value) if not isinstance(value, int) or abs(value) < 2 ** 53 else float("inf")
    if not b.ok(x):
        raise ConfigError(f"must be {b.describe()}, not {value!r}", where, key)
    return int(value) if integer else x


def numbers(value, where: str, key: str, n: int | None = None, shape: tuple | None = None):
    """A list (or nested list for ``shape``) of numbers, each checked against the key's rule."""
    def flat(v):
        return [a for x in v for a in flat(x)] if isinstance(v, list) else [v]

    if not isinstance(value, list):
        raise ConfigError(f"must be a list of numbers, not {value!r}", where, key)
    vals = flat(value)
    for x in vals:
        number(x, where, key)
    arr = np.array(vals, float)
    if shape is not None:
        try:
            arr = np.array(value, float)
        except ValueError:
            arr = np.zeros(0)
        if arr.shape != shape:
            raise ConfigError(f"must be a {'x'.join(map(str, shape))} list of numbers", where, key)
    elif n is not None and len(vals) != n:
        raise ConfigError(f"must have {n} entries, not {len(vals)}", where, key)
    return arr


def table(d: dict, name: str, where: str, key: str | None = None) -> dict:
    """``d[name]`` that must be a TOML table (``{}`` when absent)."""
    v = d.get(name, {})
    if not isinstance(v, dict):
        raise ConfigError(f"must be a table ([{key or name}]), not {v!r}", where, key or name)
    return v


def _check(d: dict, allowed: set[str], where: str, prefix: str) -> None:
    if not isinstance(d, dict):
        raise ConfigError(f"must be a table, not {d!r}", where, prefix.rstrip(".") or None)
    for k in d:
        if k not in allowed:
            raise ConfigError(f"unknown key (allowed: {', '.join(sorted(allowed))})", where, f"{prefix}{k}")


def _typed(value, typ, where, key):
    if typ in (float, int):
        return number(value, where, key, integer=typ is int)
    if typ is str and not isinstance(value, str):
        raise ConfigError(f"must be a string, not {value!r}", where, key)
    return value


_TOGSNAV_TYPES = {"rate_hz": float, "latitude_deg": float, "depth_units": str, "gyro_units": str, "imu_rate_hz": float}
_CLOCK_KEYS = {"plausible_from", "plausible_to", "max_clock_jump_s"}
_CHOICES = {"depth_units": ("dbar", "m"), "gyro_units": ("rad/sample", "rad/s")}


def togsnav_options(d: dict, where: str, base: TogsnavOptions = TogsnavOptions()) -> TogsnavOptions:
    kw = {}
    for k, v in d.items():
        if k not in _TOGSNAV_TYPES:
            continue
        v = _typed(v, _TOGSNAV_TYPES[k], where, f"togsnav.{k}")
        if k in _CHOICES and v not in _CHOICES[k]:
            raise ConfigError(f"must be one of {', '.join(_CHOICES[k])}", where, f"togsnav.{k}")
        kw[k] = v
    clock = _clock_limits(d, where, base.clock)
    return replace(base, clock=clock, **kw)


def _date_ns(v, where: str, key: str) -> int:
    try:
        t = pd.Timestamp(v)
    except (ValueError, TypeError, OverflowError):
        t = None
    if not isinstance(v, str) or t is None or t is pd.NaT or not 1970 <= t.year < 2262:
        raise ConfigError(f"must be a date 1970-01-01 .. 2261-12-31 like \"1990-01-01\", not {v!r}", where, key)
    return int((t.tz_convert("UTC") if t.tzinfo else t).value)


def _clock_limits(d: dict, where: str, base):
    kw = {}
    if "plausible_from" in d:
        kw["absolute_min_ns"] = _date_ns(d["plausible_from"], where, "togsnav.plausible_from")
    if "plausible_to" in d:
        kw["absolute_max_ns"] = _date_ns(d["plausible_to"], where, "togsnav.plausible_to")
    if "max_clock_jump_s" in d:
        kw["max_jump_s"] = number(d["max_clock_jump_s"], where, "togsnav.max_clock_jump_s")
    out = replace(base, **kw)
    if out.absolute_min_ns >= out.absolute_max_ns:
        raise ConfigError("must be before togsnav.plausible_to", where, "togsnav.plausible_from")
    return out


DIVE_KEYS = ("site", "operator", "remarks")  # the [dive] table: what the reports print about the dive


def rig_from_dict(d: dict, where: str) -> RigConfig:
    _check(d, {"rig", "dive", "togsnav", "plc", "dvl"}, where, "")
    rig = table(d, "rig", where)
    _check(rig, {"name", "vehicle", "latitude_deg", "test", "pressure_tare_dbar", "dp_vehicle"}, where, "rig.")
    dive = table(d, "dive", where)
    _check(dive, set(DIVE_KEYS), where, "dive.")
    dvl = dvl_options(table(d, "dvl", where), where)
    tog = table(d, "togsnav", where)
    _check(tog, set(_TOGSNAV_TYPES) - {"latitude_deg"} | {"format", "format_spec"} | _CLOCK_KEYS, where, "togsnav.")
    lat = rig.get("latitude_deg")
    if lat is not None:
        lat = _typed(lat, float, where, "rig.latitude_deg")
        if not -90 <= lat <= 90:
            raise ConfigError("must be within -90..90", where, "rig.latitude_deg")
    opts = togsnav_options(tog, where)
    opts = replace(opts, latitude_deg=lat)
    tare = rig.get("pressure_tare_dbar", 0.0)
    if tare == "auto":
        opts = replace(opts, pressure_tare_auto=True)
    else:
        tare = _typed(tare, float, where, "rig.pressure_tare_dbar")
        if not -1.0 <= tare <= 20.0:
            raise ConfigError("must be within -1..20 dbar (the reading at the surface), or \"auto\"", where,
                              "rig.pressure_tare_dbar")
        opts = replace(opts, pressure_tare_dbar=tare)
    opts = replace(opts, min_beams=dvl.min_beams)
    dp = rig.get("dp_vehicle", False)
    if not isinstance(dp, bool):
        raise ConfigError(f"must be true or false, not {dp!r}", where, "rig.dp_vehicle")
    plc = mapping_from_dict(d["plc"], where) if "plc" in d else None
    return RigConfig(
        name=_typed(rig.get("name", "unnamed rig"), str, where, "rig.name"),
        vehicle=_typed(rig.get("vehicle", "merlin-wr200"), str, where, "rig.vehicle"),
        **{k: _typed(dive[k], str, where, f"dive.{k}") for k in DIVE_KEYS if k in dive},
        latitude_deg=lat,
        test=_typed(rig["test"], str, where, "rig.test") if "test" in rig else None,
        format=_typed(tog["format"], str, where, "togsnav.format") if "format" in tog else None,
        format_spec=_typed(tog["format_spec"], str, where, "togsnav.format_spec") if "format_spec" in tog else None,
        togsnav=opts,
        plc=plc,
        dvl=dvl,
        dp_vehicle=dp,
        source=where,
    )


_DVL_FLOATS = ("mounting_yaw_deg", "mounting_pitch_deg", "mounting_roll_deg", "declination_deg")
_SCREEN_KEYS = {"enabled": bool, "max_error_velocity": float, "min_correlation": int, "min_amplitude": int,
                "min_percent_good": int}


def dvl_options(dvl: dict, where: str) -> Pd0Options:
    """The [dvl] table (``Pd0Options``); a screening threshold given as false is
    switched off, one left out is the instrument's own."""
    _check(dvl, set(_DVL_FLOATS) | {"min_beams", "lever_arm_m", "sound_speed_mps", "sound_speed_correction", "screening"},
           where, "dvl.")
    kw: dict = {k: _typed(dvl[k], float, where, f"dvl.{k}") for k in _DVL_FLOATS if k in dvl}
    if "min_beams" in dvl:
        kw["min_beams"] = _typed(dvl["min_beams"], int, where, "dvl.min_beams")
    if "lever_arm_m" in dvl:
        kw["lever_arm_m"] = tuple(float(x) for x in numbers(dvl["lever_arm_m"], where, "dvl.lever_arm_m", n=3))
    if "sound_speed_mps" in dvl:
        kw["sound_speed_mps"] = _typed(dvl["sound_speed_mps"], float, where, "dvl.sound_speed_mps")
    if "sound_speed_correction" in dvl:
        if not isinstance(dvl["sound_speed_correction"], bool):
            raise ConfigError(f"must be true or false, not {dvl['sound_speed_correction']!r}", where, "dvl.sound_speed_correction")
        kw["sound_speed_correction"] = dvl["sound_speed_correction"]
    sc = table(dvl, "screening", where, "dvl.screening")
    _check(sc, set(_SCREEN_KEYS), where, "dvl.screening.")
    skw: dict = {}
    for k, typ in _SCREEN_KEYS.items():
        if k not in sc:
            continue
        v = sc[k]
        if typ is bool or v is False:
            if not isinstance(v, bool) or (typ is not bool and v):
                raise ConfigError(f"must be {'true or false' if typ is bool else 'a number, or false (off)'}, not {v!r}",
                                  where, f"dvl.screening.{k}")
            skw[k] = v if typ is bool else (None if k == "max_error_velocity" else 0)
        else:
            skw[k] = _typed(v, typ, where, f"dvl.screening.{k}")
    return Pd0Options(screening=Screening(**skw), **kw)


def mapping_from_dict(d: dict, where: str) -> PlcMapping:
    """The [plc] table: which trace column is which signal (parsers/plc.py)."""
    plc = d.get("plc", d)
    _check(plc, {"cycle_s", "sync_wrap", "columns"}, where, "plc.")
    cols = {}
    for name, spec in table(plc, "columns", where, "plc.columns").items():
        key = f"plc.columns.{name}"
        if not isinstance(spec, dict) or "signal" not in spec:
            raise ConfigError("each column needs { signal = ..., scale = ..., unit = ... }", where, key)
        _check(spec, {"signal", "scale", "unit", "align"}, where, f"{key}.")
        sig = _typed(spec["signal"], str, where, f"{key}.signal")
        if sig not in CATALOGUE and not sig.startswith("plc_"):
            raise ConfigError(f"signal '{sig}' is not in the catalogue (use a plc_ prefix for other values)", where, key)
        align = spec.get("align", False)
        if not isinstance(align, bool):
            raise ConfigError(f"must be true or false, not {align!r}", where, f"{key}.align")
        cols[str(name)] = ColumnMap(sig, number(spec.get("scale", 1.0), where, f"{key}.scale"),
                                    _typed(spec.get("unit", ""), str, where, f"{key}.unit"), align)
    m = PlcMapping(cols, number(plc.get("cycle_s", 0.1), where, "plc.cycle_s"),
                   number(plc.get("sync_wrap", 65536), where, "plc.sync_wrap", integer=True))
    if m.sync_column is None:
        raise ConfigError("no column is mapped to signal 'sync': traces cannot be merged", where, "plc.columns")
    return m


def load_rig(path: str | None) -> RigConfig:
    return RigConfig() if path is None else rig_from_dict(load_toml(path), path)


def rig_with(rig: RigConfig, *, rate_hz=None, latitude_deg=None, fmt=None, format_spec=None) -> RigConfig:
    """Command-line overrides on top of a rig file."""
    opts = rig.togsnav
    if rate_hz is not None:
        opts = replace(opts, rate_hz=number(rate_hz, "--rate", None, rule_key="togsnav.rate_hz"))
    lat = rig.latitude_deg
    if latitude_deg is not None:
        if not -90 <= latitude_deg <= 90:
            raise ConfigError(f"must be within -90..90 degrees, not {latitude_deg!r}", "--latitude")
        lat = float(latitude_deg)
        opts = replace(opts, latitude_deg=lat)
    return replace(
        rig,
        togsnav=opts,
        latitude_deg=lat,
        format=fmt if fmt is not None else (None if format_spec else rig.format),
        format_spec=format_spec if format_spec is not None else (None if fmt else rig.format_spec),
    )


def as_dict(rig: RigConfig) -> dict:
    """The rig as the Run's metadata records it (plain JSON: tables as dicts, tuples as lists)."""
    out = {f.name: getattr(rig, f.name) for f in fields(rig) if f.name not in ("togsnav", "plc", "dvl")}
    out["togsnav"] = {f.name: getattr(rig.togsnav, f.name) for f in fields(rig.togsnav)}
    out["dvl"] = asdict(rig.dvl)
    out["dvl"]["lever_arm_m"] = list(rig.dvl.lever_arm_m)
    return out


# ---------------------------------------------------------------- replay settings
# A replay config (or a tune fragment) may hold [estimators], [vehicle] and the rig
# sections; a fragment changes only what it names.

PER_THRUSTER = {"control.available": bool, "control.weights": float}


def _from_dataclass(cls, d: dict, where: str, prefix: str, base, choices: dict | None = None):
    """A frozen dataclass ``base`` with the keys of ``d`` replaced, typed like the
    defaults (tuples keep their length and element type), every number checked
    against its rule (``RULES``); ``choices`` names the allowed values of string fields."""
    fs = {f.name: f for f in fields(cls)}
    _check(d, set(fs), where, prefix)
    kw = {}
    for k, v in d.items():
        cur = getattr(base, k)
        key = f"{prefix}{k}"
        if choices and k in choices and v not in choices[k]:
            raise ConfigError(f"must be one of {', '.join(choices[k])}, not {v!r}", where, key)
        if isinstance(cur, dict):
            if isinstance(v, list):
                raise ConfigError(f"is a table keyed by name since dpreplay 0.2 ({', '.join(f'{n} = ...' for n in cur)}); "
                                  "a positional list is not read (re-run tune for a fragment)", where, key)
            if not isinstance(v, dict):
                raise ConfigError(f"must be a table ({', '.join(cur)}), not {v!r}", where, key)
            new = dict(cur)
            for n, x in v.items():
                if n not in cur:
                    raise ConfigError(f"unknown name (known: {', '.join(cur)})", where, f"{key}.{n}")
                new[n] = number(x, where, f"{key}.{n}")
            kw[k] = new
        elif key in PER_THRUSTER:  # one entry per thruster of whichever vehicle: any length, checked at allocation
            kind = PER_THRUSTER[key]
            if not isinstance(v, list) or not all(isinstance(a, bool) == (kind is bool) for a in v):
                raise ConfigError(f"must be a list of {'true/false' if kind is bool else 'numbers'}, one per thruster",
                                  where, key)
            kw[k] = tuple(v) if kind is bool else tuple(float(a) for a in numbers(v, where, key))
        elif isinstance(cur, tuple) and cur and all(isinstance(a, bool) for a in cur):
            if not isinstance(v, list) or len(v) != len(cur) or not all(isinstance(a, bool) for a in v):
                raise ConfigError(f"must be a list of {len(cur)} true/false", where, key)
            kw[k] = tuple(v)
        elif isinstance(cur, bool):
            if not isinstance(v, bool):
                raise ConfigError(f"must be true or false, not {v!r}", where, key)
            kw[k] = v
        elif isinstance(cur, tuple):
            kw[k] = tuple(float(a) for a in numbers(v, where, key, n=len(cur) or None))
        elif isinstance(cur, float):
            kw[k] = number(v, where, key)
        elif isinstance(cur, int):
            kw[k] = number(v, where, key, integer=True)
        elif isinstance(cur, str):
            kw[k] = _typed(v, str, where, key)
        else:
            kw[k] = v
    return replace(base, **kw)


#: horizontal settings that, given explicitly, run as given: (given in the table?, the companion setting that
#: would put the log's own figure over it, its value for "as given") -- a bottom-track R, an inertial velocity
#: noise, a kinematic velocity density
AS_GIVEN = ((lambda h: bool({"u_bt", "v_bt"} & set(h.get("r") or {})), "bt_noise", "config"),
            (lambda h: "inertial_q_v" in h, "acc_noise", "config"),
            (lambda h: "kinematic_q_v" in h, "kinematic_q_window", 0.0))


def estimator_config(d: dict, where: str, variant: str | None = None):
    est = table(d, "estimators", where)
    v = variant or est.get("variant", "corrected")
    if v not in VARIANTS:
        raise ConfigError(f"must be one of {', '.join(VARIANTS)}", where, "estimators.variant")
    cfg = default_config(v)
    subs = {"horizontal", "vertical", "lock", "checks"}
    _check(est, subs | {"variant", "h_max", "gap_s"}, where, "estimators.")
    kw = {}
    for s in subs & set(est):
        part = getattr(cfg, s)
        kw[s] = _from_dataclass(type(part), est[s], where, f"estimators.{s}.", part,
                                {"discretization": DISCRETIZATIONS, "model": MODELS, "bt_noise": BT_NOISE,
                                 "acc_noise": ACC_NOISE})
    h = est.get("horizontal") or {}
    for given, key, value in AS_GIVEN:  # a figure given is the one used, not the log's own over it
        if given(h) and key not in h:
            kw["horizontal"] = replace(kw["horizontal"], **{key: value})
    for k in ("h_max", "gap_s"):
        if k in est:
            kw[k] = number(est[k], where, f"estimators.{k}")
    return replace(cfg, **kw)


def _vehicle_file(name: str) -> tuple[dict, str]:
    if name.endswith(".toml"):
        return load_toml(name), name
    res = resources.files("dpreplay.data").joinpath("vehicles", f"{name}.toml")
    if not res.is_file():
        known = sorted(p.name[:-5] for p in resources.files("dpreplay.data").joinpath("vehicles").iterdir()
                       if p.name.endswith(".toml"))
        raise ConfigError(f"unknown vehicle '{name}' (built in: {', '.join(known)}; or a path to a .toml)", "vehicle.name")
    return tomllib.loads(res.read_text()), f"<built-in {name}.toml>"


UNIT_KEYS = {"name", "position", "direction", "tau_max", "map", "map_a", "map_b", "table_thrust", "table_freq"}


def _check_map(p, where: str, prefix: str) -> None:
    """A thruster map (the vehicle's or a unit's own): sine with a, b > 0, or a table
    of increasing thrust and non-decreasing frequency."""
    if p.map not in ("sine", "table"):
        raise ConfigError(f"must be one of sine, table, not {p.map!r}", where, f"{prefix}map")
    if len(p.table_thrust) != len(p.table_freq) or (p.map == "table" and len(p.table_thrust) < 2):
        raise ConfigError("table_thrust and table_freq must be lists of the same length (2 or more)", where,
                          f"{prefix}table_thrust")
    if p.map == "table" and (np.any(np.diff(p.table_thrust) <= 0) or np.any(np.diff(p.table_freq) < 0)):
        raise ConfigError("must increase (N), with table_freq not decreasing (Hz)", where, f"{prefix}table_thrust")
    if p.map == "sine" and not (p.map_a > 0 and p.map_b > 0):
        raise ConfigError("a sine map needs map_a > 0 (Hz) and map_b > 0 (1/N)", where, f"{prefix}map_a")


def thruster_units(units, where: str) -> tuple:
    """The ``[[thrusters.units]]`` entries as ``Thruster``s: a name (unique; the
    signals are thrust_<name>, freq_<name>, and a rig file maps a PLC trace's
    columns to them), position (m) and direction of positive thrust (any length but
    0) in body axes at CO, and optionally its own limit (N) and thruster map."""
    if not isinstance(units, list) or not units or not all(isinstance(u, dict) for u in units):
        raise ConfigError("must be one [[thrusters.units]] table per thruster", where, "thrusters.units")
    out = []
    for i, u in enumerate(units):
        key = f"thrusters.units[{i}]"
        _check(u, UNIT_KEYS, where, f"{key}.")
        for need in ("name", "position", "direction"):
            if need not in u:
                raise ConfigError(f"is missing '{need}'", where, key)
        name = str(_typed(u["name"], (str, int), where, f"{key}.name"))
        if not name.replace("_", "").isalnum():
            raise ConfigError(f"must be letters, digits or _ (it names the signals thrust_<name>), not {name!r}",
                              where, f"{key}.name")
        r = numbers(u["position"], where, f"{key}.position", n=3)
        dvec = numbers(u["direction"], where, f"{key}.direction", n=3)
        if not np.linalg.norm(dvec) > 0:
            raise ConfigError("must not be zero", where, f"{key}.direction")
        lim = number(u.get("tau_max", 0.0), where, f"{key}.tau_max")
        if lim < 0:
            raise ConfigError("must be > 0 (or left out for the vehicle's thrusters.tau_max)", where, f"{key}.tau_max")
        own = {}
        if "map" in u:  # its own map; the others use the vehicle's
            own = {"map": _typed(u["map"], str, where, f"{key}.map"),
                   "map_a": number(u.get("map_a", 0.0), where, f"{key}.map_a"),
                   "map_b": number(u.get("map_b", 0.0), where, f"{key}.map_b"),
                   "table_thrust": tuple(float(x) for x in numbers(u.get("table_thrust", []), where, f"{key}.table_thrust")),
                   "table_freq": tuple(float(x) for x in numbers(u.get("table_freq", []), where, f"{key}.table_freq"))}
        elif set(u) & {"map_a", "map_b", "table_thrust", "table_freq"}:
            raise ConfigError("give map = \"sine\" or \"table\" with a thruster's own map numbers", where, f"{key}.map")
        t = Thruster(name, tuple(map(float, r)), tuple(map(float, dvec)), float(lim), **own)
        if own:
            _check_map(t, where, f"{key}.")
        out.append(t)
    names = [u.name for u in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"thruster names must be unique ({', '.join(dup)} repeated)", where, "thrusters.units")
    return tuple(out)


def vehicle_from_dict(d: dict, where: str):
    """VehicleModel from the vehicle TOML layout (dpreplay/data/vehicles/merlin-wr200.toml)."""
    _check(d, {"vehicle", "mass", "damping", "restoring", "thrusters", "outfits"}, where, "")
    kw = {}
    ms = table(d, "mass", where)
    _check(ms, {"m", "M"}, where, "mass.")
    if "m" in ms:
        kw["m"] = number(ms["m"], where, "mass.m")
    if "M" in ms:
        M = numbers(ms["M"], where, "mass.M", shape=(6, 6))
        if not np.allclose(M, M.T, atol=1e-9) or np.any(np.linalg.eigvalsh(M) <= 0):
            raise ConfigError("must be a symmetric positive definite 6x6 matrix (kg, kg m^2)", where, "mass.M")
        m = kw.get("m")
        if m is not None and np.any(np.diag(M)[:3] < 0.5 * m):  # M = M_RB + M_A (3.4): added mass is not far below -m
            raise ConfigError(f"its translational diagonal ({', '.join(f'{x:g}' for x in np.diag(M)[:3])} kg) must be "
                              f"at least half the mass m = {m:g} kg (M = M_RB + M_A)", where, "mass.M")
        kw["M"] = M
    dm = table(d, "damping", where)
    _check(dm, {"quadratic", "quadratic_negative", "linear"}, where, "damping.")
    for k, attr in (("quadratic", "D_q"), ("quadratic_negative", "D_q_neg"), ("linear", "D_l")):
        if k in dm:
            kw[attr] = numbers(dm[k], where, f"damping.{k}", n=6)
    rs = table(d, "restoring", where)
    _check(rs, {"g", "rho", "V", "weight_mass", "r_g", "r_b"}, where, "restoring.")
    g = number(rs.get("g", 9.81), where, "restoring.g")
    rho = number(rs.get("rho", 1024.0), where, "restoring.rho")
    kw["g"], kw["rho"] = g, rho
    if "V" in rs:
        kw["B"] = rho * g * number(rs["V"], where, "restoring.V")  # eq. 3.26
    if "weight_mass" in rs:
        kw["W"] = number(rs["weight_mass"], where, "restoring.weight_mass") * g  # eq. 3.25
    for k in ("r_g", "r_b"):
        if k in rs:
            kw[k] = numbers(rs[k], where, f"restoring.{k}", n=3)
    th = dict(table(d, "thrusters", where))
    if th:
        units, matrix = th.pop("units", None), th.pop("matrix", None)
        tp = _from_dataclass(ThrusterParams, th, where, "thrusters.", ThrusterParams())
        if units is not None and ("alpha_deg" in th or "l" in th):
            raise ConfigError("the vehicle gives its thrusters as [[thrusters.units]]: set their position and "
                              "direction, not the arms of thesis 3.3.2", where, "thrusters.alpha_deg" if "alpha_deg" in th
                              else "thrusters.l")
        if units is not None:
            tp = replace(tp, units=thruster_units(units, where))
        elif "alpha_deg" in th or "l" in th:
            tp = replace(tp, units=units_from_arms(tp.alpha_deg, tp.l))
        if matrix is not None:
            M = numbers(matrix, where, "thrusters.matrix", shape=(6, len(tp.units)))
            tp = replace(tp, matrix=tuple(tuple(float(x) for x in row) for row in M))
        kw["thrusters"] = tp
        _check_map(tp, where, "thrusters.")
    outs = {}
    for name, o in table(d, "outfits", where).items():
        key = f"outfits.{name}"
        if not isinstance(o, dict):
            raise ConfigError(f"must be a table, not {o!r}", where, key)
        _check(o, {"mass", "volume", "r_g", "r_b", "inertia"}, where, f"{key}.")
        for need in ("mass", "volume", "r_g"):
            if need not in o:
                raise ConfigError(f"is missing '{need}'", where, key)
        outs[name] = Outfit(name, number(o["mass"], where, f"{key}.mass"), number(o["volume"], where, f"{key}.volume"),
                            tuple(numbers(o["r_g"], where, f"{key}.r_g", n=3)),
                            tuple(numbers(o.get("inertia", [0.0, 0.0, 0.0]), where, f"{key}.inertia", n=3)),
                            tuple(numbers(o["r_b"], where, f"{key}.r_b", n=3)) if "r_b" in o else None)
    kw["available_outfits"] = outs
    kw["name"] = _typed(table(d, "vehicle", where).get("name", "vehicle"), str, where, "vehicle.name")
    return VehicleModel(**kw)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def parse_sets(sets) -> dict:
    """``--set a.b.c=value`` (value in TOML syntax; bare words are strings) -> nested dict."""
    out: dict = {}
    for s in sets or ():
        if "=" not in s:
            raise ConfigError("expected key=value", "--set", s)
        key, val = s.split("=", 1)
        try:
            v = tomllib.loads(f"v = {val}")["v"]
        except tomllib.TOMLDecodeError:
            v = val
        d = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = v
    return out


def layered(config_paths=(), sets=()) -> tuple[dict, str]:
    """Config files merged in order (later ones win), then ``--set``; and where it came from."""
    d: dict = {}
    where = "<defaults>"
    for p in config_paths or ():
        d = _merge(d, load_toml(p))
        where = p
    extra = parse_sets(sets)
    if extra:
        d = _merge(d, extra)
        where = f"{where} + --set" if config_paths else "--set"
    return d, where


def replay_settings(config_paths=(), sets=(), variant: str | None = None):
    """(EstimatorConfig, VehicleModel) from config files (later ones win), --set and --variant."""
    return replay_settings_from(*layered(config_paths, sets), variant)


def replay_settings_from(d: dict, where: str, variant: str | None = None):
    """``replay_settings`` of one merged config dict (``where`` names its sources)."""
    _check(d, {"estimators", "vehicle", "rig", "togsnav", "plc", "control", "dvl"}, where, "")
    cfg = estimator_config(d, where, variant)
    control_config(d, where, variant)  # every table is checked, also the ones this command does not use
    rig_part = {k: d[k] for k in ("rig", "togsnav", "plc", "dvl") if k in d}
    if rig_part:
        rig_from_dict(rig_part, where)
    veh = dict(table(d, "vehicle", where))
    _check(veh, {"name", "outfits", "mass", "damping", "restoring", "thrusters"}, where, "vehicle.")
    base, bwhere = _vehicle_file(_typed(veh.pop("name", "merlin-wr200"), str, where, "vehicle.name"))
    outfits = veh.pop("outfits", [])
    if not isinstance(outfits, list) or not all(isinstance(o, str) for o in outfits):
        raise ConfigError(f"must be a list of outfit names, not {outfits!r}", where, "vehicle.outfits")
    model = vehicle_from_dict(_merge(base, veh), f"{bwhere} + {where}")
    for o in outfits:
        if o not in model.available_outfits:
            raise ConfigError(f"unknown outfit '{o}' (known: {', '.join(model.available_outfits)})", where, "vehicle.outfits")
    model = with_outfits(model, outfits)
    derived = {"M": model.M, "W": model.W, "B": model.B, "r_g": model.r_g, "r_b": model.r_b}
    bad = [k for k, v in derived.items() if not np.all(np.isfinite(v))]
    if bad:
        raise ConfigError(f"the vehicle's {', '.join(bad)} come out not finite (a value too large?)", where, "vehicle")
    return cfg, model


def control_config(d: dict, where: str, variant: str | None = None, base_overrides: dict | None = None):
    """ControlConfig from the [control] table (a fragment changes only what it names)."""
    name = variant or table(d, "estimators", where).get("variant", "corrected")
    base = default_control(name)
    if base_overrides:
        base = replace(base, **base_overrides)
    return _from_dataclass(type(base), table(d, "control", where), where, "control.", base, {"mode": MODES})


def over_recorded(recorded: dict | None, config_paths=(), sets=()) -> tuple[dict, str]:
    """``layered`` on top of the settings a Run recorded (a simulation's:
    ``replay.recorded_settings``), and where it came from."""
    d, where = layered(config_paths, sets)
    if recorded:
        d, where = _merge(recorded, d), f"the Run's recorded settings + {where}"
    return d, where


def run_settings(recorded: dict | None, config_paths=(), sets=(), variant: str | None = None):
    """(EstimatorConfig, VehicleModel, ControlConfig) of ``over_recorded``."""
    d, where = over_recorded(recorded, config_paths, sets)
    cfg, model = replay_settings_from(d, where, variant)
    return cfg, model, control_config(d, where, variant)


def control_settings(config_paths=(), sets=(), variant: str | None = None, base_overrides: dict | None = None):
    return control_config(*layered(config_paths, sets), variant, base_overrides)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int,)) and not isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        v = float(v)  # numpy floats print as np.float64(...)
        return repr(v) if v == v and v not in (float("inf"), float("-inf")) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if hasattr(v, "item"):  # numpy scalar
        return _toml_value(v.item())
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(d: dict, header: str = "") -> str:
    """A config fragment as TOML (tables of scalars and lists; what ``tune`` writes)."""
    lines = [f"# {ln}" for ln in header.splitlines()] if header else []

    def table(prefix, t):
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict)}
        if scalars:
            if prefix:
                lines.append(f"\n[{prefix}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        for k, v in t.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", d)
    return "\n".join(lines).lstrip("\n") + "\n"
