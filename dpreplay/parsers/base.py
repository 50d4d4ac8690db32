"""What every parser returns, and the rejection bookkeeping they share."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

# Reasons a line (or PD0 ensemble / byte span) is rejected. Stable strings: reports
# and scripts key on them.
REASONS = {
    "blank_line": "empty line",
    "undecodable_bytes": "bytes that are not printable ASCII (line noise, wrong baud rate)",
    "device_chatter": "device text, not data (\"Packet loss\", menu text, command echo)",
    "glued_sentences": "two sentences on one line (a line ending was lost)",
    "damaged_header": "sentence header looks like a known one with bit errors",
    "unknown_sentence": "sentence header that no format spec describes",
    "wrong_field_count": "number of fields differs from the format spec",
    "truncated_line": "line cut short (fewer fields, last field shorter than its format)",
    "checksum_mismatch": "NMEA '*hh' or PD0 checksum does not match",
    "unparseable_number": "a numeric field holds text that is not a number",
    "bad_timestamp": "the logger time stamp cannot be read, lies outside the plausible range or leaves its "
                     "neighbours' interval (the stamp is rejected, the line kept and timed from its neighbours)",
    "garbage": "bytes between PD0 ensembles that belong to none",
    "truncated_ensemble": "PD0 ensemble cut off by the end of the file",
    "bad_header": "PD0 header with impossible sizes or offsets",
    "bad_row": "PLC trace row that does not fit the header",
    "waves_packet": "a Teledyne waves packet (0x7F79) between ensembles: not current-profile data",
}


def seconds(t_ns: np.ndarray) -> np.ndarray:
    """Integer nanoseconds -> float seconds, the nearest double (exact back with ``nanoseconds``)."""
    return np.asarray(t_ns, dtype=np.int64) / 1e9


def nanoseconds(t: np.ndarray, tick: int = 1) -> np.ndarray:
    """Float seconds -> int64 nanoseconds, on a clock of ``tick`` ns (the inverse of ``seconds``)."""
    t = np.asarray(t, dtype=float)
    if tick <= 1:
        return np.rint(t * 1e9).astype(np.int64)
    return np.rint(t * (1e9 / tick)).astype(np.int64) * tick


def tick_ns(t_ns: np.ndarray) -> int:
    """The clock's resolution: the largest power-of-ten nanoseconds dividing every stamp (1 s at most)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    tick = 1_000_000_000
    while tick > 1 and len(t_ns) and (t_ns % tick).any():
        tick //= 10
    return tick


@dataclass
class ParseResult:
    source: str
    kind: str  # "togsnav", "pd0", "plc"
    table: pd.DataFrame  # column "t" (s from the source's first sample) + catalogue signals
    flags: pd.DataFrame  # int8 Invalid codes, same rows, one column per signal that has NaN
    rejections: pd.DataFrame  # columns: position (line number or byte offset), reason, detail
    stats: dict = field(default_factory=dict)
    start_time_utc: str | None = None
    time_source: str = "nominal_rate"
    events: list = field(default_factory=list)


_NO_REJECTIONS: list = []  # the empty table, made once (string columns cost a millisecond to make)


def rejections_frame(positions, reasons, details) -> pd.DataFrame:
    if not len(positions):
        if not _NO_REJECTIONS:
            _NO_REJECTIONS.append(rejections_frame([0], [""], [""]).iloc[:0].reset_index(drop=True))
        return _NO_REJECTIONS[0].copy()
    return pd.DataFrame(
        {
            "position": np.asarray(positions, dtype=np.int64),
            "reason": pd.Series(reasons, dtype="string"),
            "detail": pd.Series(details, dtype="string"),
        }
    )


def count_stats(total: int, accepted: int, rej: pd.DataFrame, unit: str = "lines", examples: int = 10) -> dict:
    """Counts that add up: total == accepted + rejected, rejected == sum(by reason)."""
    by_reason = Counter(rej["reason"].tolist()) if len(rej) else Counter()
    ex = {}
    for reason in by_reason:
        sub = rej[rej["reason"] == reason].head(examples)
        ex[reason] = [{"position": int(p), "detail": str(d)} for p, d in zip(sub["position"], sub["detail"])]
    return {
        "unit": unit,
        f"{unit}_total": int(total),
        f"{unit}_accepted": int(accepted),
        f"{unit}_rejected": int(len(rej)),
        "rejected_by_reason": dict(sorted(by_reason.items())),
        "rejected_examples": ex,
    }
