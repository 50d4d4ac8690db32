"""Thruster configuration (3.31) and thruster maps (3.29)."""

from __future__ import annotations

import numpy as np

from dpreplay.model.params import ThrusterParams


def configuration_matrix(tp: ThrusterParams) -> np.ndarray:
    """T of eq. 3.31: columns are thrusters 1..8 (1-4 vertical, 5-8 horizontal)."""
    l1, l2, l3, l4, l5, l6 = tp.l
    s, c = np.sin(np.radians(tp.alpha_deg)), np.cos(np.radians(tp.alpha_deg))
    return np.array([
        [0, 0, 0, 0, s, s, s, s],
        [0, 0, 0, 0, -c, c, -c, c],
        [1, 1, 1, 1, 0, 0, 0, 0],
        [l2, -l2, -l2, l2, -l5, l5, -l5, l5],
        [-l1, -l1, l3, l3, -l5, -l5, -l5, -l5],
        [0, 0, 0, 0, -l4, l4, l6, -l6],
    ], dtype=float)


def freq_from_thrust(F, tp: ThrusterParams):
    """Frequency (Hz) for a thrust (N), odd in F: eq. 3.29 or the fitted table."""
    F = np.clip(np.asarray(F, float), -tp.tau_max, tp.tau_max)
    if tp.map == "table":
        a = np.interp(np.abs(F), tp.table_thrust, tp.table_freq)
        return np.sign(F) * a
    return tp.map_a * np.sin(tp.map_b * F)  # eq. 3.29


def thrust_from_freq(f, tp: ThrusterParams):
    """Inverse map: thrust (N) a frequency (Hz) gives."""
    f = np.asarray(f, float)
    if tp.map == "table":
        return np.sign(f) * np.interp(np.abs(f), tp.table_freq, tp.table_thrust)
    return np.arcsin(np.clip(f / tp.map_a, -1.0, 1.0)) / tp.map_b
