import os

import pytest
from hypothesis import settings

# Every property-based test is seeded: derandomized (the examples follow from the
# test itself), so a run is reproducible. ``--long`` runs the fuzzing campaign of
# tests/test_bad_input.py with FUZZ_SCALE times more examples.
settings.register_profile("seeded", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("seeded")


def pytest_addoption(parser):
    parser.addoption("--long", action="store_true", help="the long fuzzing campaign (about 20x the examples)")


def pytest_configure(config):
    if config.getoption("--long"):
        os.environ["DPREPLAY_FUZZ_SCALE"] = "20"

def wait_for(cond, what: str, timeout_s: float = 120.0, poll_s: float = 0.01) -> None:
    """Wait for an event another thread or process causes (``cond()`` turns true),
    however busy the machine; ``timeout_s`` only bounds a failure, it is no tolerance."""
    import time

    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"waited {timeout_s:.0f} s for {what}")
        time.sleep(poll_s)


def handlers_installed(pid: int, *signums: int) -> bool:
    """True once process ``pid`` catches every signal of ``signums`` (Linux: the
    SigCgt mask of /proc/PID/status): it is past its imports and in its command."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            mask = int(next(ln for ln in fh if ln.startswith("SigCgt:")).split()[1], 16)
    except (OSError, StopIteration):
        return False
    return all(mask >> (s - 1) & 1 for s in signums)


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "datasets")
REAL_DVL = os.path.join(DATA, "real-dvl")
FIG41 = os.path.join(DATA, "thesis", "figure-4.1.txt")


@pytest.fixture
def fig41_bytes():
    with open(FIG41, "rb") as fh:
        return fh.read()


def read(path):
    with open(path, "rb") as fh:
        return fh.read()


_SIM_CACHE = {}


def simulated(tmp_path_factory, scenario: str, seed: int = 0, duration=None):
    """(Run, truth) of a simulated scenario, ingested from the files the simulator
    wrote (so the parsers are in the loop). Cached per session."""
    key = (scenario, seed, duration)
    if key not in _SIM_CACHE:
        import pandas as pd

        from dpreplay.io.mcapio import load_run
        from dpreplay.sim.io import write_simulation
        from dpreplay.sim.scenarios import SCENARIOS

        d = tmp_path_factory.mktemp(f"sim-{scenario}-{seed}")
        paths = write_simulation(SCENARIOS[scenario], str(d / f"{scenario}.log"), seed=seed, duration_s=duration,
                                 rate_hz=10.0, latitude_deg=58.5, spec_name="ikm1", run_out=str(d / "run.mcap"))
        _SIM_CACHE[key] = (load_run(paths["run"]), pd.read_csv(paths["truth"]), paths)
    return _SIM_CACHE[key]


# ------------------------------------------------------------- Run-file readers

JS = os.path.join(ROOT, "tests", "js")
JS_PACKAGES = ("@mcap/core", "@foxglove/rosmsg", "@foxglove/rosmsg-serialization", "fzstd")


def js_reader_available() -> bool:
    import shutil

    return bool(shutil.which("node")) and all(os.path.isdir(os.path.join(JS, "node_modules", p)) for p in JS_PACKAGES)


JS_TIMEOUT_S = 900.0  # bounds a hung reader only; under load a Run file took it over 120 s (CI plus a second job)


def read_with_js(path) -> dict:
    """@mcap/core's streaming and indexed readers (CRCs on) and Foxglove's ROS 1
    decoder on ``path`` (tests/js/check_mcap.mjs). In CI the packages must be there."""
    import json
    import subprocess

    if not js_reader_available():
        if os.environ.get("DPREPLAY_SKIP_JS") == "1" and not os.environ.get("CI"):
            pytest.skip("DPREPLAY_SKIP_JS=1: the second MCAP reader (Node, tests/js) is left out")
        pytest.fail("the second MCAP reader needs Node and the npm packages of tests/js (" + ", ".join(JS_PACKAGES)
                    + "): the README's test command installs them (cd tests/js && npm install); without Node, "
                    "DPREPLAY_SKIP_JS=1 skips this reader by name")
    out = subprocess.run(["node", os.path.join(JS, "check_mcap.mjs"), str(path)], cwd=JS, capture_output=True,
                         text=True, timeout=JS_TIMEOUT_S)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def check_run_file(path) -> dict:
    """Every reader agrees with the file's summary: Python mcap's streaming
    (NonSeekingReader) and indexed readers with CRC validation, the JS readers, and
    the message counts per channel equal the Statistics record. Returns the counts."""
    from mcap.reader import NonSeekingReader, make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh, validate_crcs=True).get_summary()
    counted = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    expected = {k: n for k, n in counted.items() if n}  # readers report no count for an empty channel
    for topic, ch in {c.topic: c for c in summary.channels.values()}.items():
        assert summary.schemas[ch.schema_id].encoding in ("ros1msg",), topic
    streamed: dict = {}
    with open(path, "rb") as fh:
        for _, ch, _ in NonSeekingReader(fh, validate_crcs=True).iter_messages():
            streamed[ch.topic] = streamed.get(ch.topic, 0) + 1
    indexed: dict = {}
    with open(path, "rb") as fh:
        for _, ch, _ in make_reader(fh, validate_crcs=True).iter_messages():
            indexed[ch.topic] = indexed.get(ch.topic, 0) + 1
    assert streamed == expected == indexed
    if js_reader_available() or os.environ.get("CI"):
        js = read_with_js(path)
        assert js["streaming"]["counts"] == expected == js["indexed"]["counts"]
        assert js["streaming"]["summary"] == counted
    from dpreplay.io.mcapfile import McapReader

    with McapReader(str(path), full=True):  # the data-section CRC as well
        pass
    return counted


@pytest.fixture(autouse=True)
def _every_run_file_is_read_back(monkeypatch):
    """Every Run the suite writes through save_run is read back by every reader."""
    import dpreplay.io.mcapio as m

    original = m.save_run

    def save_and_check(run, path, *a, **k):
        original(run, path, *a, **k)
        check_run_file(path)

    monkeypatch.setattr(m, "save_run", save_and_check)


@pytest.fixture(scope="session", autouse=True)
def _kernels_compiled(tmp_path_factory):
    """On a cold numba cache (a fresh clone, an edited source) the kernels are
    compiled before the first test, as ``.ci/run`` does: a cold cache makes every
    command print its compile notice, which a test reading --json from the
    output would take for part of the answer."""
    from dpreplay import _cache

    if not _cache.cold():
        return
    from click.testing import CliRunner

    from dpreplay.cli import main

    d = tmp_path_factory.mktemp("warm")
    rdi = os.path.join(ROOT, "datasets", "real-dvl", "RDI_withBT.000")
    for args in (["simulate", "station_keeping_seabed", "-o", d / "sk.log", "--run", d / "sk.mcap", "--seed", "1",
                  "--duration", "20"], ["replay", d / "sk.mcap", "-o", d / "skr.mcap"],
                 ["ingest", rdi, "-o", d / "rdi.mcap"], ["replay", d / "rdi.mcap", "-o", d / "rdir.mcap", "--smooth"]):
        CliRunner().invoke(main, [str(a) for a in args])
