import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpreplay.errors import ConfigError
from dpreplay.parsers.spec import BUILTIN, IDENTIFIERS, OPERATORS, builtin_spec, parse_field, parse_spec


@pytest.mark.parametrize("code", sorted(IDENTIFIERS))
def test_every_identifier_of_table_10_parses(code):
    f = parse_field(f"%{code}%")
    assert f.identifier.code == code
    assert f.operators == () and f.format is None


def test_table_10_has_all_32_identifiers():
    assert len(IDENTIFIERS) == 32


@pytest.mark.parametrize(
    "op,arg,native,printed",
    [("+", 5.0, 1.0, 6.0), ("-", 2.0, 1.0, -1.0), ("/", 1000.0, 250.0, 0.25), ("*", 2.0, 3.0, 6.0)],
)
def test_arithmetic_operators_invert(op, arg, native, printed):
    f = parse_field(f"%bvx:{op}{arg:g}%")
    assert f.operators == ((op, arg),)
    assert float(f.render(native)) == pytest.approx(printed)
    assert f.invert(np.array([printed]))[0] == pytest.approx(native)


def test_limit_abs_and_sign_operators():
    f = parse_field("%bvx:M500:m-500%")
    assert f.operators == (("M", 500.0), ("m", -500.0))
    assert float(f.render(900)) == 500 and float(f.render(-900)) == -500
    assert sorted(f.limits()) == [-500.0, 500.0]
    assert float(parse_field("%rol:a%").render(-3.0)) == 3.0
    assert float(parse_field("%rol:s%").render(-3.0)) == -1.0
    assert set(OPERATORS) == set("+-/*Mmas")


def test_printf_formats_and_saturation():
    f = parse_field("%bvx:/1000:f+05.2%")
    assert (f.format.conv, f.format.flags, f.format.width, f.format.precision) == ("f", "+0", 5, 2)  # printf: flags "+0", width 5
    assert f.format.saturation == pytest.approx(9.99)
    assert f.render(-32768) == "-9.99"  # no bottom lock prints as -9.99 (thesis ch. 4)
    assert parse_field("%hea:f06.2%").render(338.65) == "338.65"
    assert parse_field("%pit:f+07.2%").render(4.65) == "+004.65"
    assert parse_field("%acx:f+09.5%").render(0.79736) == "+00.79736"
    assert parse_field("%dep:f08.3%").render(9.229) == "0009.229"
    assert parse_field("%br1:/100:f06.2%").render(0) == "000.00"


@pytest.mark.parametrize(
    "bad",
    ["%xyz%", "%hea:q%", "%hea:/0%", "%hea", "a%b", "%hea:f+07.2:*2%"],
)
def test_bad_fields_are_config_errors(bad):
    with pytest.raises(ConfigError):
        parse_field(bad)


def test_spec_needs_header_and_a_field():
    with pytest.raises(ConfigError):
        parse_spec("")
    with pytest.raises(ConfigError):
        parse_spec("$X,,,")
    with pytest.raises(ConfigError):
        parse_spec("%hea%,%pit%")


def test_builtin_specs_field_counts():
    assert builtin_spec("ikm1").n_fields == 20  # ch. 4 spec: four ranges
    assert builtin_spec("ikm1-fig41").n_fields == 21  # Figure 4.1 lines: 21 fields after the header
    assert builtin_spec("tgnav").n_fields == 14  # manual 4.3.2
    assert set(BUILTIN) == {"ikm1", "ikm1-fig41", "tgnav"}
    s = builtin_spec("ikm1-fig41")
    assert [f.literal for f in s.fields if not f.is_value] == ["", ""]


@settings(max_examples=200, deadline=None)
@given(st.floats(-9.98, 9.98), st.sampled_from(["bvx", "bvy", "rvx", "rvy"]))
def test_render_then_invert_recovers_velocity_to_format_resolution(v, code):
    f = parse_field(f"%{code}:/1000:f+05.2%")
    printed = float(f.render(v * 1000.0))
    native = f.invert(np.array([printed]))[0]
    assert math.isclose(native / 1000.0, v, abs_tol=0.005 + 1e-9)
