"""Teledyne RDI PD0 binary ensembles (the TOGSNAV's DVL port, app. F.1 section 6).

Layout (RDI "WorkHorse Commands and Output Data Format"): an ensemble starts with
0x7F 0x7F, a uint16 byte count (without the 2-byte checksum), a spare byte, the
number of data types (one byte: 1..255) and their uint16 offsets; data types are
identified by a uint16 ID (0x0000 fixed leader, 0x0080 variable leader, 0x0600
bottom track; others, e.g. WinRiver's NMEA blocks, are skipped); the ensemble
ends with a uint16 sum of all its bytes. RDI waves packets (0x7F 0x79, same
count and checksum) are recognised and counted as their own kind.

Every byte is accounted for: accepted ensembles + waves packets + rejected
spans == file size. The scanner is incremental (``Pd0Scanner.feed``): bytes may
arrive in any pieces, and the records are the same as for the whole file.

Velocities are decoded in the coordinate system each ensemble's own fixed leader
names (beam, instrument, ship or earth, ``rdi_coords``) and brought to the
body-seabed frame of the estimators; fields a short leader lacks are
NOT_MEASURED, instrument bad-value markers BAD_VALUE.
"""

from __future__ import annotations

import struct
from datetime import datetime, timezone

import numpy as np
import pandas as pd

from dpreplay.parsers.base import ParseResult, count_stats, rejections_frame, seconds
from dpreplay.parsers.rdi_coords import beam_to_instrument, earth_to_body_seabed, instrument_to_ship, ship_to_body_seabed
from dpreplay.signals import Invalid

RTC_TICK_NS = 10_000_000  # the variable leader's clock: hundredths of a second

SYNC = b"\x7f\x7f"
WAVES = b"\x7f\x79"
BAD_VELOCITY = -32768
COORDINATES = {0: "beam", 1: "instrument", 2: "ship", 3: "earth"}
FREQ_KHZ = (75, 150, 300, 600, 1200, 2400, 38, None)
BEAM_ANGLES = (15.0, 20.0, 30.0, None)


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


def _scaled(v, k):
    return None if v is None else v * k


def fixed_leader(b: bytes) -> dict:
    """Fixed leader (ID 0x0000); fields past the end of a short leader are None.

    System configuration (bytes 4-5): frequency (bits 0-2), convex head (bit 3),
    up-looking (bit 7); beam angle (MSB bits 0-1, or byte 58 where present)."""
    ex = _u8(b, 25)
    cfg = _u16(b, 4)
    angle = _u8(b, 58)
    if not angle:
        angle = BEAM_ANGLES[(cfg >> 8) & 3] if cfg is not None else None
    return {
        "firmware": f"{_u8(b, 2)}.{_u8(b, 3)}",
        "system_config": cfg,
        "frequency_khz": FREQ_KHZ[cfg & 7] if cfg is not None else None,
        "convex": bool(cfg & 0x08) if cfg is not None else True,
        "up_looking": bool(cfg & 0x80) if cfg is not None else False,
        "n_beams": _u8(b, 8),
        "n_cells": _u8(b, 9),
        "pings_per_ensemble": _u16(b, 10),
        "cell_size_m": _scaled(_u16(b, 12), 0.01),
        "blank_m": _scaled(_u16(b, 14), 0.01),
        "coord_transform": ex,
        "coordinates": COORDINATES[(ex >> 3) & 3] if ex is not None else None,
        "tilts_used": bool(ex & 0x04) if ex is not None else None,
        "three_beam_allowed": bool(ex & 0x02) if ex is not None else None,
        "heading_alignment_deg": _scaled(_i16(b, 26), 0.01),
        "heading_bias_deg": _scaled(_i16(b, 28), 0.01),
        "bin1_distance_m": _scaled(_u16(b, 32), 0.01),
        "serial": _u32(b, 54),
        "beam_angle_deg": float(angle) if angle else None,
    }


def _rtc(year, month, day, hour, minute, sec, hund, century=None) -> float:
    try:
        if century is not None and century in (19, 20, 21):
            year = century * 100 + year
        else:
            year = 2000 + year if year < 80 else 1900 + year
        d = datetime(year, month, day, hour, minute, sec, hund * 10000, tzinfo=timezone.utc)
        return d.timestamp()
    except (ValueError, TypeError, OverflowError):
        return float("nan")


def variable_leader(b: bytes) -> dict:
    """Variable leader (ID 0x0080); absent fields (a short leader, e.g. REMUS's
    46 bytes without pressure) are None."""
    t = float("nan")
    if len(b) >= 65:
        t = _rtc(b[58], b[59], b[60], b[61], b[62], b[63], b[64], century=b[57])
    if np.isnan(t) and len(b) >= 11:
        t = _rtc(b[4], b[5], b[6], b[7], b[8], b[9], b[10])
    ens = _u16(b, 2)
    msb = _u8(b, 11)
    return {
        "ensemble": None if ens is None else ens + ((msb or 0) << 16),
        "time": t,
        "sound_speed": _u16(b, 14),
        "transducer_depth": _scaled(_u16(b, 16), 0.1),
        "heading": _scaled(_u16(b, 18), 0.01),
        "pitch": _scaled(_i16(b, 20), 0.01),
        "roll": _scaled(_i16(b, 22), 0.01),
        "salinity": _u16(b, 24),
        "temperature": _scaled(_i16(b, 26), 0.01),
        "pressure_dapa": _i32(b, 48),  # signed: near the surface RDI_withBT.000 holds -1..-3 daPa
    }


def bottom_track(b: bytes) -> dict:
    """Bottom-track data (ID 0x0600): ranges (cm, + MSB byte), velocities (mm/s, in
    the ensemble's coordinates), correlation, evaluation amplitude, percent good,
    reference layer (dm) and its velocity."""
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


def block_bounds(ens: bytes) -> list[tuple[int, int]]:
    """(start, end) of each data type of a checksum-valid ensemble."""
    ntypes = ens[5]
    offsets = struct.unpack_from(f"<{ntypes}H", ens, 6)
    ends = list(offsets[1:]) + [len(ens) - 2]
    return list(zip(offsets, ends))


def decode_ensemble(ens: bytes) -> dict:
    """All known data types of one checksum-valid ensemble."""
    out: dict = {"types": []}
    for a, b in block_bounds(ens):
        block = ens[a:b]
        tid = _u16(block, 0)
        out["types"].append(tid)
        if tid == 0x0000:
            out["fixed"] = fixed_leader(block)
        elif tid == 0x0080:
            out["variable"] = variable_leader(block)
        elif tid == 0x0600:
            out["bt"] = bottom_track(block)
    return out


def _header_ok(buf, i: int, n: int) -> int | None:
    """Byte count of a plausible ensemble header at i (None if impossible; -1 if
    more bytes are needed to tell)."""
    if i + 6 > n:
        return -1
    nbytes = buf[i + 2] | (buf[i + 3] << 8)
    ntypes = buf[i + 5]
    if ntypes < 1 or nbytes < 6 + 2 * ntypes:
        return None
    if i + 6 + 2 * ntypes > n:
        return -1
    offs = struct.unpack_from(f"<{ntypes}H", buf, i + 6)
    lo = 6 + 2 * ntypes
    prev = lo - 1
    for o in offs:  # increasing, inside the ensemble, room for an ID
        if o <= prev or o + 2 > nbytes:
            return None
        prev = o
    return nbytes


def _checksum_ok(buf, i: int, nbytes: int) -> bool:
    got = int(np.frombuffer(buf, np.uint8, nbytes, i).sum(dtype=np.uint64)) & 0xFFFF
    return got == (buf[i + nbytes] | (buf[i + nbytes + 1] << 8))


class Pd0Scanner:
    """Incremental PD0 scanner. ``feed(bytes)`` returns the records that are
    certain so far, ``close()`` the rest; records are ("ok", offset, bytes),
    ("waves", offset, length) and ("reject", offset, length, reason, detail),
    with offsets counted from the first byte fed. Feeding a file in any pieces
    gives the same records as feeding it whole."""

    def __init__(self):
        self.buf = bytearray()
        self.base = 0  # file offset of buf[0]
        self.pos = 0  # next unexamined byte in buf
        self.bad_start = None  # file offset where a span of unusable bytes began
        self.bad_reason = "garbage"

    def _flush_bad(self, upto: int, out: list) -> None:
        if self.bad_start is not None and upto > self.bad_start:
            out.append(("reject", self.bad_start, upto - self.bad_start, self.bad_reason, ""))
        self.bad_start = None

    def _mark_bad(self, at: int, reason: str) -> None:
        if self.bad_start is None:
            self.bad_start, self.bad_reason = at, reason

    def feed(self, data: bytes, final: bool = False) -> list:
        self.buf += data
        out: list = []
        buf, n = self.buf, len(self.buf)
        while True:
            i = buf.find(b"\x7f", self.pos)
            if i < 0 or i + 1 >= n:
                if i < 0:
                    i = n
                if final:
                    self._mark_bad(self.base + self.pos, "garbage")
                    self.pos = n
                elif i > self.pos:
                    self._mark_bad(self.base + self.pos, "garbage")
                    self.pos = i
                break
            if buf[i + 1] not in (0x7F, 0x79):
                self._mark_bad(self.base + self.pos, "garbage")
                self.pos = i + 1
                continue
            kind = "ok" if buf[i + 1] == 0x7F else "waves"
            nbytes = _header_ok(buf, i, n) if kind == "ok" else ((buf[i + 2] | (buf[i + 3] << 8)) if i + 4 <= n else -1)
            if nbytes is None or (kind == "waves" and nbytes < 6):
                self._mark_bad(self.base + self.pos, "garbage" if i > self.pos or kind == "waves" else "bad_header")
                self.pos = i + 1
                continue
            if nbytes == -1 or i + nbytes + 2 > n:
                if not final:
                    if i > self.pos:
                        self._mark_bad(self.base + self.pos, "garbage")
                        self.pos = i
                    break
                # the end of the data: a later record may still be intact
                later = self._later_record(i + 1)
                if later is None:
                    if i > self.pos:
                        self._mark_bad(self.base + self.pos, "garbage")
                    self._flush_bad(self.base + i, out)
                    left = n - i
                    want = f"header says {nbytes + 2} bytes, " if nbytes > 0 else ""
                    out.append(("reject", self.base + i, left, "truncated_ensemble", f"{want}{left} left"))
                    self.pos = n
                    break
                self._mark_bad(self.base + self.pos, "garbage" if i > self.pos else "bad_header")
                self.pos = i + 1
                continue
            if not _checksum_ok(buf, i, nbytes):
                self._mark_bad(self.base + self.pos, "garbage" if i > self.pos else "checksum_mismatch")
                self.pos = i + 1
                continue
            if i > self.pos:
                self._mark_bad(self.base + self.pos, "garbage")
            self._flush_bad(self.base + i, out)
            if kind == "ok":
                out.append(("ok", self.base + i, bytes(buf[i:i + nbytes + 2])))
            else:
                out.append(("waves", self.base + i, nbytes + 2))
            self.pos = i + nbytes + 2
        if final:
            self._flush_bad(self.base + n, out)
        # drop what is decided (keep the undecided tail)
        keep = self.pos
        if keep > 0:
            del self.buf[:keep]
            self.base += keep
            self.pos = 0
        return out

    def close(self) -> list:
        return self.feed(b"", final=True)

    def _later_record(self, start: int):
        """Offset of the next complete, checksum-valid record after ``start``."""
        buf, n = self.buf, len(self.buf)
        j = start
        while True:
            j = buf.find(b"\x7f", j)
            if j < 0 or j + 1 >= n:
                return None
            if buf[j + 1] == 0x7F:
                nb = _header_ok(buf, j, n)
            elif buf[j + 1] == 0x79:
                nb = (buf[j + 2] | (buf[j + 3] << 8)) if j + 4 <= n else -1
            else:
                j += 1
                continue
            if nb is not None and nb >= 6 and j + nb + 2 <= n and _checksum_ok(buf, j, nb):
                return j
            j += 1


def scan(data: bytes):
    """All records of a whole PD0 file (see ``Pd0Scanner``)."""
    sc = Pd0Scanner()
    return sc.feed(data) + sc.close()


# ------------------------------------------------------------------ decoding

def _col(rows, sub, key, default=np.nan):
    return np.array([(r.get(sub) or {}).get(key, None) if (r.get(sub) or {}).get(key, None) is not None else default
                     for r in rows], dtype=float)


def _present(rows, sub, key) -> np.ndarray:
    return np.array([(r.get(sub) or {}).get(key) is not None for r in rows], dtype=bool)


def _velocity_block(rows, fixed, prefix: str, psi, phi, theta, mounting_yaw_deg: float):
    """Velocities of one kind (bottom track ``vel_`` or reference layer ``ref_vel_``)
    in the body-seabed frame: (u, v, w, e, why_uvw, why_e, beams_used)."""
    n = len(rows)
    raw = np.column_stack([_col(rows, "bt", f"{prefix}{k}") for k in range(1, 5)]) if n else np.zeros((0, 4))
    present = ~np.isnan(raw)
    bad = raw == BAD_VELOCITY
    v = np.where(bad | ~present, np.nan, raw / 1000.0)
    coords = np.array([f.get("coordinates") or "unknown" for f in fixed], dtype=object)
    u = np.full(n, np.nan)
    w_ = np.full(n, np.nan)
    vv = np.full(n, np.nan)
    e = np.full(n, np.nan)
    used = np.zeros(n, np.int8)
    for cs in ("beam", "instrument", "ship", "earth"):
        m = coords == cs
        if not m.any():
            continue
        vm = v[m]
        if cs == "earth":
            ok = np.isfinite(vm[:, :3]).all(axis=1)
            a, b, c = earth_to_body_seabed(vm[:, :3], psi[m])
            ee = vm[:, 3]
            nused = np.where(ok, np.where(np.isfinite(ee), 4, 3), 0)
        else:
            if cs == "beam":
                ang = np.array([f.get("beam_angle_deg") or 20.0 for f in np.asarray(fixed, dtype=object)[m]])
                cvx = np.array([f.get("convex", True) for f in np.asarray(fixed, dtype=object)[m]])
                xyz, ee, nused = beam_to_instrument(vm, ang, cvx)
            else:
                xyz, ee = vm[:, :3], vm[:, 3]
                nused = np.where(np.isfinite(xyz).all(axis=1), np.where(np.isfinite(ee), 4, 3), 0)
            if cs in ("beam", "instrument"):
                fx = np.asarray(fixed, dtype=object)[m]
                ea = np.array([f.get("heading_alignment_deg") or 0.0 for f in fx])
                up = np.array([f.get("up_looking", False) for f in fx])
                xyz = instrument_to_ship(xyz, ea, up)
            a, b, c = ship_to_body_seabed(xyz, phi[m], theta[m], mounting_yaw_deg)
        u[m], vv[m], w_[m], e[m], used[m] = a, b, c, ee, nused
    why = np.where(~present.any(axis=1) | (coords == "unknown"), Invalid.NOT_MEASURED, Invalid.BAD_VALUE).astype(np.int8)
    why_e = np.where(~present[:, 3] if n else np.zeros(0, bool), Invalid.NOT_MEASURED,
                     np.where(used == 3, Invalid.NOT_MEASURED, Invalid.BAD_VALUE)).astype(np.int8)
    return u, vv, w_, e, why, why_e, used


def _reference_layer_on(rows) -> np.ndarray:
    """The water-track (reference layer) ping is configured: a layer with far > near."""
    out = []
    for r in rows:
        lay = (r.get("bt") or {}).get("ref_layer_dm")
        out.append(bool(lay) and None not in lay and lay[2] > lay[1] and lay[2] > 0)
    return np.array(out, dtype=bool)


def parse_pd0(data: bytes, source: str = "<bytes>", min_beams: int = 0, mounting_yaw_deg: float = 0.0) -> ParseResult:
    """``min_beams``: beams with a bottom range that bottom lock needs (0: the DVL's
    own verdict, a velocity; RDI computes it from three of four beams); ``mounting_yaw_deg``: the DVL's
    forward axis clockwise from the vehicle's x axis (rig file, ``[dvl]``)."""
    return records_to_result(scan(data), len(data), source, min_beams, mounting_yaw_deg)


def records_to_result(records, n_bytes: int, source: str, min_beams: int = 0, mounting_yaw_deg: float = 0.0,
                      fixed: dict | None = None) -> ParseResult:
    """The Run table of scanned records; ``fixed``: the fixed leader in force before
    the first (the records of a stream read on in pieces); the last one in force
    after them is ``stats["fixed_leader_last"]``."""
    rows, rej_pos, rej_reason, rej_detail = [], [], [], []
    bytes_ok = waves_bytes = n_waves = 0
    last_fixed: dict = dict(fixed or {})
    fixed_per_row = []
    for item in records:
        if item[0] == "ok":
            _, off, ens = item
            d = decode_ensemble(ens)
            bytes_ok += len(ens)
            if "fixed" in d:
                last_fixed = d["fixed"]
            fixed_per_row.append(d.get("fixed") or last_fixed)
            rows.append((off, d))
        elif item[0] == "waves":
            _, off, length = item
            rej_pos.append(off)
            rej_reason.append("waves_packet")
            rej_detail.append(f"{length} bytes")
            waves_bytes += length
            n_waves += 1
        else:
            _, off, length, reason, detail = item
            rej_pos.append(off)
            rej_reason.append(reason)
            rej_detail.append(f"{length} bytes" + (f"; {detail}" if detail else ""))
    rej = rejections_frame(rej_pos, rej_reason, rej_detail)
    recs = [r for _, r in rows]
    n = len(recs)
    off = np.array([o for o, _ in rows], dtype=np.int64)
    out: dict[str, np.ndarray] = {"offset": off}
    flags: dict[str, np.ndarray] = {}

    def put(name, values, present, bad=None):
        out[name] = np.where(present & (True if bad is None else ~bad), values, np.nan)
        code = np.where(~present, Invalid.NOT_MEASURED, Invalid.VALID)
        if bad is not None:
            code = np.where(present & bad, Invalid.BAD_VALUE, code)
        flags[name] = code.astype(np.int8)

    has_var = np.array(["variable" in r for r in recs], dtype=bool)

    def put_var(name, values, key, bad=None):  # an ensemble without a variable leader: NO_BLOCK
        put(name, values, _present(recs, "variable", key), bad)
        flags[name][~has_var] = Invalid.NO_BLOCK
    t_abs = _col(recs, "variable", "time")
    heading = _col(recs, "variable", "heading")
    psi = np.mod(np.deg2rad(heading - mounting_yaw_deg), 2 * np.pi)
    theta = np.deg2rad(_col(recs, "variable", "pitch"))  # RDI pitch: beam 3 up = bow up (SNAME)
    phi = np.deg2rad(_col(recs, "variable", "roll"))
    put_var("ensemble", _col(recs, "variable", "ensemble"), "ensemble")
    put_var("psi", psi, "heading")
    put_var("theta", theta, "pitch")
    put_var("phi", phi, "roll")
    put_var("sound_speed", _col(recs, "variable", "sound_speed"), "sound_speed")
    put_var("water_temperature", _col(recs, "variable", "temperature"), "temperature")
    put_var("salinity", _col(recs, "variable", "salinity"), "salinity")
    pr = _col(recs, "variable", "pressure_dapa")
    put_var("pressure", pr * 1e-3, "pressure_dapa")  # deca-pascal -> dbar
    put_var("depth", _col(recs, "variable", "transducer_depth"), "transducer_depth")
    has_bt = np.array(["bt" in r for r in recs], dtype=bool)
    for k in range(1, 5):
        r = _col(recs, "bt", f"range_cm_{k}")
        pres = ~np.isnan(r)
        out[f"range_{k}"] = np.where(pres & (r > 0), r / 100.0, np.nan)
        flags[f"range_{k}"] = np.where(~pres, Invalid.NOT_MEASURED, np.where(r == 0, Invalid.ZERO_RANGE, 0)).astype(np.int8)
        for q in ("corr", "pg"):
            x = _col(recs, "bt", f"{q}_{k}")
            out[f"bt_{q}_{k}"] = x
            flags[f"bt_{q}_{k}"] = np.where(~np.isnan(x), Invalid.VALID, np.where(has_bt, Invalid.NOT_MEASURED,
                                                                                  Invalid.NO_BLOCK)).astype(np.int8)
    psi_v = np.where(np.isfinite(psi), psi, 0.0)
    u, v, w, e, why, why_e, used = _velocity_block(recs, fixed_per_row, "vel_", psi_v, phi, theta, mounting_yaw_deg)
    for name, x, code in (("u_bt", u, why), ("v_bt", v, why), ("w_bt", w, why), ("e_bt", e, why_e)):
        out[name] = x
        flags[name] = np.where(np.isnan(x), code, 0).astype(np.int8)
    layer_on = _reference_layer_on(recs)
    uw, vw, ww, ew, whyw, whyw_e, _ = _velocity_block(recs, fixed_per_row, "ref_vel_", psi_v, phi, theta, mounting_yaw_deg)
    off_code = np.int8(Invalid.NOT_MEASURED)
    for name, x, code in (("u_wt", uw, whyw), ("v_wt", vw, whyw), ("w_wt", ww, whyw), ("e_wt", ew, whyw_e)):
        x = np.where(layer_on, x, np.nan)  # reference layer switched off: nothing measured, not 0
        out[name] = x
        flags[name] = np.where(np.isnan(x), np.where(layer_on, code, off_code), 0).astype(np.int8)
    R = np.vstack([out[f"range_{k}"] for k in range(1, 5)]) if n else np.zeros((4, 0))
    nb = (~np.isnan(R)).sum(axis=0)
    out["n_beams"] = nb.astype(np.int8)
    with np.errstate(invalid="ignore"):
        out["altitude"] = np.where(nb > 0, np.nansum(R, axis=0) / np.maximum(nb, 1), np.nan)
    flags["altitude"] = np.where(nb > 0, 0, Invalid.NO_BEAMS).astype(np.int8)
    out["bottom_lock"] = np.isfinite(u) & np.isfinite(v) & (nb >= min_beams)

    table = pd.DataFrame(out)
    table["ensemble"] = table["ensemble"].fillna(-1).astype(np.int64)
    start_utc = None
    ok_t = np.isfinite(t_abs) & has_var
    if n and ok_t.any():
        if (~ok_t).any():
            idx = np.arange(n)
            t_abs[~ok_t] = np.interp(idx[~ok_t], idx[ok_t], t_abs[ok_t])
        ticks = np.rint(t_abs * 100).astype(np.int64)  # the RTC counts hundredths of a second
        t0 = int(ticks[ok_t][0])
        start_utc = pd.Timestamp(t0 * RTC_TICK_NS, unit="ns", tz="UTC").isoformat()
        t = seconds((ticks - t0) * RTC_TICK_NS)
        time_source = "timestamp"
        clock = {"name": "instrument_rtc", "tick_ns": RTC_TICK_NS}
    else:
        t = np.arange(n, dtype=float)
        time_source = "ensemble_index"
        clock = {"name": "ensemble_index", "tick_ns": 1_000_000_000}
    table.insert(0, "t", t)
    fl = pd.DataFrame({k: v for k, v in flags.items() if (v != 0).any()})
    stats = count_stats(n + len(rej), n, rej, unit="records")
    coords = [f.get("coordinates") or "unknown" for f in fixed_per_row]
    by_coords = {c: coords.count(c) for c in dict.fromkeys(coords)}
    stats.update({
        "clock": clock,
        "ensembles_accepted": n,
        "waves_packets": n_waves,
        "bytes_total": int(n_bytes),
        "bytes_accepted": bytes_ok,
        "bytes_rejected": int(sum(int(d.split(" ")[0]) for d in rej_detail)),
        "coordinates": max(by_coords, key=by_coords.get) if by_coords else None,
        "coordinates_by_ensemble": by_coords,
        "coordinate_handling": {c: _HANDLING[c] for c in by_coords},
        "three_beam_solutions": int(np.sum(used == 3)),
        "fixed_leader": fixed_per_row[0] if fixed_per_row else None,
        "fixed_leader_last": last_fixed or None,
        "bottom_lock_share": float(table["bottom_lock"].mean()) if n else 0.0,
        "mounting_yaw_deg": mounting_yaw_deg,
        # the instrument's least significant digits: mm/s, dm transducer depth, cm ranges, 0.01 deg
        "resolution": {"u_bt": 0.001, "v_bt": 0.001, "w_bt": 0.001, "u_wt": 0.001, "v_wt": 0.001, "depth": 0.1,
                       "altitude": 0.01, "psi": np.deg2rad(0.01), "phi": np.deg2rad(0.01), "theta": np.deg2rad(0.01)},
    })
    d = np.diff(t)
    stats["timestamps_backwards"] = int((d < 0).sum())
    stats["timestamps_repeated"] = int((d == 0).sum())
    return ParseResult(source, "pd0", table, fl, rej, stats, start_utc, time_source)


_HANDLING = {
    "beam": "beam velocities -> instrument (RDI beam matrix, beam angle and convex/concave from the fixed leader, "
            "3-beam solutions) -> ship (heading alignment EA) -> levelled body-seabed frame",
    "instrument": "instrument -> ship (heading alignment EA) -> levelled body-seabed frame",
    "ship": "ship (starboard, forward, up) -> levelled body-seabed frame (pitch, roll of the ensemble)",
    "earth": "East, North, Up -> body-seabed frame by the ensemble's heading (eq. 3.9)",
    "unknown": "no fixed leader seen yet: velocities not decoded (NOT_MEASURED)",
}


def _valid_ensembles(data: bytes, end: int):
    """(offset, length) of each checksum-valid ensemble that starts before ``end``, in order."""
    n, stop, pos = len(data), min(end, len(data)), 0
    while True:
        i = data.find(SYNC, pos, stop)
        if i < 0:
            return
        nbytes = _header_ok(data, i, n)
        if nbytes is not None and nbytes > 0 and i + nbytes + 2 <= n and _checksum_ok(data, i, nbytes):
            yield i, nbytes + 2
            pos = i + nbytes + 2
        else:
            pos = i + 1


def ensemble_bytes(data: bytes, end: int | None = None) -> tuple[int, int]:
    """Checksum-valid ensembles that start before ``end`` (default: the whole of
    ``data``): how many, and how many bytes they cover."""
    lengths = [ln for _, ln in _valid_ensembles(data, len(data) if end is None else end)]
    return len(lengths), sum(lengths)


def looks_like_pd0(data: bytes) -> bool:
    """True when a checksum-valid ensemble starts within the first 64 KiB."""
    return next(_valid_ensembles(data, 1 << 16), None) is not None
