"""Reading Run files of format version 1 (dpreplay 0.1: JSON sample channels, the
tables in Parquet attachments). Writing always uses version 2 (``mcapio``);
``dpreplay upgrade`` rewrites a version-1 file as version 2."""

from __future__ import annotations

import base64
import io
import json

import pyarrow.parquet as pq
from mcap.reader import make_reader

from dpreplay.run import Run, Source


def _read_parquet(data: bytes):
    return pq.read_table(io.BytesIO(data)).to_pandas()


def load_run_v1(path: str, raw: bool = True) -> Run:
    """A version-1 Run: the tables from their Parquet attachments, the sources from the raw channel."""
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
