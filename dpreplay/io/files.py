"""Files: inputs that are files (not devices or pipes), and outputs written
whole or not at all.

Every output goes to a temporary name next to its target
(``.NAME.dpreplay-PID-TAG.part``, TAG a hash of NAME and PID that only dpreplay
computes) and is renamed into place when complete. Where the file system keeps
extended attributes the temporary also carries ``user.dpreplay.partial = PID``.

A signal handler removes the temporaries being written (``remove_pending``); a
process killed outright (SIGKILL, power loss) cannot, so the next output written
to the same directory removes every temporary whose process is gone, and says so
on stderr. Only a file whose name carries the right TAG (and, where the file
system keeps them, the attribute) is ever removed: a user's ``.notes.tmp-9`` is
never touched."""

from __future__ import annotations

import errno
import hashlib
import os
import re
import stat
import sys
from contextlib import contextmanager

#: temporary files being written now: a signal handler removes them before the process exits
PENDING: set = set()
_TEMP = re.compile(r"^\.(?P<name>.+)\.dpreplay-(?P<pid>\d+)-(?P<tag>[0-9a-f]{12})\.part$")
_XATTR = "user.dpreplay.partial"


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


def _tag(name: str, pid: int) -> str:
    return hashlib.sha256(f"dpreplay partial output\0{name}\0{pid}".encode()).hexdigest()[:12]


def temp_path(path: str) -> str:
    d = os.path.dirname(os.path.abspath(path))
    name, pid = os.path.basename(path), os.getpid()
    return os.path.join(d, f".{name}.dpreplay-{pid}-{_tag(name, pid)}.part")


def is_temporary(name: str) -> bool:
    """True for a file name that dpreplay's ``temp_path`` gives (its tag verifies)."""
    m = _TEMP.match(name)
    return bool(m) and m["tag"] == _tag(m["name"], int(m["pid"]))


def _mark(tmp: str) -> None:
    """The attribute that says dpreplay wrote ``tmp`` (where the file system keeps attributes)."""
    try:
        os.setxattr(tmp, _XATTR, str(os.getpid()).encode())
    except (OSError, AttributeError):
        pass


def _marked_or_unmarkable(path: str, pid: int) -> bool:
    """The file carries dpreplay's attribute for ``pid``, or its file system keeps none."""
    try:
        return os.getxattr(path, _XATTR) == str(pid).encode()
    except AttributeError:  # no xattr calls on this platform
        return True
    except OSError as e:
        return e.errno in (errno.ENOTSUP, errno.EOPNOTSUPP)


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
        if not is_temporary(n):
            continue
        pid, path = int(_TEMP.match(n)["pid"]), os.path.join(directory, n)
        if pid == os.getpid() or _alive(pid) or not _marked_or_unmarkable(path, pid):
            continue
        try:
            os.remove(path)
        except OSError:
            continue
        removed.append(n)
        sys.stderr.write(f"dpreplay: removed {path}, a partial output left by an "
                         f"interrupted dpreplay (process {pid} is gone)\n")
    return removed


@contextmanager
def atomic_path(path: str):
    """A temporary path to write ``path`` through (for writers that need a file name)."""
    tmp = temp_path(path)
    remove_stale(os.path.dirname(tmp))
    PENDING.add(tmp)
    try:
        with open(tmp, "wb"):  # created here, so it carries the mark whoever writes it
            pass
        _mark(tmp)
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        if e.filename is None:  # a write that failed (a full disk): name the output it was for
            raise OSError(e.errno, e.strerror, path) from e
        raise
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
