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
    dvl_mounting_yaw_deg: float = 0.0  # [dvl]: the DVL's forward axis, clockwise from the vehicle's x axis
    dvl_min_beams: int = 0  # [dvl]: beams with a range bottom lock needs (0: the DVL's own verdict)
    dp_vehicle: bool = False  # [rig]: the vehicle flew DP (replay runs the controller without a PLC trace)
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


_TOGSNAV_TYPES = {"rate_hz": float, "latitude_deg": float, "depth_units": str, "gyro_units": str, "imu_rate_hz": float}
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
    _check(d, {"rig", "togsnav", "plc", "dvl"}, where, "")
    rig = d.get("rig", {})
    _check(rig, {"name", "vehicle", "latitude_deg", "test", "pressure_tare_dbar", "dp_vehicle"}, where, "rig.")
    dvl = d.get("dvl", {})
    _check(dvl, {"mounting_yaw_deg", "min_beams"}, where, "dvl.")
    tog = d.get("togsnav", {})
    _check(tog, set(_TOGSNAV_TYPES) - {"latitude_deg"} | {"format", "format_spec"}, where, "togsnav.")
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
    yaw = _typed(dvl.get("mounting_yaw_deg", 0.0), float, where, "dvl.mounting_yaw_deg")
    if not -360.0 <= yaw <= 360.0:
        raise ConfigError("must be within -360..360 degrees", where, "dvl.mounting_yaw_deg")
    mb = _typed(dvl.get("min_beams", 0), int, where, "dvl.min_beams")
    if not 0 <= mb <= 4:
        raise ConfigError("must be 0..4", where, "dvl.min_beams")
    opts = replace(opts, min_beams=mb)
    dp = rig.get("dp_vehicle", False)
    if not isinstance(dp, bool):
        raise ConfigError(f"must be true or false, not {dp!r}", where, "rig.dp_vehicle")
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
        dvl_mounting_yaw_deg=yaw,
        dvl_min_beams=mb,
        dp_vehicle=dp,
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


# ---------------------------------------------------------------- replay settings
# A replay config (or a tune fragment) may hold [estimators], [vehicle] and the rig
# sections; a fragment changes only what it names.

def _from_dataclass(cls, d: dict, where: str, prefix: str, base, choices: dict | None = None):
    """A frozen dataclass ``base`` with the keys of ``d`` replaced, typed like the
    defaults (tuples keep their length and element type); ``choices`` names the
    allowed values of string fields."""
    fs = {f.name: f for f in fields(cls)}
    _check(d, set(fs), where, prefix)
    kw = {}
    for k, v in d.items():
        cur = getattr(base, k)
        key = f"{prefix}{k}"
        if choices and k in choices and v not in choices[k]:
            raise ConfigError(f"must be one of {', '.join(choices[k])}", where, key)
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
                x = _typed(x, float, where, f"{key}.{n}")
                if not (x >= 0):
                    raise ConfigError("must be >= 0", where, f"{key}.{n}")
                new[n] = x
            kw[k] = new
            continue
        if isinstance(cur, tuple) and cur and all(isinstance(a, bool) for a in cur):
            if not isinstance(v, list) or len(v) != len(cur) or not all(isinstance(a, bool) for a in v):
                raise ConfigError(f"must be a list of {len(cur)} true/false", where, key)
            kw[k] = tuple(v)
            continue
        if isinstance(cur, bool):
            if not isinstance(v, bool):
                raise ConfigError(f"must be true or false, not {v!r}", where, key)
        elif isinstance(cur, tuple):
            if not isinstance(v, list) or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in v):
                raise ConfigError(f"must be a list of numbers, not {v!r}", where, key)
            if cur and len(v) != len(cur):
                raise ConfigError(f"must have {len(cur)} entries, not {len(v)}", where, key)
            if any(a < 0 for a in v) and k in ("q", "r", "P0"):
                raise ConfigError("variances must be >= 0", where, key)
            v = tuple(float(a) for a in v)
        elif isinstance(cur, float):
            v = _typed(v, float, where, key)
        elif isinstance(cur, int):
            v = _typed(v, int, where, key)
        elif isinstance(cur, str):
            v = _typed(v, str, where, key)
        kw[k] = v
    return replace(base, **kw)


def estimator_config(d: dict, where: str, variant: str | None = None):
    from dpreplay.estimators.params import VARIANTS, default_config

    est = d.get("estimators", {})
    v = variant or est.get("variant", "corrected")
    if v not in VARIANTS:
        raise ConfigError(f"must be one of {', '.join(VARIANTS)}", where, "estimators.variant")
    cfg = default_config(v)
    subs = {"horizontal", "vertical", "lock", "checks"}
    _check(est, subs | {"variant", "h_max"}, where, "estimators.")
    kw = {}
    for s in subs & set(est):
        part = getattr(cfg, s)
        kw[s] = _from_dataclass(type(part), est[s], where, f"estimators.{s}.", part)
    if "h_max" in est:
        kw["h_max"] = _typed(est["h_max"], float, where, "estimators.h_max")
        if kw["h_max"] <= 0:
            raise ConfigError("must be > 0", where, "estimators.h_max")
    return replace(cfg, **kw)


def _vehicle_file(name: str) -> tuple[dict, str]:
    from importlib import resources

    if name.endswith(".toml"):
        return load_toml(name), name
    res = resources.files("dpreplay.data").joinpath("vehicles", f"{name}.toml")
    if not res.is_file():
        raise ConfigError(f"unknown vehicle '{name}' (built in: merlin-wr200; or a path to a .toml)", "vehicle.name")
    return tomllib.loads(res.read_text()), f"<built-in {name}.toml>"


def vehicle_from_dict(d: dict, where: str):
    """VehicleModel from the vehicle TOML layout (dpreplay/data/vehicles/merlin-wr200.toml)."""
    import numpy as np

    from dpreplay.model.params import Outfit, ThrusterParams, VehicleModel

    _check(d, {"vehicle", "mass", "damping", "restoring", "thrusters", "outfits"}, where, "")
    kw = {}
    ms = d.get("mass", {})
    _check(ms, {"m", "M"}, where, "mass.")
    if "m" in ms:
        kw["m"] = _typed(ms["m"], float, where, "mass.m")
    if "M" in ms:
        M = np.array(ms["M"], float)
        if M.shape != (6, 6) or not np.allclose(M, M.T, atol=1e-9) or np.any(np.linalg.eigvalsh(M) <= 0):
            raise ConfigError("must be a symmetric positive definite 6x6 matrix", where, "mass.M")
        kw["M"] = M
    dm = d.get("damping", {})
    _check(dm, {"quadratic", "quadratic_negative", "linear"}, where, "damping.")
    for k, attr in (("quadratic", "D_q"), ("quadratic_negative", "D_q_neg"), ("linear", "D_l")):
        if k in dm:
            a = np.array(dm[k], float)
            if a.shape != (6,) or np.any(a < 0):
                raise ConfigError("must be 6 non-negative numbers", where, f"damping.{k}")
            kw[attr] = a
    rs = d.get("restoring", {})
    _check(rs, {"g", "rho", "V", "weight_mass", "r_g", "r_b"}, where, "restoring.")
    g, rho = float(rs.get("g", 9.81)), float(rs.get("rho", 1024.0))
    kw["g"], kw["rho"] = g, rho
    if "V" in rs:
        kw["B"] = rho * g * float(rs["V"])  # eq. 3.26
    if "weight_mass" in rs:
        kw["W"] = float(rs["weight_mass"]) * g  # eq. 3.25
    for k in ("r_g", "r_b"):
        if k in rs:
            kw[k] = np.array(rs[k], float)
    th = d.get("thrusters", {})
    if th:
        tp = ThrusterParams()
        th = dict(th)
        if "l" in th:
            th["l"] = list(th["l"])
        kw["thrusters"] = _from_dataclass(ThrusterParams, th, where, "thrusters.", tp)
    outs = {}
    for name, o in d.get("outfits", {}).items():
        _check(o, {"mass", "volume", "r_g", "r_b", "inertia"}, where, f"outfits.{name}.")
        outs[name] = Outfit(name, float(o["mass"]), float(o["volume"]), tuple(o["r_g"]), tuple(o.get("inertia", (0, 0, 0))),
                            tuple(o["r_b"]) if "r_b" in o else None)
    kw["available_outfits"] = outs
    kw["name"] = d.get("vehicle", {}).get("name", "vehicle")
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
    from dpreplay.model.params import with_outfits

    d, where = layered(config_paths, sets)
    _check(d, {"estimators", "vehicle", "rig", "togsnav", "plc", "control"}, where, "")
    cfg = estimator_config(d, where, variant)
    veh = dict(d.get("vehicle", {}))
    _check(veh, {"name", "outfits", "mass", "damping", "restoring", "thrusters"}, where, "vehicle.")
    base, bwhere = _vehicle_file(veh.pop("name", "merlin-wr200"))
    outfits = veh.pop("outfits", [])
    model = vehicle_from_dict(_merge(base, veh), f"{bwhere} + {where}")
    for o in outfits:
        if o not in model.available_outfits:
            raise ConfigError(f"unknown outfit '{o}' (known: {', '.join(model.available_outfits)})", where, "vehicle.outfits")
    return cfg, with_outfits(model, outfits)


def control_config(d: dict, where: str, variant: str | None = None, base_overrides: dict | None = None):
    """ControlConfig from the [control] table (a fragment changes only what it names)."""
    from dpreplay.control.params import MODES, default_control

    name = variant or d.get("estimators", {}).get("variant", "corrected")
    base = default_control(name)
    if base_overrides:
        base = replace(base, **base_overrides)
    return _from_dataclass(type(base), d.get("control", {}), where, "control.", base, {"mode": MODES})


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
