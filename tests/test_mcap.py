"""The Run file, format version 2: conformance (three readers), exactness, selective
loading, Foxglove decodability, version-1 files, damage detection."""

import glob
import os
import struct

import numpy as np
import pandas as pd
import pytest

from conftest import FIG41, REAL_DVL, ROOT, check_run_file, read, read_with_js
from dpreplay.config import RigConfig
from dpreplay.ingest import ingest_files
from dpreplay.io.mcapfile import DamagedFile, McapReader
from dpreplay.io.mcapio import FORMAT_VERSION, format_version, load_run, save_run, schema_text, stream_layout

V1 = os.path.join(ROOT, "tests", "data", "v1-drift-replayed.mcap")


def _run():
    return ingest_files([FIG41, os.path.join(REAL_DVL, "adcp_auv_51.pd0")], RigConfig(latitude_deg=58.5))


def assert_runs_equal(a, b):
    assert set(a.streams) == set(b.streams)
    for k in a.streams:
        pd.testing.assert_frame_equal(a.streams[k], b.streams[k])
        pd.testing.assert_frame_equal(a.flags[k], b.flags[k], check_index_type=False, check_column_type=False)
        assert (np.rint(a.streams[k]["t"] * 1e9) == np.rint(b.streams[k]["t"] * 1e9)).all()
    pd.testing.assert_frame_equal(a.rejections.reset_index(drop=True), b.rejections.reset_index(drop=True), check_dtype=False)
    pd.testing.assert_frame_equal(a.events.reset_index(drop=True), b.events.reset_index(drop=True), check_dtype=False)
    assert [(s.id, s.sha256, s.raw, s.stats) for s in a.sources] == [(s.id, s.sha256, s.raw, s.stats) for s in b.sources]
    assert a.meta == b.meta


def test_load_save_load_is_exact(tmp_path):
    run = _run()
    p1, p2 = tmp_path / "a.mcap", tmp_path / "b.mcap"
    save_run(run, str(p1))
    check_run_file(p1)
    r1 = load_run(str(p1))
    save_run(r1, str(p2))
    r2 = load_run(str(p2))
    assert_runs_equal(r1, r2)
    for k in run.streams:  # and equal to what ingest made, dtypes included
        pd.testing.assert_frame_equal(run.streams[k], r1.streams[k])
        pd.testing.assert_frame_equal(run.flags[k], r1.flags[k], check_index_type=False, check_column_type=False)
    assert read(p1) == read(p2)  # the writer is deterministic
    assert not [f for f in os.listdir(tmp_path) if ".part" in f]


def test_times_are_exact_nanoseconds():
    """The PD0 RTC counts hundredths, the TOGSNAV logger writes centiseconds: every
    t is an exact multiple of the clock's tick (no float32 or Unix-seconds rounding)."""
    run = _run()
    for name, df in run.streams.items():
        tick = run.meta["stream_meta"][name]["clock"]["tick_ns"]
        t_ns = np.rint(df["t"].to_numpy() * 1e9).astype(np.int64)
        assert (t_ns % tick == 0).all(), name
        assert (t_ns / 1e9 == df["t"].to_numpy()).all(), name  # t is the nearest double of an integer ns
    assert run.meta["stream_meta"]["pd0"]["clock"] == {"name": "instrument_rtc", "tick_ns": 10_000_000}
    assert run.streams["pd0"]["t"].iloc[1] == 2.04  # RTC 0.04 s past the two-second interval (was 2.0399999618530273)


def test_channels_schemas_messages_and_raw(tmp_path):
    run = _run()
    p = tmp_path / "a.mcap"
    save_run(run, str(p))
    counts = check_run_file(p)
    assert counts["/togsnav"] == 5 and counts["/pd0"] == 51
    with McapReader(str(p)) as r:
        assert {"/togsnav", "/pd0"} <= set(r.topics())
        assert not [a.name for a in r.summary.attachments if a.name.startswith("streams/")]  # one copy of every value
    js = read_with_js(p)
    first = js["streaming"]["first"]["/togsnav"]
    assert first["t_ns"] == "0" and first["u_bt"] == "NaN" and first["why_u_bt"] == 2  # NaN, and its reason alongside
    assert js["streaming"]["schemaNames"]["/pd0"] == "dpreplay/Pd0"
    r = load_run(str(p))
    assert r.sources[0].raw == read(FIG41) and r.sources[1].raw == read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))
    assert r.sources[0].sha256 == __import__("hashlib").sha256(r.sources[0].raw).hexdigest()


def test_schemas_parse_as_ros1_with_thesis_names():
    """ROS 1 keeps the thesis' capitals (N_hat); a ROS 2 definition would refuse them."""
    run = _run()
    text = schema_text(stream_layout(run.streams["pd0"], run.flags["pd0"]))
    lines = [ln for ln in text.splitlines() if ln]
    assert lines[0].startswith("int64 t_ns")
    types = {ln.split()[1]: ln.split()[0] for ln in lines}
    assert types["n_beams"] == "int8" and types["bottom_lock"] == "bool" and types["ensemble"] == "int64"
    assert all(k.startswith("why_") for k, v in types.items() if v == "int8" and k != "n_beams")


def test_pose_matches_foxglove_pose_in_frame(tmp_path, tmp_path_factory):
    """/vehicle/pose decodes (Foxglove's own ROS 1 deserializer) to exactly the
    fields of foxglove.PoseInFrame, with the estimate's position and a unit quaternion."""
    from conftest import simulated
    from dpreplay.config import replay_settings
    from dpreplay.estimators.params import EstimatorConfig
    from dpreplay.replay import replay

    run, _, _ = simulated(tmp_path_factory, "drift", 0, 60.0)
    out = replay(run, EstimatorConfig(), replay_settings()[1])
    p = tmp_path / "r.mcap"
    save_run(out, str(p))
    js = read_with_js(p)
    pose = js["streaming"]["last"]["/vehicle/pose"]
    assert js["streaming"]["schemaNames"]["/vehicle/pose"] == "foxglove_msgs/PoseInFrame"
    assert set(pose) == {"timestamp", "frame_id", "pose"} and pose["frame_id"] == "ned"
    assert set(pose["timestamp"]) == {"sec", "nsec"}
    assert set(pose["pose"]) == {"position", "orientation"}
    q = pose["pose"]["orientation"]
    assert set(q) == {"x", "y", "z", "w"} and abs(sum(v * v for v in q.values()) - 1) < 1e-9
    est = out.streams["estimates"].iloc[-1]
    assert pose["pose"]["position"]["x"] == pytest.approx(est["N_hat"], abs=0)
    assert pose["pose"]["position"]["z"] == pytest.approx(est["D_hat"], abs=0)


def test_selective_load_decodes_only_what_is_asked(tmp_path):
    run = _run()
    p = tmp_path / "a.mcap"
    save_run(run, str(p))
    r = load_run(str(p), streams=["pd0"], columns=["u_bt", "altitude"], raw=False)
    assert list(r.streams) == ["pd0"]
    assert list(r.streams["pd0"].columns) == ["t", "u_bt", "altitude"]
    assert set(r.flags["pd0"].columns) <= {"u_bt", "altitude"}
    pd.testing.assert_series_equal(r.streams["pd0"]["u_bt"], run.streams["pd0"]["u_bt"])
    assert r.sources[0].raw == b""
    with pytest.raises(KeyError, match="no stream nope"):
        load_run(str(p), streams=["nope"])


def test_a_run_read_packed_carries_its_sources_through_checked(tmp_path):
    """``load_run(raw="packed")`` keeps each source as the file holds it (its zstd
    frame, not the bytes unpacked), and ``save_run`` writes that frame as it is:
    read back, the sources are the original files' bytes and sha256; the check
    still runs (a frame whose bytes do not match their sha256 is refused)."""
    from dpreplay.io.mcapfile import DamagedFile, McapReader

    run = _run()
    p1, p2 = tmp_path / "a.mcap", tmp_path / "b.mcap"
    save_run(run, str(p1))
    packed = load_run(str(p1), raw="packed")
    assert [s.raw for s in packed.sources] == [b"", b""] and all(len(s.packed) < s.size for s in packed.sources)
    save_run(packed, str(p2))
    back = load_run(str(p2))
    assert back.sources[0].raw == read(FIG41) and back.sources[1].raw == read(os.path.join(REAL_DVL, "adcp_auv_51.pd0"))
    assert_runs_equal(load_run(str(p1)), back)
    name = "raw/" + run.sources[1].id + ".zst"
    with McapReader(str(p1)) as r1, McapReader(str(p2)) as r2:  # the same frame, byte for byte
        assert r2.attachment(name) == r1.attachment(name) == packed.sources[1].packed
    bad = tmp_path / "bad.mcap"
    from dataclasses import replace

    save_run(replace(packed, sources=(packed.sources[0], replace(packed.sources[1], sha256="0" * 64))), str(bad))
    with pytest.raises(DamagedFile, match="sha256"):
        load_run(str(bad), raw="packed")


def test_a_chunk_whose_length_field_is_wild_is_damage_not_a_crash(tmp_path):
    """A chunk record whose data length says 2**64 - 1 bytes (a damaged field) is read to
    the file's end, as a slice reads, never an OverflowError from the reader's page
    release (the long CLI fuzz found it): the Run loads (the zstd frame ends where
    it ends) or is refused as damage."""
    import struct

    from dpreplay.io.mcapfile import DamagedFile, McapReader

    p = tmp_path / "a.mcap"
    save_run(_run(), str(p))
    with McapReader(str(p)) as r:
        pos = min(c.chunk_start_offset for c in r.summary.chunks)
    data = bytearray(p.read_bytes())
    cl = struct.unpack_from("<I", data, pos + 37)[0]
    struct.pack_into("<Q", data, pos + 41 + cl, 2 ** 64 - 1)
    p.write_bytes(bytes(data))
    try:
        run = load_run(str(p), verify=False)
    except DamagedFile:
        return
    assert len(run.streams["togsnav"]) == len(_run().streams["togsnav"])



def test_a_metadata_index_pointing_beyond_any_size_is_damage_not_a_crash(tmp_path):
    """A metadata index whose offset has its top bit flipped (2**63 and more: no C size
    holds it) made ``upgrade`` end in an OverflowError from struct (the long CLI fuzz
    found it): reading the metadata is a damaged file, exit 1 through the CLI."""
    import struct

    from click.testing import CliRunner

    from dpreplay.cli import main
    from dpreplay.io.mcapfile import DamagedFile, McapReader
    from dpreplay.io.mcapio import format_version

    p = tmp_path / "a.mcap"
    save_run(_run(), str(p))
    with McapReader(str(p)) as r:
        off = r.summary.metadata[0].offset
    data = bytearray(p.read_bytes())
    at = data.rindex(struct.pack("<Q", off))  # the index record, in the summary at the end
    data[at + 7] ^= 0x80
    p.write_bytes(bytes(data))
    with pytest.raises(DamagedFile, match="past the end"):
        format_version(str(p))
    r = CliRunner().invoke(main, ["upgrade", str(p), "-o", str(tmp_path / "u.mcap")])
    assert r.exit_code == 1 and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    assert str(p) in r.output and "past the end" in r.output


def test_version_1_file_loads_and_upgrades(tmp_path):
    from click.testing import CliRunner

    from dpreplay.cli import main

    assert format_version(V1) == "1"
    old = load_run(V1)
    assert {"togsnav", "plc", "estimates"} <= set(old.streams) and len(old.sources) == 2
    out = tmp_path / "v2.mcap"
    res = CliRunner().invoke(main, ["upgrade", V1, "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert format_version(str(out)) == FORMAT_VERSION
    check_run_file(out)
    new = load_run(str(out))
    for k in old.streams:
        pd.testing.assert_frame_equal(old.streams[k].drop(columns="t"), new.streams[k].drop(columns="t"))
        assert np.allclose(old.streams[k]["t"], new.streams[k]["t"], atol=1e-9, rtol=0)
    assert [s.raw for s in old.sources] == [s.raw for s in new.sources]
    res = CliRunner().invoke(main, ["upgrade", V1, "-o", V1])
    assert res.exit_code == 2 and "never overwrites an input" in res.output


def test_damage_is_detected(tmp_path):
    run = _run()
    p = tmp_path / "a.mcap"
    save_run(run, str(p))
    data = bytearray(read(p))
    with McapReader(str(p)) as r:
        chunk = r.summary.chunks[0].chunk_start_offset
    bad = bytearray(data)
    bad[chunk + 80] ^= 0xFF  # inside the compressed records of the first chunk
    q = tmp_path / "bad.mcap"
    q.write_bytes(bytes(bad))
    with pytest.raises(DamagedFile):
        load_run(str(q))
    with pytest.raises(DamagedFile, match="data section CRC"):
        McapReader(str(q), full=True)
    q.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(DamagedFile, match="no MCAP magic at the end \\(truncated\\)"):
        load_run(str(q))


def test_interrupted_write_leaves_no_file(tmp_path, monkeypatch):
    run = _run()
    p = tmp_path / "a.mcap"
    import dpreplay.io.mcapio as m

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(m, "payload_dtype", boom)
    with pytest.raises(RuntimeError):
        m.save_run(run, str(p))
    assert os.listdir(tmp_path) == []


def test_real_files_round_trip(tmp_path):
    """Every bundled real PD0 file: ingest -> save -> load exact, all readers agree."""
    for k, path in enumerate(sorted(glob.glob(os.path.join(REAL_DVL, "*")))):
        if path.endswith(".md"):
            continue
        run = ingest_files([path], RigConfig(latitude_deg=58.5))
        p = tmp_path / f"{k}.mcap"
        save_run(run, str(p))
        back = load_run(str(p))
        for s in run.streams:
            pd.testing.assert_frame_equal(run.streams[s], back.streams[s])
        assert struct.unpack("<I", read(p)[-12:-8])[0] != 0  # the summary CRC is written
