"""Robust statistics shared by the fleet report (outlier dives) and the joint
fits of ``tune`` (the Run that disagrees): pure numpy."""

from __future__ import annotations

import numpy as np


def robust_z(x: np.ndarray) -> np.ndarray:
    """(x - median) / (1.4826 MAD); 0 where the spread is nil."""
    x = np.asarray(x, float)
    med = np.nanmedian(x)
    mad = 1.4826 * np.nanmedian(np.abs(x - med))
    if not np.isfinite(mad) or mad == 0:
        return np.zeros_like(x)
    return (x - med) / mad
