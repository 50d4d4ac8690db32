"""Run <-> MCAP file (Foxglove-readable), written atomically.

Layout of a Run file:

- one JSON-schema channel per stream and sensor group, ``/<stream>/<group>``, one
  message per sample (NaN as null, the Invalid code as ``why_<signal>``);
- ``/raw/<source id>``: the raw source bytes in blocks, latin-1 text for line
  formats (a lossless byte <-> code point map) or base64 for PD0, so a Run can be
  re-parsed from itself;
- ``/events``: state-machine and parser events;
- metadata ``dpreplay.run`` (rig, latitude, start time, streams, parser totals)
  and ``dpreplay.source.<id>`` (path, sha256, size, parser statistics);
- attachments ``streams/<name>.parquet`` (signals + flags) and
  ``rejections.parquet``: loading reads these, so load -> save -> load is exact.

Sample messages are written through ``_BulkWriter``, which builds chunk records
with numpy instead of one Python call per message (6 us each in mcap 1.6).
"""

from __future__ import annotations

import base64
import io
import json
import os
import zlib
from contextlib import contextmanager

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import lz4.frame
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex
from mcap.writer import CompressionType, Writer

from dpreplay.io.jsonlines import encode_rows, message_records
from dpreplay.run import Run, Source
from dpreplay.signals import group_of, signal

FORMAT_VERSION = "1"
RAW_BLOCK = 1 << 16
CHUNK_TARGET = 4 << 20
_HDR = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"), ("pt", "<u8")])
_IDX = np.dtype([("t", "<u8"), ("o", "<u8")])


class _BulkWriter(Writer):
    """mcap.Writer plus ``add_messages`` for many messages of one channel at once.

    It uses the Writer's private state (mcap 1.x) to append ready-made chunks and
    their message indexes; everything else (schemas, channels, attachments,
    metadata, summary) goes through the public API."""

    def add_messages(self, channel_id: int, log_time: np.ndarray, payload: bytes, bounds: np.ndarray) -> None:
        n = len(log_time)
        if n == 0:
            return
        self._Writer__finalize_chunk()
        lens = np.diff(bounds).astype(np.int64)
        rec = lens + _HDR.itemsize
        csum = np.cumsum(rec)
        a = 0
        while a < n:
            base = csum[a - 1] if a else 0
            b = int(np.searchsorted(csum, base + CHUNK_TARGET, side="right"))
            b = max(b, a + 1)
            self._write_chunk(channel_id, log_time[a:b], payload, bounds[a : b + 1])
            a = b
        st = self._Writer__statistics
        st.channel_message_counts[channel_id] += n
        lo, hi = int(log_time.min()), int(log_time.max())
        st.message_start_time = lo if st.message_count == 0 else min(lo, st.message_start_time)
        st.message_end_time = max(hi, st.message_end_time)
        st.message_count += n

    def _write_chunk(self, cid, lt, payload, bounds):
        m = len(lt)
        recs, starts = message_records(np.frombuffer(payload, dtype=np.uint8), bounds, lt.astype(np.uint64), int(cid))
        chunk_data = recs.tobytes()
        compressed = lz4.frame.compress(chunk_data)  # 5x faster than zstd; Foxglove reads both
        chunk = Chunk(
            compression="lz4",
            data=compressed,
            message_start_time=int(lt.min()),
            message_end_time=int(lt.max()),
            uncompressed_crc=zlib.crc32(chunk_data),
            uncompressed_size=len(chunk_data),
        )
        rb = self._Writer__record_builder
        stream = self._Writer__stream
        self._Writer__flush()
        chunk_start = stream.tell()
        chunk.write(rb)
        chunk_len = rb.count
        self._Writer__flush()
        idx = np.empty(m, dtype=_IDX)
        idx["t"] = lt
        idx["o"] = starts
        body = idx.tobytes()
        msg_index = bytes([0x07]) + (2 + 4 + len(body)).to_bytes(8, "little") + int(cid).to_bytes(2, "little") + len(body).to_bytes(4, "little") + body
        mi_start = stream.tell()
        stream.write(msg_index)
        self._Writer__chunk_indices.append(
            ChunkIndex(
                message_start_time=chunk.message_start_time,
                message_end_time=chunk.message_end_time,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_len,
                message_index_offsets={int(cid): mi_start},
                message_index_length=len(msg_index),
                compression="lz4",
                compressed_size=len(compressed),
                uncompressed_size=len(chunk_data),
            )
        )
        self._Writer__statistics.chunk_count += 1


@contextmanager
def atomic_output(path: str):
    """Write to a temporary file next to ``path`` and rename it into place."""
    d = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(d, f".{os.path.basename(path)}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _json_schema(title: str, columns: list[str], why: list[str]) -> bytes:
    props = {"t": {"type": "number", "description": "s from the Run's start"}}
    for c in columns:
        s = signal(c)
        if s.dtype == "bool":
            typ = "boolean"
        elif s.dtype.startswith("int"):
            typ = ["integer", "null"]
        else:
            typ = ["number", "null"]
        props[c] = {"type": typ, "description": f"{s.description} [{s.unit}, {s.frame}]"}
    for c in why:
        props[f"why_{c}"] = {"type": "integer", "description": "dpreplay.signals.Invalid code (0 = valid)"}
    return json.dumps({"title": title, "type": "object", "properties": props}).encode()


def _parquet_bytes(df: pd.DataFrame) -> bytes:
    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), buf, compression="zstd")
    return buf.getvalue()


def _read_parquet(data: bytes) -> pd.DataFrame:
    return pq.read_table(io.BytesIO(data)).to_pandas()


def _log_times(t: np.ndarray, t0_ns: int) -> np.ndarray:
    tt = np.where(np.isfinite(t), t, 0.0)
    return (t0_ns + np.round(np.maximum(tt, 0.0) * 1e9)).astype(np.uint64)


def _start_ns(run: Run) -> int:
    s = run.meta.get("start_time_utc")
    return int(pd.Timestamp(s).value) if s else 0


def _group_payload(df: pd.DataFrame, flags: pd.DataFrame, cols: list[str]) -> tuple[bytes, np.ndarray, list[str]]:
    """JSON messages of one sensor group, concatenated, and their bounds."""
    why = [c for c in cols if c in flags.columns]
    part = df[["t"] + cols].copy()
    for c in why:
        part[f"why_{c}"] = flags[c].to_numpy()
    payload, bounds = encode_rows(part)
    return payload, bounds, why


def save_run(run: Run, path: str) -> None:
    with atomic_output(path) as fh:
        w = _BulkWriter(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="dpreplay")
        t0 = _start_ns(run)
        meta = dict(run.meta)
        meta["format_version"] = FORMAT_VERSION
        meta["parser_totals"] = run.parser_totals()
        meta["streams"] = {n: {"rows": len(df), "columns": [c for c in df.columns if c != "t"]} for n, df in run.streams.items()}
        w.add_metadata("dpreplay.run", {"format_version": FORMAT_VERSION, "json": json.dumps(meta, default=str)})
        for s in run.sources:
            w.add_metadata(
                f"dpreplay.source.{s.id}",
                {"path": s.path, "kind": s.kind, "sha256": s.sha256, "size": str(s.size), "stats": json.dumps(s.stats, default=str)},
            )
        for name, df in run.streams.items():
            flags = run.flags.get(name, pd.DataFrame(index=df.index))
            groups: dict[str, list[str]] = {}
            for c in df.columns:
                if c != "t":
                    groups.setdefault(group_of(c), []).append(c)
            lt = _log_times(df["t"].to_numpy(dtype=float), t0)
            for g, cols in groups.items():
                payload, bounds, why = _group_payload(df, flags, cols)
                sid = w.register_schema(f"dpreplay.{g}", "jsonschema", _json_schema(f"{name} {g}", cols, why))
                cid = w.register_channel(f"/{name}/{g}", "json", sid, {"stream": name})
                w.add_messages(cid, lt, payload, bounds)
            table = df.copy()
            for c in flags.columns:
                table[f"flag:{c}"] = flags[c].to_numpy()
            w.add_attachment(0, t0, f"streams/{name}.parquet", "application/vnd.apache.parquet", _parquet_bytes(table))
        _add_pose(w, run, t0)
        w.add_attachment(0, t0, "rejections.parquet", "application/vnd.apache.parquet", _parquet_bytes(run.rejections))
        w.add_attachment(0, t0, "events.parquet", "application/vnd.apache.parquet", _parquet_bytes(run.events))
        raw_schema = w.register_schema(
            "dpreplay.raw",
            "jsonschema",
            json.dumps(
                {
                    "type": "object",
                    "properties": {
                        "source": {"type": "string"},
                        "offset": {"type": "integer", "description": "byte offset in the source file"},
                        "encoding": {"type": "string", "description": "latin-1 (text) or base64 (binary)"},
                        "data": {"type": "string"},
                    },
                }
            ).encode(),
        )
        for s in run.sources:
            cid = w.register_channel(f"/raw/{s.id}", "json", raw_schema, {"path": s.path})
            enc = "base64" if s.kind == "pd0" else "latin-1"
            for k, off in enumerate(range(0, len(s.raw), RAW_BLOCK)):
                block = s.raw[off : off + RAW_BLOCK]
                text = base64.b64encode(block).decode() if enc == "base64" else block.decode("latin-1")
                msg = json.dumps({"source": s.id, "offset": off, "encoding": enc, "data": text}).encode()
                w.add_message(cid, t0 + k, msg, t0 + k)
        ev_schema = w.register_schema(
            "dpreplay.event", "jsonschema", json.dumps({"type": "object", "properties": {"t": {"type": "number"}, "stream": {"type": "string"}, "kind": {"type": "string"}, "detail": {"type": "string"}}}).encode()
        )
        ecid = w.register_channel("/events", "json", ev_schema)
        for row in run.events.itertuples(index=False):
            tt = int(_log_times(np.array([row.t], dtype=float), t0)[0])
            w.add_message(ecid, tt, json.dumps({"t": float(row.t), "stream": str(row.stream), "kind": str(row.kind), "detail": str(row.detail)}).encode(), tt)
        w.finish()


_POSE_SCHEMA = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}},
            "orientation": {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}}},
    },
}


def _add_pose(w, run: Run, t0: int) -> None:
    """/vehicle/pose as foxglove.PoseInFrame (frame "ned": x north, y east, z down)
    from the estimates and the AHRS attitude, so Foxglove's 3D panel shows the vehicle."""
    est, nav = run.streams.get("estimates"), run.streams.get(run.primary) if run.primary else None
    if est is None or nav is None or len(est) != len(nav) or len(est) == 0:
        return
    from dpreplay.export.rerun import quaternion_xyzw

    pos = est[["N_hat", "E_hat", "D_hat"]].to_numpy(float)
    att = [np.nan_to_num(nav[c].to_numpy(float)) if c in nav else np.zeros(len(nav)) for c in ("phi", "theta", "psi")]
    q = quaternion_xyzw(*att)
    lt = _log_times(est["t"].to_numpy(float), t0)
    ok = np.isfinite(pos).all(axis=1)
    parts = [b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"ned","pose":{"position":{"x":%.4f,"y":%.4f,"z":%.4f},'
             b'"orientation":{"x":%.6f,"y":%.6f,"z":%.6f,"w":%.6f}}}'
             % (int(t) // 1_000_000_000, int(t) % 1_000_000_000, *p, *qq) for t, p, qq in zip(lt[ok], pos[ok], q[ok])]
    if not parts:
        return
    bounds = np.cumsum([0] + [len(x) for x in parts]).astype(np.int64)
    sid = w.register_schema("foxglove.PoseInFrame", "jsonschema", json.dumps(_POSE_SCHEMA).encode())
    cid = w.register_channel("/vehicle/pose", "json", sid, {"frame": "ned"})
    w.add_messages(cid, lt[ok], b"".join(parts), bounds)


def load_run(path: str, raw: bool = True) -> Run:
    """Read a Run written by ``save_run`` (attachments for tables, raw channel for sources)."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        meta, srcs = {}, {}
        for m in reader.iter_metadata():
            if m.name == "dpreplay.run":
                meta = json.loads(m.metadata["json"])
            elif m.name.startswith("dpreplay.source."):
                sid = m.name[len("dpreplay.source.") :]
                srcs[sid] = m.metadata
        if not meta:
            raise ValueError(f"{path}: not a dpreplay Run (no dpreplay.run metadata)")
        streams, flags = {}, {}
        rejections = events = None
        for a in reader.iter_attachments():
            if a.name.startswith("streams/"):
                name = a.name[len("streams/") : -len(".parquet")]
                df = _read_parquet(a.data)
                fcols = [c for c in df.columns if c.startswith("flag:")]
                flags[name] = df[fcols].rename(columns=lambda c: c[5:])
                streams[name] = df.drop(columns=fcols)
            elif a.name == "rejections.parquet":
                rejections = _read_parquet(a.data)
            elif a.name == "events.parquet":
                events = _read_parquet(a.data)
        blocks: dict[str, list] = {sid: [] for sid in srcs}
        if raw and srcs:
            for _, ch, msg in reader.iter_messages(topics=[f"/raw/{sid}" for sid in srcs]):
                d = json.loads(msg.data)
                data = base64.b64decode(d["data"]) if d["encoding"] == "base64" else d["data"].encode("latin-1")
                blocks[d["source"]].append((d["offset"], data))
    order = [s for s in meta.get("source_order", srcs)]
    sources = []
    for sid in order:
        m = srcs[sid]
        data = b"".join(b for _, b in sorted(blocks.get(sid, [])))
        sources.append(Source(sid, m["path"], m["kind"], m["sha256"], int(m["size"]), json.loads(m["stats"]), data))
    for k in ("format_version", "parser_totals", "streams"):
        meta.pop(k, None)
    run = Run(streams, flags, rejections, tuple(sources), meta)
    if events is not None:
        run = Run(streams, flags, rejections, tuple(sources), meta, events)
    return run
