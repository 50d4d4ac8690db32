"""pass / warn / fail: the one way a figure is judged against its bands, for the
estimator diagnostics (``estimators.diagnostics.LIMITS``), the sea-trial
criteria of the plans (``metrics``) and what-if's consistency check."""

from __future__ import annotations

import math
import numbers

LEVELS = ("pass", "warn", "fail")
NA = "n/a"  # a figure that cannot be computed: no level, and not a pass


def level(value, limit, warn=None, comparator: str = "<=") -> str:
    """The level of ``value`` against ``limit`` (pass) and ``warn`` (warn; above both:
    fail). Numbers compare with ``comparator`` ("<=" or ">="); a level limit
    ("pass", "warn") compares levels by rank. None, NaN or an unknown level: n/a."""
    if value is None or (isinstance(value, numbers.Real) and not math.isfinite(value)):
        return NA
    if isinstance(limit, str):
        if value not in LEVELS:
            return NA
        if LEVELS.index(value) <= LEVELS.index(limit):
            return "pass"
        return "warn" if warn is not None and LEVELS.index(value) <= LEVELS.index(warn) else "fail"
    ok = (lambda v, lim: v <= lim) if comparator == "<=" else (lambda v, lim: v >= lim)
    if ok(value, limit):
        return "pass"
    return "warn" if warn is not None and ok(value, warn) else "fail"


def worst(levels) -> str:
    """The worst of ``levels``; n/a when none is a level."""
    ls = [x for x in levels if x in LEVELS]
    return max(ls, key=LEVELS.index) if ls else NA
