"""Run <-> MCAP file, format version 2 (docs/run-format.md), written atomically.

- one channel per stream, ``/<stream>``, schema ``dpreplay/<Stream>`` (``ros1msg``,
  message encoding ``ros1``): one message per sample, ``int64 t_ns`` then every
  column in its own dtype, then ``int8 why_<column>`` for the flagged columns. A
  ROS 1 message of fixed-size fields is a packed little-endian struct, so a whole
  stream is one numpy structured array each way;
- ``/events`` (``dpreplay/Event``) and ``/vehicle/pose`` (``foxglove_msgs/PoseInFrame``,
  a view for Foxglove's 3D panel, never read back);
- attachments ``raw/<source id>.zst`` (the source bytes, zstd) and
  ``rejections.parquet``;
- metadata ``dpreplay.run``, ``dpreplay.stream.<name>``, ``dpreplay.source.<id>``.

Version-1 files (JSON channels + Parquet attachments) load through ``mcap_v1``.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import zstandard

from dpreplay.errors import InputError
from dpreplay.io.files import atomic_output
from dpreplay.io.mcap_v1 import load_run_v1
from dpreplay.io.mcapfile import DamagedFile, McapReader, McapWriter
from dpreplay.model.kinematics import quaternion_xyzw
from dpreplay.parsers.base import nanoseconds, seconds
from dpreplay.run import Run, Source, navigation_stream, stream_stats
from dpreplay.signals import signal

FORMAT_VERSION = "2"
_ROS = {"float64": "float64", "float32": "float32", "int8": "int8", "int16": "int16", "int32": "int32",
        "int64": "int64", "uint8": "uint8", "uint16": "uint16", "uint32": "uint32", "uint64": "uint64",
        "bool": "bool"}
_NP = {"float64": "<f8", "float32": "<f4", "int8": "i1", "int16": "<i2", "int32": "<i4", "int64": "<i8",
       "uint8": "u1", "uint16": "<u2", "uint32": "<u4", "uint64": "<u8", "bool": "?"}
_EVENT = "int64 t_ns  # ns from the Run's start\nstring stream\nstring kind\nstring detail\n"
_POSE = """# foxglove_msgs/PoseInFrame: the estimated position (north, east, down) and the AHRS attitude
time timestamp
string frame_id
geometry_msgs/Pose pose
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
"""
_POSE_DTYPE = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("frame_len", "<u4"), ("frame_id", "S3"),
                        ("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                        ("qx", "<f8"), ("qy", "<f8"), ("qz", "<f8"), ("qw", "<f8")])


class FormatError(ValueError):
    """The file is not a Run this version of dpreplay can read."""


class NoSuchStream(KeyError):
    """``load_run(streams=[...])`` named a stream the Run does not have (the file is fine)."""


# ------------------------------------------------------------------ schemas

def field_name(column: str) -> str:
    """A ROS 1 field name for a column (letters, digits, '_', starting with a letter)."""
    f = re.sub(r"\W", "_", column)
    return f if re.match(r"[A-Za-z]", f) else f"c_{f}"


def _kind(series: pd.Series) -> str:
    k = str(series.dtype)
    if k not in _ROS:
        raise FormatError(f"column {series.name!r} has dtype {k}: a Run stores numbers and booleans only")
    return k


def stream_layout(df: pd.DataFrame, flags: pd.DataFrame) -> list[tuple[str, str, str]]:
    """(field, column, dtype) of a stream's message: t_ns, the columns, why_<flagged column>."""
    out = [("t_ns", "t", "int64")]
    for c in df.columns:
        if c != "t":
            out.append((field_name(c), c, _kind(df[c])))
    for c in flags.columns:
        out.append((f"why_{field_name(c)}", f"why:{c}", "int8"))
    fields = [f for f, _, _ in out]
    if len(set(fields)) != len(fields):
        raise FormatError(f"two columns map to one field name: {sorted(f for f in fields if fields.count(f) > 1)}")
    return out


def payload_dtype(layout) -> np.dtype:
    return np.dtype([(f, _NP[k]) for f, _, k in layout])


def schema_text(layout) -> str:
    """The ``ros1msg`` definition, each field with its unit and description as a comment."""
    lines = []
    for f, c, k in layout:
        if c == "t":
            note = "ns from the Run's start (the log time is the start time plus t_ns)"
        elif c.startswith("why:"):
            note = f"dpreplay.signals.Invalid code of {c[4:]} (0 = valid)"
        else:
            s = signal(c)
            note = f"{s.description} [{s.unit or '-'}, {s.frame}]"
        lines.append(f"{_ROS[k]} {f}  # {note}".replace("\n", " "))
    return "\n".join(lines) + "\n"


def _type_name(stream: str) -> str:
    return "dpreplay/" + "".join(p.capitalize() for p in re.split(r"[^A-Za-z0-9]", stream) if p)


# ------------------------------------------------------------------ writing

def _start_ns(run: Run) -> int:
    s = run.meta.get("start_time_utc")
    return int(pd.Timestamp(s).value) if s else 0


def _tick(run: Run, name: str) -> int:
    return int(run.meta.get("stream_meta", {}).get(name, {}).get("clock", {}).get("tick_ns", 1))


def _events_payloads(ev: pd.DataFrame, tick_of) -> tuple[np.ndarray, list]:
    t_ns = nanoseconds(np.nan_to_num(ev["t"].to_numpy(float)))
    out = []
    for t, s, k, d in zip(t_ns, ev["stream"].astype(str), ev["kind"].astype(str), ev["detail"].astype(str)):
        parts = [struct.pack("<q", int(t))]
        for x in (s, k, d):
            b = x.encode()
            parts.append(struct.pack("<I", len(b)) + b)
        out.append(b"".join(parts))
    return t_ns, out


def _pose_columns(run: Run, lt: np.ndarray) -> dict | None:
    est = run.streams.get("estimates")
    nav = run.streams.get(run.primary) if run.primary else None
    if est is None or nav is None or len(est) != len(nav) or len(est) == 0:
        return None

    att = [np.nan_to_num(nav[c].to_numpy(float)) if c in nav else np.zeros(len(nav)) for c in ("phi", "theta", "psi")]
    q = quaternion_xyzw(*att)
    cols = {"sec": (lt // 1_000_000_000).astype(np.uint32), "nsec": (lt % 1_000_000_000).astype(np.uint32),
            "frame_len": np.full(len(lt), 3, np.uint32), "frame_id": np.full(len(lt), b"ned", "S3")}
    for k, c in zip("xyz", ("N_hat", "E_hat", "D_hat")):
        cols[k] = est[c].to_numpy(float)
    for j, k in enumerate(("qx", "qy", "qz", "qw")):
        cols[k] = q[:, j]
    return cols


MAX_T_S = (2 ** 63 - 1) / 1e9  # a stamp in int64 nanoseconds: about 292 years either side of the start


def _wild_stamp(run: Run, start_ns: int) -> str | None:
    """The first stamp a Run file cannot hold (log time is unsigned 64-bit nanoseconds
    from 1970; t is signed 64-bit nanoseconds from the start), said in a sentence; or None."""
    tables = [(f"stream {n}", df["t"].to_numpy(float)) for n, df in run.streams.items()]
    tables.append(("events", np.nan_to_num(run.events["t"].to_numpy(float)) if len(run.events) else np.zeros(0)))
    for what, t in tables:
        bad = ~np.isfinite(t) | (np.abs(t) > MAX_T_S) | (start_ns + t * 1e9 >= 2.0 ** 64) | (start_ns + t * 1e9 < -MAX_T_S * 1e9)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            return (f"{what} row {i + 1} has t = {t[i]:g} s, which a Run's log time cannot hold (signed 64-bit "
                    f"nanoseconds, about 292 years from the start; {int(bad.sum())} such rows): a wild stamp that the "
                    "ingest of this version rejects; ingest the raw log again")
    return None


def save_run(run: Run, path: str, compression: str = "zstd", pose: bool = True) -> None:
    """Write ``run`` as a version-2 Run file (atomically: a temporary file renamed into place).
    A stamp the file cannot hold is refused (``InputError``) before anything is written."""
    start = _start_ns(run)
    wild = _wild_stamp(run, start)
    if wild:
        raise InputError(f"{path}: not written: {wild}")
    t_streams = {n: nanoseconds(df["t"].to_numpy(float), _tick(run, n)) for n, df in run.streams.items()}
    lows = [int(v.min()) for v in t_streams.values() if len(v)]
    base = max(start, -min(lows + [0]))  # log times are unsigned: a stream that starts before t = 0 shifts the base
    meta = dict(run.meta)
    meta["parser_totals"] = run.parser_totals()
    if "salvaged" in meta:  # what this Run was made from had been damaged: provenance, not this file's damage
        meta["salvaged_from"] = meta.pop("salvaged")
    with atomic_output(path) as fh, ThreadPoolExecutor(max_workers=2) as pool:
        raw_jobs = {s.id: pool.submit(_packed, s) for s in run.sources}
        w = McapWriter(fh, profile="", library="dpreplay", compression=compression)
        written: dict = {}

        def add_metadata(name, m):
            written[name] = {k: str(v) for k, v in m.items()}
            w.add_metadata(name, m)
        for name, df in run.streams.items():
            flags = run.flags.get(name, pd.DataFrame(index=df.index))
            layout = stream_layout(df, flags)
            dt = payload_dtype(layout)
            t_ns = t_streams[name]
            cols = {"t_ns": t_ns}
            for f, c, k in layout[1:]:
                cols[f] = flags[c[4:]].to_numpy(np.int8) if c.startswith("why:") else df[c].to_numpy(_NP[k])
            sid = w.add_schema(_type_name(name), "ros1msg", schema_text(layout).encode())
            cid = w.add_channel(f"/{name}", sid, "ros1", {"stream": name})
            w.add_fixed_messages(cid, (base + t_ns).astype(np.uint64), dt, cols, pool)
            add_metadata(f"dpreplay.stream.{name}", {
                "topic": f"/{name}", "rows": str(len(df)),
                "layout": json.dumps(layout),
                "clock": json.dumps(run.meta.get("stream_meta", {}).get(name, {}).get("clock", {"name": "derived"})),
                "stats": json.dumps(stream_stats(df, run.meta.get("stream_meta", {}).get(name, {}).get("time_source")),
                                    allow_nan=False),
            })
        if len(run.events):
            sid = w.add_schema("dpreplay/Event", "ros1msg", _EVENT.encode())
            cid = w.add_channel("/events", sid, "ros1", {})
            t_ns, payloads = _events_payloads(run.events, None)
            order = np.argsort(t_ns, kind="stable")
            w.add_messages(cid, (base + t_ns[order]).astype(np.uint64), [payloads[i] for i in order])
        if pose and "estimates" in t_streams:
            lt = (base + t_streams["estimates"]).astype(np.uint64)
            cols = _pose_columns(run, lt)
            if cols is not None:
                ok = np.isfinite(cols["x"]) & np.isfinite(cols["y"]) & np.isfinite(cols["z"])
                sid = w.add_schema("foxglove_msgs/PoseInFrame", "ros1msg", _POSE.encode())
                cid = w.add_channel("/vehicle/pose", sid, "ros1", {"frame": "ned: x north, y east, z down"})
                w.add_fixed_messages(cid, lt[ok], _POSE_DTYPE, {k: v[ok] for k, v in cols.items()}, pool)
        for s in run.sources:
            add_metadata(f"dpreplay.source.{s.id}", {
                "path": s.path, "kind": s.kind, "sha256": s.sha256, "size": str(s.size),
                "stats": json.dumps(s.stats, default=str), "raw": f"raw/{s.id}.zst"})
            w.add_attachment(f"raw/{s.id}.zst", "application/zstd", raw_jobs[s.id].result(), base)
        buf = io.BytesIO()
        pq.write_table(pa.Table.from_pandas(run.rejections, preserve_index=False), buf, compression="zstd")
        w.add_attachment("rejections.parquet", "application/vnd.apache.parquet", buf.getvalue(), base)
        top = {"format_version": FORMAT_VERSION, "log_time_base_ns": str(base), "json": json.dumps(meta, default=str)}
        written["dpreplay.run"] = top
        w.add_metadata("dpreplay.run", {**top, "metadata_crc32": str(metadata_crc(written))})
        w.finish()


def _packed(s: Source) -> bytes:
    """A source's raw bytes as the Run file holds them: carried through when they were
    read packed (``load_run(raw="packed")``), else compressed."""
    return s.packed if s.packed and not s.raw else zstandard.ZstdCompressor(level=3).compress(s.raw)


def metadata_crc(md: dict) -> int:
    """CRC-32 of every metadata record (name, keys, values; ``metadata_crc32`` itself
    left out). MCAP gives metadata no CRC of its own: this one lets a salvage trust
    the layouts and statistics when the data-section CRC has failed."""
    canon = {n: {k: v for k, v in m.items() if k != "metadata_crc32"} for n, m in md.items()}
    return zlib.crc32(json.dumps(canon, sort_keys=True, separators=(",", ":")).encode())


# ------------------------------------------------------------------ reading

def format_version(path: str) -> str:
    with McapReader(path, verify=False) as r:
        m = r.metadata().get("dpreplay.run")
    if m is None:
        raise FormatError(f"{path}: an MCAP file, but not a dpreplay Run (no dpreplay.run metadata)")
    return m.get("format_version", "1")


def _decode_events(msgs) -> pd.DataFrame:
    rows = {"t": [], "stream": [], "kind": [], "detail": []}
    for _, p in msgs:
        t = struct.unpack_from("<q", p, 0)[0]
        pos, vals = 8, []
        for _ in range(3):
            n = struct.unpack_from("<I", p, pos)[0]
            vals.append(p[pos + 4:pos + 4 + n].decode())
            pos += 4 + n
        rows["t"].append(t / 1e9)
        for k, v in zip(("stream", "kind", "detail"), vals):
            rows[k].append(v)
    return pd.DataFrame({"t": np.asarray(rows["t"], float), "stream": rows["stream"], "kind": rows["kind"],
                         "detail": rows["detail"]})


def load_run(path: str, raw: bool = True, streams=None, columns=None, verify: bool = True, salvage: bool = False) -> Run:
    """Read a Run file. ``streams``: only these streams; ``columns``: only these columns
    (in every stream that has them; ``t`` and the flags of the loaded columns always come).
    ``raw=False`` skips the source bytes; ``raw="packed"`` keeps them as the file holds
    them (``Source.packed``, checked as ``raw=True`` checks them: a Run read to be
    written again, by ``replay``, carries them through without holding them
    unpacked or packing them again). Version-1 files load through their own reader.

    ``verify``: every CRC the file has (summary, data section, chunks,
    attachments) and every source's bytes against their
    sha256; a damaged part raises ``DamagedFile`` naming it. ``salvage``: load what
    verifies instead, leaving out damaged chunks (their samples) and sources, and
    list what was left out in ``meta["salvaged"]``."""
    notes: list[str] = []
    on_damage = notes.append if salvage else None
    try:
        r = McapReader(path, verify=verify)
        if verify:  # 0.5 s per GB: cheap next to decoding, and it covers the metadata records
            try:
                r.verify_data_section()
            except DamagedFile as e:
                if not salvage:
                    r.close()
                    raise
                notes.append(str(e))
        return _load(path, r, raw, streams, columns, verify, on_damage, notes)
    except DamagedFile as e:
        raise type(e)(f"{path}: {e}") from None
    except NoSuchStream:
        raise
    except (struct.error, UnicodeDecodeError, json.JSONDecodeError, KeyError, ValueError, zstandard.ZstdError) as e:
        raise DamagedFile(f"{path}: damaged ({type(e).__name__}: {e})") from None


def _load(path, r, raw, streams, columns, verify, on_damage, notes) -> Run:
    with r:
        md = r.metadata()
        top = md.get("dpreplay.run")
        if top is None:
            raise FormatError(f"{path}: an MCAP file, but not a dpreplay Run (no dpreplay.run metadata)")
        if verify and "metadata_crc32" in top and str(metadata_crc(md)) != top["metadata_crc32"]:
            raise DamagedFile("the metadata records are damaged (their CRC does not match): nothing can be salvaged")
        if top.get("format_version", "1") == "1":
            return load_run_v1(path, raw=raw)
        if top["format_version"] != FORMAT_VERSION:
            raise FormatError(f"{path}: Run format version {top['format_version']}; this dpreplay reads versions 1 and "
                              f"{FORMAT_VERSION} (upgrade dpreplay)")
        meta = json.loads(top["json"])
        meta.pop("parser_totals", None)
        topics = r.topics()
        want_cols = set(columns) if columns else None
        out_s, out_f = {}, {}
        for key, m in md.items():
            if not key.startswith("dpreplay.stream."):
                continue
            name = key[len("dpreplay.stream."):]
            if streams is not None and name not in streams:
                continue
            layout = [tuple(x) for x in json.loads(m["layout"])]
            keep = [x for x in layout if x[1] == "t" or want_cols is None
                    or (x[1][4:] if x[1].startswith("why:") else x[1]) in want_cols]
            cid = topics[m["topic"]].id
            lt, cols = r.fixed_columns(cid, payload_dtype(layout), [f for f, _, _ in keep], verify, on_damage)
            df = pd.DataFrame({"t": seconds(cols["t_ns"])} | {c: cols[f] for f, c, _ in keep[1:] if not c.startswith("why:")},
                              copy=False)
            why = {c[4:]: cols[f] for f, c, _ in keep if c.startswith("why:")}
            fl = pd.DataFrame(why, index=df.index, copy=False) if why else pd.DataFrame(index=df.index)
            out_s[name], out_f[name] = df, fl
        if streams is not None:
            missing = [s for s in streams if s not in out_s]
            if missing:
                raise NoSuchStream(f"{path}: no stream {', '.join(missing)} (streams: "
                               f"{', '.join(k[16:] for k in md if k.startswith('dpreplay.stream.'))})")
        events = _decode_events(r.messages(topics["/events"].id, verify, on_damage)) if "/events" in topics else None
        rej_bytes = _attachment(r, "rejections.parquet", verify, notes if on_damage else None)
        rejections = pq.read_table(io.BytesIO(rej_bytes)).to_pandas() if rej_bytes is not None else None
        sources = []
        for sid in meta.get("source_order", []):
            m = md[f"dpreplay.source.{sid}"]
            data, blob = b"", b""
            if raw:
                got = _source_bytes(r, sid, m, verify)
                if isinstance(got, DamagedFile):
                    if on_damage is None:
                        raise got
                    notes.append(f"{got}: the source's raw bytes are left out")
                else:
                    data, blob = (b"", got[1]) if raw == "packed" else (got[0], b"")  # one of the two is kept
            sources.append(Source(sid, m["path"], m["kind"], m["sha256"], int(m["size"]), json.loads(m["stats"]), data,
                                  blob))
    if rejections is None:
        rejections = pd.DataFrame({"source": [], "position": [], "reason": [], "detail": []})
    meta.pop("salvaged", None)  # a Run made from a salvaged one says so in "salvaged_from", not here
    if notes:
        meta["salvaged"] = notes
    run = Run(out_s, out_f, rejections, tuple(sources), meta)
    if events is not None:
        run = Run(out_s, out_f, rejections, tuple(sources), meta, events)
    return run


def _attachment(r: McapReader, name: str, verify: bool, notes: list | None) -> bytes | None:
    try:
        return r.attachment(name, verify)
    except DamagedFile as e:
        if notes is None:
            raise
        notes.append(f"{e}: left out")
        return None


def _source_bytes(r: McapReader, sid: str, m: dict, verify: bool):
    """(a source's raw bytes, the zstd frame they were read from), checked against
    their size and sha256 (a ``DamagedFile`` returned, not raised)."""
    try:
        blob = r.attachment(m["raw"], verify)
    except DamagedFile as e:
        return e
    if blob is None:
        return DamagedFile(f"the raw bytes of source {sid} ({m['raw']}) are missing")
    try:
        data = zstandard.ZstdDecompressor().decompress(blob, max_output_size=int(m["size"]))
    except zstandard.ZstdError as e:
        return DamagedFile(f"the raw bytes of source {sid} do not decompress ({e})")
    if verify and (len(data) != int(m["size"]) or hashlib.sha256(data).hexdigest() != m["sha256"]):
        return DamagedFile(f"the raw bytes of source {sid} ({m['path']}) do not match their recorded size and sha256")
    return data, blob


def summary(path: str) -> dict:
    """What a Run holds, from its metadata alone (nothing decoded): meta, streams, its channels' topics."""
    with McapReader(path, verify=False) as r:
        md, topics = r.metadata(), sorted(r.topics())
    top = md.get("dpreplay.run")
    if top is None:
        raise FormatError(f"{path}: not a dpreplay Run")
    return {"format_version": top.get("format_version", "1"), "meta": json.loads(top["json"]), "topics": topics,
            "streams": {k[16:]: {"rows": int(v["rows"]), "layout": json.loads(v["layout"]), "clock": json.loads(v["clock"]),
                                 "stats": json.loads(v["stats"]) if "stats" in v else None}
                        for k, v in md.items() if k.startswith("dpreplay.stream.")}}


def recorded_stats(path: str) -> dict | None:
    """Each stream's figures as the Run file records them (``stream_stats``), from
    its metadata alone; None when a stream lacks them (an older file) or the
    summary cannot be read (loading the Run then says what is wrong)."""
    try:
        st = summary(path)["streams"]
    except Exception:  # noqa: BLE001 - the loader names what is wrong with the file
        return None
    return {n: v["stats"] for n, v in st.items()} if all(v.get("stats") for v in st.values()) else None


def topic_fields(path: str) -> tuple[dict, str | None]:
    """Each topic of a Run file with its message fields (from the metadata, nothing
    decoded; /vehicle/pose and /events by their channels) and the Run's navigation
    stream (the one the estimators ran on)."""
    s = summary(path)
    out = {t: set() for t in s["topics"]}
    for name, st in s["streams"].items():
        if f"/{name}" in out:
            out[f"/{name}"] = {f for f, _, _ in st["layout"]}
    return out, navigation_stream({n: st["rows"] for n, st in s["streams"].items()})
