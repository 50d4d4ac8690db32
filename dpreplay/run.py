"""The Run: one dive or trial as time-indexed signal tables plus metadata.

A Run holds one table per *stream* (a clock domain: the TOGSNAV string, the PD0
ensembles, the merged PLC traces, and later the replayed channels), each with a
``t`` column in seconds from the Run's start and catalogue signal names; a flag
table per stream with the ``Invalid`` reason of every NaN; the rejected input
records; the raw sources (bytes, for re-parsing and for the MCAP raw channel);
and metadata. Stages return new Runs (``with_stream``); none mutates its input.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from dpreplay.estimators.checks import FROZEN_SIGNALS, CheckParams, frozen, unit_alive
from dpreplay.estimators.ping import DVL_REPORT, DVL_SIGNALS, ping_interval


@dataclass(frozen=True)
class Source:
    id: str
    path: str
    kind: str  # togsnav, pd0, plc
    sha256: str
    size: int
    stats: dict
    raw: bytes = field(default=b"", repr=False, compare=False)
    #: the raw bytes as a Run file holds them (one zstd frame), kept instead of ``raw``
    #: by ``load_run(raw="packed")``: a Run read to be written again carries them through
    packed: bytes = field(default=b"", repr=False, compare=False)

    @staticmethod
    def of(id: str, path: str, kind: str, data: bytes, stats: dict) -> "Source":
        return Source(id, path, kind, hashlib.sha256(data).hexdigest(), len(data), stats, data)


def navigation_stream(rows: dict) -> str | None:
    """Of streams (name -> rows), the one the estimators run on: TOGSNAV, else PD0,
    one with samples before an empty one; else the first stream."""
    nav = [n for n in ("togsnav", "pd0") if n in rows]
    with_rows = [n for n in nav if rows[n]]
    if with_rows or nav:
        return (with_rows or nav)[0]
    return next(iter(rows), None)


@dataclass(frozen=True)
class Run:
    streams: dict  # name -> DataFrame with "t" and signals
    flags: dict  # name -> DataFrame of int8 Invalid codes (same rows as the stream)
    rejections: pd.DataFrame  # source, position, reason, detail
    sources: tuple = ()
    meta: dict = field(default_factory=dict)
    events: pd.DataFrame = field(default_factory=lambda: pd.DataFrame({"t": [], "stream": [], "kind": [], "detail": []}))

    # ------------------------------------------------------------------ views
    def stream(self, name: str) -> pd.DataFrame:
        return self.streams[name]

    @property
    def primary(self) -> str | None:
        """The stream the estimators run on: the navigation stream (TOGSNAV, else
        PD0) that has samples; an empty one is passed over for one that has them."""
        return navigation_stream({n: len(df) for n, df in self.streams.items()})

    # -------------------------------------------------------------- derivation
    def with_stream(self, name: str, table: pd.DataFrame, flags: pd.DataFrame | None = None) -> "Run":
        """A new Run with ``name`` added or replaced (replaying twice replaces, never stacks)."""
        streams = dict(self.streams)
        fl = dict(self.flags)
        streams[name] = table
        fl[name] = flags if flags is not None else pd.DataFrame(index=table.index)
        return replace(self, streams=streams, flags=fl)

    def with_meta(self, **kv) -> "Run":
        m = dict(self.meta)
        m.update(kv)
        return replace(self, meta=m)

    # ------------------------------------------------------------- statistics
    def parser_totals(self) -> dict:
        """Line/record counts summed over sources: total == accepted + rejected."""
        total = accepted = 0
        by: dict[str, int] = {}
        for s in self.sources:
            st = s.stats
            unit = st.get("unit", "lines")
            total += st.get(f"{unit}_total", 0)
            accepted += st.get(f"{unit}_accepted", 0)
            for r, c in st.get("rejected_by_reason", {}).items():
                by[r] = by.get(r, 0) + c
        return {
            "lines_total": int(total),
            "lines_accepted": int(accepted),
            "lines_rejected": int(sum(by.values())),
            "rejected_by_reason": dict(sorted(by.items())),
        }


def empty_run(meta: dict | None = None) -> Run:
    return Run({}, {}, pd.DataFrame({"source": [], "position": [], "reason": [], "detail": []}), (), meta or {})


def span(t: np.ndarray) -> float:
    return float(t[-1] - t[0]) if len(t) > 1 else 0.0


def stream_stats(df: pd.DataFrame, time_source: str | None = None) -> dict:
    """A stream's rows, span, rate, gaps, valid share per signal and bottom lock:
    what ``dpreplay info`` prints of it (recorded in the Run file, so ``info`` reads
    it without decoding the stream)."""
    t = df["t"].to_numpy(dtype=float)
    d = np.diff(t)
    pos = d[d > 0]
    st = {
        "rows": len(df),
        "t_start": float(t[0]) if len(t) else None,
        "t_end": float(t[-1]) if len(t) else None,
        "duration_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
        "rate_hz": float(1.0 / np.median(pos)) if len(pos) else None,
        "gaps": int((pos > 1.5 * np.median(pos)).sum()) if len(pos) else 0,
        "longest_gap_s": float(pos.max()) if len(pos) else 0.0,
        "time_source": time_source,
        "signals": {c: {"valid_share": None if not len(df) else  # n/a: a stream without rows (a salvage)
                        float(df[c].notna().mean()) if df[c].dtype != bool else 1.0}
                    for c in df.columns if c != "t"},
    }
    for c, share in frozen_shares(df).items():  # frozen is not valid: the filters do not use it either
        st["signals"][c]["frozen_share"] = share
        st["signals"][c]["valid_share"] = max(st["signals"][c]["valid_share"] - share, 0.0)
    if "bottom_lock" in df and len(df):
        st["bottom_lock"] = lock_stats(t, df["bottom_lock"].to_numpy(dtype=bool))
    dvl = [c for c in DVL_REPORT if c in df.columns]
    if any(c in df.columns for c in DVL_SIGNALS) and len(df):
        ping = ping_interval(t, df[dvl].to_numpy(float))
        st["dvl_ping_s"] = ping if np.isfinite(ping) else None
    return st


def frozen_shares(df: pd.DataFrame) -> dict:
    """Per signal the checks freeze-test (``checks.FROZEN_SIGNALS``): the share of
    samples the estimators' checks call frozen (hung at one value while the
    sensor unit shows no life)."""
    if len(df) < 2:
        return {}
    t = np.maximum.accumulate(df["t"].to_numpy(float))
    fs = CheckParams().frozen_s
    return {c: float(frozen(t, df[c].to_numpy(float), fs, unit_alive(df, c)).mean())
            for c in FROZEN_SIGNALS if c in df.columns and df[c].dtype != bool}


def lock_stats(t: np.ndarray, lock: np.ndarray) -> dict:
    """Share of samples with bottom lock, number of dropouts, longest dropout."""
    if lock.all():
        return {"share": 1.0, "dropouts": 0, "longest_dropout_s": 0.0}
    dropouts = []
    a = np.flatnonzero(np.diff(np.concatenate([[0], (~lock).astype(np.int8)])) == 1)
    b = np.flatnonzero(np.diff(np.concatenate([(~lock).astype(np.int8), [0]])) == -1)
    for i, j in zip(a, b):
        t_end = t[j + 1] if j + 1 < len(t) else t[j]
        dropouts.append(t_end - t[i])
    return {"share": float(lock.mean()), "dropouts": len(dropouts), "longest_dropout_s": float(max(dropouts))}
