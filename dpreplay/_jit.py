"""numba's ``njit`` for dpreplay's kernels, imported only after numba's cache
directory is set (``_cache``: keyed by a hash of the sources, which numba's own
per-file check is not). Every kernel module takes ``njit`` from here, so the
directory is set where numba is first needed and importing the package does
no work."""

from dpreplay._cache import configure

configure()

from numba import njit  # noqa: E402  (numba reads NUMBA_CACHE_DIR when imported)

__all__ = ["njit"]


#: below this many values a job is done in the calling thread: starting a pool
#: costs about a millisecond, more than the job (a live pass's few new samples)
POOL_MIN_VALUES = 20_000


def map_two(f, items, values: int) -> list:
    """``[f(x) for x in items]``, two at a time on a thread pool (the compiled and
    numpy parts release the GIL) when the work is worth it (``values``: how many
    values it handles in all, against ``POOL_MIN_VALUES``)."""
    items = list(items)
    if values < POOL_MIN_VALUES or len(items) < 2:
        return [f(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(f, items))
