"""A Run's streams as one table for pandas users: one row per sample instant.

Names: a signal keeps its catalogue name in the reference stream (``on``; by
default the navigation stream) and in any stream that alone carries it; where two
streams carry one name, the others' copies are ``name@stream`` (``tau_X@control``
is the controller's command, ``tau_X`` the PLC's). Alignment of streams that
sample at other instants than the reference:

- ``none``: every instant at which a contributing stream sampled is a row (an
  exact join on the integer-nanosecond time stamps), NaN where a stream has no
  sample then;
- ``nearest``: the reference stream's instants; every other stream's nearest
  sample within half its median sample interval, else NaN;
- ``hold``: the reference stream's instants; every other stream's last sample at
  or before the instant (what a controller sees), if not older than twice its
  median interval, else NaN.

Integers and booleans keep their dtypes (pandas' nullable ``Int64`` / ``boolean``
where alignment leaves holes). ``flags`` adds ``why_<column>`` (the Invalid code)
for every exported column: the recorded reason, 6 (not measured) where the
stream has no sample at the row's instant or a NaN without a recorded reason.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from dpreplay.io.mcapio import summary
from dpreplay.parsers.base import nanoseconds
from dpreplay.run import Run, empty_run
from dpreplay.signals import Invalid, signal

ALIGN = ("nearest", "hold", "none")


def column_names(run: Run, on: str | None = None) -> dict:
    """{exported name: (stream, column)} by the clash rule of the module docstring."""
    ref = on or run.primary
    order = ([ref] if ref in run.streams else []) + [n for n in run.streams if n != ref]
    out: dict = {}
    for n in order:
        for c in run.streams[n].columns:
            if c == "t":
                continue
            out[c if c not in out else f"{c}@{n}"] = (n, c)
    return out


def _median_dt_ns(t_ns: np.ndarray) -> int:
    d = np.diff(t_ns)
    d = d[d > 0]
    return int(np.median(d)) if len(d) else 0


def _match(ref_ns: np.ndarray, t_ns: np.ndarray, align: str) -> np.ndarray:
    """Index into a stream for every reference instant (-1: no sample close enough)."""
    if len(t_ns) == 0:
        return np.full(len(ref_ns), -1)
    dt = _median_dt_ns(t_ns)
    if align == "hold":
        j = np.searchsorted(t_ns, ref_ns, side="right") - 1
        ok = (j >= 0) & (ref_ns - t_ns[np.maximum(j, 0)] <= 2 * dt)
        return np.where(ok, j, -1)
    j = np.clip(np.searchsorted(t_ns, ref_ns), 1, len(t_ns) - 1) if len(t_ns) > 1 else np.zeros(len(ref_ns), int)
    if len(t_ns) > 1:
        left = np.abs(ref_ns - t_ns[j - 1]) <= np.abs(t_ns[j] - ref_ns)
        j = np.where(left, j - 1, j)
    ok = np.abs(t_ns[j] - ref_ns) * 2 <= dt if dt else t_ns[j] == ref_ns
    return np.where(ok, j, -1)


def _exact(rows: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """Index of the sample at exactly each instant (-1: none)."""
    if len(t_ns) == 0:
        return np.full(len(rows), -1)
    j = np.minimum(np.searchsorted(t_ns, rows), len(t_ns) - 1)
    return np.where(t_ns[j] == rows, j, -1)


def _take(values: np.ndarray, idx: np.ndarray) -> pd.Series | np.ndarray:
    """values[idx] with -1 as a hole: NaN for floats, pandas NA for integers and booleans."""
    hole = idx < 0
    got = values[np.maximum(idx, 0)] if len(values) else np.zeros(len(idx), values.dtype)
    if not hole.any():
        return got
    if values.dtype.kind == "f":
        return np.where(hole, np.nan, got)
    arr = pd.array(got, dtype="boolean" if values.dtype == bool else "Int64")
    arr[hole] = pd.NA
    return arr


def sample_table(run: Run, columns=None, align: str = "nearest", on: str | None = None,
                 flags: bool = False, names: dict | None = None) -> tuple[pd.DataFrame, dict]:
    """(table, column notes) of ``run``: ``t`` [s], ``time`` (UTC, when the Run's start is
    known), the columns, and with ``flags`` their ``why_`` codes. Notes: per exported
    column its stream, unit, frame and description. ``names``: the export names of
    the whole Run when ``run`` was loaded with only some streams."""
    if align not in ALIGN:
        raise ValueError(f"align must be one of {', '.join(ALIGN)}")
    names = names or column_names(run, on)
    if on is not None and on not in run.streams:
        raise KeyError(f"no stream {on!r} (streams: {', '.join(run.streams)})")
    wanted = [c for c in columns if c != "t"] if columns else list(names)
    missing = [c for c in wanted if c not in names]
    if missing:
        raise KeyError(", ".join(missing))
    used = list(dict.fromkeys(names[c][0] for c in wanted))
    t_of, order = {}, {}
    for n in used:
        t = nanoseconds(run.streams[n]["t"].to_numpy(float))
        order[n] = np.argsort(t, kind="stable") if len(t) > 1 and (np.diff(t) < 0).any() else None  # backwards stamps
        t_of[n] = t if order[n] is None else t[order[n]]
    ref = on or (run.primary if run.primary in used else max(used, key=lambda n: len(run.streams[n]), default=None))
    if align == "none" or ref is None:
        rows = np.unique(np.concatenate([t_of[n] for n in used])) if used else np.zeros(0, np.int64)
        exact = True
    else:
        rows = t_of[ref] if ref in t_of else nanoseconds(run.streams[ref]["t"].to_numpy(float))
        exact = False
    idx = {}
    for n in used:
        if exact or n == ref:
            idx[n] = _exact(rows, t_of[n])
        else:
            idx[n] = _match(rows, t_of[n], align)
        if order[n] is not None:
            idx[n] = np.where(idx[n] >= 0, order[n][np.maximum(idx[n], 0)], -1)
    out = {"t": rows / 1e9}
    start = run.meta.get("start_time_utc")
    if start:
        out["time"] = pd.to_datetime(pd.Timestamp(start).value + rows, unit="ns", utc=True)
    notes = {"t": {"unit": "s", "description": "time from the Run's start", "stream": ""}}
    if start:
        notes["time"] = {"unit": "UTC", "description": "absolute time of the sample", "stream": ""}
    for c in wanted:
        n, col = names[c]
        out[c] = _take(run.streams[n][col].to_numpy(), idx[n])
        s = signal(col)
        notes[c] = {"unit": s.unit or "-", "frame": s.frame, "description": s.description, "stream": n}
        fl = run.flags.get(n)
        if flags:
            if fl is not None and col in fl.columns:
                codes = fl[col].to_numpy(np.int8)
            else:  # no reasons recorded: a NaN is "not measured"
                codes = np.where(pd.isna(run.streams[n][col]).to_numpy(), Invalid.NOT_MEASURED, 0).astype(np.int8)
            why = np.where(idx[n] >= 0, codes[np.maximum(idx[n], 0)] if len(codes) else 0, Invalid.NOT_MEASURED).astype(np.int8)
            out[f"why_{c}"] = why
            notes[f"why_{c}"] = {"unit": "1", "description": f"Invalid code of {c}: "
                                 + ", ".join(f"{int(v)} {v.name.lower()}" for v in Invalid), "stream": n}
    return pd.DataFrame(out), notes


def write_parquet(table: pd.DataFrame, notes: dict, fh) -> None:
    """Parquet with each column's unit, frame, description and stream in its field metadata."""
    t = pa.Table.from_pandas(table, preserve_index=False)
    fields = [f.with_metadata({k: str(v) for k, v in notes.get(f.name, {}).items()}) for f in t.schema]
    meta = dict(t.schema.metadata or {})
    meta[b"dpreplay.units"] = json.dumps({k: v.get("unit", "") for k, v in notes.items()}).encode()
    pq.write_table(t.cast(pa.schema(fields, metadata=meta)), fh, compression="zstd")


def write_csv(table: pd.DataFrame, notes: dict, fh, units: bool = False) -> None:
    """CSV; with ``units`` the header names carry them, ``psi [rad]``."""
    out = table.rename(columns={c: f"{c} [{notes[c]['unit']}]" for c in table.columns if c in notes}) if units else table
    out.to_csv(fh, index=False)


def load_arguments(path: str, cols, on) -> tuple[dict, dict | None]:
    """load_run arguments that decode only the streams and columns ``cols`` name
    (from the Run's metadata; everything for a version-1 file or no --columns),
    and the export names of the whole Run (the clash rule sees every stream)."""
    if not cols:
        return {}, None
    try:
        s = summary(path)
    except Exception:  # noqa: BLE001 - the loader reports what is wrong with the file
        return {}, None
    if s["format_version"] == "1" or not s["streams"]:
        return {}, None
    shell = empty_run(s["meta"])
    for name, st in s["streams"].items():
        shell = shell.with_stream(name, pd.DataFrame(columns=[c for _, c, _ in st["layout"] if not c.startswith("why:")]))
    names = column_names(shell, on)
    if any(c not in names for c in cols if c != "t") or (on and on not in shell.streams):
        return {}, None  # sample_table names what is missing
    picked = [names[c] for c in cols if c != "t"]
    streams = list(dict.fromkeys([n for n, _ in picked] + ([on] if on else [])))
    return {"streams": streams, "columns": sorted({c for _, c in picked})}, names
