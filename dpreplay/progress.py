"""Progress of long work on stderr, for a person at a terminal and for a log.

At a terminal a tqdm bar (rate, elapsed and remaining time). Elsewhere (CI, a script, a
notebook's captured stderr) every ``every_s`` seconds at most one whole line is
written, plus the first and the last, so a log shows that work goes on without
a line per step. ``quiet`` (a command whose --json answer goes to the same
output) writes nothing. The clock is injectable (tests step it)."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm


class Progress:
    def __init__(self, label: str, total: int | None = None, stream=None, every_s: float = 10.0,
                 clock=time.monotonic, quiet: bool = False):
        self.label, self.total, self.every_s, self.clock, self.quiet = label, total, every_s, clock, quiet
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.n, self.text, self.last, self.t0 = 0, "", None, clock()
        self.written, self.shown = False, None
        self.bar = None
        if self.tty and not quiet:
            self.bar = tqdm(total=total, desc=label, file=self.stream, dynamic_ncols=True, leave=True)

    def line(self) -> str:
        count = f"{self.n} / {self.total}" if self.total is not None else str(self.n)
        took = self.clock() - self.t0
        return f"{self.label}: {count}{', ' + self.text if self.text else ''} ({took:.0f} s)"

    def _write(self) -> None:
        self.stream.write(self.line() + "\n")
        self.stream.flush()
        self.written, self.last, self.shown = True, self.clock(), (self.n, self.text)

    def update(self, n: int = 1, text: str | None = None) -> None:
        """``n`` more steps done; ``text``: what is being done now (or the counts so far)."""
        self.n += n
        if text is not None:
            self.text = text
        if self.quiet:
            return
        if self.bar is not None:
            if text is not None:
                self.bar.set_postfix_str(text, refresh=False)
            if n:
                self.bar.update(n)
            else:
                self.bar.refresh()
        elif self.last is None or self.clock() - self.last >= self.every_s:
            self._write()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.written and not self.quiet and self.shown != (self.n, self.text):  # the last step, if held back
            self._write()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
