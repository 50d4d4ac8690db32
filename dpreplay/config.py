"""TOML configuration loaded into frozen, typed objects.

Unknown keys are rejected with a message naming the key and the file. A rig file
describes the site and the sources of a dive::

    [rig]
    name = "Merlin WR200 at Sirevaag"
    latitude_deg = 58.5

    [togsnav]
    format = "ikm1-fig41"      # built-in spec, or format_spec = "my.spec"
    rate_hz = 10.0
    depth_units = "dbar"       # firmware 1.1.5 prints decibar; "m" if yours prints metres
    gyro_units = "rad/sample"  # app. F Table 10; "rad/s" if the thesis text is right for yours

    [plc]                      # mapping of PLC data-trace columns, see parsers/plc.py
    cycle_s = 0.1
    [plc.columns]
    D1000 = { signal = "sync" }
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, replace

from dpreplay.errors import ConfigError
from dpreplay.parsers.plc import PlcMapping, mapping_from_dict
from dpreplay.parsers.togsnav import TogsnavOptions


@dataclass(frozen=True)
class RigConfig:
    name: str = "unnamed rig"
    vehicle: str = "merlin-wr200"
    latitude_deg: float | None = None
    test: str | None = None  # which ch. 8 test the dive is (reports use it)
    format: str | None = None
    format_spec: str | None = None
    togsnav: TogsnavOptions = field(default_factory=TogsnavOptions)
    plc: PlcMapping | None = None
    source: str = "<defaults>"


def load_toml(path: str) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError("file not found", path) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML ({e})", path) from None


def _check(d: dict, allowed: set[str], where: str, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            raise ConfigError(f"unknown key (allowed: {', '.join(sorted(allowed))})", where, f"{prefix}{k}")


def _typed(value, typ, where, key):
    if typ is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if typ is float and not isinstance(value, float):
        raise ConfigError(f"must be a number, not {value!r}", where, key)
    if typ is int and (not isinstance(value, int) or isinstance(value, bool)):
        raise ConfigError(f"must be an integer, not {value!r}", where, key)
    if typ is str and not isinstance(value, str):
        raise ConfigError(f"must be a string, not {value!r}", where, key)
    return value


_TOGSNAV_TYPES = {"rate_hz": float, "latitude_deg": float, "depth_units": str, "gyro_units": str, "imu_rate_hz": float, "min_beams": int}
_CHOICES = {"depth_units": ("dbar", "m"), "gyro_units": ("rad/sample", "rad/s")}


def togsnav_options(d: dict, where: str, base: TogsnavOptions = TogsnavOptions()) -> TogsnavOptions:
    kw = {}
    for k, v in d.items():
        if k not in _TOGSNAV_TYPES:
            continue
        v = _typed(v, _TOGSNAV_TYPES[k], where, f"togsnav.{k}")
        if k in _CHOICES and v not in _CHOICES[k]:
            raise ConfigError(f"must be one of {', '.join(_CHOICES[k])}", where, f"togsnav.{k}")
        if k in ("rate_hz", "imu_rate_hz") and v <= 0:
            raise ConfigError("must be > 0", where, f"togsnav.{k}")
        kw[k] = v
    return replace(base, **kw)


def rig_from_dict(d: dict, where: str) -> RigConfig:
    _check(d, {"rig", "togsnav", "plc"}, where, "")
    rig = d.get("rig", {})
    _check(rig, {"name", "vehicle", "latitude_deg", "test"}, where, "rig.")
    tog = d.get("togsnav", {})
    _check(tog, set(_TOGSNAV_TYPES) - {"latitude_deg"} | {"format", "format_spec"}, where, "togsnav.")
    lat = rig.get("latitude_deg")
    if lat is not None:
        lat = _typed(lat, float, where, "rig.latitude_deg")
        if not -90 <= lat <= 90:
            raise ConfigError("must be within -90..90", where, "rig.latitude_deg")
    opts = togsnav_options(tog, where)
    opts = replace(opts, latitude_deg=lat)
    plc = mapping_from_dict(d["plc"], where) if "plc" in d else None
    return RigConfig(
        name=_typed(rig.get("name", "unnamed rig"), str, where, "rig.name"),
        vehicle=_typed(rig.get("vehicle", "merlin-wr200"), str, where, "rig.vehicle"),
        latitude_deg=lat,
        test=rig.get("test"),
        format=tog.get("format"),
        format_spec=tog.get("format_spec"),
        togsnav=opts,
        plc=plc,
        source=where,
    )


def load_rig(path: str | None) -> RigConfig:
    return RigConfig() if path is None else rig_from_dict(load_toml(path), path)


def rig_with(rig: RigConfig, *, rate_hz=None, latitude_deg=None, fmt=None, format_spec=None) -> RigConfig:
    """Command-line overrides on top of a rig file."""
    opts = rig.togsnav
    if rate_hz is not None:
        if rate_hz <= 0:
            raise ConfigError("must be > 0", "--rate")
        opts = replace(opts, rate_hz=float(rate_hz))
    lat = rig.latitude_deg
    if latitude_deg is not None:
        if not -90 <= latitude_deg <= 90:
            raise ConfigError("must be within -90..90", "--latitude")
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
    out = {f.name: getattr(rig, f.name) for f in fields(rig) if f.name not in ("togsnav", "plc")}
    out["togsnav"] = {f.name: getattr(rig.togsnav, f.name) for f in fields(rig.togsnav)}
    return out
