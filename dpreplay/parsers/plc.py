"""Omron CX-Programmer data traces of the sea trials (thesis ch. 6.4).

The logging set-up: several PLCs, each traced on its own PC, at most 16 addresses
per trace, floats logged as integers times 1000, and a synchronisation value
that the DP PLC sends to the others so the traces can be merged afterwards.

Accepted CSV layout (the vendor export, see docs/formats.md)::

    # comment lines are ignored
    Time,D1000,D1002,...        <- header: addresses or names; the first column may be
    0,1523,-210,...                a time column (Time, time_ms, Sample) that is kept but
    100,1524,-205,...              not trusted: the sync value is the common clock

A mapping file (TOML) says what each column is::

    [plc]
    cycle_s = 0.1          # period of the sync counter (one count per DP cycle)
    sync_wrap = 65536      # the counter wraps at this value (0 = never)
    [plc.columns]
    D1000 = { signal = "sync" }
    D1002 = { signal = "tau_X", scale = 0.001, unit = "N" }
    D1004 = { signal = "psi", scale = 0.001, unit = "rad", align = true }

A column marked ``align = true`` is a value the PLC took from the TOGSNAV; its
cross-correlation with the navigation stream gives the time offset.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from dpreplay.errors import ConfigError, InputError
from dpreplay.parsers.base import ParseResult, count_stats, rejections_frame, seconds
from dpreplay.signals import Invalid

NAN_WORDS = ("nan", "-nan", "+nan")  # what a PLC or a spreadsheet writes for not-a-number
MIN_ALIGN_SAMPLES = 4  # valid samples on each side that a cross-correlation needs
TIME_COLUMNS = ("time", "time_ms", "time[ms]", "sample", "t")


@dataclass(frozen=True)
class ColumnMap:
    signal: str
    scale: float = 1.0
    unit: str = ""
    align: bool = False


@dataclass(frozen=True)
class PlcMapping:
    columns: dict = field(default_factory=dict)  # column name -> ColumnMap
    cycle_s: float = 0.1
    sync_wrap: int = 65536

    @property
    def sync_column(self) -> str | None:
        return next((c for c, m in self.columns.items() if m.signal == "sync"), None)


def unwrap_counter(x: np.ndarray, wrap: int) -> np.ndarray:
    """Counter values with wrap-arounds removed (a drop of more than wrap/2 is a wrap)."""
    x = np.asarray(x, dtype=np.int64)
    if wrap <= 0 or len(x) < 2:
        return x
    d = np.diff(x)
    jumps = np.concatenate([[0], np.cumsum(np.where(d < -wrap // 2, wrap, 0) - np.where(d > wrap // 2, wrap, 0))])
    return x + jumps


def header_damage(header: list[str]) -> str | None:
    """Why a trace's header line cannot be a header (a name twice or empty, a byte
    no export writes: the newline after it lost, a row glued on), or None."""
    seen, twice = set(), None
    for h in header:
        if h in seen and twice is None:
            twice = h
        seen.add(h)
    if twice is not None:
        return f"the column name '{twice[:30]}' is there twice"
    if any(not h for h in header):
        return f"column {header.index('') + 1} has no name"
    odd = next((h for h in header if any(ord(ch) < 32 or ord(ch) > 126 for ch in h)), None)
    if odd is not None:
        return f"the name {odd[:30]!r} holds a control byte"
    return None


def read_trace(data: bytes, source: str, mapping: PlcMapping) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """One trace CSV -> (rows with 'line', 'sync' and mapped signals, rejections, lines total)."""
    text = data.decode("latin-1")
    lines = text.splitlines()
    rej_pos, rej_reason, rej_detail = [], [], []
    hdr_i = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")), None)
    if hdr_i is None:
        return pd.DataFrame(), rejections_frame([i + 1 for i in range(len(lines))], ["blank_line"] * len(lines), [""] * len(lines)), len(lines)
    header = [h.strip() for h in lines[hdr_i].split(",")]
    damaged = header_damage(header)
    if damaged:
        raise InputError(f"{source} line {hdr_i + 1}: the header is damaged ({damaged}), so no column can be "
                         "mapped; mend the header line (the rows are intact) or leave the trace out")
    good_lines, good_idx = [], []
    for i in range(len(lines)):
        if i == hdr_i:
            continue
        ln = lines[i]
        if i < hdr_i or not ln.strip() or ln.lstrip().startswith("#"):
            rej_pos.append(i + 1)
            rej_reason.append("blank_line" if not ln.strip() else "device_chatter")
            rej_detail.append("comment" if ln.strip() else "")
            continue
        if ln.count(",") != len(header) - 1:
            rej_pos.append(i + 1)
            rej_reason.append("bad_row")
            rej_detail.append(f"{ln.count(',') + 1} columns, header has {len(header)}")
            continue
        good_lines.append(ln)
        good_idx.append(i + 1)
    df = pd.read_csv(io.StringIO("\n".join(good_lines)), header=None, names=header, dtype=str,
                     keep_default_na=False) if good_lines else pd.DataFrame(columns=header)
    num = df.apply(lambda c: pd.to_numeric(c.str.strip(), errors="coerce"))
    text = df.apply(lambda c: c.str.strip().str.lower())
    bad = (num.isna() & (text != "") & ~text.isin(NAN_WORDS)).any(axis=1).to_numpy()
    for ln in np.asarray(good_idx)[bad]:
        rej_pos.append(int(ln))
        rej_reason.append("unparseable_number")
        rej_detail.append("")
    sync_col = mapping.sync_column
    if sync_col not in header:
        raise ConfigError(f"the trace has no column '{sync_col}' (columns: {', '.join(header)})", source)
    idx = np.asarray(good_idx, dtype=np.int64)
    sync = num[sync_col].to_numpy(dtype=float)
    no_sync = ~bad & ~(np.isfinite(sync) & (sync == np.round(sync)) & (np.abs(sync) < 2.0 ** 53))
    for ln in idx[no_sync]:
        rej_pos.append(int(ln))
        rej_reason.append("bad_row")
        rej_detail.append(f"no whole-number sync value in column {sync_col}")
    keep = ~bad & ~no_sync
    num, raw = num[keep].reset_index(drop=True), df[keep].reset_index(drop=True)
    out = pd.DataFrame({"line": idx[keep]})
    for col in header:
        m = mapping.columns.get(col)
        if m is None and col.lower() in TIME_COLUMNS:
            continue
        name = m.signal if m is not None else f"plc_{col}"
        x = num[col].to_numpy(dtype=float) * (1.0 if m is None or m.signal == "sync" else m.scale)
        why = value_flags(raw[col], x)
        out[name] = np.where(why == 0, x, np.nan)
        if name != "sync":
            out[f"why_{name}"] = why
    rej = rejections_frame(rej_pos, rej_reason, rej_detail).sort_values("position").reset_index(drop=True)
    return out, rej, len(lines)


def value_flags(raw: pd.Series, x: np.ndarray) -> np.ndarray:
    """Why each PLC value is not valid (0: valid): an empty field, "nan" written
    by the PLC, or an infinite value (written as inf, or beyond float range: 1e400)."""
    r = raw.fillna("").astype(str).str.strip().str.lower().to_numpy(str)
    why = np.zeros(len(x), np.int8)
    why[~np.isfinite(x)] = Invalid.NOT_FINITE
    why[np.isin(r, NAN_WORDS)] = Invalid.NAN_IN_SOURCE
    why[r == ""] = Invalid.EMPTY_FIELD
    return why


def merge_traces(traces: list[pd.DataFrame], mapping: PlcMapping) -> tuple[pd.DataFrame, dict]:
    """Outer-join traces on the unwrapped sync value; t = (sync - sync0) * cycle_s."""
    parts = []
    stats = {"duplicate_sync_rows": 0, "missing_sync_values": 0, "traces": len(traces)}
    for k, tr in enumerate(traces):
        if tr.empty:
            continue
        tr = tr.dropna(subset=["sync"]).copy()
        tr["sync"] = unwrap_counter(tr["sync"].to_numpy(dtype=np.int64), mapping.sync_wrap)
        dup = tr["sync"].duplicated(keep="first")
        stats["duplicate_sync_rows"] += int(dup.sum())
        tr = tr[~dup].drop(columns=["line"]).set_index("sync")
        parts.append(tr)
    if not parts:
        return pd.DataFrame({"t": pd.Series(dtype=float), "sync": pd.Series(dtype=np.int64)}), stats
    # traces started at different times: unwrapping each alone can leave them one wrap apart
    ref = parts[0].index[0]
    for i in range(1, len(parts)):
        shift = round((parts[i].index[0] - ref) / mapping.sync_wrap) * mapping.sync_wrap if mapping.sync_wrap else 0
        if shift and abs(parts[i].index[0] - shift - ref) < abs(parts[i].index[0] - ref):
            parts[i].index = parts[i].index - shift
    merged = parts[0]
    for p in parts[1:]:
        overlap = [c for c in p.columns if c in merged.columns]
        merged = merged.join(p.drop(columns=overlap), how="outer") if overlap else merged.join(p, how="outer")
    merged = merged.sort_index()
    s = merged.index.to_numpy()
    stats["missing_sync_values"] = int((s[-1] - s[0] + 1) - len(s)) if len(s) else 0
    merged = merged.reset_index()
    cycle_ns = round(mapping.cycle_s * 1e9)
    merged.insert(0, "t", seconds((merged["sync"] - merged["sync"].iloc[0]).to_numpy(dtype=np.int64) * cycle_ns))
    stats["clock"] = {"name": "plc_sync", "tick_ns": int(cycle_ns)}
    merged["sync"] = merged["sync"].astype(np.int64)
    return merged, stats


def parse_plc(files: list[tuple[str, bytes]], mapping: PlcMapping) -> ParseResult:
    traces, rejs, total = [], [], 0
    per_file = {}
    for name, data in files:
        tr, rej, n = read_trace(data, name, mapping)
        traces.append(tr)
        rej = rej.assign(detail=rej["detail"].astype(str).radd(f"{name}: ")) if len(rej) else rej
        rejs.append(rej)
        total += n - 1  # the header line is not a sample
        per_file[name] = {"lines": n, "rows_accepted": len(tr), "rows_rejected": len(rej)}
    table, mstats = merge_traces(traces, mapping)
    rej = pd.concat(rejs, ignore_index=True) if rejs else rejections_frame([], [], [])
    accepted = sum(len(t) for t in traces)
    stats = count_stats(total, accepted, rej, unit="lines")
    stats.update(mstats)
    stats["files"] = per_file
    align = [m.signal for m in mapping.columns.values() if m.align]
    stats["align_signals"] = align
    table, fl = split_flags(table)
    return ParseResult(",".join(n for n, _ in files), "plc", table, fl, rej, stats, None, "sync_counter")


def split_flags(table: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The merged trace's ``why_<signal>`` columns as the flag table; a value NaN
    without a reason there (a cycle another trace has and this one lacks) is
    NOT_MEASURED."""
    whys = [c for c in table.columns if c.startswith("why_")]
    fl = {}
    for c in whys:
        name = c[4:]
        w = table[c].to_numpy(dtype=float)
        miss = table[name].isna().to_numpy()
        code = np.where(np.isnan(w), np.where(miss, Invalid.NOT_MEASURED, Invalid.VALID), w).astype(np.int8)
        if code.any():
            fl[name] = code
    return table.drop(columns=whys), pd.DataFrame(fl, index=table.index)


def align_offset(t_ref: np.ndarray, x_ref: np.ndarray, t: np.ndarray, x: np.ndarray, max_lag_s: float = 600.0, dt: float = 0.1, angle: bool = False) -> float:
    """Lag L (s) such that x(t) matches x_ref(t + L): cross-correlation of the
    increments on a common grid (angles are unwrapped first)."""
    ok_r, ok = np.isfinite(x_ref), np.isfinite(x)
    t_ref, x_ref, t, x = t_ref[ok_r], x_ref[ok_r], t[ok], x[ok]
    if len(t_ref) < MIN_ALIGN_SAMPLES or len(t) < MIN_ALIGN_SAMPLES:
        raise ValueError("too few samples to align")
    g_ref = np.arange(t_ref[0], t_ref[-1], dt)
    g = np.arange(t[0], t[-1], dt)

    def chans(tt, xx, grid):
        # correlate increments: a random-walk-like signal (a heading) has a flat,
        # overlap-biased correlation; its increments give a sharp peak
        if angle:
            xx = np.unwrap(xx)
        return [np.diff(np.interp(grid, tt, xx))]

    a = chans(t_ref, x_ref, g_ref)
    b = chans(t, x, g)
    nfft = 1 << int(np.ceil(np.log2(len(g_ref) + len(g))))
    cc = np.zeros(nfft)
    for ar, br in zip(a, b):
        ar = ar - ar.mean()
        br = br - br.mean()
        cc += np.fft.irfft(np.fft.rfft(ar, nfft) * np.conj(np.fft.rfft(br, nfft)), nfft)
    lags = np.concatenate([np.arange(0, nfft // 2), np.arange(-nfft // 2, 0)]) * dt
    ok = np.abs(lags + (g_ref[0] - g[0])) <= max_lag_s
    k = np.argmax(np.where(ok, cc, -np.inf))
    return float(lags[k] + g_ref[0] - g[0])
