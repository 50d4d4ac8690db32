"""Files: inputs that are files (not devices or pipes), and outputs written
whole or not at all.

Every output goes to a temporary name next to its target (``.NAME.tmp-PID``)
and is renamed into place when complete.

A signal handler removes the temporaries being written (``remove_pending``); a
process killed outright (SIGKILL, power loss) cannot, so the next output written
to the same directory removes every temporary whose process is gone, and says so
on stderr."""

from __future__ import annotations

import os
import re
import stat
import sys
from contextlib import contextmanager

#: temporary files being written now: a signal handler removes them before the process exits
PENDING: set = set()
_TEMP = re.compile(r"^\..+\.tmp-(\d+)$")


def not_a_file(path: str) -> str | None:
    """Why ``path`` cannot be read as a file (a device, FIFO or socket: no end, or
    blocking without a writer), or None. Checked with stat, before any open."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None  # open() reports it
    for test, what in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return f"is {what}, not a file"
    return None


def temp_path(path: str) -> str:
    d = os.path.dirname(os.path.abspath(path))
    return os.path.join(d, f".{os.path.basename(path)}.tmp-{os.getpid()}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale(directory: str) -> list[str]:
    """Remove the temporaries of dead dpreplay processes in ``directory``; their names."""
    removed = []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for n in names:
        m = _TEMP.match(n)
        if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            try:
                os.remove(os.path.join(directory, n))
            except OSError:
                continue
            removed.append(n)
            sys.stderr.write(f"dpreplay: removed {os.path.join(directory, n)}, a partial output left by an "
                             f"interrupted dpreplay (process {m.group(1)} is gone)\n")
    return removed


@contextmanager
def atomic_path(path: str):
    """A temporary path to write ``path`` through (for writers that need a file name)."""
    tmp = temp_path(path)
    remove_stale(os.path.dirname(tmp))
    PENDING.add(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        PENDING.discard(tmp)
        if os.path.exists(tmp):
            os.remove(tmp)


@contextmanager
def atomic_output(path: str):
    """An open binary file that becomes ``path`` when the block ends without an error."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def remove_pending() -> None:
    """Remove every temporary output still being written (from a signal handler)."""
    for tmp in list(PENDING):
        try:
            os.remove(tmp)
        except OSError:
            pass
