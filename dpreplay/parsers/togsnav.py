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

import io
import math
import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

from dpreplay.parsers.base import ParseResult, count_stats, rejections_frame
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
    min_beams: int = 3  # beams with a range needed for bottom lock (3-beam solution)


_CHATTER = re.compile(
    rb"packet loss|togsnav|menu|mode\s*=|status\s*=|^\s*\d\.\s|back$|baud|^\s*\$cdl\.|>|enter|saving|flash",
    re.IGNORECASE,
)
_HEADERISH = re.compile(rb"(?:^|[\s,;\]])([A-Za-z][A-Za-z0-9]{3,6})[,.]")
_UNIX = re.compile(r"^\d{9,11}(\.\d*)?$")


# ----------------------------------------------------------------- helpers


def _line_bounds(buf: np.ndarray):
    """Start, end (exclusive, without \\r\\n) and terminated flag of every line."""
    n = len(buf)
    nl = np.flatnonzero(buf == 10)
    starts = np.concatenate([[0], nl + 1]).astype(np.int64)
    ends = np.concatenate([nl, [n]]).astype(np.int64)
    terminated = np.ones(len(starts), dtype=bool)
    terminated[-1] = False
    if n == 0 or (len(nl) and nl[-1] == n - 1):
        starts, ends, terminated = starts[:-1], ends[:-1], terminated[:-1]
    if len(starts):
        last = np.maximum(ends - 1, 0)
        cr = (ends > starts) & (buf[last] == 13)
        ends = ends - cr
    return starts, ends, terminated


def _counts(positions: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """How many of the sorted byte ``positions`` fall in each line [start, end)."""
    return (np.searchsorted(positions, ends) - np.searchsorted(positions, starts)).astype(np.int32)


def _gather(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> bytes:
    """The byte ranges [starts, ends) of non-overlapping, sorted lines, each followed by
    a newline. ``ends`` may point at the line's \r or \n; what follows is replaced."""
    if len(starts) == 0:
        return b""
    gaps = starts - np.concatenate([[0], ends[:-1]])
    seg = np.empty(2 * len(starts) + 1, dtype=np.int64)
    seg[0:-1:2], seg[1:-1:2], seg[-1] = gaps, ends - starts, len(buf) - ends[-1]
    pattern = np.zeros(len(seg), dtype=bool)
    pattern[1::2] = True
    keep = np.repeat(pattern, seg)  # sorted, non-overlapping ranges: no cumulative sum needed
    out = buf.copy()
    out[ends[ends < len(buf)]] = 10  # the terminator of each kept line becomes \n
    keep[ends[ends < len(buf)]] = True
    data = out[keep].tobytes()
    return data if data.endswith(b"\n") else data + b"\n"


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
    p = _strip_prefix(prefix)
    if p and parse_timestamps(pd.Series([p.decode("ascii")])).isna().iloc[0]:
        return ("bad_timestamp", p[:40].decode("ascii"))
    return ("accept", k, p, rest)


def parse_timestamps(prefixes: pd.Series) -> pd.Series:
    """Logger timestamps -> float Unix seconds (NaN where unreadable).

    Unix seconds, or ISO 8601 (a time without zone is taken as UTC)."""
    s = prefixes.astype("string")
    try:  # the common case, all Unix seconds: pandas' C float parser
        out = pd.Series(np.asarray(s, dtype=object).astype(float), index=s.index)
        return out.where(s.str.fullmatch(_UNIX.pattern) | out.isna()) if (out > 1e12).any() else out
    except (ValueError, TypeError):
        pass
    out = pd.to_numeric(s.where(s.str.fullmatch(_UNIX.pattern)), errors="coerce").astype(float)
    rest = out.isna() & s.notna() & (s.str.len() > 0)
    if rest.any():
        dt = pd.to_datetime(s[rest], errors="coerce", utc=True, format="ISO8601")
        out[rest] = (dt - pd.Timestamp(0, tz="UTC")).dt.total_seconds().to_numpy()
    return out


# --------------------------------------------------------- block parsing


@dataclass
class _Block:
    line0: int
    n_lines: int
    is_data: np.ndarray  # line holds a sentence attempt (not blank, not chatter)
    accepted: list  # per spec: (line numbers, prefixes or None, body bytes)
    rej_pos: list
    rej_reason: list
    rej_detail: list


def _parse_block(data: bytes, line0: int, specs: Sequence[Spec], final: bool) -> _Block:
    buf = np.frombuffer(data, dtype=np.uint8)
    starts, ends, terminated = _line_bounds(buf)
    if not final:
        terminated[:] = True
    nlines = len(starts)
    bad = np.flatnonzero(((buf < 32) & (buf != 9) & (buf != 10) & (buf != 13)) | (buf > 126))
    crs = np.flatnonzero(buf == 13)
    n_bad = _counts(bad, starts, ends) + _counts(crs, starts, ends)  # a \r inside a line is noise
    dpos = np.flatnonzero(buf == 36)
    n_dollar = _counts(dpos, starts, ends)
    n_comma = _counts(np.flatnonzero(buf == 44), starts, ends)
    n_star = _counts(np.flatnonzero(buf == 42), starts, ends)
    first = np.full(nlines, -1, dtype=np.int64)
    if len(dpos):
        j = np.searchsorted(dpos, starts)
        ok = j < len(dpos)
        cand = np.where(ok, dpos[np.minimum(j, len(dpos) - 1)], -1)
        first = np.where(ok & (cand < ends), cand, -1)
    fast_any = np.zeros(nlines, dtype=bool)
    accepted = []
    for spec in specs:
        h = np.frombuffer(spec.header.encode() + b",", dtype=np.uint8)
        m = (first >= 0) & (n_bad == 0) & (n_dollar == 1) & (n_star == 0) & (n_comma == spec.n_fields)
        m &= first + len(h) <= ends
        idx = np.flatnonzero(m)
        for jj, ch in enumerate(h):
            pos = np.minimum(first[idx] + jj, len(buf) - 1)
            idx = idx[buf[pos] == ch]
        sel = np.zeros(nlines, dtype=bool)
        sel[idx] = True
        fast_any |= sel
        has_prefix = first[idx] > starts[idx]
        prefixes = None
        if has_prefix.any():
            blob = _gather(buf, starts[idx], first[idx]).decode("ascii")
            prefixes = blob.split("\n")[: len(idx)]  # stripped later, vectorized
        body = _gather(buf, first[idx] + len(h), ends[idx])
        accepted.append([list((idx + line0 + 1).tolist()), prefixes, [body]])
    is_data = np.ones(nlines, dtype=bool)
    rej_pos, rej_reason, rej_detail = [], [], []
    for i in np.flatnonzero(~fast_any):
        line = data[starts[i] : ends[i]]
        res = classify_line(line, specs, bool(terminated[i]))
        if res[0] == "accept":
            _, k, prefix, body = res
            acc = accepted[k]
            acc[0].append(int(i) + line0 + 1)
            if prefix or acc[1] is not None:
                if acc[1] is None:
                    acc[1] = [""] * (len(acc[0]) - 1)
                acc[1].append(prefix.decode("ascii"))
            acc[2].append(body + b"\n")
            continue
        reason, detail = res
        if reason in ("blank_line", "device_chatter"):
            is_data[i] = False
        rej_pos.append(int(i) + line0 + 1)
        rej_reason.append(reason)
        rej_detail.append(detail)
    return _Block(line0, nlines, is_data, accepted, rej_pos, rej_reason, rej_detail)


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


def _read_fields(spec: Spec, body: bytes) -> pd.DataFrame:
    cols = [i for i, _ in spec.value_fields]
    names = [f"f{i}" for i in range(spec.n_fields)]
    dtypes = {f"f{i}": str for i, f in spec.value_fields if f.identifier.kind == "hex"}
    if not body:
        return pd.DataFrame({f"f{i}": pd.Series(dtype=float) for i in cols})
    return pd.read_csv(
        io.BytesIO(body),
        header=None,
        names=names,
        usecols=[f"f{i}" for i in cols],
        dtype=dtypes,
        quoting=3,
        skipinitialspace=True,
        keep_default_na=False,
        na_values=["", "nan", "NaN", "NAN"],
        skip_blank_lines=False,
        engine="c",
    )


def _hex_column(s: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """Hex strings -> float values and a 'bad' mask (each distinct value parsed once)."""
    codes, uniq = pd.factorize(s.astype("string").str.strip(), use_na_sentinel=True)
    vals = np.full(len(uniq) + 1, np.nan)
    badu = np.zeros(len(uniq) + 1, dtype=bool)
    for k, u in enumerate(uniq):
        if u == "":
            continue
        try:
            vals[k] = int(u, 16)
        except ValueError:
            badu[k] = True
    return vals[codes], badu[codes]  # code -1 (missing) picks the trailing NaN slot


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


def decode_fields(spec: Spec, raw: pd.DataFrame, opts: TogsnavOptions):
    """Parsed text columns -> (signals, flags, bad_rows mask with the bad column name)."""
    n = len(raw)
    out: dict[str, np.ndarray] = {}
    flags: dict[str, np.ndarray] = {}
    bad_rows = np.zeros(n, dtype=bool)
    bad_col = np.full(n, "", dtype=object)
    for i, f in spec.value_fields:
        col = raw[f"f{i}"]
        ident = f.identifier
        if ident.kind == "hex":
            printed, bad = _hex_column(col)
        elif col.dtype.kind in "fiu":
            printed, bad = col.to_numpy(dtype=float), np.zeros(n, dtype=bool)
        else:
            s = col.astype("string").str.strip()
            printed = pd.to_numeric(s, errors="coerce").to_numpy(dtype=float)
            bad = np.isnan(printed) & s.notna().to_numpy() & ~s.isin(["", "nan", "NaN", "NAN"]).fillna(True).to_numpy()
        bad_col[bad & ~bad_rows] = ident.code
        bad_rows |= bad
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
        value = np.where(code == 0, value, np.nan)
        if ident.code == "dep":
            if opts.depth_units == "m":
                out["depth"], flags["depth"] = value, code
                continue
        out[ident.signal] = value
        flags[ident.signal] = code
    return out, flags, bad_rows, bad_col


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


def derive_depth(out: dict, flags: dict, latitude: float) -> None:
    if "pressure" in out:
        out["depth"] = depth_from_pressure(out["pressure"], latitude)  # UNESCO 1983
        flags["depth"] = flags["pressure"].copy()


# ----------------------------------------------------------------- entry


def parse_togsnav(
    data: bytes,
    specs: Sequence[Spec],
    source: str = "<bytes>",
    opts: TogsnavOptions = TogsnavOptions(),
    block_bytes: int = BLOCK_BYTES,
) -> ParseResult:
    lines_seen = 0
    per_spec: list[list] = [[[], [], []] for _ in specs]  # line numbers, prefixes, bodies
    is_data_parts = []
    rej_pos, rej_reason, rej_detail = [], [], []
    for a, b, final in _blocks(data, block_bytes):
        blk = _parse_block(data[a:b], lines_seen, specs, final)
        lines_seen += blk.n_lines
        is_data_parts.append(blk.is_data)
        rej_pos += blk.rej_pos
        rej_reason += blk.rej_reason
        rej_detail += blk.rej_detail
        for k, (nums, prefixes, bodies) in enumerate(blk.accepted):
            tgt = per_spec[k]
            if prefixes is not None:
                tgt[1].extend([""] * (len(tgt[0]) - len(tgt[1])))
                tgt[1].extend(prefixes)
            tgt[0].extend(nums)
            tgt[2].extend(bodies)
    is_data = np.concatenate(is_data_parts) if is_data_parts else np.zeros(0, dtype=bool)

    frames, flag_frames, prefix_parts = [], [], []
    latitude = opts.latitude_deg if opts.latitude_deg is not None else DEFAULT_LATITUDE
    for spec, (nums, prefixes, bodies) in zip(specs, per_spec):
        if not nums:
            continue
        body = b"".join(bodies)
        raw = _read_fields(spec, body)
        if len(raw) != len(nums):  # cannot happen for vetted lines; keep the counts honest if it does
            raise RuntimeError(f"{source}: {spec.header}: {len(raw)} rows parsed from {len(nums)} lines")
        out, flags, bad_rows, bad_col = decode_fields(spec, raw, opts)
        n = len(raw)
        derive_dvl(out, flags, opts, n)
        if opts.depth_units == "dbar":
            derive_depth(out, flags, latitude)
        nums = np.asarray(nums, dtype=np.int64)
        for ln, c in zip(nums[bad_rows], bad_col[bad_rows]):
            rej_pos.append(int(ln))
            rej_reason.append("unparseable_number")
            rej_detail.append(f"field {c}")
        keep = ~bad_rows
        df = pd.DataFrame({k: v[keep] for k, v in out.items()})
        df.insert(0, "line", nums[keep])
        frames.append(df)
        fl = pd.DataFrame({k: v[keep] for k, v in flags.items() if (v[keep] != 0).any()}, index=pd.RangeIndex(int(keep.sum())))
        flag_frames.append(fl)
        if prefixes:
            pre = list(prefixes) + [""] * (len(nums) - len(prefixes))
            prefix_parts.append(pd.Series(pre, dtype="string")[keep])
        else:
            prefix_parts.append(pd.Series([""] * int(keep.sum()), dtype="string"))

    rej = rejections_frame(rej_pos, rej_reason, rej_detail).sort_values("position", kind="stable").reset_index(drop=True)
    if frames:
        table = pd.concat(frames, ignore_index=True)
        fl = pd.concat(flag_frames, ignore_index=True).fillna(Invalid.NOT_MEASURED).astype(np.int8)
        pre = pd.concat(prefix_parts, ignore_index=True)
        order = np.argsort(table["line"].to_numpy(), kind="stable")
        table = table.iloc[order].reset_index(drop=True)
        fl = fl.iloc[order].reset_index(drop=True)
        pre = pre.iloc[order].reset_index(drop=True)
        for c in table.columns:  # signals one spec has and another lacks
            if c in ("line",) or table[c].dtype == bool:
                continue
            miss = table[c].isna().to_numpy()
            if miss.any() and c not in fl.columns:
                fl[c] = np.where(miss, Invalid.NOT_MEASURED, 0).astype(np.int8)
        if "bottom_lock" in table:
            table["bottom_lock"] = table["bottom_lock"].fillna(False).astype(bool)
        if "n_beams" in table:
            table["n_beams"] = table["n_beams"].fillna(0).astype(np.int8)
    else:
        table = pd.DataFrame({"line": pd.Series(dtype=np.int64)})
        fl = pd.DataFrame(index=table.index)
        pre = pd.Series([], dtype="string")

    # time: logger timestamps if the lines have them, else the nominal rate
    slot = np.cumsum(is_data) - 1  # sample slot of every line; rejected sentences keep theirs
    line_idx = table["line"].to_numpy() - 1
    stats_time: dict = {}
    start_utc = None
    pre = pre.str.strip().str.strip(",;|\t[] ")
    has_ts = pre.str.len().fillna(0).to_numpy() > 0
    ts = parse_timestamps(pre).to_numpy(dtype=float).copy() if has_ts.any() else np.full(len(pre), np.nan)
    if has_ts.any():
        bad_ts = has_ts & np.isnan(ts)
        if bad_ts.any():
            for ln in table["line"].to_numpy()[bad_ts]:
                rej_pos.append(int(ln))
                rej_reason.append("bad_timestamp")
                rej_detail.append("")
            keep = ~bad_ts
            table, fl, ts, line_idx = table[keep].reset_index(drop=True), fl[keep].reset_index(drop=True), ts[keep], line_idx[keep]
            has_ts = has_ts[keep]
            rej = rejections_frame(rej_pos, rej_reason, rej_detail).sort_values("position", kind="stable").reset_index(drop=True)
    if np.isfinite(ts).any():
        known = ~np.isnan(ts)
        if (~known).any():  # lines without a timestamp inside a timestamped capture
            ts[~known] = np.interp(slot[line_idx[~known]], slot[line_idx[known]], ts[known])
        t0 = ts[known][0]
        start_utc = pd.Timestamp(round(t0 * 1e6), unit="us", tz="UTC").isoformat()
        t = ts - t0
        time_source = "timestamp"
        d = np.diff(t)
        rep = np.flatnonzero(d == 0)
        back = np.flatnonzero(d < 0)
        lines = table["line"].to_numpy()
        stats_time = {
            "lines_without_timestamp": int((~known).sum()),
            "timestamps_repeated": int(len(rep)),
            "timestamps_backwards": int(len(back)),
            "repeated_at_lines": [int(x) for x in lines[rep + 1][:20]],
            "backwards_at_lines": [int(x) for x in lines[back + 1][:20]],
        }
    else:
        t = slot[line_idx].astype(float) / opts.rate_hz if len(line_idx) else np.zeros(0)
        time_source = "nominal_rate"
        stats_time = {"nominal_rate_hz": opts.rate_hz}
    table.insert(0, "t", t)

    stats = count_stats(lines_seen, len(table), rej)
    stats.update(stats_time)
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

