"""Reports printed to PDF the way a reader prints them: by a browser. Headless
Chromium (Debian's ``chromium``) renders the self-contained HTML with its print
style sheet (A4, figures never split) and writes the PDF."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile

from dpreplay.errors import InputError, UsageError
from dpreplay.io.files import atomic_path

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
TIMEOUT_S = 600.0


def browser() -> str | None:
    """The path of a Chromium-family browser that can print headless, or None."""
    env = os.environ.get("DPREPLAY_CHROMIUM")
    if env:
        return shutil.which(env) or (env if os.access(env, os.X_OK) else None)
    return next((p for p in map(shutil.which, BROWSERS) if p), None)


def no_browser(path: str) -> str:
    return (f"{path}: a PDF is printed by headless Chromium, which is not installed (Debian: apt install chromium; "
            "or set DPREPLAY_CHROMIUM to its path); write .html and print it from a browser")


def write_pdf(html: str, path: str) -> None:
    """Print ``html`` to ``path`` (atomically); refused with a sentence when no browser is installed."""
    exe = browser()
    if exe is None:
        raise UsageError(no_browser(path))
    with tempfile.TemporaryDirectory(prefix="dpreplay-print-") as d, atomic_path(path) as tmp:
        page = os.path.join(d, "report.html")
        with open(page, "w", encoding="utf-8") as fh:
            fh.write(html)
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-pdf-header-footer",
               f"--user-data-dir={os.path.join(d, 'profile')}", f"--print-to-pdf={tmp}", "file://" + page]
        try:
            done = subprocess.run(cmd, capture_output=True, timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise InputError(f"{path}: {exe} did not finish printing within {TIMEOUT_S:.0f} s") from None
        with open(tmp, "rb") as fh:
            head = fh.read(5)
        if done.returncode != 0 or head != b"%PDF-":
            last = (done.stderr.decode(errors="replace").strip().splitlines() or ["no message"])[-1]
            raise InputError(f"{path}: {exe} could not print the report (exit status {done.returncode}: {last[:200]})")
