"""An MCAP writer and reader for fixed-layout messages, vectorised with numpy.

The writer owns its whole state (offsets, indexes, statistics, CRCs) and writes
MCAP as the specification lays it out: magic, Header, the data section (each
channel's Schema and Channel records before its first message, chunks holding
one channel each, their MessageIndex records, attachments, metadata), DataEnd
with the data-section CRC, the summary section (schemas, channels, statistics,
chunk, attachment and metadata indexes), summary offsets, the Footer with the
summary CRC, magic. Small records are built with the ``mcap`` package's public
record classes; a chunk of fixed-size messages is one numpy structured array
(the Message records and their payloads, packed), so encoding and decoding a
channel is a ``tobytes`` / ``frombuffer`` over whole columns.

Reading gets the summary from the end of the file and decodes only the chunks of
the channels asked for; CRCs are checked (chunk, data section, summary,
attachments) and a mismatch raises ``DamagedFile`` naming the part."""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from io import BytesIO

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (AttachmentIndex, Channel, ChunkIndex, DataEnd, Header, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)

MAGIC = b"\x89MCAP0\r\n"
CHUNK_BYTES = 4 << 20
ZSTD_LEVEL = 3  # a replayed 10-hour Run: level 1 is 3% bigger and no faster (the write, not zstd, sets the pace)
#: the Message record header before each payload: opcode, record length, channel, sequence, log and publish time
MESSAGE_HEADER = [("_op", "u1"), ("_len", "<u8"), ("_ch", "<u2"), ("_seq", "<u4"), ("_lt", "<u8"), ("_pt", "<u8")]
MESSAGE_HEADER_BYTES = 31


class DamagedFile(Exception):
    """A CRC or a record of the file does not check out."""


class NotMcap(DamagedFile):
    """The file is not MCAP at all (the user gave the wrong file)."""


def _unpack(fmt: str, buf, pos: int) -> tuple:
    """struct.unpack_from for the reader: a length or offset that points past the end
    of the file (or of a chunk) is a damaged file, not a struct.error."""
    try:
        return struct.unpack_from(fmt, buf, pos)
    except (struct.error, OverflowError):  # OverflowError: an offset beyond any C size (a flipped high bit)
        raise DamagedFile(f"a record at byte {pos} runs past the end of its section (a damaged offset or "
                          "length)") from None


def record_dtype(payload: np.dtype) -> np.dtype:
    """Packed Message record + payload of one fixed-size message."""
    return np.dtype(MESSAGE_HEADER + [(n, payload.fields[n][0]) for n in payload.names])


def _compress(kind: str, data: bytes) -> bytes:
    if kind == "lz4":
        return lz4.frame.compress(data)
    if kind == "zstd":
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(data)
    return data


def _decompress(kind: str, data: bytes, size: int) -> bytes:
    if kind == "lz4":
        return lz4.frame.decompress(data)
    if kind == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if kind == "":
        return data
    raise DamagedFile(f"unknown chunk compression {kind!r}")


def _record(rec) -> bytes:
    b = RecordBuilder()
    rec.write(b)
    return b.end()


class McapWriter:
    """Write an MCAP file to a binary file object (see the module docstring)."""

    def __init__(self, fh, profile: str = "", library: str = "dpreplay", compression: str = "lz4"):
        self.fh = fh
        self.pos = 0
        self.crc = 0
        self.compression = compression
        self.schemas: list = []
        self.channels: list = []
        self.chunk_indexes: list = []
        self.attachment_indexes: list = []
        self.metadata_indexes: list = []
        self.counts: dict = {}
        self.t_min = None
        self.t_max = None
        self.n_messages = 0
        self._write(MAGIC)
        self._write(_record(Header(profile=profile, library=library)))

    def _write(self, data) -> int:
        at = self.pos
        self.fh.write(data)
        self.crc = zlib.crc32(data, self.crc)
        self.pos += len(data)
        return at

    # ------------------------------------------------------------- records
    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self.schemas) + 1
        s = Schema(id=sid, data=data, encoding=encoding, name=name)
        self.schemas.append(s)
        self._write(_record(s))
        return sid

    def add_channel(self, topic: str, schema_id: int, message_encoding: str, metadata: dict | None = None) -> int:
        cid = len(self.channels) + 1
        c = Channel(id=cid, topic=topic, message_encoding=message_encoding, metadata=dict(metadata or {}),
                    schema_id=schema_id)
        self.channels.append(c)
        self.counts[cid] = 0
        self._write(_record(c))
        return cid

    def add_metadata(self, name: str, metadata: dict) -> None:
        data = _record(Metadata(name=name, metadata={k: str(v) for k, v in metadata.items()}))
        at = self._write(data)
        self.metadata_indexes.append(MetadataIndex(offset=at, length=len(data), name=name))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int = 0) -> None:
        """One Attachment record with its CRC (the data written once, not copied through a builder)."""
        head = struct.pack("<QQ", log_time, log_time) + struct.pack("<I", len(name.encode())) + name.encode() + \
            struct.pack("<I", len(media_type.encode())) + media_type.encode() + struct.pack("<Q", len(data))
        crc = zlib.crc32(data, zlib.crc32(head))
        length = len(head) + len(data) + 4
        at = self._write(struct.pack("<BQ", Opcode.ATTACHMENT, length))
        self._write(head)
        self._write(data)
        self._write(struct.pack("<I", crc))
        self.attachment_indexes.append(AttachmentIndex(offset=at, length=9 + length, log_time=log_time,
                                                       create_time=log_time, data_size=len(data), name=name,
                                                       media_type=media_type))

    # ------------------------------------------------------------ messages
    def _chunk(self, cid: int, records: bytes, log_times: np.ndarray, offsets: np.ndarray, compressed: bytes,
               crc: int | None = None) -> None:
        t0, t1 = int(log_times.min()), int(log_times.max())
        crc = zlib.crc32(records) if crc is None else crc
        comp = self.compression
        body = struct.pack("<QQQI", t0, t1, len(records), crc) + struct.pack("<I", len(comp)) + comp.encode() + \
            struct.pack("<Q", len(compressed))
        length = len(body) + len(compressed)
        start = self._write(struct.pack("<BQ", Opcode.CHUNK, length))
        self._write(body)
        self._write(compressed)
        chunk_len = self.pos - start
        idx = np.empty(len(log_times), dtype=[("t", "<u8"), ("o", "<u8")])
        idx["t"], idx["o"] = log_times, offsets
        ib = idx.tobytes()
        mi_start = self._write(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(ib), cid, len(ib)) + ib)
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=start, chunk_length=chunk_len,
            message_index_offsets={cid: mi_start}, message_index_length=self.pos - mi_start, compression=comp,
            compressed_size=len(compressed), uncompressed_size=len(records)))
        self._count(cid, log_times)

    def _count(self, cid, log_times):
        n = len(log_times)
        self.counts[cid] += n
        self.n_messages += n
        lo, hi = int(log_times.min()), int(log_times.max())
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)

    def add_fixed_messages(self, cid: int, log_time: np.ndarray, payload: np.dtype, columns: dict, pool=None) -> None:
        """Messages of one channel whose payloads are rows of the packed struct ``payload``,
        field ``f`` taken from ``columns[f]`` (whole arrays): chunks of about CHUNK_BYTES,
        compressed two at a time."""
        n = len(log_time)
        if n == 0:
            return
        rd = record_dtype(payload)
        size = rd.itemsize
        per = max(1, CHUNK_BYTES // size)

        def build(a):
            b = min(n, a + per)
            rec = np.empty(b - a, dtype=rd)
            rec["_op"] = Opcode.MESSAGE
            rec["_len"] = size - 9
            rec["_ch"] = cid
            rec["_seq"] = np.arange(a, b, dtype=np.uint32)
            rec["_lt"] = log_time[a:b]
            rec["_pt"] = log_time[a:b]
            for name in payload.names:
                rec[name] = columns[name][a:b]
            data = rec.tobytes()  # CRC and compression in the worker thread (both release the GIL)
            return data, _compress(self.compression, data), log_time[a:b], np.arange(b - a, dtype=np.uint64) * size, \
                zlib.crc32(data)

        own = pool is None
        pool = pool or ThreadPoolExecutor(max_workers=2)
        try:
            for recs, comp, lt, off, crc in pool.map(build, range(0, n, per)):
                self._chunk(cid, recs, np.asarray(lt, np.uint64), off, comp, crc)
        finally:
            if own:
                pool.shutdown()

    def add_messages(self, cid: int, log_time: np.ndarray, payloads: list) -> None:
        """Messages of variable size (events): one chunk, records built one by one."""
        if not len(payloads):
            return
        buf = BytesIO()
        offsets = np.empty(len(payloads), np.uint64)
        for k, (t, p) in enumerate(zip(log_time, payloads)):
            offsets[k] = buf.tell()
            buf.write(struct.pack("<BQHIQQ", Opcode.MESSAGE, 22 + len(p), cid, k, int(t), int(t)))
            buf.write(p)
        recs = buf.getvalue()
        self._chunk(cid, recs, np.asarray(log_time, np.uint64), offsets, _compress(self.compression, recs))

    # -------------------------------------------------------------- finish
    def finish(self) -> None:
        self._write(_record(DataEnd(data_section_crc=self.crc)))
        summary_start = self.pos
        self.crc = 0  # from here: the summary CRC
        groups = []

        def group(opcode, records):
            if not records:
                return
            at = self.pos
            for r in records:
                self._write(_record(r))
            groups.append(SummaryOffset(group_opcode=opcode, group_start=at, group_length=self.pos - at))

        group(Opcode.SCHEMA, self.schemas)
        group(Opcode.CHANNEL, self.channels)
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=len(self.attachment_indexes), channel_count=len(self.channels),
            channel_message_counts=dict(self.counts), chunk_count=len(self.chunk_indexes),
            message_count=self.n_messages, message_end_time=self.t_max or 0, message_start_time=self.t_min or 0,
            metadata_count=len(self.metadata_indexes), schema_count=len(self.schemas))])
        group(Opcode.CHUNK_INDEX, self.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self.attachment_indexes)
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        offsets_start = self.pos
        for g in groups:
            self._write(_record(g))
        head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offsets_start)
        self._write(head)
        crc = self.crc
        self.fh.write(struct.pack("<I", crc) + MAGIC)
        self.pos += 4 + len(MAGIC)


# ------------------------------------------------------------------ reading

@dataclass
class McapSummary:
    schemas: dict = field(default_factory=dict)  # id -> Schema
    channels: dict = field(default_factory=dict)  # id -> Channel
    chunks: list = field(default_factory=list)  # ChunkIndex
    attachments: list = field(default_factory=list)  # AttachmentIndex
    metadata: list = field(default_factory=list)  # MetadataIndex
    statistics: object = None
    data_end: int = 0  # offset of the DataEnd record


READ_PIECE = 1 << 26  # bytes read at a time where a whole section is read (the data section's CRC)


class McapReader:
    """Random access to an MCAP file written by ``McapWriter`` (or any MCAP file
    with a summary section). ``verify``: the summary CRC on opening, chunk and
    attachment CRCs as they are read; ``full``: the data-section CRC too (reads
    the whole file once)."""

    def __init__(self, path: str, verify: bool = True, full: bool = False):
        self.path = path
        self.f = open(path, "rb")
        size = os.fstat(self.f.fileno()).st_size
        head = self.f.read(len(MAGIC))
        if head != MAGIC:
            self.f.close()
            raise NotMcap("not an MCAP file (no MCAP magic at the start)")
        if size < 2 * len(MAGIC) + 29:
            self.f.close()
            raise DamagedFile("too short to be a whole MCAP file (truncated)")
        self.mm = mmap.mmap(self.f.fileno(), 0, access=mmap.ACCESS_READ)
        mm = self.mm
        if mm[-8:] != MAGIC:
            raise DamagedFile("no MCAP magic at the end (truncated)")
        foot = size - 8 - 29
        op, length, s_start, o_start, crc = _unpack("<BQQQI", mm, foot)
        if op != Opcode.FOOTER or length != 20 or not (0 < s_start <= o_start <= foot):
            raise DamagedFile("the footer is damaged")
        if verify and zlib.crc32(mm[s_start:foot + 25]) != crc:
            raise DamagedFile("summary section CRC mismatch")
        self.summary = self._summary(s_start, o_start)
        if full:
            self.verify_data_section()

    def close(self):
        self.mm.close()
        self.f.close()

    def _read(self, a: int, b: int) -> bytes:
        """Bytes a .. b - 1 of the file, copied out; their pages are then dropped from
        this process's mapping (the page cache keeps them), so reading a Run costs
        what is decoded from it, not its file size as well."""
        b = min(b, len(self.mm))  # a damaged length reads to the end, as a slice does
        a = min(a, b)
        data = self.mm[a:b]
        lo = a - a % mmap.PAGESIZE
        if b > lo and hasattr(self.mm, "madvise"):
            self.mm.madvise(mmap.MADV_DONTNEED, lo, b - lo)
        return data

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _records(self, a: int, b: int):
        pos = a
        while pos < b:
            op, length = _unpack("<BQ", self.mm, pos)
            yield op, pos, self.mm[pos + 9:pos + 9 + length]
            pos += 9 + length

    def _summary(self, a: int, b: int) -> McapSummary:
        s = McapSummary()
        readers = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.CHUNK_INDEX: ChunkIndex,
                   Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.METADATA_INDEX: MetadataIndex,
                   Opcode.STATISTICS: Statistics}
        try:
            for op, _, body in self._records(a, b):
                cls = readers.get(op)
                if cls is None:
                    continue
                rec = cls.read(ReadDataStream(BytesIO(body)))
                if op == Opcode.SCHEMA:
                    s.schemas[rec.id] = rec
                elif op == Opcode.CHANNEL:
                    s.channels[rec.id] = rec
                elif op == Opcode.CHUNK_INDEX:
                    s.chunks.append(rec)
                elif op == Opcode.ATTACHMENT_INDEX:
                    s.attachments.append(rec)
                elif op == Opcode.METADATA_INDEX:
                    s.metadata.append(rec)
                else:
                    s.statistics = rec
        except Exception as e:  # noqa: BLE001 - any parse error is a damaged summary
            raise DamagedFile(f"the summary section does not parse ({e})") from None
        s.data_end = a - 13  # DataEnd: opcode, length 4, crc
        return s

    def verify_data_section(self) -> None:
        de = self.summary.data_end
        op, length, crc = _unpack("<BQI", self.mm, de)
        if op != Opcode.DATA_END or length != 4:
            raise DamagedFile("no DataEnd record before the summary")
        got = 0
        for a in range(0, de, READ_PIECE):
            got = zlib.crc32(self._read(a, min(a + READ_PIECE, de)), got)
        if crc and got != crc:
            raise DamagedFile("data section CRC mismatch (the file was damaged after it was written)")

    def topics(self) -> dict:
        return {c.topic: c for c in self.summary.channels.values()}

    def metadata(self) -> dict:
        out = {}
        for m in self.summary.metadata:
            op, length = _unpack("<BQ", self.mm, m.offset)
            if op != Opcode.METADATA:
                raise DamagedFile(f"metadata {m.name!r}: the index points at no metadata record")
            try:
                rec = Metadata.read(ReadDataStream(BytesIO(self.mm[m.offset + 9:m.offset + 9 + length])))
            except Exception:  # noqa: BLE001 - any parse error is a damaged record
                raise DamagedFile(f"metadata {m.name!r}: the record does not parse") from None
            out[rec.name] = rec.metadata
        return out

    def attachment(self, name: str, verify: bool = True) -> bytes | None:
        for a in self.summary.attachments:
            if a.name == name:
                mm, pos = self.mm, a.offset
                op, length = _unpack("<BQ", mm, pos)
                body = self._read(pos + 9, pos + 9 + length)
                nl = _unpack("<I", body, 16)[0]
                ml = _unpack("<I", body, 20 + nl)[0]
                at = 24 + nl + ml
                dl = _unpack("<Q", body, at)[0]
                data = body[at + 8:at + 8 + dl]
                crc = _unpack("<I", body, at + 8 + dl)[0]
                if verify and crc and zlib.crc32(body[:at + 8 + dl]) != crc:
                    raise DamagedFile(f"attachment {name!r}: CRC mismatch")
                return data
        return None

    def chunk_records(self, cid: int, verify: bool = True, on_damage=None):
        """The decompressed record bytes of every chunk holding channel ``cid``, in
        order. ``on_damage(message)``: called for a damaged chunk, which is then
        skipped (salvage); without it a damaged chunk raises ``DamagedFile``."""
        for ci in sorted(self.summary.chunks, key=lambda c: c.chunk_start_offset):
            if cid not in ci.message_index_offsets:
                continue
            try:
                recs = self._chunk(ci, cid, verify)
            except (DamagedFile, struct.error, UnicodeDecodeError) as e:
                if on_damage is None:
                    raise DamagedFile(str(e)) from None
                on_damage(str(e))
                continue
            yield recs

    def _chunk(self, ci, cid: int, verify: bool):
        pos = ci.chunk_start_offset
        op, length = _unpack("<BQ", self.mm, pos)
        if op != Opcode.CHUNK:
            raise DamagedFile(f"chunk at byte {pos}: not a chunk record")
        t0, t1, usize, ucrc, cl = _unpack("<QQQII", self.mm, pos + 9)
        comp = bytes(self.mm[pos + 41:pos + 41 + cl]).decode()
        dl = _unpack("<Q", self.mm, pos + 41 + cl)[0]
        data = self._read(pos + 49 + cl, pos + 49 + cl + dl)
        try:
            recs = _decompress(comp, data, usize)
        except Exception as e:  # noqa: BLE001
            raise DamagedFile(f"chunk at byte {pos}: does not decompress ({e})") from None
        if verify and ucrc and zlib.crc32(recs) != ucrc:
            raise DamagedFile(f"chunk at byte {pos} (channel {self.summary.channels[cid].topic}): CRC mismatch")
        return recs

    def message_count(self, cid: int) -> int:
        st = self.summary.statistics
        return int(st.channel_message_counts.get(cid, 0)) if st else -1

    def fixed_columns(self, cid: int, payload: np.dtype, names, verify: bool = True,
                      on_damage=None) -> tuple[np.ndarray, dict]:
        """(log times, {field: array}) of a channel of fixed-size messages, only the
        fields in ``names`` decoded (a strided copy out of each decompressed chunk).
        ``on_damage``: see ``chunk_records``; the messages of damaged chunks are left out."""
        rd = record_dtype(payload)
        topic = self.summary.channels[cid].topic
        total = self.message_count(cid)
        lt = np.empty(max(total, 0), np.uint64)
        out = {n: np.empty(max(total, 0), payload.fields[n][0]) for n in names}
        k = 0
        for recs in self.chunk_records(cid, verify, on_damage):
            if len(recs) % rd.itemsize:
                raise DamagedFile(f"channel {topic}: a chunk is not whole records of its schema")
            arr = np.frombuffer(recs, dtype=rd)
            if len(arr) and ((arr["_op"] != Opcode.MESSAGE).any() or (arr["_ch"] != cid).any()):
                raise DamagedFile(f"channel {topic}: a chunk holds records that are not its messages")
            m = len(arr)
            if k + m > len(lt):
                raise DamagedFile(f"channel {topic}: more messages than the summary counts ({total})")
            lt[k:k + m] = arr["_lt"]
            for n in names:
                out[n][k:k + m] = arr[n]
            k += m
        if k != total:
            if on_damage is None:
                raise DamagedFile(f"channel {topic}: {k} messages, the summary counts {total}")
            lt, out = lt[:k], {n: v[:k] for n, v in out.items()}
        return lt, out

    def messages(self, cid: int, verify: bool = True, on_damage=None):
        """(log time, payload bytes) of a channel of variable-size messages."""
        out = []
        for recs in self.chunk_records(cid, verify, on_damage):
            pos = 0
            while pos < len(recs):
                op, length = _unpack("<BQ", recs, pos)
                if op == Opcode.MESSAGE:
                    ch, _, lt, _ = _unpack("<HIQQ", recs, pos + 9)
                    if ch == cid:
                        out.append((lt, bytes(recs[pos + 31:pos + 9 + length])))
                pos += 9 + length
        return out
