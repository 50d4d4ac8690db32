import json
import os

import pandas as pd
from mcap.reader import make_reader

from conftest import FIG41, REAL_DVL, read
from dpreplay.config import RigConfig
from dpreplay.ingest import ingest_files
from dpreplay.io.mcapio import load_run, save_run
from dpreplay.parsers.spec import builtin_spec
from dpreplay.parsers.togsnav import TogsnavOptions, parse_togsnav


def _run():
    return ingest_files([FIG41, os.path.join(REAL_DVL, "adcp_auv_51.pd0")], RigConfig(latitude_deg=58.5))


def assert_runs_equal(a, b):
    assert set(a.streams) == set(b.streams)
    for k in a.streams:
        pd.testing.assert_frame_equal(a.streams[k], b.streams[k])
        pd.testing.assert_frame_equal(a.flags[k], b.flags[k], check_index_type=False)
    pd.testing.assert_frame_equal(a.rejections.reset_index(drop=True), b.rejections.reset_index(drop=True), check_dtype=False)
    assert [(s.id, s.sha256, s.raw, s.stats) for s in a.sources] == [(s.id, s.sha256, s.raw, s.stats) for s in b.sources]
    assert a.meta == b.meta


def test_load_save_load_is_exact(tmp_path):
    run = _run()
    p1, p2 = tmp_path / "a.mcap", tmp_path / "b.mcap"
    save_run(run, str(p1))
    r1 = load_run(str(p1))
    save_run(r1, str(p2))
    r2 = load_run(str(p2))
    assert_runs_equal(r1, r2)
    for k in run.streams:
        pd.testing.assert_frame_equal(run.streams[k], r1.streams[k])
    assert not [f for f in os.listdir(tmp_path) if ".tmp-" in f]


def test_channels_schemas_and_raw_reparse(tmp_path):
    run = _run()
    p = tmp_path / "a.mcap"
    save_run(run, str(p))
    with open(p, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert {"/togsnav/attitude", "/togsnav/dvl_bt", "/pd0/dvl_bt", "/raw/s1", "/raw/s2"} <= set(topics)
        for c in topics.values():
            sch = summary.schemas[c.schema_id]
            assert sch.encoding == "jsonschema" and c.message_encoding == "json"
            json.loads(sch.data)
        counts = summary.statistics.channel_message_counts
        assert counts[topics["/togsnav/attitude"].id] == 5 and counts[topics["/pd0/dvl_bt"].id] == 51
        msgs = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/togsnav/dvl_bt"])]
        assert msgs[0]["u_bt"] is None and msgs[0]["why_u_bt"] == 2  # NaN is null, the reason rides along
    r = load_run(str(p))
    assert r.sources[0].raw == read(FIG41) and r.sources[1].raw == read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))
    again = parse_togsnav(r.sources[0].raw, [builtin_spec("ikm1-fig41")], "x", TogsnavOptions(latitude_deg=58.5))
    pd.testing.assert_frame_equal(again.table.drop(columns=["line"]), r.streams["togsnav"])


def test_interrupted_write_leaves_no_file(tmp_path, monkeypatch):
    run = _run()
    p = tmp_path / "a.mcap"
    import dpreplay.io.mcapio as m

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(m, "_parquet_bytes", boom)
    try:
        save_run(run, str(p))
    except RuntimeError:
        pass
    assert os.listdir(tmp_path) == []
