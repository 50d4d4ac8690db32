"""The compiled scan's number parsing is exact: it equals Python's float()."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dpreplay.parsers.fastscan import _parse_hex, _parse_num

FMTS = ["%+07.2f", "%08.3f", "%+09.5f", "%06.2f", "%.9f", "%g", "%e", "%d", "%+05.2f"]


def _num(text: str):
    b = np.frombuffer(text.encode(), np.uint8)
    return _parse_num(b, 0, len(b))


@settings(max_examples=400, deadline=None)
@given(st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False), st.sampled_from(FMTS))
def test_printed_numbers_parse_exactly_like_float(x, fmt):
    text = fmt % (int(x) if fmt == "%d" else x)
    v, status = _num(text)
    if status == 3:  # too many digits for the fast path: the slow path takes it
        return
    assert status == 0 and v == float(text), text


@given(st.integers(0, 2 ** 40))
def test_hex(x):
    for text in ("%x" % x, "%X" % x, " %02X " % x):
        b = np.frombuffer(text.encode(), np.uint8)
        assert _parse_hex(b, 0, len(b)) == (float(x), 0)


def test_empty_nan_and_garbage():
    assert _num("")[1] == 1 and _num("  ")[1] == 1 and _num("NaN")[1] == 1
    for bad in ("1.2.3", "abc", "+", "1e", "--1", "1,2"):
        assert _num(bad)[1] == 2, bad
    assert _num("12345678901234567890")[1] == 3
