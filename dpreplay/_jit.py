"""numba's ``njit`` for dpreplay's kernels, imported only after numba's cache
directory is set (``_cache``: keyed by a hash of the sources, which numba's own
per-file check is not). Every kernel module takes ``njit`` from here, so the
directory is set where numba is first needed and importing the package does
no work."""

from dpreplay._cache import configure

configure()

from numba import njit  # noqa: E402  (numba reads NUMBA_CACHE_DIR when imported)

__all__ = ["njit"]
