"""Teledyne RDI PD0 binary ensembles (the TOGSNAV's DVL port, app. F.1 section 6).

Layout (RDI "WorkHorse Commands and Output Data Format"): an ensemble starts with
0x7F 0x7F, a uint16 byte count (without the 2-byte checksum), a spare byte, the
number of data types and their uint16 offsets; data types are identified by a
uint16 ID (0x0000 fixed leader, 0x0080 variable leader, 0x0600 bottom track,
others skipped); the ensemble ends with a uint16 sum of all its bytes.

The reader resynchronises after garbage, checks every checksum, reads short
(older firmware) leaders field by field, and accounts for every byte: accepted
ensembles + rejected spans == file size.
"""

from __future__ import annotations

import struct
from datetime import datetime, timezone

import numpy as np
import pandas as pd

from dpreplay.parsers.base import ParseResult, count_stats, rejections_frame
from dpreplay.signals import Invalid

SYNC = b"\x7f\x7f"
BAD_VELOCITY = -32768
COORDINATES = {0: "beam", 1: "instrument", 2: "ship", 3: "earth"}


def _u8(b, off):
    return b[off] if off < len(b) else None


def _u16(b, off):
    return struct.unpack_from("<H", b, off)[0] if off + 2 <= len(b) else None


def _i16(b, off):
    return struct.unpack_from("<h", b, off)[0] if off + 2 <= len(b) else None


def _u32(b, off):
    return struct.unpack_from("<I", b, off)[0] if off + 4 <= len(b) else None


def _i32(b, off):
    return struct.unpack_from("<i", b, off)[0] if off + 4 <= len(b) else None


def fixed_leader(b: bytes) -> dict:
    """Fixed leader (ID 0x0000); fields past the end of a short leader are None."""
    ex = _u8(b, 25)
    return {
        "firmware": f"{_u8(b, 2)}.{_u8(b, 3)}",
        "system_config": _u16(b, 4),
        "n_beams": _u8(b, 8),
        "n_cells": _u8(b, 9),
        "pings_per_ensemble": _u16(b, 10),
        "cell_size_m": None if _u16(b, 12) is None else _u16(b, 12) / 100.0,
        "blank_m": None if _u16(b, 14) is None else _u16(b, 14) / 100.0,
        "coord_transform": ex,
        "coordinates": COORDINATES[(ex >> 3) & 3] if ex is not None else None,
        "heading_alignment_deg": None if _i16(b, 26) is None else _i16(b, 26) / 100.0,
        "heading_bias_deg": None if _i16(b, 28) is None else _i16(b, 28) / 100.0,
        "bin1_distance_m": None if _u16(b, 32) is None else _u16(b, 32) / 100.0,
        "serial": _u32(b, 54),
        "beam_angle_deg": _u8(b, 58),
    }


def _rtc(year, month, day, hour, minute, sec, hund, century=None) -> float:
    try:
        if century is not None and century in (19, 20, 21):
            year = century * 100 + year
        else:
            year = 2000 + year if year < 80 else 1900 + year
        d = datetime(year, month, day, hour, minute, sec, hund * 10000, tzinfo=timezone.utc)
        return d.timestamp()
    except (ValueError, TypeError):
        return float("nan")


def variable_leader(b: bytes) -> dict:
    """Variable leader (ID 0x0080)."""
    t = float("nan")
    if len(b) >= 65:
        t = _rtc(b[58], b[59], b[60], b[61], b[62], b[63], b[64], century=b[57])
    if np.isnan(t) and len(b) >= 11:
        t = _rtc(b[4], b[5], b[6], b[7], b[8], b[9], b[10])
    ens = _u16(b, 2)
    msb = _u8(b, 11)
    press = _i32(b, 48)  # signed: near the surface RDI_withBT.000 holds -1..-3 daPa
    return {
        "ensemble": None if ens is None else ens + ((msb or 0) << 16),
        "time": t,
        "sound_speed": _u16(b, 14),
        "transducer_depth": None if _u16(b, 16) is None else _u16(b, 16) / 10.0,
        "heading": None if _u16(b, 18) is None else _u16(b, 18) / 100.0,
        "pitch": None if _i16(b, 20) is None else _i16(b, 20) / 100.0,
        "roll": None if _i16(b, 22) is None else _i16(b, 22) / 100.0,
        "salinity": _u16(b, 24),
        "temperature": None if _i16(b, 26) is None else _i16(b, 26) / 100.0,
        "pressure_dapa": press,
    }


def bottom_track(b: bytes) -> dict:
    """Bottom-track data (ID 0x0600): ranges (cm, + MSB byte), velocities (mm/s),
    correlation, evaluation amplitude, percent good, reference-layer velocity."""
    out = {}
    for k in range(4):
        r = _u16(b, 16 + 2 * k)
        msb = _u8(b, 77 + k) if len(b) >= 81 else 0
        out[f"range_cm_{k + 1}"] = None if r is None else r + ((msb or 0) << 16)
        out[f"vel_{k + 1}"] = _i16(b, 24 + 2 * k)
        out[f"corr_{k + 1}"] = _u8(b, 32 + k)
        out[f"amp_{k + 1}"] = _u8(b, 36 + k)
        out[f"pg_{k + 1}"] = _u8(b, 40 + k)
        out[f"ref_vel_{k + 1}"] = _i16(b, 50 + 2 * k)
    out["pings"] = _u16(b, 2)
    out["ref_layer_dm"] = (_u16(b, 44), _u16(b, 46), _u16(b, 48))
    out["max_depth_dm"] = _u16(b, 70)
    return out


def decode_ensemble(ens: bytes) -> dict:
    """All known data types of one checksum-valid ensemble."""
    ntypes = ens[5]
    offsets = struct.unpack_from(f"<{ntypes}H", ens, 6)
    bounds = list(offsets) + [len(ens)]
    out: dict = {"types": []}
    for k, off in enumerate(offsets):
        end = min(b for b in bounds if b > off) if any(b > off for b in bounds) else len(ens)
        block = ens[off:end]
        tid = _u16(block, 0)
        out["types"].append(tid)
        if tid == 0x0000:
            out["fixed"] = fixed_leader(block)
        elif tid == 0x0080:
            out["variable"] = variable_leader(block)
        elif tid == 0x0600:
            out["bt"] = bottom_track(block)
    return out


def _header_ok(data: bytes, i: int) -> int | None:
    """Byte count of a plausible ensemble header at i, else None."""
    if i + 6 > len(data):
        return None
    nbytes = _u16(data, i + 2)
    ntypes = data[i + 5]
    if ntypes < 1 or ntypes > 64 or nbytes < 6 + 2 * ntypes:
        return None
    if i + 6 + 2 * ntypes > len(data):
        return nbytes
    offs = struct.unpack_from(f"<{ntypes}H", data, i + 6)
    if any(o < 6 + 2 * ntypes or o >= nbytes for o in offs) or list(offs) != sorted(offs):
        return None
    return nbytes


def scan(data: bytes):
    """Yield ("ok", offset, bytes) for valid ensembles and
    ("reject", offset, length, reason, detail) for every other byte span."""
    n = len(data)
    pos = 0
    bad_start = None  # start of a span of bytes that belong to no valid ensemble
    bad_reason = "garbage"
    while pos < n:
        i = data.find(SYNC, pos)
        if i < 0:
            break
        nbytes = _header_ok(data, i)
        if nbytes is None:
            if bad_start is None:
                bad_start, bad_reason = pos, ("garbage" if i > pos else "bad_header")
            pos = i + 1
            continue
        if i + nbytes + 2 > n:
            if bad_start is not None and bad_start < i:
                yield ("reject", bad_start, i - bad_start, bad_reason, "")
            elif bad_start is None and i > pos:
                yield ("reject", pos, i - pos, "garbage", "")
            yield ("reject", i, n - i, "truncated_ensemble", f"header says {nbytes + 2} bytes, {n - i} left")
            return
        want = _u16(data, i + nbytes)
        got = int(np.frombuffer(data, np.uint8, nbytes, i).sum(dtype=np.uint64)) & 0xFFFF
        if got != want:
            if bad_start is None:
                bad_start, bad_reason = pos, ("garbage" if i > pos else "checksum_mismatch")
            pos = i + 1
            continue
        if bad_start is not None:
            yield ("reject", bad_start, i - bad_start, bad_reason, "")
            bad_start = None
        elif i > pos:
            yield ("reject", pos, i - pos, "garbage", "")
        yield ("ok", i, data[i : i + nbytes + 2])
        pos = i + nbytes + 2
    if bad_start is not None:
        yield ("reject", bad_start, n - bad_start, bad_reason, "")
    elif pos < n:
        yield ("reject", pos, n - pos, "garbage", "")


def _body_velocity(v1, v2, v3, coords, heading_rad):
    """RDI velocity components -> vehicle (u, v, w) in the body-seabed frame (x fwd, y stbd, z down).

    RDI reports the velocity of the bottom (or water layer) relative to the
    instrument; the vehicle's velocity is its negative.

    earth: East, North, Up rotated by the heading; ship/instrument: starboard(X),
    forward(Y), up(Z) with beam 3 forward (the standard mounting)."""
    if coords == "earth":
        c, s = np.cos(heading_rad), np.sin(heading_rad)
        return -(v2 * c + v1 * s), -(-v2 * s + v1 * c), v3
    if coords in ("ship", "instrument"):
        return -v2, -v1, v3
    nan = np.full_like(v1, np.nan)
    return nan, nan, nan


def parse_pd0(data: bytes, source: str = "<bytes>", min_beams: int = 3) -> ParseResult:
    rows, rej_pos, rej_reason, rej_detail = [], [], [], []
    bytes_ok = 0
    fixed = None
    for item in scan(data):
        if item[0] == "ok":
            _, off, ens = item
            d = decode_ensemble(ens)
            bytes_ok += len(ens)
            fixed = fixed or d.get("fixed")
            rows.append((off, d))
        else:
            _, off, length, reason, detail = item
            rej_pos.append(off)
            rej_reason.append(reason)
            rej_detail.append(f"{length} bytes" + (f"; {detail}" if detail else ""))
    rej = rejections_frame(rej_pos, rej_reason, rej_detail)
    n = len(rows)

    def col(key, sub, scale=1.0):
        return np.array([(r.get(sub) or {}).get(key) for _, r in rows], dtype=float) * scale

    off = np.array([o for o, _ in rows], dtype=np.int64)
    t_abs = col("time", "variable")
    heading = col("heading", "variable")
    coords = (fixed or {}).get("coordinates") or "beam"
    out: dict[str, np.ndarray] = {"offset": off}
    flags: dict[str, np.ndarray] = {}
    out["ensemble"] = col("ensemble", "variable")
    out["psi"] = np.mod(np.deg2rad(heading), 2 * np.pi)
    out["theta"] = np.deg2rad(col("pitch", "variable"))  # RDI pitch: beam 3 up = bow up (SNAME)
    out["phi"] = np.deg2rad(col("roll", "variable"))
    out["sound_speed"] = col("sound_speed", "variable")
    out["water_temperature"] = col("temperature", "variable")
    out["salinity"] = col("salinity", "variable")
    pr = col("pressure_dapa", "variable")
    bad_p = np.isnan(pr)
    out["pressure"] = np.where(bad_p, np.nan, pr * 1e-3)  # deca-pascal -> dbar
    flags["pressure"] = np.where(bad_p, Invalid.BAD_VALUE, 0).astype(np.int8)
    out["depth"] = col("transducer_depth", "variable")
    has_bt = np.array(["bt" in r for _, r in rows], dtype=bool)
    vel = {}
    for k in range(1, 5):
        v = col(f"vel_{k}", "bt")
        bad = np.isnan(v) | (v == BAD_VELOCITY)
        vel[k] = np.where(bad, np.nan, v / 1000.0)
        r = col(f"range_cm_{k}", "bt")
        zero = ~np.isnan(r) & (r == 0)
        out[f"range_{k}"] = np.where(zero | np.isnan(r), np.nan, r / 100.0)
        flags[f"range_{k}"] = np.where(zero, Invalid.ZERO_RANGE, np.where(np.isnan(r), Invalid.NOT_MEASURED, 0)).astype(np.int8)
        out[f"bt_corr_{k}"] = col(f"corr_{k}", "bt")
        out[f"bt_pg_{k}"] = col(f"pg_{k}", "bt")
    u, v, w = _body_velocity(vel[1], vel[2], vel[3], coords, np.deg2rad(heading))
    why = np.where(~has_bt, Invalid.NOT_MEASURED, Invalid.BAD_VALUE).astype(np.int8)
    if coords == "beam":
        why[:] = Invalid.NOT_MEASURED
    for name, x in (("u_bt", u), ("v_bt", v), ("w_bt", w), ("e_bt", vel[4])):
        out[name] = x
        flags[name] = np.where(np.isnan(x), why, 0).astype(np.int8)
    refv = {k: col(f"ref_vel_{k}", "bt") for k in range(1, 5)}
    refv = {k: np.where(np.isnan(x) | (x == BAD_VELOCITY), np.nan, x / 1000.0) for k, x in refv.items()}
    uw, vw, ww = _body_velocity(refv[1], refv[2], refv[3], coords, np.deg2rad(heading))
    for name, x in (("u_wt", uw), ("v_wt", vw), ("w_wt", ww), ("e_wt", refv[4])):
        out[name] = x
        flags[name] = np.where(np.isnan(x), why, 0).astype(np.int8)
    R = np.vstack([out[f"range_{k}"] for k in range(1, 5)]) if n else np.zeros((4, 0))
    nb = (~np.isnan(R)).sum(axis=0)
    out["n_beams"] = nb.astype(np.int8)
    out["altitude"] = np.where(nb > 0, np.nansum(R, axis=0) / np.maximum(nb, 1), np.nan)
    flags["altitude"] = np.where(nb > 0, 0, Invalid.NO_BEAMS).astype(np.int8)
    out["bottom_lock"] = ~np.isnan(u) & ~np.isnan(v) & (nb >= min_beams)

    table = pd.DataFrame(out)
    for c in ("ensemble",):
        table[c] = table[c].fillna(-1).astype(np.int64)
    start_utc = None
    if n and np.isfinite(t_abs).any():
        known = np.isfinite(t_abs)
        if (~known).any():
            idx = np.arange(n)
            t_abs[~known] = np.interp(idx[~known], idx[known], t_abs[known])
        t0 = t_abs[known][0]
        start_utc = pd.Timestamp(round(t0 * 1e6), unit="us", tz="UTC").isoformat()
        t = t_abs - t0
        time_source = "timestamp"
    else:
        t = np.arange(n, dtype=float)
        time_source = "ensemble_index"
    table.insert(0, "t", t)
    fl = pd.DataFrame({k: v for k, v in flags.items() if (v != 0).any()})
    stats = count_stats(n + len(rej), n, rej, unit="records")
    stats.update(
        {
            "ensembles_accepted": n,
            "bytes_total": len(data),
            "bytes_accepted": bytes_ok,
            "bytes_rejected": int(sum(int(d.split(" ")[0]) for d in rej_detail)),
            "coordinates": coords,
            "fixed_leader": fixed,
            "bottom_lock_share": float(table["bottom_lock"].mean()) if n else 0.0,
        }
    )
    d = np.diff(t)
    stats["timestamps_backwards"] = int((d < 0).sum())
    stats["timestamps_repeated"] = int((d == 0).sum())
    return ParseResult(source, "pd0", table, fl, rej, stats, start_utc, time_source)


def looks_like_pd0(data: bytes) -> bool:
    """True when a checksum-valid ensemble starts within the first 64 KiB."""
    head = data[: 1 << 16]
    pos = 0
    while True:
        i = head.find(SYNC, pos)
        if i < 0:
            return False
        nbytes = _header_ok(data, i)
        if nbytes is not None and i + nbytes + 2 <= len(data):
            got = int(np.frombuffer(data, np.uint8, nbytes, i).sum(dtype=np.uint64)) & 0xFFFF
            if got == _u16(data, i + nbytes):
                return True
        pos = i + 1
