"""Compiled JSON encoding of numeric sample tables: one object per row.

The MCAP sensor channels carry one JSON message per sample (for Foxglove); the
exact values live in the Parquet attachment, so here floats are written with 9
decimals (trailing zeros trimmed), which is far below any sensor's resolution.
numba turns ~30 M values a second into text; pandas' ujson path does ~3 M.
"""

from __future__ import annotations

import numba
import numpy as np
import pandas as pd

FLOAT, INT, BOOL = 0, 1, 2
_SCALE = 10**9


@numba.njit(cache=True)
def _write_digits(out, pos, x, n):
    """The n lowest decimal digits of x >= 0, most significant first."""
    for k in range(n - 1, -1, -1):
        out[pos + k] = 48 + x % 10
        x //= 10
    return pos + n


@numba.njit(cache=True)
def _write_uint(out, pos, x):
    n = 1
    tmp = x // 10
    while tmp > 0:
        tmp //= 10
        n += 1
    return _write_digits(out, pos, x, n)


@numba.njit(cache=True)
def _write_value(out, pos, v, kind):
    if kind == 2:  # bool
        if v != 0.0:
            out[pos : pos + 4] = np.array([116, 114, 117, 101], dtype=np.uint8)
            return pos + 4
        out[pos : pos + 5] = np.array([102, 97, 108, 115, 101], dtype=np.uint8)
        return pos + 5
    if not np.isfinite(v) or abs(v) >= 9.0e9:
        out[pos : pos + 4] = np.array([110, 117, 108, 108], dtype=np.uint8)
        return pos + 4
    if v < 0:
        out[pos] = 45
        pos += 1
        v = -v
    if kind == 1:
        return _write_uint(out, pos, np.int64(round(v)))
    scaled = np.int64(round(v * 1e9))
    ip = scaled // _SCALE
    fp = scaled % _SCALE
    pos = _write_uint(out, pos, ip)
    out[pos] = 46
    pos += 1
    digits = 9
    while digits > 1 and fp % 10 == 0:
        fp //= 10
        digits -= 1
    return _write_digits(out, pos, fp, digits)


@numba.njit(cache=True)
def _encode(values, kinds, keys, key_bounds):
    n, k = values.shape
    cap = n * (2 + int(key_bounds[-1]) + k * 24)
    out = np.empty(cap, dtype=np.uint8)
    bounds = np.empty(n + 1, dtype=np.int64)
    pos = 0
    for i in range(n):
        bounds[i] = pos
        out[pos] = 123
        pos += 1
        for j in range(k):
            a, b = key_bounds[j], key_bounds[j + 1]
            out[pos : pos + (b - a)] = keys[a:b]
            pos += b - a
            pos = _write_value(out, pos, values[i, j], kinds[j])
        out[pos] = 125
        pos += 1
    bounds[n] = pos
    return out[:pos], bounds


def encode_rows(df: pd.DataFrame) -> tuple[bytes, np.ndarray]:
    """Rows of a numeric/bool table as concatenated JSON objects and their bounds."""
    cols = list(df.columns)
    kinds = np.array([BOOL if df[c].dtype == bool else INT if df[c].dtype.kind in "iu" else FLOAT for c in cols], dtype=np.int64)
    parts = [(b"," if j else b"") + b'"' + c.encode() + b'":' for j, c in enumerate(cols)]
    keys = b"".join(parts)
    key_bounds = np.cumsum([0] + [len(p) for p in parts]).astype(np.int64)
    values = np.empty((len(df), len(cols)), dtype=np.float64)
    for j, c in enumerate(cols):
        values[:, j] = df[c].to_numpy(dtype=np.float64, na_value=np.nan)
    out, bounds = _encode(values, kinds, np.frombuffer(keys, dtype=np.uint8), key_bounds)
    return out.tobytes(), bounds


@numba.njit(cache=True)
def _put_u64(out, pos, x):
    for k in range(8):
        out[pos + k] = (x >> (8 * k)) & 0xFF


@numba.njit(cache=True)
def message_records(payload, bounds, log_time, channel_id):
    """MCAP Message records (opcode 0x05) for payload[bounds[i]:bounds[i+1]], and
    each record's offset in the returned buffer (for the message index)."""
    m = len(log_time)
    total = (bounds[m] - bounds[0]) + 31 * m
    out = np.empty(total, dtype=np.uint8)
    offsets = np.empty(m, dtype=np.uint64)
    pos = 0
    for i in range(m):
        a, b = bounds[i], bounds[i + 1]
        offsets[i] = pos
        out[pos] = 0x05
        _put_u64(out, pos + 1, np.uint64(22 + (b - a)))
        out[pos + 9] = channel_id & 0xFF
        out[pos + 10] = (channel_id >> 8) & 0xFF
        out[pos + 11 : pos + 15] = 0  # sequence
        _put_u64(out, pos + 15, log_time[i])
        _put_u64(out, pos + 23, log_time[i])
        out[pos + 31 : pos + 31 + (b - a)] = payload[a:b]
        pos += 31 + (b - a)
    return out, offsets
