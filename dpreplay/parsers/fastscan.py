"""Compiled scan of a TOGSNAV capture: one pass over the bytes finds the lines,
vets the ones that can take the fast path (printable, one '$', no '*', the spec's
header and comma count), and parses their logger timestamp and every value
field straight into float arrays. Lines it cannot vet go to the per-line
classifier (``togsnav.classify_line``), so the reasons stay in one place.

Numbers: sign, digits, '.', digits, optional exponent; M / 10^k with M < 2^53
and |k| <= 22 is exact IEEE division, i.e. the correctly rounded value that
``float(text)`` gives. Longer numbers send the line to the slow path."""

from __future__ import annotations

import numpy as np

from dpreplay._jit import njit

K_SKIP, K_NUM, K_HEX = 0, 1, 2
P_NONE, P_UNIX, P_TEXT = 0, 1, 2
NO_TIME = np.iinfo(np.int64).min  # "no timestamp" in the int64 nanosecond arrays
MAX_UNIX_S = 9_223_372_035  # the last whole second int64 nanoseconds hold (2262-04-11): later stamps do not parse
_POW10 = np.array([10.0 ** i for i in range(23)])


@njit(cache=True, inline="always")
def _is_space(c):
    return c == 32 or c == 9


@njit(cache=True, inline="always")
def _trim(buf, a, b):
    """buf[a:b] without leading and trailing blanks (skipinitialspace, both ends)."""
    while a < b and _is_space(buf[a]):
        a += 1
    while b > a and _is_space(buf[b - 1]):
        b -= 1
    return a, b


@njit(cache=True)
def _parse_num(buf, a, b):
    """(value, status) of buf[a:b]: status 0 ok, 1 empty/nan, 2 bad, 3 too long for the fast path."""
    a, b = _trim(buf, a, b)
    if a == b:
        return np.nan, 1
    if b - a == 3 and (buf[a] | 32) == 110 and (buf[a + 1] | 32) == 97 and (buf[a + 2] | 32) == 110:
        return np.nan, 1
    neg = False
    if buf[a] == 43 or buf[a] == 45:
        neg = buf[a] == 45
        a += 1
    M = 0
    nd = 0
    frac = 0
    seen_dot = False
    i = a
    while i < b:
        c = buf[i]
        if 48 <= c <= 57:
            if nd >= 18:
                return np.nan, 3
            M = M * 10 + (c - 48)
            nd += 1
            if seen_dot:
                frac += 1
        elif c == 46 and not seen_dot:
            seen_dot = True
        else:
            break
        i += 1
    if nd == 0:
        return np.nan, 2
    e = 0
    if i < b and (buf[i] | 32) == 101:
        i += 1
        eneg = False
        if i < b and (buf[i] == 43 or buf[i] == 45):
            eneg = buf[i] == 45
            i += 1
        ne = 0
        while i < b and 48 <= buf[i] <= 57:
            e = e * 10 + (buf[i] - 48)
            ne += 1
            i += 1
        if ne == 0:
            return np.nan, 2
        if eneg:
            e = -e
    if i != b:
        return np.nan, 2
    k = e - frac
    if M >= (1 << 53) or k > 22 or k < -22:
        return np.nan, 3
    v = float(M)
    v = v * _POW10[k] if k >= 0 else v / _POW10[-k]
    return (-v if neg else v), 0


@njit(cache=True)
def _parse_unix_ns(buf, a, b):
    """(nanoseconds, ok) of Unix seconds written as digits[.digits]: exact to the
    nanosecond (fraction digits past the ninth are dropped); anything else is not ok."""
    a, b = _trim(buf, a, b)
    s = 0
    ns = 0
    nd = 0
    nf = -1
    for i in range(a, b):
        c = buf[i]
        if 48 <= c <= 57:
            if nf < 0:
                if nd >= 11:
                    return NO_TIME, False
                s = s * 10 + (c - 48)
                nd += 1
            else:
                if nf < 9:
                    ns = ns * 10 + (c - 48)
                nf += 1
        elif c == 46 and nf < 0:
            nf = 0
        else:
            return NO_TIME, False
    if nd == 0 or s > MAX_UNIX_S:
        return NO_TIME, False
    for _ in range(max(nf, 0), 9):
        ns *= 10
    return s * 1_000_000_000 + ns, True


@njit(cache=True)
def _parse_hex(buf, a, b):
    a, b = _trim(buf, a, b)
    if a == b:
        return np.nan, 1
    v = 0
    for i in range(a, b):
        c = buf[i]
        if 48 <= c <= 57:
            d = c - 48
        elif 97 <= (c | 32) <= 102:
            d = (c | 32) - 87
        else:
            return np.nan, 2
        v = v * 16 + d
        if v > (1 << 52):
            return np.nan, 3
    return float(v), 0


@njit(cache=True)
def _strip_prefix(buf, a, b):
    """The bytes the Python path strips around a logger timestamp (' ,;|\\t[]')."""
    while a < b and (buf[a] == 32 or buf[a] == 9 or buf[a] == 44 or buf[a] == 59 or buf[a] == 124
                     or buf[a] == 91 or buf[a] == 93):
        a += 1
    while b > a and (buf[b - 1] == 32 or buf[b - 1] == 9 or buf[b - 1] == 44 or buf[b - 1] == 59
                     or buf[b - 1] == 124 or buf[b - 1] == 91 or buf[b - 1] == 93):
        b -= 1
    return a, b


@njit(cache=True, nogil=True)
def scan(buf, headers, hlen, nfields, kinds, nval_max):
    """Per line: spec index (-1 = slow path), bounds, '$' position, values, first
    bad value field (-1 none), timestamp (int64 ns, NO_TIME if none) and its kind, and the line count."""
    n = buf.shape[0]
    nlines = 0
    for i in range(n):
        if buf[i] == 10:
            nlines += 1
    if n > 0 and buf[n - 1] != 10:
        nlines += 1
    spec = np.full(nlines, -1, np.int8)
    start = np.empty(nlines, np.int64)
    end = np.empty(nlines, np.int64)
    dollar = np.full(nlines, -1, np.int64)
    vals = np.full((nlines, nval_max), np.nan)
    badf = np.full(nlines, -1, np.int16)
    ts = np.full(nlines, NO_TIME, np.int64)
    pkind = np.zeros(nlines, np.int8)
    S = headers.shape[0]
    pos = 0
    for ln in range(nlines):
        a = pos
        e = a
        while e < n and buf[e] != 10:
            e += 1
        terminated = e < n
        pos = e + 1
        b = e
        if b > a and buf[b - 1] == 13:
            b -= 1
        start[ln], end[ln] = a, b
        if not terminated:
            continue  # the last line without a newline: the classifier decides (truncated?)
        nd = 0
        nc = 0
        dp = -1
        ok = True
        for i in range(a, b):
            c = buf[i]
            if (c < 32 and c != 9) or c > 126 or c == 42:
                ok = False
                break
            if c == 36:
                nd += 1
                dp = i
            elif c == 44:
                nc += 1
        if not ok or nd != 1:
            continue
        dollar[ln] = dp
        k = -1
        for s in range(S):
            if nc != nfields[s] or dp + hlen[s] > b:
                continue
            match = True
            for j in range(hlen[s]):
                if buf[dp + j] != headers[s, j]:
                    match = False
                    break
            if match:
                k = s
                break
        if k < 0:
            continue
        # the value fields
        f = 0
        v = 0
        fa = dp + hlen[k]
        slow = False
        for i in range(fa, b + 1):
            if i == b or buf[i] == 44:
                kind = kinds[k, f]
                if kind != K_SKIP:
                    if kind == K_HEX:
                        x, st = _parse_hex(buf, fa, i)
                    else:
                        x, st = _parse_num(buf, fa, i)
                    if st == 3:
                        slow = True
                        break
                    vals[ln, v] = x
                    if st == 2 and badf[ln] < 0:
                        badf[ln] = v
                    v += 1
                f += 1
                fa = i + 1
        if slow:
            continue
        # the logger timestamp before the sentence
        pa, pb = _strip_prefix(buf, a, dp)
        if pb > pa:
            x, good = _parse_unix_ns(buf, pa, pb)
            if good:
                ts[ln] = x
                pkind[ln] = P_UNIX
            else:
                pkind[ln] = P_TEXT
        spec[ln] = k
    return nlines, spec, start, end, dollar, vals, badf, ts, pkind


def spec_tables(specs):
    """Headers (with the comma after them), lengths, field counts and value-field kinds."""
    hs = [s.header.encode() + b"," for s in specs]
    H = max(len(h) for h in hs)
    F = max(s.n_fields for s in specs) + 1
    headers = np.zeros((len(specs), H), np.uint8)
    kinds = np.zeros((len(specs), F), np.int8)
    for k, (s, h) in enumerate(zip(specs, hs)):
        headers[k, : len(h)] = np.frombuffer(h, np.uint8)
        for i, fld in enumerate(s.fields):
            if fld.is_value:
                kinds[k, i] = K_HEX if fld.identifier.kind == "hex" else K_NUM
    nval = max(len(s.value_fields) for s in specs)
    return headers, np.array([len(h) for h in hs], np.int64), np.array([s.n_fields for s in specs], np.int64), kinds, nval
