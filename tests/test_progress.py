"""Progress on stderr: redrawn in place at a terminal; elsewhere whole lines, at
most one per interval plus the first and the last; nothing with --json. A
stepped clock, no sleeps."""

from __future__ import annotations

import io

from click.testing import CliRunner

from dpreplay.cli import main
from dpreplay.progress import Progress


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_a_log_gets_the_first_line_one_per_interval_and_the_last():
    out, clock = io.StringIO(), Clock()
    with Progress("dives", 100, stream=out, every_s=10.0, clock=clock) as bar:
        for i in range(100):
            clock.t = 0.5 * i  # a step every 0.5 s: 50 s in all
            bar.update(1, f"done {i + 1}")
    lines = out.getvalue().splitlines()
    assert lines[0] == "dives: 1 / 100, done 1 (0 s)"
    assert [ln.split(":")[1].split(",")[0].strip() for ln in lines] == ["1 / 100", "21 / 100", "41 / 100", "61 / 100",
                                                                          "81 / 100", "100 / 100"]
    assert lines[-1] == "dives: 100 / 100, done 100 (50 s)"


def test_the_last_line_is_not_written_twice_and_quiet_writes_nothing():
    out, clock = io.StringIO(), Clock()
    with Progress("fit", stream=out, clock=clock) as bar:
        bar.update(1)
    assert out.getvalue() == "fit: 1 (0 s)\n"
    out = io.StringIO()
    with Progress("fit", 3, stream=out, clock=clock, quiet=True) as bar:
        bar.update(3)
    assert out.getvalue() == ""


def test_a_terminal_gets_a_tqdm_bar():
    out, clock = Tty(), Clock()
    with Progress("report (stages)", 2, stream=out, clock=clock) as bar:
        bar.update(0, "loading")
        bar.update(1)
        bar.update(1, "figures")
    text = out.getvalue()
    assert "\r" in text and text.endswith("\n")
    last = text.rstrip("\n").split("\r")[-1]
    assert last.startswith("report (stages): 100%") and "2/2" in last and "figures" in last


def test_a_cold_cache_is_announced_without_a_terminal(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "empty"))  # what dpreplay._cache.cold() looks at
    r = CliRunner().invoke(main, ["ingest", str(tmp_path / "missing.log"), "-o", str(tmp_path / "a.mcap")])
    assert r.exit_code == 2 and "compiling the filters and the controller" in r.output
    r = CliRunner().invoke(main, ["info", str(tmp_path / "missing.mcap")])
    assert "compiling" not in r.output  # info runs no kernel
