"""TOGSNAV serial captures (thesis ch. 4, app. F.1) -> signal table.

Grammar of an accepted line::

    [timestamp <sep>] <header>,<field>,...,<field>[*hh] [\\r]

where the timestamp is what a logger wrote before the sentence (Unix seconds or
ISO 8601), the header and field count come from a format spec, and ``*hh`` is an
optional NMEA checksum. Every line of the file is accepted or rejected with one
reason of ``parsers.base.REASONS`` and its 1-based line number.

Speed: the common case (a well-formed line) is classified with numpy over the
whole block and parsed by pandas' C CSV reader; only lines that fail the fast
checks go through the per-line Python classifier, which names the reason (or
accepts an unusual but valid line, e.g. one with a checksum). The file is worked
in blocks so that temporary memory stays bounded.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

from dpreplay._jit import map_two
from dpreplay.parsers.base import ParseResult, count_stats, rejections_frame, seconds, tick_ns
from dpreplay.parsers.clock import ClockLimits, check_stamps, stamp_report
from dpreplay.parsers.fastscan import MAX_UNIX_S, NO_TIME, scan, spec_tables
from dpreplay.parsers.spec import Spec
from dpreplay.seawater import depth_from_pressure
from dpreplay.signals import Invalid

BLOCK_BYTES = 8 << 20
DEFAULT_LATITUDE = 45.0


@dataclass(frozen=True)
class TogsnavOptions:
    rate_hz: float = 10.0  # nominal output rate when lines carry no timestamp (thesis ch. 4: 10 Hz)
    latitude_deg: float | None = None  # site latitude for the UNESCO depth formula
    depth_units: str = "dbar"  # what the dep field holds: "dbar" (firmware 1.1.5) or "m"
    gyro_units: str = "rad/sample"  # gwx..gwz: "rad/sample" (app. F Table 10) or "rad/s" (thesis text)
    imu_rate_hz: float = 50.0  # TOGS processor sample rate (app. F Table 10, note 2)
    min_beams: int = 0  # beams with a range bottom lock needs; 0: the DVL's own verdict (a velocity, RDI: 3 of 4 beams)
    pressure_tare_dbar: float = 0.0  # subtracted before depth: the sensor's reading at the surface (Figure 4.1: ~9 dbar)
    clock: ClockLimits = ClockLimits()  # plausible logger stamps (parsers/clock.py)
    pressure_tare_auto: bool = False  # the tare from the first samples of the log (the dive starts at the surface)


_CHATTER = re.compile(
    rb"packet loss|togsnav|menu|mode\s*=|status\s*=|^\s*\d\.\s|back$|baud|^\s*\$cdl\.|>|enter|saving|flash",
    re.IGNORECASE,
)
_HEADERISH = re.compile(rb"(?:^|[\s,;\]])([A-Za-z][A-Za-z0-9]{3,6})[,.]")
_UNIX = re.compile(r"^\d{1,11}(\.\d*)?$")  # what fastscan._parse_unix_ns reads


# ----------------------------------------------------------------- helpers


def _edit_distance(a: bytes, b: bytes) -> int:
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]


def _nmea_checksum_ok(sentence: bytes) -> bool | None:
    star = sentence.rfind(b"*")
    if star < 0:
        return None
    want = sentence[star + 1 : star + 3]
    x = 0
    for ch in sentence[1:star]:
        x ^= ch
    try:
        return int(want, 16) == x
    except ValueError:
        return False


def _strip_prefix(prefix: bytes) -> bytes:
    return prefix.strip().strip(b",;|\t").strip().strip(b"[]").strip()


# ----------------------------------------------------- per-line classifier


def classify_line(line: bytes, specs: Sequence[Spec], terminated: bool = True):
    """Reason a line is rejected, or ``("accept", spec_index, prefix, body)``.

    The slow path for lines that fail the vectorized checks; it never raises."""
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line.strip():
        return ("blank_line", "")
    if any((b < 32 and b != 9) or b > 126 for b in line):
        bad = next(i for i, b in enumerate(line) if (b < 32 and b != 9) or b > 126)
        last = max(i for i, b in enumerate(line) if (b < 32 and b != 9) or b > 126)
        tail = classify_line(line[last + 1:], specs, terminated) if b"$" in line[last + 1:] else None
        if tail is not None and tail[0] == "accept":  # binary bytes glued before a whole sentence: the sentence is kept
            return tail
        return ("undecodable_bytes", f"byte 0x{line[bad]:02x} at column {bad + 1}")
    headers = [s.header.encode() for s in specs]
    bare = [h.lstrip(b"$") for h in headers]
    start = line.find(b"$")
    if start < 0:
        # a standard sentence printed without '$' (manual 4.3.2 shows "TGNAV, ...")
        for k, h in enumerate(bare):
            pos = line.find(h + b",")
            if pos >= 0 and (pos == 0 or line[pos - 1 : pos] in b" \t,;]"):
                start = pos
                break
        else:
            m = _HEADERISH.search(line[:48])
            if m:
                near = min(headers, key=lambda h: _edit_distance(m.group(1), h))
                digits = sum(ch in b"0123456789" for ch in line) / len(line)
                if _edit_distance(m.group(1), near) <= (3 if digits > 0.5 else 2):
                    return ("damaged_header", f"'{m.group(1).decode('ascii')}' (is it {near.decode('ascii')}?)")
            n_commas = line.count(b",")
            shaped = next((s.header for s in specs if n_commas == s.n_fields), None)
            if shaped is not None:  # a sentence's shape whose header lost its '$' (a bit error): it had a slot
                return ("damaged_header", f"no header, but the {n_commas + 1} fields of {shaped}")
            return ("device_chatter", line[:60].decode("ascii"))
    prefix, sentence = line[:start], line[start:]
    comma = sentence.find(b",")
    if comma < 0:
        return ("device_chatter", sentence[:60].decode("ascii"))
    head = sentence[:comma]
    k = next((i for i, h in enumerate(headers) if head in (h, h.lstrip(b"$"))), None)
    if k is None:
        near = min(headers, key=lambda h: _edit_distance(head, h))
        if _edit_distance(head, near) <= 2:
            return ("damaged_header", f"'{head.decode('ascii')}' (is it {near.decode('ascii')}?)")
        if _CHATTER.search(line) and len(line) < 80:
            return ("device_chatter", line[:60].decode("ascii"))
        return ("unknown_sentence", head[:20].decode("ascii"))
    spec = specs[k]
    rest = sentence[comma + 1 :]
    for h in headers + [b"$"]:
        if rest.find(h) >= 0:
            return ("glued_sentences", f"second sentence at column {start + comma + 2 + rest.find(h)}")
    ok = _nmea_checksum_ok(sentence)
    if ok is False:
        return ("checksum_mismatch", sentence[sentence.rfind(b"*") :].decode("ascii"))
    if ok:
        rest = rest[: rest.rfind(b"*")]
    fields = rest.split(b",")
    if len(fields) != spec.n_fields:
        if len(fields) < spec.n_fields:
            f = spec.fields[len(fields) - 1]
            short = f.format is not None and 0 < len(fields[-1].strip()) < f.format.width
            if short or not terminated:
                return ("truncated_line", f"{len(fields)} of {spec.n_fields} fields")
        return ("wrong_field_count", f"{len(fields)} fields, {spec.header} has {spec.n_fields}")
    return ("accept", k, _strip_prefix(prefix), rest)


def parse_timestamps(prefixes: pd.Series) -> np.ndarray:
    """Logger timestamps -> int64 Unix nanoseconds (NO_TIME where unreadable).

    Unix seconds (digits[.digits], exact to the nanosecond), or ISO 8601 (a time
    without zone is taken as UTC)."""
    s = prefixes.astype("string").fillna("")
    out = np.full(len(s), NO_TIME, np.int64)
    unix = s.str.fullmatch(_UNIX.pattern).fillna(False).to_numpy(bool)
    if unix.any():
        parts = s[unix].str.partition(".")
        frac9 = parts[2].str.slice(0, 9).str.pad(9, side="right", fillchar="0")
        whole = parts[0].astype(np.int64).to_numpy()
        fits = whole <= MAX_UNIX_S
        out[np.flatnonzero(unix)[fits]] = whole[fits] * 1_000_000_000 + frac9.astype(np.int64).to_numpy()[fits]
    rest = ~unix & (s.str.len() > 0).to_numpy(bool)
    if rest.any():
        dt = pd.to_datetime(s[rest], errors="coerce", utc=True, format="ISO8601")
        ok = dt.notna().to_numpy()
        idx = np.flatnonzero(rest)
        out[idx[ok]] = _epoch_ns(dt[ok].dt.tz_localize(None).to_numpy())
    return out


def _epoch_ns(dt: np.ndarray) -> np.ndarray:
    """datetime64 of any unit -> int64 ns since the epoch; NO_TIME where int64 ns cannot hold it (after 2262)."""
    unit, _ = np.datetime_data(dt.dtype)
    per = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}[unit]
    v = dt.astype(np.int64)
    lim = np.iinfo(np.int64).max // per
    ok = np.abs(v) < lim
    return np.where(ok, v * np.where(ok, per, 0), NO_TIME)


# --------------------------------------------------------- block parsing


def _blocks(data: bytes, block_bytes: int):
    """Split at newlines into blocks of about ``block_bytes``."""
    pos = 0
    n = len(data)
    while pos < n:
        end = min(pos + block_bytes, n)
        if end < n:
            nl = data.rfind(b"\n", pos, end)
            end = nl + 1 if nl >= pos else (data.find(b"\n", end) + 1 or n)
        yield pos, end, end >= n
        pos = end


# -------------------------------------------------------- field decoding


def _to_si(code: str, native: np.ndarray, opts: TogsnavOptions) -> np.ndarray:
    """Identifier native unit (app. F Table 10) -> SI catalogue unit."""
    if code == "hea":
        return np.mod(np.deg2rad(native), 2 * np.pi)
    if code in ("pit", "rol"):
        return np.deg2rad(native)  # CDL pitch +bow up, roll +port up == SNAME (docs/thesis-deviations.md)
    if code.startswith("br"):
        return native / 100.0
    if code[:2] in ("bv", "rv"):
        return native / 1000.0
    if code.startswith("gw"):
        return native * opts.imu_rate_hz if opts.gyro_units == "rad/sample" else native
    if code in ("ihr", "ipr", "irr"):
        return np.deg2rad(native) / 60.0
    if code == "tmp":
        return native / 100.0
    return native


def _decode_field(f, printed: np.ndarray, opts: TogsnavOptions):
    """One value field: printed numbers -> (SI value, Invalid code)."""
    ident = f.identifier
    code = np.where(np.isnan(printed), Invalid.EMPTY_FIELD, Invalid.VALID).astype(np.int8)
    sat = f.format.saturation if f.format is not None else None
    if sat is not None:
        half = 0.5 * 10.0 ** (-(f.format.precision or 0))
        code[(np.abs(printed) >= sat - half) & (code == 0)] = Invalid.SATURATED
    for lim in f.limits():
        code[(np.abs(printed - lim) < 1e-9) & (code == 0)] = Invalid.CLIPPED
    native = f.invert(printed)
    if ident.code.startswith("br"):
        code[(native == 0) & (code == 0)] = Invalid.ZERO_RANGE
    value = _to_si(ident.code, native, opts)
    return np.where(code == 0, value, np.nan), code


def decode_fields(spec: Spec, raw, opts: TogsnavOptions):
    """Printed numbers -> (signals in SI, Invalid codes). ``raw``: a 2-D array with
    one column per value field (NaN where empty), or a table with columns f<i>.
    Fields are independent and numpy releases the GIL: two at a time."""
    cols = [raw[:, j] if isinstance(raw, np.ndarray) else raw[f"f{i}"].to_numpy(dtype=float)
            for j, (i, _) in enumerate(spec.value_fields)]
    res = map_two(lambda a: _decode_field(a[0], a[1], opts), [(f, c) for (_, f), c in zip(spec.value_fields, cols)],
                  sum(len(c) for c in cols))
    out: dict[str, np.ndarray] = {}
    flags: dict[str, np.ndarray] = {}
    for (_, f), (value, code) in zip(spec.value_fields, res):
        name = "depth" if f.identifier.code == "dep" and opts.depth_units == "m" else f.identifier.signal
        out[name], flags[name] = value, code
    return out, flags


def resolution(spec: Spec, opts: TogsnavOptions) -> dict:
    """The print step of every value field in SI (what quantisation adds to a
    measurement's noise: step^2 / 12)."""
    out = {}
    for _, f in spec.value_fields:
        fmt = f.format
        if fmt is None or fmt.precision is None or fmt.conv != "f":
            step = 1.0 if fmt is not None and fmt.conv in "di" else None
        else:
            step = 10.0 ** (-fmt.precision)
        if step is None:
            continue
        code = f.identifier.code
        a, b = f.invert(np.array([0.0])), f.invert(np.array([step]))
        if code == "hea":
            si = np.deg2rad(abs(float(b[0] - a[0])))
        else:
            si = abs(float(_to_si(code, b, opts)[0] - _to_si(code, a, opts)[0]))
        name = "depth" if code == "dep" and opts.depth_units == "m" else f.identifier.signal
        out[name] = si
        if code == "dep" and opts.depth_units == "dbar":
            out["depth"] = si * 1.02  # m per dbar near the surface (UNESCO 1983)
        if code.startswith("br"):
            out["altitude"] = si
    return out


def derive_dvl(out: dict, flags: dict, opts: TogsnavOptions, n: int) -> None:
    """Altitude from the valid beams, number of beams, bottom lock (in place)."""
    ranges = [out[k] for k in ("range_1", "range_2", "range_3", "range_4") if k in out]
    if ranges:
        R = np.vstack(ranges)
        valid = ~np.isnan(R)
        nb = valid.sum(axis=0)
        with np.errstate(invalid="ignore"):
            alt = np.where(nb > 0, np.nansum(R, axis=0) / np.maximum(nb, 1), np.nan)
        out["altitude"] = alt
        flags["altitude"] = np.where(nb > 0, Invalid.VALID, Invalid.NO_BEAMS).astype(np.int8)
        out["n_beams"] = nb.astype(np.int8)
    if "u_bt" in out and "v_bt" in out:
        lock = ~np.isnan(out["u_bt"]) & ~np.isnan(out["v_bt"])
        if ranges:
            lock &= out["n_beams"] >= min(opts.min_beams, len(ranges))
        out["bottom_lock"] = lock


AUTO_TARE_SAMPLES = 20


def pressure_tare(pressure: np.ndarray, opts: TogsnavOptions) -> float:
    """The reading at the surface to subtract: the rig's value, or with ``auto`` the
    median of the first valid samples (the dive must start at the surface)."""
    if not opts.pressure_tare_auto:
        return float(opts.pressure_tare_dbar)
    ok = pressure[np.isfinite(pressure)][:AUTO_TARE_SAMPLES]
    return float(np.median(ok)) if len(ok) else 0.0


def derive_depth(out: dict, flags: dict, latitude: float, tare: float = 0.0) -> None:
    """Depth from the gauge pressure p - tare (UNESCO 1983)."""
    if "pressure" in out:
        out["depth"] = depth_from_pressure(out["pressure"] - tare, latitude)  # UNESCO 1983
        flags["depth"] = flags["pressure"].copy()


# ----------------------------------------------------------------- entry


def _scan_blocks(data: bytes, specs: Sequence[Spec], block_bytes: int):
    """Run the compiled scan block by block (split at newlines), two blocks at a
    time (the scan releases the GIL); line indices are global."""
    tabs = spec_tables(specs)
    spans = list(_blocks(data, block_bytes))

    def one(span):
        a, b, _ = span
        return a, scan(np.frombuffer(data, dtype=np.uint8, count=b - a, offset=a), *tabs)

    results = map_two(one, spans, len(data))
    parts = []
    line0 = 0
    for a, (nl, spec_i, st, en, dollar, vals, badf, ts, pk) in results:
        parts.append((line0, a, nl, spec_i, st + a, en + a, np.where(dollar >= 0, dollar + a, -1), vals, badf, ts, pk))
        line0 += nl
    return parts, line0


def _slow_path(data: bytes, specs, lines, starts, ends, n_total: int, ends_with_nl: bool):
    """Lines the scan did not vet: the per-line classifier. Returns accepted
    (spec -> [(line index, prefix, body)]), rejections, and the non-data lines."""
    accepted = {k: [] for k in range(len(specs))}
    rej_pos, rej_reason, rej_detail, not_data = [], [], [], []
    for i, a, b in zip(lines, starts, ends):
        terminated = i < n_total - 1 or ends_with_nl
        res = classify_line(data[a:b], specs, bool(terminated))
        if res[0] == "accept":
            _, k, prefix, body = res
            accepted[k].append((int(i), prefix, body))
            continue
        reason, detail = res
        if reason in ("blank_line", "device_chatter"):
            not_data.append(int(i))
        rej_pos.append(int(i) + 1)
        rej_reason.append(reason)
        rej_detail.append(detail)
    return accepted, rej_pos, rej_reason, rej_detail, not_data


def parse_togsnav(
    data: bytes,
    specs: Sequence[Spec],
    source: str = "<bytes>",
    opts: TogsnavOptions = TogsnavOptions(),
    block_bytes: int = BLOCK_BYTES,
) -> ParseResult:
    parts, lines_seen = _scan_blocks(data, specs, block_bytes)
    cat = lambda j: np.concatenate([p[j] for p in parts]) if parts else np.zeros(0)  # noqa: E731
    spec_i, starts, ends, dollar = cat(3).astype(np.int8), cat(4).astype(np.int64), cat(5).astype(np.int64), cat(6).astype(np.int64)
    badf, ts_all, pk_all = cat(8).astype(np.int16), cat(9).astype(np.int64), cat(10).astype(np.int8)
    slow = np.flatnonzero(spec_i < 0)
    slow_acc, rej_pos, rej_reason, rej_detail, not_data = _slow_path(
        data, specs, slow, starts[slow], ends[slow], lines_seen, data.endswith(b"\n"))
    is_data = np.ones(lines_seen, dtype=bool)
    is_data[not_data] = False

    frames, flag_frames, ts_parts, pk_parts, text_parts, arrays = [], [], [], [], [], []
    tares: list = []
    latitude = opts.latitude_deg if opts.latitude_deg is not None else DEFAULT_LATITUDE
    for k, spec in enumerate(specs):
        idx = np.flatnonzero(spec_i == k)
        nvf = len(spec.value_fields)
        blocks = [p[7][p[3] == k, :nvf] for p in parts]  # one copy of the values, block by block
        V = np.concatenate(blocks) if blocks else np.zeros((0, nvf))
        B, T, PK = badf[idx], ts_all[idx], pk_all[idx]
        tj = np.flatnonzero(pk_all[idx] == 2)
        text = {int(j): data[starts[idx[j]]:dollar[idx[j]]].decode("ascii") for j in tj}
        nums = idx + 1
        if slow_acc[k]:  # classifier-accepted lines: parse their fields with the same kernel
            blob = b"".join(spec.header.encode() + b"," + body + b"\n" for _, _, body in slow_acc[k])
            _, sp2, _, _, _, v2, b2, _, _ = scan(np.frombuffer(blob, dtype=np.uint8), *spec_tables([spec]))
            too_long = sp2 < 0
            b2 = np.where(too_long, 0, b2).astype(np.int16)
            lines2 = np.array([i for i, _, _ in slow_acc[k]], dtype=np.int64)
            pre2 = [p.decode("ascii") for _, p, _ in slow_acc[k]]
            base = len(nums)
            for j, p in enumerate(pre2):
                if p:
                    text[base + j] = p
            V = np.vstack([V, v2[:, : len(spec.value_fields)]])
            B = np.concatenate([B, b2])
            T = np.concatenate([T, np.full(len(lines2), NO_TIME, np.int64)])
            PK = np.concatenate([PK, np.where([bool(p) for p in pre2], 2, 0).astype(np.int8)])
            nums = np.concatenate([nums, lines2 + 1])
            for ln in lines2[too_long] + 1:
                rej_pos.append(int(ln))
                rej_reason.append("unparseable_number")
                rej_detail.append("a number with more digits than a float holds")
            keep2 = np.concatenate([np.ones(base, bool), ~too_long])
            V, B, T, PK, nums = V[keep2], B[keep2], T[keep2], PK[keep2], nums[keep2]
            text = {j: v for j, v in text.items() if keep2[j]}
            remap = np.cumsum(keep2) - 1
            text = {int(remap[j]): v for j, v in text.items()}
        if len(nums) == 0:
            continue
        out, flags = decode_fields(spec, V, opts)
        bad_rows = B >= 0
        codes = [f.identifier.code for _, f in spec.value_fields]
        n = len(V)
        derive_dvl(out, flags, opts, n)
        if opts.depth_units == "dbar":
            tare = pressure_tare(out.get("pressure", np.zeros(0)), opts)
            tares.append(tare)
            derive_depth(out, flags, latitude, tare)
        for ln, c in zip(nums[bad_rows], B[bad_rows]):
            rej_pos.append(int(ln))
            rej_reason.append("unparseable_number")
            rej_detail.append(f"field {codes[int(c)]}")
        keep = ~bad_rows
        sel = (lambda v: v) if keep.all() else (lambda v: v[keep])  # no copy when every line is good
        cols = {"line": sel(nums), **{kk: sel(v) for kk, v in out.items()}}
        frames.append(pd.DataFrame(cols, copy=False))
        arrays.append(cols)
        fl = pd.DataFrame({kk: sel(v) for kk, v in flags.items() if (sel(v) != 0).any()}, index=pd.RangeIndex(int(keep.sum())))
        flag_frames.append(fl)
        kept_pos = np.cumsum(keep) - 1
        ts_parts.append(T[keep])
        pk_parts.append(PK[keep])
        text_parts.append({int(kept_pos[j]): v for j, v in text.items() if keep[j]})

    rej = rejections_frame(rej_pos, rej_reason, rej_detail)
    if len(rej) > 1 and (np.diff(rej["position"].to_numpy()) < 0).any():  # into file order (a sort costs ms)
        rej = rej.sort_values("position", kind="stable").reset_index(drop=True)
    if frames:
        table = frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True)
        fl = flag_frames[0] if len(frames) == 1 else pd.concat(flag_frames, ignore_index=True)
        fl = fl.fillna(Invalid.NOT_MEASURED).astype(np.int8)
        ts = np.concatenate(ts_parts)
        pk = np.concatenate(pk_parts)
        offs = np.cumsum([0] + [len(f) for f in frames])
        if any(text_parts):  # text timestamps (ISO 8601 ...): parsed once, vectorized
            where = np.array([o + j for o, tp in zip(offs, text_parts) for j in tp], dtype=np.int64)
            strs = pd.Series([v for tp in text_parts for v in tp.values()], dtype="string")
            ts[where] = parse_timestamps(strs.str.strip().str.strip(",;|\t[] "))
        lines_ = table["line"].to_numpy()
        if len(lines_) > 1 and (np.diff(lines_) < 0).any():  # several specs: back into file order
            order = np.argsort(lines_, kind="stable")
            table = table.iloc[order].reset_index(drop=True)
            fl = fl.iloc[order].reset_index(drop=True)
            ts, pk = ts[order], pk[order]
        # signals one spec has and another lacks (one spec: its own arrays, as pandas' per-column calls cost ms)
        values = arrays[0].items() if len(frames) == 1 else ((c, table[c]) for c in table.columns)
        for c, v in values:
            if c in ("line",) or v.dtype == bool:
                continue
            miss = pd.isna(v) if isinstance(v, pd.Series) else (np.isnan(v) if v.dtype.kind == "f" else None)
            if miss is not None and miss.any() and c not in fl.columns:
                fl[c] = np.where(miss, Invalid.NOT_MEASURED, 0).astype(np.int8)
        if "bottom_lock" in table and table["bottom_lock"].dtype != bool:  # several specs: missing in some
            table["bottom_lock"] = table["bottom_lock"].fillna(False).astype(bool)
        if "n_beams" in table and table["n_beams"].dtype != np.int8:
            table["n_beams"] = table["n_beams"].fillna(0).astype(np.int8)
    else:
        table = pd.DataFrame({"line": pd.Series(dtype=np.int64)})
        fl = pd.DataFrame(index=table.index)
        ts, pk = np.zeros(0, np.int64), np.zeros(0, np.int8)

    # time: logger timestamps if the lines have them, else the nominal rate
    slot = np.cumsum(is_data) - 1  # sample slot of every line; rejected sentences keep theirs
    line_idx = table["line"].to_numpy() - 1
    stats_time: dict = {}
    start_utc = None
    period_ns = round(1e9 / opts.rate_hz)
    if (pk > 0).any():
        t_ns, stamp_bad, stamp_why, steps = check_stamps(ts, slot[line_idx], opts.clock, period_ns, present=pk > 0)
        lines = table["line"].to_numpy()
        t0 = int(t_ns[0])
        start_utc = pd.Timestamp(t0, unit="ns", tz="UTC").isoformat()
        t_ns = t_ns - t0
        time_source = "timestamp"
        d = np.diff(t_ns)
        rep = np.flatnonzero(d == 0)
        back = np.flatnonzero(d < 0)
        stats_time = {
            "lines_without_timestamp": int((pk == 0).sum()),
            "timestamps_repeated": int(len(rep)),
            "timestamps_backwards": int(len(back)),
            "repeated_at_lines": [int(x) for x in lines[rep + 1][:20]],
            "backwards_at_lines": [int(x) for x in lines[back + 1][:20]],
            "timestamps_rejected": stamp_report(stamp_bad, stamp_why, lines),
            "clock_steps": [{"line": int(lines[i]), "jump_s": j / 1e9} for i, j in steps],
        }
        stats_time["clock"] = {"name": "logger", "tick_ns": tick_ns(t_ns)}
    else:
        t_ns = slot[line_idx].astype(np.int64) * period_ns if len(line_idx) else np.zeros(0, np.int64)
        time_source = "nominal_rate"
        stats_time = {"nominal_rate_hz": opts.rate_hz, "clock": {"name": "nominal_rate", "tick_ns": int(period_ns)}}
    t = seconds(t_ns)
    table.insert(0, "t", t)

    stats = count_stats(lines_seen, len(table), rej)
    stats.update(stats_time)
    res: dict = {}
    for spec in specs:
        for k, v in resolution(spec, opts).items():
            res[k] = max(res.get(k, 0.0), v)
    stats["resolution"] = res
    if tares:
        stats["pressure_tare_dbar"] = float(tares[0])
    if opts.depth_units == "dbar" and opts.latitude_deg is None and "pressure" in table:
        stats["latitude_assumed_deg"] = DEFAULT_LATITUDE
    gaps = _gaps(t, opts.rate_hz)
    stats.update(gaps)
    return ParseResult(source, "togsnav", table, fl, rej, stats, start_utc, time_source)


def _gaps(t: np.ndarray, rate_hz: float) -> dict:
    if len(t) < 2:
        return {"gaps": 0, "longest_gap_s": 0.0}
    d = np.diff(t)
    nominal = np.median(d[d > 0]) if (d > 0).any() else 1.0 / rate_hz
    g = d > 1.5 * nominal
    return {"gaps": int(g.sum()), "longest_gap_s": float(d.max()) if g.any() else 0.0}


def sentence_bytes(data: bytes, specs: Sequence[Spec], end: int = 1 << 20) -> int:
    """Bytes of the lines before ``end`` that hold a sentence of ``specs`` (a header
    and a comma): how much of a capture is navigation text."""
    heads = [s.header.encode() + b"," for s in specs] + [s.header.lstrip("$").encode() + b"," for s in specs]
    return sum(len(ln) + 1 for ln in data[:end].split(b"\n") if any(h in ln for h in heads))


def detect_specs(data: bytes, known: Sequence[Spec]) -> list[Spec]:
    """Specs whose header and field count match the first lines of a capture.

    Two specs with the same header (the four- and three-range $IKM1) are told
    apart by the field count that most lines have."""
    head = data[: 1 << 20].split(b"\n")[:5000]
    votes: dict[int, int] = {}
    for line in head:
        s = line.find(b"$")
        for k, spec in enumerate(known):
            h = spec.header.encode()
            pos = line.find(h + b",") if s < 0 else (s if line.startswith(h + b",", s) else -1)
            if pos >= 0 and line[pos:].rstrip(b"\r").split(b"*")[0].count(b",") == spec.n_fields:
                votes[k] = votes.get(k, 0) + 1
    if not votes:
        return []
    best_per_header: dict[str, int] = {}
    for k, v in votes.items():
        h = known[k].header
        if h not in best_per_header or v > votes[best_per_header[h]]:
            best_per_header[h] = k
    return [known[k] for k in sorted(best_per_header.values())]

