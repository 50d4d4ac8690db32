"""TOGSNAV custom-string format specs (thesis app. F.1, section 5.4.7-5.4.8).

A spec is the string typed into the TOGSNAV output string generator, e.g.::

    $IKM1,%hea:f06.2%,%pit:f+07.2%,...,%bvx:/1000:f+05.2%,...

The first comma-separated token is the sentence header. Every other token is
either empty (an empty field in the output), literal text, or a field
``%id[:op...][:format]%`` with an identifier of Table 10, operators of Table 11
(``+n -n /n *n Mn mn a s``) and a printf-like format whose conversion letter
comes first (``f+07.2`` is printf's ``%+07.2f``).

Parsing a printed value back to SI inverts the operator chain and then the
identifier's native unit (``bvx`` is mm/s, printed after ``/1000`` as m/s).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from importlib import resources

from dpreplay.errors import ConfigError


@dataclass(frozen=True)
class Identifier:
    """One row of app. F Table 10 and how dpreplay maps it into the catalogue."""

    code: str
    signal: str
    kind: str  # "float", "int" or "hex"
    native_unit: str
    description: str


# app. F, Table 10. ``native_unit`` is what the TOGSNAV computes before operators.
IDENTIFIERS: dict[str, Identifier] = {
    i.code: i
    for i in [
        Identifier("acx", "acc_x", "float", "m/s^2", "X-axis accelerometer reading (unscaled)"),
        Identifier("acy", "acc_y", "float", "m/s^2", "Y-axis accelerometer reading (unscaled)"),
        Identifier("acz", "acc_z", "float", "m/s^2", "Z-axis accelerometer reading (unscaled)"),
        Identifier("br1", "range_1", "int", "cm", "DVL beam 1 bottom range"),
        Identifier("br2", "range_2", "int", "cm", "DVL beam 2 bottom range"),
        Identifier("br3", "range_3", "int", "cm", "DVL beam 3 bottom range"),
        Identifier("br4", "range_4", "int", "cm", "DVL beam 4 bottom range"),
        Identifier("bvx", "u_bt", "int", "mm/s", "DVL X bottom velocity"),
        Identifier("bvy", "v_bt", "int", "mm/s", "DVL Y bottom velocity"),
        Identifier("bvz", "w_bt", "int", "mm/s", "DVL Z bottom velocity"),
        Identifier("crc", "crc", "hex", "1", "CRC (algorithm not documented; kept, not checked)"),
        Identifier("dep", "pressure", "float", "dbar", "depth in dBar pressure units (note 3)"),
        Identifier("dvs", "dvl_layer_status", "hex", "1", "DVL reference layer status"),
        Identifier("dvt", "dvl_temperature", "int", "degC", "DVL temperature"),
        Identifier("epo", "epoch", "int", "s", "epoch"),
        Identifier("erf", "status_flags", "hex", "1", "error flags"),
        Identifier("frm", "frame_counter", "int", "1", "IMU frame counter"),
        Identifier("gwx", "p", "float", "rad/sample", "X-axis angular velocity (note 2: 50 Hz)"),
        Identifier("gwy", "q", "float", "rad/sample", "Y-axis angular velocity"),
        Identifier("gwz", "r", "float", "rad/sample", "Z-axis angular velocity"),
        Identifier("hea", "psi", "float", "deg", "heading"),
        Identifier("ihr", "heading_rate", "float", "deg/min", "change in heading (note 1)"),
        Identifier("ipr", "pitch_rate", "float", "deg/min", "change in pitch"),
        Identifier("irr", "roll_rate", "float", "deg/min", "change in roll"),
        Identifier("mod", "imu_mode", "hex", "1", "mode"),
        Identifier("pit", "theta", "float", "deg", "pitch (+ bow up, = SNAME)"),
        Identifier("rol", "phi", "float", "deg", "roll (+ port up, = SNAME starboard down)"),
        Identifier("rve", "e_wt", "int", "mm/s", "DVL reference layer error velocity"),
        Identifier("rvx", "u_wt", "int", "mm/s", "DVL reference layer X velocity"),
        Identifier("rvy", "v_wt", "int", "mm/s", "DVL reference layer Y velocity"),
        Identifier("rvz", "w_wt", "int", "mm/s", "DVL reference layer Z velocity"),
        Identifier("tmp", "imu_temperature", "int", "degC*100", "IMU temperature"),
    ]
}

OPERATORS = {
    "+": "add to value",
    "-": "subtract from value",
    "/": "divide by",
    "*": "multiply by",
    "M": "limit value to maximum",
    "m": "limit value to minimum",
    "a": "absolute value (modulus)",
    "s": "sign of value",
}

_FORMAT = re.compile(r"^([fdixXeEg])([-+ 0#]*)(\d*)(?:\.(\d+))?$")
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_OPERATOR = re.compile(rf"^([-+/*Mm])({_NUMBER})$|^([as])$")


@dataclass(frozen=True)
class Format:
    conv: str
    flags: str
    width: int
    precision: int | None

    @property
    def saturation(self) -> float | None:
        """Largest magnitude the fixed-width field can print (``f+05.2`` -> 9.99).

        The TOGSNAV pins out-of-range values to it: bottom-track velocity without
        lock (-32768 mm/s) prints as -9.99 (thesis ch. 4 and Figure 4.1)."""
        if self.conv != "f" or self.width == 0 or self.precision is None:
            return None
        sign = 1 if ("+" in self.flags or " " in self.flags) else 0
        point = 1 if self.precision > 0 else 0
        int_digits = self.width - sign - point - self.precision
        if int_digits < 1:
            return None
        return 10.0**int_digits - 10.0 ** (-self.precision)

    def render(self, value: float) -> str:
        """printf rendering, used by the simulator to write logs."""
        if self.conv == "f":
            sat = self.saturation
            if sat is not None and math.isfinite(value):
                value = max(-sat, min(sat, value))
            return f"%{self.flags}{self.width or ''}.{self.precision if self.precision is not None else 6}f" % value
        if self.conv in "di":
            return f"%{self.flags}{self.width or ''}d" % int(round(value))
        if self.conv in "xX":
            return f"%{self.flags}{self.width or ''}{self.conv}" % int(value)
        return f"%{self.flags}{self.width or ''}.{self.precision or 6}{self.conv}" % value


@dataclass(frozen=True)
class Field:
    """One comma-separated token of a spec after the header."""

    identifier: Identifier | None  # None: empty or literal field
    operators: tuple[tuple[str, float | None], ...] = ()
    format: Format | None = None
    literal: str = ""

    @property
    def is_value(self) -> bool:
        return self.identifier is not None

    def invert(self, printed):
        """Printed number(s) -> value in the identifier's native unit (Table 11 inverted)."""
        v = printed
        for op, arg in reversed(self.operators):
            if op == "+":
                v = v - arg
            elif op == "-":
                v = v + arg
            elif op == "/":
                v = v * arg
            elif op == "*":
                v = v / arg
            # M, m, a, s are not invertible: the value stays as printed (see limits()).
        return v

    def limits(self) -> list[float]:
        """Printed values that mean "clipped" (M/m operators, after later operators)."""
        out = []
        for k, (op, arg) in enumerate(self.operators):
            if op in "Mm":
                v = arg
                for op2, arg2 in self.operators[k + 1 :]:
                    v = _apply(op2, arg2, v)
                out.append(v)
        return out

    def render(self, native_value: float) -> str:
        v = native_value
        for op, arg in self.operators:
            v = _apply(op, arg, v)
        if self.format is None:
            if self.identifier is not None and self.identifier.kind == "hex":
                return "%02X" % int(v)
            if self.identifier is not None and self.identifier.kind == "int" and not self.operators:
                return "%d" % int(round(v))
            return repr(float(v))
        return self.format.render(v)


def _apply(op: str, arg: float | None, v: float) -> float:
    if op == "+":
        return v + arg
    if op == "-":
        return v - arg
    if op == "/":
        return v / arg
    if op == "*":
        return v * arg
    if op == "M":
        return min(v, arg)
    if op == "m":
        return max(v, arg)
    if op == "a":
        return abs(v)
    return math.copysign(1.0, v) if v != 0 else 0.0


@dataclass(frozen=True)
class Spec:
    name: str
    header: str
    fields: tuple[Field, ...]
    text: str = field(default="", compare=False)

    @property
    def n_fields(self) -> int:
        return len(self.fields)

    @property
    def value_fields(self) -> list[tuple[int, Field]]:
        return [(i, f) for i, f in enumerate(self.fields) if f.is_value]

    def signals(self) -> list[str]:
        return [f.identifier.signal for _, f in self.value_fields]

    def render(self, values: dict[str, float]) -> str:
        """A line as the TOGSNAV would print it for native-unit ``values`` (by identifier)."""
        parts = [self.header]
        for f in self.fields:
            if f.identifier is None:
                parts.append(f.literal)
            else:
                v = values.get(f.identifier.code)
                parts.append("" if v is None or (isinstance(v, float) and math.isnan(v)) else f.render(v))
        return ",".join(parts)


def parse_field(token: str, where: str = "spec") -> Field:
    if not token.startswith("%"):
        if "%" in token:
            raise ConfigError(f"field '{token}' has a stray '%'", where)
        return Field(None, literal=token)
    if not token.endswith("%") or len(token) < 3:
        raise ConfigError(f"field '{token}' must look like %id[:op...][:format]%", where)
    parts = token[1:-1].split(":")
    code = parts[0]
    if code not in IDENTIFIERS:
        raise ConfigError(f"unknown identifier '{code}' (known: {', '.join(sorted(IDENTIFIERS))})", where)
    ops: list[tuple[str, float | None]] = []
    fmt = None
    for k, part in enumerate(parts[1:], start=1):
        m = _FORMAT.match(part)
        if m and k == len(parts) - 1 and not _OPERATOR.match(part):
            conv, flags, width, prec = m.groups()
            fmt = Format(conv, flags, int(width) if width else 0, int(prec) if prec is not None else None)
            continue
        o = _OPERATOR.match(part)
        if not o:
            raise ConfigError(f"'{part}' in field '{token}' is neither an operator ({' '.join(OPERATORS)}) nor a format", where)
        if o.group(3):
            ops.append((o.group(3), None))
        else:
            arg = float(o.group(2))
            if o.group(1) in "/*" and arg == 0:
                raise ConfigError(f"operator '{part}' in field '{token}' divides or multiplies by zero", where)
            ops.append((o.group(1), arg))
    return Field(IDENTIFIERS[code], tuple(ops), fmt)


def parse_spec(text: str, name: str = "custom", where: str | None = None) -> Spec:
    """Parse a custom-string spec (one line; surrounding whitespace ignored)."""
    where = where or f"format spec '{name}'"
    text = text.strip()
    if not text:
        raise ConfigError("the format spec is empty", where)
    tokens = text.split(",")
    header = tokens[0]
    if not header or "%" in header:
        raise ConfigError("a spec starts with a literal sentence header such as $IKM1", where)
    fields = tuple(parse_field(t.strip(), where) for t in tokens[1:])
    if not any(f.is_value for f in fields):
        raise ConfigError("the spec has no %id% field", where)
    return Spec(name, header, fields, text)


BUILTIN = {
    "ikm1": "ikm1.spec",
    "ikm1-fig41": "ikm1-fig41.spec",
    "tgnav": "tgnav.spec",
}


def builtin_spec(name: str) -> Spec:
    if name not in BUILTIN:
        raise ConfigError(f"unknown format '{name}' (built in: {', '.join(BUILTIN)})", "--format")
    text = resources.files("dpreplay.data").joinpath("specs", BUILTIN[name]).read_text()
    return spec_from_text(text, name)


def spec_from_text(text: str, name: str, where: str | None = None) -> Spec:
    """The spec of a spec file's text: its one line that is not blank or a # comment."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) != 1:
        raise ConfigError(f"a spec file holds one spec line (found {len(lines)})", where or name)
    return parse_spec(lines[0], name=name, where=where)
