"""Figures as the terminal shows them."""

from __future__ import annotations

import math


def figure(x, spec: str, scale: float = 1.0) -> str:
    """A figure for the terminal; n/a for a value the diagnostics could not give (None, NaN)."""
    if x is None or not math.isfinite(x):
        return "n/a"
    return format(scale * x, spec)
