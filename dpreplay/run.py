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


@dataclass(frozen=True)
class Source:
    id: str
    path: str
    kind: str  # togsnav, pd0, plc
    sha256: str
    size: int
    stats: dict
    raw: bytes = field(default=b"", repr=False, compare=False)

    @staticmethod
    def of(id: str, path: str, kind: str, data: bytes, stats: dict) -> "Source":
        return Source(id, path, kind, hashlib.sha256(data).hexdigest(), len(data), stats, data)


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
        nav = [n for n in ("togsnav", "pd0") if n in self.streams]
        with_rows = [n for n in nav if len(self.streams[n])]
        if with_rows or nav:
            return (with_rows or nav)[0]
        return next(iter(self.streams), None)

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
