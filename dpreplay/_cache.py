"""Where numba keeps dpreplay's compiled kernels.

numba's own cache checks only the file that defines a function, not the files of
the functions it calls or inlines, so after an edit or an upgrade it can load a
kernel built from older code. dpreplay therefore keys the cache directory by a
hash of all its sources: new code, new directory. A user's NUMBA_CACHE_DIR wins."""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path


@functools.cache
def source_hash() -> str:  # once per process: ingest, replay and every fleet dive's key ask for it
    h = hashlib.sha256()
    root = Path(__file__).parent
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> str:
    """Where the kernels are cached: the user's NUMBA_CACHE_DIR, else a directory
    of the user cache named by ``source_hash``."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return os.environ["NUMBA_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "dpreplay", "numba", source_hash())


def configure() -> None:
    """Point numba at ``cache_dir()``; must run before numba is imported (``_jit``)."""
    os.environ["NUMBA_CACHE_DIR"] = cache_dir()


def cold() -> bool:
    """No compiled kernel in the cache yet (first run after an install or upgrade)."""
    d = cache_dir()
    if not os.path.isdir(d):
        return True
    return not any(f.endswith(".nbi") for _, _, files in os.walk(d) for f in files)
